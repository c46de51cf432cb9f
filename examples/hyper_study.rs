//! Hyperparameter-rule study on real environment maps (docs/hyperparameters.md).
//!
//! For every map: diffuse (albedo 1) and one glossy lobe, `--normals` Fibonacci shading normals,
//! n = 20, 40, 80 Sobol points (cosine map, the same points for every method). Methods:
//! QMC, QMC with the fitted SG mixture as control variate, and BMC with three prior means
//! (map average, GLS constant, SG mixture) × three rules (ML-II, LOO, held-out integral).
//! Reference: exact per-pixel sums of the map against `p` (texel × p(pixel centre) × solid angle).
//!
//! Run: `cargo run --release --example hyper_study [-- --maps DIR] [--normals 1024]`

mod common;

use std::time::Instant;

use adaptive_bmc::envprior::{fit_sg_mixture, EnvFitOptions};
use adaptive_bmc::hyper::{
    self, fibonacci_sphere, gls_weights, FitOptions, MeanModel, Rule, TrainingSet,
};
use adaptive_bmc::prelude::*;
use common::envmap::EnvMap;
use common::metrics::{median_abs_error, rmse, ErrorStats};
use common::study::{pixel_references, study_frames, study_glossy};
use glam::DVec3;
use rayon::prelude::*;

struct Args {
    maps: std::path::PathBuf,
    normals: usize,
}

fn args() -> Args {
    let mut a = Args {
        maps: "/work/shared/data/envmaps".into(),
        normals: 1024,
    };
    let v: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < v.len() {
        match v[i].as_str() {
            "--maps" => {
                a.maps = v[i + 1].clone().into();
                i += 1;
            }
            "--normals" => {
                a.normals = v[i + 1].parse().expect("--normals N");
                i += 1;
            }
            other => panic!("unknown argument {other}"),
        }
        i += 1;
    }
    a
}

/// Per-pixel reference `Σ texel · p(local dir) · Ω` for every normal.

#[derive(Clone, Copy, PartialEq)]
enum Mean {
    Avg,
    Gls,
    Mix,
}

impl Mean {
    fn name(self) -> &'static str {
        match self {
            Mean::Avg => "avg",
            Mean::Gls => "GLS",
            Mean::Mix => "SG-mix",
        }
    }
}

fn rule_name(r: Rule) -> &'static str {
    match r {
        Rule::MaximumLikelihood => "ML-II",
        Rule::LeaveOneOut => "LOO",
        Rule::HeldOutIntegral => "held-out",
        Rule::HeldOutRelative => "held-out-rel",
        Rule::HeldOutBalanced => "held-out-bal",
    }
}

struct Ctx<'a> {
    points: &'a PointSet,
    frames: &'a [Frame],
    /// Samples per test normal.
    ys: &'a [Vec<DVec3>],
    /// Mixture at the samples per test normal.
    mix_y: &'a [Vec<DVec3>],
    avg: DVec3,
}

/// BMC estimates at all test normals for one (mean, ℓ, η) and measure.
fn bmc_estimates(
    c: &Ctx<'_>,
    mean: Mean,
    ell: f64,
    eta: f64,
    measure: &SgMeasure,
    mix_int: &[DVec3],
) -> Vec<DVec3> {
    let prior = GpPrior::new(SeKernel::new(ell, 1.0).unwrap(), ConstantMean::ZERO)
        .with_noise_variance(eta)
        .unwrap();
    let plan = BmcQuadrature::builder(prior, measure.clone())
        .level(c.points.clone())
        .with_variance(false)
        .build()
        .unwrap();
    let w = match mean {
        Mean::Gls => gls_weights(&plan, 1).unwrap(),
        _ => plan.weights(1).unwrap().to_vec(),
    };
    let mass = measure.mass();
    (0..c.frames.len())
        .map(|h| {
            let y = &c.ys[h];
            match mean {
                Mean::Avg => {
                    c.avg * mass
                        + w.iter()
                            .zip(y)
                            .map(|(wi, v)| *wi * (*v - c.avg))
                            .sum::<DVec3>()
                }
                Mean::Gls => w.iter().zip(y).map(|(wi, v)| *wi * *v).sum(),
                Mean::Mix => {
                    mix_int[h]
                        + w.iter()
                            .zip(y.iter().zip(&c.mix_y[h]))
                            .map(|(wi, (v, m))| *wi * (*v - *m))
                            .sum::<DVec3>()
                }
            }
        })
        .collect()
}

fn main() {
    let a = args();
    let mut files: Vec<_> = std::fs::read_dir(&a.maps)
        .expect("maps dir")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("hdr" | "exr")))
        .collect();
    files.sort();
    let t_all = Instant::now();
    let frames = study_frames(a.normals);
    let train_normals = fibonacci_sphere(256, 0.5);
    let diffuse = SgMeasure::diffuse(1.0).unwrap();
    let glossy = study_glossy();
    let rules = [
        Rule::MaximumLikelihood,
        Rule::LeaveOneOut,
        Rule::HeldOutIntegral,
        Rule::HeldOutRelative,
    ];
    let means = [Mean::Avg, Mean::Gls, Mean::Mix];
    let mut summary = Vec::new();
    for file in &files {
        let t0 = Instant::now();
        let map = EnvMap::load(file).expect("load map");
        let f = |d: DVec3| map.lookup(d);
        let mut refs = pixel_references(&map, &frames, &[&diffuse, &glossy]).into_iter();
        let (refs_d, refs_g) = (refs.next().unwrap(), refs.next().unwrap());
        let env = fit_sg_mixture(f, &EnvFitOptions::default()).unwrap();
        let mix = env.mixture.clone();
        let avg = env.average;
        let mix_int = |m: &SgMeasure| -> Vec<DVec3> {
            frames
                .par_iter()
                .map(|fr| mix.transformed(|d| fr.to_local(d)).integral(m))
                .collect()
        };
        let mi_d = mix_int(&diffuse);
        let mi_g = mix_int(&glossy);
        println!(
            "\n## {}  (SG fit: {} lobes, {} narrow, rel. L2 {:.3}, sphere-integral error {:+.2e}; prep {:.1}s)",
            map.name,
            mix.lobes().len(),
            env.narrow_lobes,
            env.relative_l2,
            env.integral_error,
            t0.elapsed().as_secs_f64()
        );
        for n in [20usize, 40, 80] {
            let points = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
            let ys: Vec<Vec<DVec3>> = frames
                .par_iter()
                .map(|fr| {
                    points
                        .directions()
                        .iter()
                        .map(|&x| f(fr.to_world(x)))
                        .collect()
                })
                .collect();
            let mix_y: Vec<Vec<DVec3>> = frames
                .par_iter()
                .map(|fr| {
                    points
                        .directions()
                        .iter()
                        .map(|&x| mix.value(fr.to_world(x)))
                        .collect()
                })
                .collect();
            let ctx = Ctx {
                points: &points,
                frames: &frames,
                ys: &ys,
                mix_y: &mix_y,
                avg,
            };
            let training = TrainingSet::from_fn(&points, &train_normals, f)
                .unwrap()
                .with_references(&diffuse, 4096, Some(&mix), f)
                .unwrap();
            let configs: Vec<(Mean, Rule)> = means
                .iter()
                .flat_map(|&m| rules.iter().map(move |&r| (m, r)))
                .collect();
            let fits: Vec<_> = configs
                .par_iter()
                .map(|&(m, r)| {
                    let opts = FitOptions {
                        rule: r,
                        mean: match m {
                            Mean::Avg => MeanModel::Constant(avg),
                            Mean::Gls => MeanModel::Gls,
                            Mean::Mix => MeanModel::Mixture(mix.clone()),
                        },
                        ..FitOptions::default()
                    };
                    hyper::fit(&training, &opts).unwrap()
                })
                .collect();
            for (mname, measure, refs, mi) in [
                ("diffuse", &diffuse, &refs_d, &mi_d),
                ("glossy", &glossy, &refs_g, &mi_g),
            ] {
                let qmc = QmcQuadrature::new(measure, vec![points.clone()]).unwrap();
                let q: Vec<DVec3> = ys
                    .iter()
                    .map(|y| qmc.estimate_rgb(y).unwrap().mean)
                    .collect();
                let qcv: Vec<DVec3> = (0..frames.len())
                    .map(|h| {
                        let r: Vec<DVec3> =
                            ys[h].iter().zip(&mix_y[h]).map(|(a, b)| *a - *b).collect();
                        mi[h] + qmc.estimate_rgb(&r).unwrap().mean
                    })
                    .collect();
                let (q_rmse, q_med) = (rmse(&q, refs, None), median_abs_error(&q, refs, None));
                let (c_rmse, c_med) = (rmse(&qcv, refs, None), median_abs_error(&qcv, refs, None));
                let (q_st, c_st) = (
                    ErrorStats::of(&q, refs, None),
                    ErrorStats::of(&qcv, refs, None),
                );
                println!(
                    "\n### {} {mname} n = {n}   (ref. RMS {:.4})",
                    map.name,
                    common::metrics::rms(refs, None)
                );
                println!("| method | ℓ | η | RMSE | median | RMSE / QMC | RMSE / QMC-CV | relMSE | median rel | p99 rel | relMSE / QMC |");
                println!("|---|---|---|---|---|---|---|---|---|---|---|");
                println!(
                    "| QMC | | | {q_rmse:.4e} | {q_med:.3e} | 1.000 | {:.3} | {:.3e} | {:.3e} | {:.3e} | 1.000 |",
                    q_rmse / c_rmse,
                    q_st.relmse,
                    q_st.median_rel,
                    q_st.p99_rel
                );
                println!(
                    "| QMC + SG-mix CV | | | {c_rmse:.4e} | {c_med:.3e} | {:.3} | 1.000 | {:.3e} | {:.3e} | {:.3e} | {:.3} |",
                    c_rmse / q_rmse,
                    c_st.relmse,
                    c_st.median_rel,
                    c_st.p99_rel,
                    c_st.relmse / q_st.relmse
                );
                for (&(m, r), fit) in configs.iter().zip(&fits) {
                    let est =
                        bmc_estimates(&ctx, m, fit.length_scale, fit.noise_ratio, measure, mi);
                    let (e_rmse, e_med) =
                        (rmse(&est, refs, None), median_abs_error(&est, refs, None));
                    let e_st = ErrorStats::of(&est, refs, None);
                    println!(
                        "| BMC {} {} | {:.3} | {:.0e} | {e_rmse:.4e} | {e_med:.3e} | {:.3} | {:.3} | {:.3e} | {:.3e} | {:.3e} | {:.3} |",
                        m.name(),
                        rule_name(r),
                        fit.length_scale,
                        fit.noise_ratio,
                        e_rmse / q_rmse,
                        e_rmse / c_rmse,
                        e_st.relmse,
                        e_st.median_rel,
                        e_st.p99_rel,
                        e_st.relmse / q_st.relmse
                    );
                    summary.push((
                        map.name.clone(),
                        mname,
                        n,
                        m.name(),
                        rule_name(r),
                        e_rmse / q_rmse,
                        e_rmse / c_rmse,
                        e_med / q_med,
                        e_med / c_med,
                        fit.length_scale,
                        e_st.relmse / q_st.relmse,
                        e_st.median_rel / q_st.median_rel,
                    ));
                }
                // Sensitivity of the held-out fits to ℓ.
                let mut line = String::new();
                for (&(m, r), fit) in configs.iter().zip(&fits) {
                    if !r.needs_references() {
                        continue;
                    }
                    let base = if m == Mean::Mix { c_rmse } else { q_rmse };
                    let vals: Vec<String> = [
                        0.5,
                        std::f64::consts::FRAC_1_SQRT_2,
                        1.0,
                        std::f64::consts::SQRT_2,
                        2.0,
                    ]
                    .iter()
                    .map(|&s| {
                        let ell = (fit.length_scale * s).max(1e-3);
                        let est = bmc_estimates(&ctx, m, ell, fit.noise_ratio, measure, mi);
                        format!("{:.3}", rmse(&est, refs, None) / base)
                    })
                    .collect();
                    line += &format!(" {} [{}]", m.name(), vals.join(" "));
                }
                println!("\nsensitivity (RMSE / {{QMC, QMC-CV for SG-mix}} at ℓ×0.5,0.71,1,1.41,2):{line}");
            }
        }
        println!("\n(map done in {:.1}s)", t0.elapsed().as_secs_f64());
    }
    println!("\n## Summary: worst / median RMSE ratio per (measure, mean, rule) over maps and n");
    println!("| measure | mean | rule | worst RMSE/QMC | median RMSE/QMC | worst RMSE/QMC-CV | median RMSE/QMC-CV | maps×n better than QMC | median-err/QMC (median) | worst relMSE/QMC | worst median-rel/QMC |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for mname in ["diffuse", "glossy"] {
        for m in means {
            for r in rules {
                let rows: Vec<_> = summary
                    .iter()
                    .filter(|s| s.1 == mname && s.3 == m.name() && s.4 == rule_name(r))
                    .collect();
                if rows.is_empty() {
                    continue;
                }
                let med = |v: &mut Vec<f64>| {
                    v.sort_by(f64::total_cmp);
                    v[v.len() / 2]
                };
                let mut a: Vec<f64> = rows.iter().map(|s| s.5).collect();
                let mut b: Vec<f64> = rows.iter().map(|s| s.6).collect();
                let mut c: Vec<f64> = rows.iter().map(|s| s.7).collect();
                let better = a.iter().filter(|&&x| x < 1.0).count();
                let total = a.len();
                let worst_rel = rows.iter().map(|s| s.10).fold(0.0, f64::max);
                let worst_medrel = rows.iter().map(|s| s.11).fold(0.0, f64::max);
                println!(
                    "| {mname} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {better}/{total} | {:.3} | {worst_rel:.3} | {worst_medrel:.3} |",
                    m.name(),
                    rule_name(r),
                    a.iter().cloned().fold(0.0, f64::max),
                    med(&mut a),
                    b.iter().cloned().fold(0.0, f64::max),
                    med(&mut b),
                    med(&mut c)
                );
            }
        }
    }
    println!("\ntotal {:.1}s", t_all.elapsed().as_secs_f64());
}

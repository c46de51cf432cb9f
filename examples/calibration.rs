//! Calibration study of the BMC error bars (docs/calibration.md, THEORY §11.5).
//!
//! z = (Î − I)/σ over many shading points, per channel, for
//! * GP draws with known hyperparameters (`env = gp_draws`; exact integrals by `GpSampler`),
//! * SG-mixture scenes (`env = sg_scene_<seed>`; exact closed-form integrals),
//! * each shared map (`env = <map>`; exact per-texel references of the nearest-texel map) and
//!   the same map with the compact lights split out (`env = <map>+split`: BMC on the remainder,
//!   the lights integrated by the split's rule),
//! * BQ over the visibility (`env = bq_visibility_<map>[+split]`, the occlusion renderer's
//!   `bq_visibility`: `VisibilityQuadrature::integrate_with_std`) on the default configuration's
//!   remainder as a 64 × 32 cell sky, with random analytic occluders (spherical caps and a wall)
//!   per shading point, so that the occluded integral is an exact sum over the visible cells;
//!   `default` = the renderer's rule (`(ℓ, η)` pooled over 64 pilot points), `per_call` = the
//!   grid searched at every point,
//!
//! diffuse and glossy (the studies' lobe), n = 20 / 40 / 80, Sobol points (cosine map; for the
//! glossy measure pushed through the lobe's vMF warp, the default renderer's lobe-adapted
//! directions), the
//! crate's default prior (`EnvironmentPrior`, SG-mixture mean, held-out hyperparameter rule).
//! Methods: `plan` (the plan's fixed-σf² σ), `ml` (ML-rescaled Gaussian σ), `student_t`
//! (`Calibrator::default()`, ν = n), `eb` (inverse-gamma prior by empirical Bayes on the
//! training normals), `default` (the crate's rule `calibration::fit_environment`: EB prior plus
//! held-out inflation; for GP draws, where the hyperparameters are known, `Calibrator::default()`).
//!
//! Part 2 (refinement): two levels 20 + 20, error-targeted refinement (`ErrorTarget`, relative and
//! absolute σ) against colour entropy at the same total number of samples over all shading
//! points (25 % and 50 % of the points refined), relMSE and RMSE against the exact references.
//!
//! Output (`--out DIR`, default `out/calibration`): `calibration.csv`
//! (`env,measure,n,method,coverage_1sigma,coverage_2sigma,median_abs_z`), `reliability.png`
//! (+ `.csv`), `refinement.csv`; the tables on stdout.
//!
//! Run: `cargo run --release --example calibration [-- --quick] [--maps DIR] [--normals N]
//! [--out DIR]`; an unknown flag is an error with the usage.

mod common;

use std::path::PathBuf;
use std::time::Instant;

use adaptive_bmc::calibration::{
    fit_environment, Calibrator, GpSampler, HeldOutOptions, ScalePrior, ScaleStatistics,
};
use adaptive_bmc::envprior::{EnvPriorOptions, EnvironmentPrior, MixtureControlVariate};
use adaptive_bmc::hyper::fibonacci_sphere;
use adaptive_bmc::lights::{LatLongMap, LightSplit, Reconstruction, SplitOptions};
use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::LUMINANCE;
use adaptive_bmc::visibility::{KnownRadiance, PointLight, VisibilityQuadrature};
use adaptive_bmc::warp::LobeWarp;
use clap::Parser;
use common::envmap::EnvMap;
use common::metrics::ErrorStats;
use common::plot::{write_plot, PlotSpec, Series, PALETTE};
use common::study::{pixel_references, study_frames, study_glossy};
use glam::DVec3;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

const SIZES: [usize; 3] = [20, 40, 80];
const METHODS: [&str; 5] = ["default", "student_t", "eb", "ml", "plan"];
/// Nominal levels of the reliability plot.
const LEVELS: [f64; 10] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.683, 0.8, 0.9, 0.954];

/// Command line (clap, as the other examples).
#[derive(Parser, Debug)]
#[command(about = "Calibration study of the BMC error bars (docs/calibration.md)")]
struct Args {
    /// The bundled maps and fewer shading points (a run under 2 minutes after the build).
    #[arg(long)]
    quick: bool,
    /// Folder of .hdr/.exr maps (default: $ABMC_MAP_DIR or /work/shared/data/envmaps; with
    /// --quick the bundled maps).
    #[arg(long)]
    maps: Option<PathBuf>,
    /// Study shading points (Fibonacci normals); default 1024, or 128 with --quick.
    #[arg(long)]
    normals: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "out/calibration")]
    out: PathBuf,
    /// Also write `points.csv`: every map and SG-scene shading point's raw statistics (estimate,
    /// reference, quadratic form, plan variance, the default σ), and `bq_points.csv` (the
    /// `bq_visibility` rows' estimate, reference, σ and occluded sample count), for offline
    /// analysis.
    #[arg(long)]
    dump: bool,
}

/// The resolved settings of a run.
struct Settings {
    quick: bool,
    dump: bool,
    maps: PathBuf,
    normals: usize,
    out: PathBuf,
}

fn args() -> Settings {
    let a = Args::parse();
    let maps = if a.quick {
        common::envmap::bundled_dir()
    } else {
        a.maps.unwrap_or_else(|| {
            std::env::var_os(common::envmap::MAP_DIR_ENV)
                .map_or_else(|| "/work/shared/data/envmaps".into(), Into::into)
        })
    };
    Settings {
        quick: a.quick,
        dump: a.dump,
        maps,
        normals: a.normals.unwrap_or(if a.quick { 128 } else { 1024 }),
        out: a.out,
    }
}

/// The directions of the default renderer configuration (`abmc_env`, THEORY §11.6) for a
/// measure: the cosine set itself for the diffuse measure; for a glossy measure the set pushed
/// through the folded vMF warp of its lobe (as `examples/common/lobe.rs` does per view bin).
fn lobe_adapted(measure: &SgMeasure, set: &PointSet) -> PointSet {
    match measure.terms() {
        [t] if t.lobe.sharpness() > 0.0 => {
            let warp = LobeWarp::vmf(t.lobe.axis(), t.lobe.sharpness()).unwrap();
            warp.warp_set(set, HemisphereMap::Cosine).unwrap().0
        }
        _ => set.clone(),
    }
}

/// One z sample: the error and the estimate it belongs to (for the reliability curve).
#[derive(Clone, Copy)]
struct Z {
    err: f64,
    sigma: f64,
    dof: Option<f64>,
}

impl Z {
    fn z(&self) -> f64 {
        if self.sigma > 0.0 {
            self.err.abs() / self.sigma
        } else if self.err == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    }
}

fn zs(e: &Estimate<DVec3>, reference: DVec3) -> [Z; 3] {
    let s = e.std_dev();
    std::array::from_fn(|c| Z {
        err: e.mean[c] - reference[c],
        sigma: s[c],
        dof: e.dof,
    })
}

struct Row {
    env: String,
    measure: &'static str,
    n: usize,
    method: &'static str,
    cov1: f64,
    cov2: f64,
    median: f64,
}

fn summarize(env: &str, measure: &'static str, n: usize, method: &'static str, z: &[Z]) -> Row {
    let mut a: Vec<f64> = z.iter().map(Z::z).collect();
    a.sort_by(f64::total_cmp);
    let m = a.len() as f64;
    Row {
        env: env.to_owned(),
        measure,
        n,
        method,
        cov1: a.iter().filter(|&&x| x <= 1.0).count() as f64 / m,
        cov2: a.iter().filter(|&&x| x <= 2.0).count() as f64 / m,
        median: a[a.len() / 2],
    }
}

/// Share of the credible intervals of each nominal level that contain the reference (the
/// quantile factor is computed once per distinct `dof`).
fn reliability(z: &[Z]) -> Vec<(f64, f64)> {
    let mut cache: std::collections::HashMap<(u64, usize), f64> = Default::default();
    LEVELS
        .iter()
        .enumerate()
        .map(|(li, &l)| {
            let hit = z
                .iter()
                .filter(|s| {
                    let key = (s.dof.map_or(0, f64::to_bits), li);
                    let q = *cache.entry(key).or_insert_with(|| {
                        Estimate {
                            dof: s.dof,
                            ..Estimate::new(0.0, 1.0)
                        }
                        .quantile_factor(l)
                        .unwrap()
                    });
                    s.z() <= q
                })
                .count();
            (l, hit as f64 / z.len() as f64)
        })
        .collect()
}

/// Everything per shading point of one plan: the plan's estimate, its scale statistics and the
/// reference, plus the offset added to the estimate (the split's exact light part).
struct Points {
    est: Vec<Estimate<DVec3>>,
    stats: Vec<ScaleStatistics>,
    refs: Vec<DVec3>,
}

fn evaluate(
    plan: &MixtureControlVariate<BmcQuadrature>,
    frames: &[Frame],
    f: &(dyn Fn(DVec3) -> DVec3 + Sync),
    offset: &(dyn Fn(&Frame) -> DVec3 + Sync),
    refs: &[DVec3],
) -> Points {
    let per: Vec<(Estimate<DVec3>, ScaleStatistics)> = frames
        .par_iter()
        .map(|fr| {
            let at = plan.at(fr);
            let y: Vec<DVec3> = at.directions().iter().map(|&d| f(fr.to_world(d))).collect();
            let mut e = at.estimate_rgb(&y).unwrap();
            e.mean += offset(fr);
            (e, at.scale_statistics(&y).unwrap())
        })
        .collect();
    Points {
        est: per.iter().map(|p| p.0).collect(),
        stats: per.iter().map(|p| p.1).collect(),
        refs: refs.to_vec(),
    }
}

/// The z samples of every method on one set of points.
fn methods(p: &Points, default: &Calibrator, eb: &Calibrator) -> Vec<(&'static str, Vec<Z>)> {
    let mut out: Vec<(&'static str, Vec<Z>)> = METHODS.iter().map(|&m| (m, Vec::new())).collect();
    for ((e, s), r) in p.est.iter().zip(&p.stats).zip(&p.refs) {
        let ml = Estimate::new(e.mean, s.quad_form * (s.variance / s.samples as f64));
        let list = [
            default.apply(*e, s).unwrap(),
            Calibrator::default().apply(*e, s).unwrap(),
            eb.apply(*e, s).unwrap(),
            ml,
            *e,
        ];
        for (k, est) in list.iter().enumerate() {
            out[k].1.extend(zs(est, *r));
        }
    }
    out
}

/// Analytic occluders of one shading point, in its local frame: spherical caps (an occluding
/// sphere seen from the point: centre direction, cosine of its angular radius) and at most one
/// wall (the half-space `ω · a > t` of a horizontal axis `a`, a wall on one side).
struct Occluders {
    caps: Vec<(DVec3, f64)>,
    wall: Option<(DVec3, f64)>,
}

impl Occluders {
    /// One to three caps of angular radius 0.15–0.6 rad centred anywhere above the horizon, and
    /// a wall on half of the points: from no occlusion at all to most of the hemisphere.
    fn random(seed: u64) -> Self {
        let mut rng = rand::rngs::StdRng::seed_from_u64(0x0CC1 ^ seed.wrapping_mul(0x9E37_79B9));
        let caps = (0..rng.random_range(1..=3))
            .map(|_| {
                let z: f64 = rng.random_range(0.05..1.0);
                let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let r = (1.0 - z * z).sqrt();
                let radius: f64 = rng.random_range(0.15..0.6);
                (DVec3::new(r * phi.cos(), r * phi.sin(), z), radius.cos())
            })
            .collect();
        let wall = rng.random_bool(0.5).then(|| {
            let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            (
                DVec3::new(phi.cos(), phi.sin(), 0.0),
                rng.random_range(0.0..0.6),
            )
        });
        Self { caps, wall }
    }

    fn visible(&self, w: DVec3) -> bool {
        self.caps.iter().all(|&(c, cos_r)| w.dot(c) <= cos_r)
            && self.wall.is_none_or(|(a, t)| w.dot(a) <= t)
    }
}

/// The known radiance of the occlusion renderer's `bq_visibility` for a map: `f` (the map or the
/// split's remainder) as 64 × 32 cells of texels (solid-angle-weighted box filter), each a point
/// light of the cell's power at the cell centre. The scene's sky *is* these point lights, so the
/// occluded integral `Σ_p Φ_p ρ(ω_p) V(ω_p)` is exact.
fn sky_cells(map: &EnvMap, f: &(dyn Fn(DVec3) -> DVec3 + Sync)) -> KnownRadiance {
    let full = EnvMap::from_dir_fn(map.width, map.height, f);
    let cells = full.downsample((map.width / 64).max(1));
    let points = (0..cells.height)
        .flat_map(|i| (0..cells.width).map(move |j| (i, j)))
        .map(|(i, j)| PointLight {
            direction: cells.pixel_center_dir(i, j),
            power: cells.texel(i, j) * cells.pixel_solid_angle(i),
        })
        .filter(|p| p.power.max_element() > 0.0)
        .collect();
    KnownRadiance::new(None, points).expect("finite non-negative cells")
}

/// Coverage rows of BQ over the visibility (`VisibilityQuadrature::integrate_with_std`, the
/// occlusion renderer's `bq_visibility`) on a cell sky with random analytic occluders per
/// shading point: `default` is the renderer's rule (`recommended()` with `(ℓ, η)` pooled over
/// 64 pilot points with contrast, per measure and n), `per_call` the same grid searched at
/// every point.
fn bq_visibility_rows(
    env: &str,
    sky: &KnownRadiance,
    frames: &[Frame],
    measures: &[(&'static str, &SgMeasure)],
    rows: &mut Vec<Row>,
    dump: Option<&mut String>,
) {
    let mut dump = dump;
    let occluders: Vec<Occluders> = (0..frames.len() as u64).map(Occluders::random).collect();
    for (mname, m) in measures {
        // Exact: the visible cells' share of the unoccluded integral.
        let exact: Vec<DVec3> = frames
            .par_iter()
            .zip(&occluders)
            .map(|(fr, occ)| {
                let visible = sky
                    .points()
                    .iter()
                    .filter(|p| occ.visible(fr.to_local(p.direction)))
                    .copied()
                    .collect();
                KnownRadiance::new(None, visible).unwrap().integral(fr, m)
            })
            .collect();
        for n in SIZES {
            let pts = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
            let dirs = lobe_adapted(m, &pts).directions().to_vec();
            let vis: Vec<Vec<f64>> = occluders
                .iter()
                .map(|o| {
                    dirs.iter()
                        .map(|&d| f64::from(u8::from(o.visible(d))))
                        .collect()
                })
                .collect();
            let contrast: Vec<(&[DVec3], &[f64])> = vis
                .iter()
                .filter(|v| v.contains(&0.0) && v.contains(&1.0))
                .map(|v| (dirs.as_slice(), v.as_slice()))
                .collect();
            let stride = contrast.len().div_ceil(64).max(1);
            let pilots: Vec<(&[DVec3], &[f64])> =
                contrast.iter().step_by(stride).copied().collect();
            let per_call = VisibilityQuadrature::recommended();
            let pooled = per_call.pooled(&pilots).unwrap();
            for (method, rule) in [("default", &pooled), ("per_call", &per_call)] {
                let per: Vec<(DVec3, DVec3)> = frames
                    .par_iter()
                    .zip(&vis)
                    .map(|(fr, v)| {
                        let e = rule.integrate_with_std(fr, m, sky, &dirs, v).unwrap();
                        (e.mean, e.std.expect("integrate_with_std gives a σ"))
                    })
                    .collect();
                let z: Vec<Z> = per
                    .iter()
                    .zip(&exact)
                    .flat_map(|(&(mean, s), &exact)| {
                        (0..3).map(move |c| Z {
                            err: mean[c] - exact[c],
                            sigma: s[c],
                            dof: None,
                        })
                    })
                    .collect();
                if let Some(d) = dump.as_deref_mut() {
                    for (i, ((&(mean, s), r), v)) in per.iter().zip(&exact).zip(&vis).enumerate() {
                        let occluded = v.iter().filter(|&&x| x == 0.0).count();
                        for c in 0..3 {
                            d.push_str(&format!(
                                "{env},{mname},{n},{method},{i},{c},{:e},{:e},{:e},{occluded}\n",
                                mean[c], r[c], s[c]
                            ));
                        }
                    }
                }
                rows.push(summarize(env, mname, n, method, &z));
            }
        }
    }
}

struct RefineRow {
    env: String,
    measure: &'static str,
    criterion: &'static str,
    refined: f64,
    samples: usize,
    stats: ErrorStats,
}

fn main() {
    let a = args();
    std::fs::create_dir_all(&a.out).expect("create the output directory");
    let t0 = Instant::now();
    let frames = study_frames(a.normals);
    let diffuse = SgMeasure::diffuse(1.0).unwrap();
    let glossy = study_glossy();
    let measures: [(&'static str, &SgMeasure); 2] = [("diffuse", &diffuse), ("glossy", &glossy)];
    let mut rows: Vec<Row> = Vec::new();
    let mut pooled: Vec<(String, Vec<Z>)> = Vec::new();
    let mut push_pooled = |name: String, z: &[Z]| {
        if let Some(p) = pooled.iter_mut().find(|p| p.0 == name) {
            p.1.extend_from_slice(z);
        } else {
            pooled.push((name, z.to_vec()));
        }
    };

    // ---- GP draws with known hyperparameters -------------------------------------------------
    let draws = if a.quick { 400 } else { 3000 };
    for (mname, m) in measures {
        for n in SIZES {
            let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(0.5))
                .with_noise_variance(1e-4)
                .unwrap();
            let plan = BmcQuadrature::builder(prior, m.clone())
                .level(Sobol::new(HemisphereMap::Cosine).generate(n).unwrap())
                .build()
                .unwrap();
            let sampler = GpSampler::new(&plan, 1).unwrap();
            let mut rng = rand::rngs::StdRng::seed_from_u64(1000 + n as u64);
            let mut p = Points {
                est: Vec::new(),
                stats: Vec::new(),
                refs: Vec::new(),
            };
            for _ in 0..draws {
                let scale = 10f64.powf(rng.random_range(-1.0..1.0));
                let (y, exact) = sampler.draw(scale, &mut rng).unwrap();
                p.est.push(plan.estimate_rgb(&y).unwrap());
                p.stats.push(plan.scale_statistics(&y).unwrap());
                p.refs.push(exact);
            }
            let cal = Calibrator::default();
            for (method, z) in methods(&p, &cal, &cal) {
                if method == "eb" || method == "student_t" {
                    continue; // identical to default here
                }
                rows.push(summarize("gp_draws", mname, n, method, &z));
                if method == "default" {
                    push_pooled("GP draws: default".into(), &z);
                }
            }
        }
    }
    eprintln!("GP draws done ({:.0} s)", t0.elapsed().as_secs_f64());

    // ---- SG-mixture scenes and maps ------------------------------------------------------------
    struct Env {
        name: String,
        f: Box<dyn Fn(DVec3) -> DVec3 + Sync>,
        refs: [Vec<DVec3>; 2],
        split: Option<LightSplit>,
        /// The default configuration's known radiance for the `bq_visibility` rows.
        sky: Option<KnownRadiance>,
    }
    let mut envs: Vec<Env> = Vec::new();
    let scene_seeds: &[u64] = if a.quick { &[1] } else { &[1, 2, 3] };
    for &seed in scene_seeds {
        let scene = SgMixture::random(seed, 8, (2.0, 60.0));
        let refs = [&diffuse, &glossy].map(|m| {
            frames
                .par_iter()
                .map(|fr| scene.integral_in(fr, m))
                .collect::<Vec<_>>()
        });
        envs.push(Env {
            name: format!("sg_scene_{seed}"),
            f: Box::new(move |d| scene.value(d)),
            refs,
            split: None,
            sky: None,
        });
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(&a.maps)
        .expect("read the map directory")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("hdr" | "exr")))
        .collect();
    files.sort();
    for file in &files {
        let map = EnvMap::load(file).expect("load map");
        let mut r = pixel_references(&map, &frames, &[&diffuse, &glossy]).into_iter();
        let refs = [r.next().unwrap(), r.next().unwrap()];
        let ll = LatLongMap::new(map.width, map.height, map.texels.clone()).unwrap();
        let split = LightSplit::new(
            &ll,
            &SplitOptions {
                reconstruction: Reconstruction::Nearest,
                ..SplitOptions::default()
            },
        )
        .unwrap();
        let name = map.name.clone();
        // BQ over the visibility measures the default configuration's remainder (the map itself
        // when the split is empty), as the occlusion renderer does.
        let sky = if split.is_empty() {
            sky_cells(&map, &|d| map.lookup_nearest(d))
        } else {
            sky_cells(&map, &|d| split.remainder_radiance(d))
        };
        let map = std::sync::Arc::new(map);
        let m2 = map.clone();
        envs.push(Env {
            name: name.clone(),
            f: Box::new(move |d| m2.lookup_nearest(d)),
            refs: refs.clone(),
            split: None,
            sky: split.is_empty().then(|| sky.clone()),
        });
        if !split.is_empty() {
            envs.push(Env {
                name: format!("{name}+split"),
                f: Box::new(|_| DVec3::ZERO), // replaced by the remainder below
                refs,
                split: Some(split),
                sky: Some(sky),
            });
        }
    }

    let mut refine_rows: Vec<RefineRow> = Vec::new();
    let mut bq_dump = String::from(
        "env,measure,n,method,point,channel,estimate,reference,sigma,occluded_samples\n",
    );
    let mut dump = String::from(
        "env,measure,n,point,channel,estimate,offset,reference,quad_form,variance,default_sigma\n",
    );
    let train_normals = 256;
    let held = HeldOutOptions {
        normals: train_normals,
        ..HeldOutOptions::default()
    };
    for env in &envs {
        let t_env = Instant::now();
        let remainder;
        let f: &(dyn Fn(DVec3) -> DVec3 + Sync) = match &env.split {
            Some(s) => {
                remainder = move |d: DVec3| s.remainder_radiance(d);
                &remainder
            }
            None => &*env.f,
        };
        for n in SIZES {
            let pts = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
            let prior = EnvironmentPrior::from_fn(f, &pts, &EnvPriorOptions::default()).unwrap();
            for (k, (mname, m)) in measures.iter().enumerate() {
                let plan = prior
                    .plan((*m).clone(), vec![lobe_adapted(m, &pts)])
                    .unwrap();
                let offset = |fr: &Frame| {
                    env.split
                        .as_ref()
                        .map_or(DVec3::ZERO, |s| s.integrate_measure(fr, *m))
                };
                let p = evaluate(&plan, &frames, f, &offset, &env.refs[k]);
                let default = fit_environment(&plan, 1, m, f, &held).unwrap();
                // EB only: the prior fitted on the training normals' quadratic forms.
                let train: Vec<f64> = fibonacci_sphere(train_normals, 0.5)
                    .par_iter()
                    .flat_map_iter(|&nrm| {
                        let fr = Frame::from_normal(nrm).unwrap();
                        let at = plan.at(&fr);
                        let y: Vec<DVec3> =
                            at.directions().iter().map(|&d| f(fr.to_world(d))).collect();
                        at.scale_statistics(&y).unwrap().quad_form.to_array()
                    })
                    .collect();
                let eb = Calibrator::new(ScalePrior::fit(&train, n).unwrap());
                if a.dump {
                    for (i, ((e, s), r)) in p.est.iter().zip(&p.stats).zip(&p.refs).enumerate() {
                        let sd = default.apply(*e, s).unwrap().std_dev();
                        let off = offset(&frames[i]);
                        for c in 0..3 {
                            dump.push_str(&format!(
                                "{},{mname},{n},{i},{c},{:e},{:e},{:e},{:e},{:e},{:e}\n",
                                env.name,
                                e.mean[c],
                                off[c],
                                r[c],
                                s.quad_form[c],
                                s.variance,
                                sd[c]
                            ));
                        }
                    }
                }
                for (method, z) in methods(&p, &default, &eb) {
                    rows.push(summarize(&env.name, mname, n, method, &z));
                    if !env.name.starts_with("sg_scene") {
                        let tag = if env.split.is_some() { " (split)" } else { "" };
                        push_pooled(format!("maps{tag}: {method}"), &z);
                    }
                }
            }
        }
        if let Some(sky) = &env.sky {
            let start = rows.len();
            bq_visibility_rows(
                &format!("bq_visibility_{}", env.name),
                sky,
                &frames,
                &measures,
                &mut rows,
                a.dump.then_some(&mut bq_dump),
            );
            eprintln!(
                "  bq_visibility rows: {} ({:.0} s so far)",
                rows.len() - start,
                t_env.elapsed().as_secs_f64()
            );
        }
        // ---- Part 2: refinement at equal total samples --------------------------------------
        let pts = Sobol::new(HemisphereMap::Cosine).generate(40).unwrap();
        let prior = EnvironmentPrior::from_fn(f, &pts, &EnvPriorOptions::default()).unwrap();
        let levels = Sobol::new(HemisphereMap::Cosine).levels(&[20, 20]).unwrap();
        for (k, (mname, m)) in measures.iter().enumerate() {
            let lv = levels.iter().map(|l| lobe_adapted(m, l)).collect();
            let plan = prior.plan((*m).clone(), lv).unwrap();
            let cal = fit_environment(&plan, 1, m, f, &held).unwrap();
            struct Pt {
                e1: DVec3,
                e2: DVec3,
                sigma_rel: f64,
                sigma_abs: f64,
                contrast: f64,
            }
            let pts: Vec<Pt> = frames
                .par_iter()
                .map(|fr| {
                    let at = plan.at(fr);
                    let y: Vec<DVec3> =
                        at.directions().iter().map(|&d| f(fr.to_world(d))).collect();
                    let off = env
                        .split
                        .as_ref()
                        .map_or(DVec3::ZERO, |s| s.integrate_measure(fr, *m));
                    let y1 = &y[..20];
                    let e1 = cal.calibrate(&at, y1).unwrap();
                    let e2 = at.estimate_rgb(&y).unwrap();
                    let sigma = e1.std_dev().dot(LUMINANCE);
                    // Relative to the whole estimate (lights included), as a renderer would.
                    let total = (e1.mean + off).dot(LUMINANCE).abs().max(1e-12);
                    Pt {
                        e1: e1.mean + off,
                        e2: e2.mean + off,
                        sigma_rel: sigma / total,
                        sigma_abs: sigma,
                        contrast: ColorEntropy::contrast(y1),
                    }
                })
                .collect();
            for share in [0.25, 0.5] {
                let k_ref = (share * pts.len() as f64).round() as usize;
                type Score = fn(&Pt) -> f64;
                let crit: [(&'static str, Score); 3] = [
                    ("error_target_rel", |p: &Pt| p.sigma_rel),
                    ("error_target_abs", |p: &Pt| p.sigma_abs),
                    ("color_entropy", |p: &Pt| p.contrast),
                ];
                for (name, score) in crit {
                    let mut order: Vec<usize> = (0..pts.len()).collect();
                    order.sort_by(|&i, &j| score(&pts[j]).total_cmp(&score(&pts[i])));
                    let mut refined = vec![false; pts.len()];
                    for &i in &order[..k_ref] {
                        refined[i] = true;
                    }
                    let est: Vec<DVec3> = pts
                        .iter()
                        .zip(&refined)
                        .map(|(p, &r)| if r { p.e2 } else { p.e1 })
                        .collect();
                    refine_rows.push(RefineRow {
                        env: env.name.clone(),
                        measure: mname,
                        criterion: name,
                        refined: share,
                        samples: 20 * pts.len() + 20 * k_ref,
                        stats: ErrorStats::of(&est, &env.refs[k], None),
                    });
                }
            }
        }
        eprintln!("{}: {:.0} s", env.name, t_env.elapsed().as_secs_f64());
    }

    // ---- Output ----------------------------------------------------------------------------------
    if a.dump {
        std::fs::write(a.out.join("points.csv"), &dump).expect("write points.csv");
        std::fs::write(a.out.join("bq_points.csv"), &bq_dump).expect("write bq_points.csv");
    }
    let mut csv =
        String::from("env,measure,n,method,coverage_1sigma,coverage_2sigma,median_abs_z\n");
    println!("## Coverage (share of |z| ≤ 1 and ≤ 2, median |z|; ideal 0.683 / 0.954 / 0.674)\n");
    println!("| env | measure | n | method | abs(z) ≤ 1 | abs(z) ≤ 2 | median abs(z) |");
    println!("|---|---|---|---|---|---|---|");
    for r in &rows {
        csv.push_str(&format!(
            "{},{},{},{},{:.4},{:.4},{:.4}\n",
            r.env, r.measure, r.n, r.method, r.cov1, r.cov2, r.median
        ));
        println!(
            "| {} | {} | {} | {} | {:.3} | {:.3} | {:.2} |",
            r.env, r.measure, r.n, r.method, r.cov1, r.cov2, r.median
        );
    }
    std::fs::write(a.out.join("calibration.csv"), csv).expect("write calibration.csv");
    let in_target = |r: &&Row| {
        if r.env == "gp_draws" {
            (r.cov1 - 0.683).abs() <= 0.03 && (r.cov2 - 0.954).abs() <= 0.02
        } else {
            (0.60..=0.76).contains(&r.cov1) && (0.90..=0.98).contains(&r.cov2)
        }
    };
    println!("\n## Default rows in the target band\n");
    for group in ["gp_draws", "sg_scene", "+split", "bq_visibility", "map"] {
        let sel: Vec<&Row> = rows
            .iter()
            .filter(|r| r.method == "default")
            .filter(|r| match group {
                "gp_draws" => r.env == "gp_draws",
                "sg_scene" => r.env.starts_with("sg_scene"),
                "bq_visibility" => r.env.starts_with("bq_visibility"),
                "+split" => r.env.ends_with("+split") && !r.env.starts_with("bq_visibility"),
                _ => {
                    r.env != "gp_draws"
                        && !r.env.starts_with("sg_scene")
                        && !r.env.starts_with("bq_visibility")
                        && !r.env.ends_with("+split")
                }
            })
            .collect();
        if !sel.is_empty() {
            let ok = sel.iter().filter(|r| in_target(r)).count();
            println!("- {group}: {ok} / {} rows in target", sel.len());
        }
    }

    let series: Vec<Series> = pooled
        .iter()
        .enumerate()
        .map(|(i, (name, z))| {
            Series::new(name.clone(), reliability(z)).color(PALETTE[i % PALETTE.len()])
        })
        .chain(std::iter::once(
            Series::new("ideal", LEVELS.iter().map(|&l| (l, l)).collect())
                .color([0, 0, 0])
                .line(common::plot::LineStyle::Dashed),
        ))
        .collect();
    let spec = PlotSpec {
        title: "Reliability: share of credible intervals containing the truth".into(),
        x_label: "nominal level".into(),
        y_label: "empirical coverage".into(),
        log_y: false,
        width: 900,
        height: 600,
    };
    write_plot(a.out.join("reliability.png"), &spec, &series).expect("write reliability.png");

    let mut csv =
        String::from("env,measure,criterion,refined_share,total_samples,relmse,rmse,median_rel\n");
    println!("\n## Refinement at equal total samples (20 + 20, relMSE ε = 1e-2·mean(r)²)\n");
    println!("| env | measure | refined | criterion | relMSE | RMSE | median rel |");
    println!("|---|---|---|---|---|---|---|");
    for r in &refine_rows {
        csv.push_str(&format!(
            "{},{},{},{},{},{:.6e},{:.6e},{:.6e}\n",
            r.env,
            r.measure,
            r.criterion,
            r.refined,
            r.samples,
            r.stats.relmse,
            r.stats.rmse,
            r.stats.median_rel
        ));
        println!(
            "| {} | {} | {:.0}% | {} | {:.4e} | {:.4e} | {:.4} |",
            r.env,
            r.measure,
            100.0 * r.refined,
            r.criterion,
            r.stats.relmse,
            r.stats.rmse,
            r.stats.median_rel
        );
    }
    std::fs::write(a.out.join("refinement.csv"), csv).expect("write refinement.csv");
    eprintln!(
        "wrote {} ({:.0} s)",
        a.out.display(),
        t0.elapsed().as_secs_f64()
    );
}

//! Point-set study on real environment maps (docs/sample_sets.md).
//!
//! Part 1: RMSE of BMC with Sobol, Fibonacci, BMC-optimised (shipped tables, nearest ℓ) and
//! greedy sets against QMC with Sobol at matched sample counts, single level (n = 20, 40, 80)
//! and two-level unions (10+10, 10+30, 10+70, 40+40: optimised level 2 π-rotated or jointly
//! optimised, Fibonacci π-rotated, Sobol continued), for the diffuse measure and one glossy lobe.
//! Hyperparameters: the crate's default rule (held-out integral) fitted per map, point set and
//! prior mean (map average, SG mixture), as `EnvironmentPrior` does.
//!
//! Part 2: calibration of the posterior standard deviation (plan variance as is and the
//! ML-rescaled `scaled_std_dev`) for BMC with Sobol points, diffuse, both means.
//!
//! Reference: exact per-pixel sums of the map against `p` (as examples/hyper_study.rs).
//!
//! Run: `cargo run --release --example point_set_study [-- --maps DIR --normals N]`

mod common;

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use adaptive_bmc::design::Level2Method;
use adaptive_bmc::envprior::{
    constant_mixture, fit_sg_mixture, EnvFitOptions, MixtureControlVariate,
};
use adaptive_bmc::hyper::{
    self, fibonacci_sphere, spacing_length_scale, FitOptions, FittedHyper, MeanModel, Rule,
    TrainingSet,
};
use adaptive_bmc::prelude::*;
use common::envmap::EnvMap;
use common::metrics::{median, median_abs_error, rmse, ErrorStats};
use common::study::{pixel_references, study_frames, study_glossy};
use glam::DVec3;
use rayon::prelude::*;

struct Args {
    maps: std::path::PathBuf,
    normals: usize,
}

fn args() -> Args {
    let mut a = Args {
        maps: std::env::var_os(common::envmap::MAP_DIR_ENV)
            .map_or_else(|| "/work/shared/data/envmaps".into(), Into::into),
        normals: 1024,
    };
    let v: Vec<String> = std::env::args().skip(1).collect();
    let mut i = 0;
    while i < v.len() {
        match v[i].as_str() {
            "--maps" => {
                a.maps = v.get(i + 1).expect("--maps DIR").clone().into();
                i += 1;
            }
            "--normals" => {
                a.normals = v
                    .get(i + 1)
                    .and_then(|s| s.parse().ok())
                    .expect("--normals N");
                i += 1;
            }
            other => panic!("unknown argument {other}"),
        }
        i += 1;
    }
    a
}

/// Per-pixel references `Σ texel · p(local dir) · Ω` for every normal, for two measures at once.

#[derive(Clone, Copy, PartialEq, Eq, Hash, Debug)]
enum Mean {
    Avg,
    Mix,
    /// SG-mix mean with the ℓ search bounds of the Sobol set of the same size for every set
    /// (separates the point set from its spacing bound `ℓ_min`).
    MixSobolBound,
}

impl Mean {
    fn name(self) -> &'static str {
        match self {
            Mean::Avg => "avg",
            Mean::Mix => "SG-mix",
            Mean::MixSobolBound => "SG-mix, Sobol ℓ bounds",
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kind {
    Sobol,
    Fibonacci,
    Optimized,
    Greedy,
    SobolCont,
    FibPi,
    OptPi,
    OptJoint,
}

const SINGLE_KINDS: [Kind; 4] = [Kind::Sobol, Kind::Fibonacci, Kind::Optimized, Kind::Greedy];
const PAIR_KINDS: [Kind; 4] = [Kind::OptPi, Kind::OptJoint, Kind::FibPi, Kind::SobolCont];
const SIZES: [usize; 3] = [20, 40, 80];
const PAIRS: [(usize, usize); 4] = [(10, 10), (10, 30), (10, 70), (40, 40)];

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Sobol => "Sobol",
            Kind::Fibonacci => "Fibonacci",
            Kind::Optimized => "optimised",
            Kind::Greedy => "greedy",
            Kind::SobolCont => "Sobol continued",
            Kind::FibPi => "Fibonacci π-rot.",
            Kind::OptPi => "optimised π-rot.",
            Kind::OptJoint => "optimised joint",
        }
    }
}

/// Everything about one map the jobs share.
struct MapCtx<'a> {
    map: &'a EnvMap,
    frames: &'a [Frame],
    train_normals: &'a [DVec3],
    measures: [&'a SgMeasure; 2],
    refs: [Vec<DVec3>; 2],
    mixture: SgMixture,
    avg: DVec3,
    /// `∫_H mix p` per frame, per measure.
    mix_int: [Vec<DVec3>; 2],
    training: Mutex<HashMap<Vec<u64>, Arc<OnceLock<TrainingSet>>>>,
    fits: Mutex<FitCache>,
}

type FitCache = HashMap<(Vec<u64>, Mean), Arc<OnceLock<FittedHyper>>>;

impl MapCtx<'_> {
    fn f(&self, d: DVec3) -> DVec3 {
        self.map.lookup(d)
    }

    fn mean_model(&self, m: Mean) -> MeanModel {
        match m {
            Mean::Avg => MeanModel::Constant(self.avg),
            Mean::Mix | Mean::MixSobolBound => MeanModel::Mixture(self.mixture.clone()),
        }
    }

    fn mean_mixture(&self, m: Mean) -> SgMixture {
        match m {
            Mean::Avg => constant_mixture(self.avg).expect("finite map average"),
            Mean::Mix | Mean::MixSobolBound => self.mixture.clone(),
        }
    }

    /// The default rule (held-out integral) on 256 training normals with 4096-sample references
    /// (the SG mixture as control variate), as `EnvironmentPrior::from_fn` does. Training sets and
    /// fits are cached by the directions (the references do not depend on the mean).
    fn fit(&self, points: &PointSet, m: Mean) -> FittedHyper {
        let key: Vec<u64> = points
            .directions()
            .iter()
            .flat_map(|d| d.to_array().map(f64::to_bits))
            .collect();
        let fit_cell = self
            .fits
            .lock()
            .unwrap()
            .entry((key.clone(), m))
            .or_default()
            .clone();
        fit_cell
            .get_or_init(|| {
                let train_cell = self
                    .training
                    .lock()
                    .unwrap()
                    .entry(key)
                    .or_default()
                    .clone();
                let training = train_cell.get_or_init(|| {
                    let f = |d: DVec3| self.f(d);
                    TrainingSet::from_fn(points, self.train_normals, f)
                        .unwrap()
                        .with_references(self.measures[0], 4096, Some(&self.mixture), f)
                        .unwrap()
                });
                let bounds = (m == Mean::MixSobolBound).then(|| {
                    let sobol = Sobol::new(HemisphereMap::Cosine)
                        .generate(points.len())
                        .unwrap();
                    (spacing_length_scale(sobol.directions()).unwrap(), 3.0)
                });
                let opts = FitOptions {
                    rule: Rule::default(),
                    mean: self.mean_model(m),
                    length_scale_bounds: bounds,
                    ..FitOptions::default()
                };
                hyper::fit(training, &opts).unwrap()
            })
            .clone()
    }

    /// Samples of `f` at the union of `levels` in every frame.
    fn samples(&self, dirs: &[DVec3]) -> Vec<Vec<DVec3>> {
        self.frames
            .iter()
            .map(|fr| dirs.iter().map(|&x| self.f(fr.to_world(x))).collect())
            .collect()
    }

    /// BMC estimates (last level) for both measures at every frame; returns (RMSE, median) each.
    fn evaluate(&self, levels: &[PointSet], fit: &FittedHyper, m: Mean) -> [Errs; 2] {
        let union: Vec<DVec3> = levels
            .iter()
            .flat_map(|l| l.directions().iter().copied())
            .collect();
        let ys = self.samples(&union);
        let mean_vals: Vec<Vec<DVec3>> = match m {
            Mean::Avg => vec![vec![self.avg; union.len()]; self.frames.len()],
            Mean::Mix | Mean::MixSobolBound => self
                .frames
                .iter()
                .map(|fr| {
                    union
                        .iter()
                        .map(|&x| self.mixture.value(fr.to_world(x)))
                        .collect()
                })
                .collect(),
        };
        let mut out = [(0.0, 0.0, ErrorStats::default()); 2];
        for (k, measure) in self.measures.iter().enumerate() {
            let plan =
                BmcQuadrature::builder(fit.prior(ConstantMean::ZERO).unwrap(), (*measure).clone())
                    .levels(levels.to_vec())
                    .with_variance(false)
                    .build()
                    .unwrap();
            let w = plan.weights(levels.len()).unwrap();
            let mass = measure.mass();
            let est: Vec<DVec3> = (0..self.frames.len())
                .map(|h| {
                    let base = match m {
                        Mean::Avg => self.avg * mass,
                        Mean::Mix | Mean::MixSobolBound => self.mix_int[k][h],
                    };
                    base + w
                        .iter()
                        .zip(ys[h].iter().zip(&mean_vals[h]))
                        .map(|(wi, (y, mu))| *wi * (*y - *mu))
                        .sum::<DVec3>()
                })
                .collect();
            out[k] = (
                rmse(&est, &self.refs[k], None),
                median_abs_error(&est, &self.refs[k], None),
                ErrorStats::of(&est, &self.refs[k], None),
            );
        }
        out
    }
}

/// One measured (map, mean, configuration, set).
#[derive(Clone, Debug)]
struct Row {
    map: String,
    mean: Mean,
    n1: usize,
    n2: usize,
    kind: Kind,
    ell: f64,
    eta: f64,
    /// ℓ of the shipped optimised table used (optimised kinds only).
    table: Option<f64>,
    /// (RMSE, median abs. error, image metrics) for diffuse and glossy.
    err: [Errs; 2],
}

/// (RMSE, median abs. error, the image metrics) of one estimator over the shading points.
type Errs = (f64, f64, ErrorStats);

/// QMC-Sobol baseline: (map, n, (RMSE, median abs. error) for diffuse and glossy).
type QmcRow = (String, usize, [Errs; 2]);

/// Calibration counts for one (map, n, mean): (within 1σ, within 2σ, |e|/σ values) for the plan
/// std and the ML-rescaled std.
struct Calib {
    map: String,
    n: usize,
    mean: Mean,
    ell: f64,
    plan: Vec<f64>,
    ml: Vec<f64>,
    /// Spearman rank correlation of |error| and the ML-rescaled std over RGB × normals.
    spearman: f64,
}

fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    for (k, &i) in idx.iter().enumerate() {
        r[i] = k as f64;
    }
    r
}

fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let m = (n - 1.0) / 2.0;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - m) * (y - m);
        saa += (x - m) * (x - m);
        sbb += (y - m) * (y - m);
    }
    sab / (saa * sbb).sqrt()
}

fn frac_within(z: &[f64], k: f64) -> f64 {
    z.iter().filter(|&&v| v <= k).count() as f64 / z.len() as f64
}

fn quantile(v: &[f64], q: f64) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn med(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    median(&mut v)
}

fn table_nearest(ell: f64) -> Optimized {
    Optimized::diffuse_nearest(ell)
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
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    println!(
        "machine: {} threads (rayon {}), {cpu}; {} maps in {}, {} normals",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        rayon::current_num_threads(),
        files.len(),
        a.maps.display(),
        a.normals
    );
    let frames = study_frames(a.normals);
    let train_normals = fibonacci_sphere(256, 0.5);
    let diffuse = SgMeasure::diffuse(1.0).unwrap();
    let glossy = study_glossy();
    let mut rows: Vec<Row> = Vec::new();
    let mut qmc_rows: Vec<QmcRow> = Vec::new();
    let mut calib: Vec<Calib> = Vec::new();
    let means = [Mean::Avg, Mean::Mix, Mean::MixSobolBound];
    for file in &files {
        let t0 = Instant::now();
        let map = EnvMap::load(file).expect("load map");
        let mut refs = pixel_references(&map, &frames, &[&diffuse, &glossy]).into_iter();
        let (rd, rg) = (refs.next().unwrap(), refs.next().unwrap());
        let env = fit_sg_mixture(|d| map.lookup(d), &EnvFitOptions::default()).unwrap();
        let mixture = env.mixture.clone();
        let mix_int = |m: &SgMeasure| -> Vec<DVec3> {
            frames
                .par_iter()
                .map(|fr| mixture.transformed(|d| fr.to_local(d)).integral(m))
                .collect()
        };
        let ctx = MapCtx {
            map: &map,
            frames: &frames,
            train_normals: &train_normals,
            measures: [&diffuse, &glossy],
            refs: [rd, rg],
            mix_int: [mix_int(&diffuse), mix_int(&glossy)],
            mixture: mixture.clone(),
            avg: env.average,
            training: Mutex::default(),
            fits: Mutex::default(),
        };
        let t_prep = t0.elapsed().as_secs_f64();
        // QMC with Sobol (cosine map), the baseline at every total count.
        for n in SIZES {
            let pts = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
            let ys = ctx.samples(pts.directions());
            let mut e = [(0.0, 0.0, ErrorStats::default()); 2];
            for (k, m) in ctx.measures.iter().enumerate() {
                let qmc = QmcQuadrature::new(*m, vec![pts.clone()]).unwrap();
                let q: Vec<DVec3> = ys
                    .iter()
                    .map(|y| qmc.estimate_rgb(y).unwrap().mean)
                    .collect();
                e[k] = (
                    rmse(&q, &ctx.refs[k], None),
                    median_abs_error(&q, &ctx.refs[k], None),
                    ErrorStats::of(&q, &ctx.refs[k], None),
                );
            }
            qmc_rows.push((map.name.clone(), n, e));
        }
        // Phase 1: Sobol fits (they pick the optimised table and the greedy design's ℓ).
        let sobol_jobs: Vec<(Mean, usize)> = means
            .iter()
            .flat_map(|&m| SIZES.iter().map(move |&n| (m, n)))
            .collect();
        let sobol_fits: Vec<FittedHyper> = sobol_jobs
            .par_iter()
            .map(|&(m, n)| ctx.fit(&Sobol::new(HemisphereMap::Cosine).generate(n).unwrap(), m))
            .collect();
        let sobol_fit = |m: Mean, n: usize| -> &FittedHyper {
            let k = sobol_jobs.iter().position(|&j| j == (m, n)).unwrap();
            &sobol_fits[k]
        };
        // Calibration (Sobol, diffuse, both means) with the public plan + mixture wrapper.
        for (&(m, n), fit) in sobol_jobs.iter().zip(&sobol_fits) {
            if m == Mean::MixSobolBound {
                continue; // identical to SG-mix for the Sobol set
            }
            let pts = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
            let plan =
                BmcQuadrature::builder(fit.prior(ConstantMean::ZERO).unwrap(), diffuse.clone())
                    .level(pts.clone())
                    .build()
                    .unwrap();
            let cv = MixtureControlVariate::new(plan, ctx.mean_mixture(m), diffuse.clone());
            let zs: Vec<[DVec3; 4]> = frames
                .par_iter()
                .zip(&ctx.refs[0])
                .map(|(fr, r)| {
                    let at = cv.at(fr);
                    let y: Vec<DVec3> = pts
                        .directions()
                        .iter()
                        .map(|&x| ctx.f(fr.to_world(x)))
                        .collect();
                    let e = at.estimate_rgb(&y).unwrap();
                    let err = (e.mean - *r).abs();
                    let ml = at.scaled_std_dev(&y).unwrap();
                    [err / e.std_dev(), err / ml, err, ml]
                })
                .collect();
            let errs: Vec<f64> = zs.iter().flat_map(|z| z[2].to_array()).collect();
            let mls: Vec<f64> = zs.iter().flat_map(|z| z[3].to_array()).collect();
            calib.push(Calib {
                map: map.name.clone(),
                n,
                mean: m,
                ell: fit.length_scale,
                plan: zs.iter().flat_map(|z| z[0].to_array()).collect(),
                ml: zs.iter().flat_map(|z| z[1].to_array()).collect(),
                spearman: spearman(&errs, &mls),
            });
        }
        // Phase 2: every (mean, configuration, set).
        let mut jobs: Vec<(Mean, usize, usize, Kind)> = Vec::new();
        for &m in &means {
            for n in SIZES {
                for k in SINGLE_KINDS {
                    jobs.push((m, n, 0, k));
                }
            }
            for (n1, n2) in PAIRS {
                for k in PAIR_KINDS {
                    jobs.push((m, n1, n2, k));
                }
            }
        }
        let new_rows: Vec<Row> = jobs
            .par_iter()
            .map(|&(m, n1, n2, kind)| {
                let total = n1 + n2;
                let sf = sobol_fit(m, total);
                let sobol = Sobol::new(HemisphereMap::Cosine);
                // Builds the levels for a given optimised table.
                let build = |opt: Optimized| -> Vec<PointSet> {
                    match kind {
                        Kind::Optimized => vec![opt.generate(n1).unwrap()],
                        Kind::OptPi => opt
                            .level_pair(n1, n2, Level2Method::PiRotated)
                            .unwrap()
                            .to_vec(),
                        Kind::OptJoint => opt
                            .level_pair(n1, n2, Level2Method::Joint)
                            .unwrap()
                            .to_vec(),
                        _ => unreachable!(),
                    }
                };
                let union = |levels: &[PointSet]| -> PointSet {
                    levels[1..]
                        .iter()
                        .fold(levels[0].clone(), |acc, l| acc.concat(l).unwrap())
                };
                let (levels, fit, table) = match kind {
                    Kind::Sobol | Kind::SobolCont => {
                        let levels = if n2 == 0 {
                            vec![sobol.generate(n1).unwrap()]
                        } else {
                            sobol.levels(&[n1, n2]).unwrap()
                        };
                        let fit = ctx.fit(&union(&levels), m);
                        (levels, fit, None)
                    }
                    Kind::Fibonacci | Kind::FibPi => {
                        let levels = if n2 == 0 {
                            vec![Fibonacci.generate(n1).unwrap()]
                        } else {
                            Fibonacci.levels(&[n1, n2]).unwrap()
                        };
                        let fit = ctx.fit(&union(&levels), m);
                        (levels, fit, None)
                    }
                    Kind::Greedy => {
                        // Designed for the Sobol-fitted ℓ with the tables' design noise (1e-6).
                        let prior = GpPrior::new(
                            SeKernel::new(sf.length_scale, 1.0).unwrap(),
                            ConstantMean::ZERO,
                        )
                        .with_noise_variance(1e-6)
                        .unwrap();
                        let levels = vec![Greedy::new(&prior, &diffuse).generate(n1).unwrap()];
                        let fit = ctx.fit(&levels[0], m);
                        (levels, fit, None)
                    }
                    Kind::Optimized | Kind::OptPi | Kind::OptJoint => {
                        // Table nearest to the Sobol-fitted ℓ; refit on the set; switch once if the
                        // refitted ℓ is nearer another table.
                        let mut opt = table_nearest(sf.length_scale);
                        let mut levels = build(opt);
                        let mut fit = ctx.fit(&union(&levels), m);
                        let again = table_nearest(fit.length_scale);
                        if again.table().length_scale != opt.table().length_scale {
                            opt = again;
                            levels = build(opt);
                            fit = ctx.fit(&union(&levels), m);
                        }
                        (levels, fit, Some(opt.table().length_scale))
                    }
                };
                let err = ctx.evaluate(&levels, &fit, m);
                Row {
                    map: map.name.clone(),
                    mean: m,
                    n1,
                    n2,
                    kind,
                    ell: fit.length_scale,
                    eta: fit.noise_ratio,
                    table,
                    err,
                }
            })
            .collect();
        rows.extend(new_rows);
        eprintln!(
            "{}: {} lobes; prep {t_prep:.1}s, total {:.1}s",
            map.name,
            mixture.lobes().len(),
            t0.elapsed().as_secs_f64()
        );
    }
    report(&rows, &qmc_rows, &calib);
    println!("\ntotal {:.1}s", t_all.elapsed().as_secs_f64());
}

fn config_name(n1: usize, n2: usize) -> String {
    if n2 == 0 {
        format!("{n1}")
    } else {
        format!("{n1}+{n2}")
    }
}

fn report(rows: &[Row], qmc: &[QmcRow], calib: &[Calib]) {
    let maps: Vec<String> = {
        let mut v: Vec<String> = qmc.iter().map(|q| q.0.clone()).collect();
        v.dedup();
        v
    };
    let qmc_of = |map: &str, n: usize| -> [Errs; 2] {
        qmc.iter().find(|q| q.0 == map && q.1 == n).unwrap().2
    };
    let find = |map: &str, m: Mean, n1: usize, n2: usize, k: Kind| -> &Row {
        rows.iter()
            .find(|r| r.map == map && r.mean == m && r.n1 == n1 && r.n2 == n2 && r.kind == k)
            .unwrap()
    };
    let configs_single: Vec<(usize, usize)> = SIZES.iter().map(|&n| (n, 0)).collect();
    let configs_pair: Vec<(usize, usize)> = PAIRS.to_vec();
    let pname = ["diffuse", "glossy"];
    // Per-map tables.
    for (p, pn) in pname.iter().enumerate() {
        for m in [Mean::Mix, Mean::Avg] {
            for (configs, kinds, label) in [
                (&configs_single, &SINGLE_KINDS, "single level"),
                (&configs_pair, &PAIR_KINDS, "two levels (union)"),
            ] {
                println!(
                    "\n### {pn}, {} mean, {label}: RMSE / QMC-Sobol (median abs. error / QMC-Sobol; relMSE / QMC-Sobol)\n",
                    m.name()
                );
                let head: Vec<&str> = kinds.iter().map(|k| k.name()).collect();
                println!("| map | n | QMC RMSE / median | {} |", head.join(" | "));
                println!("|---|---|---|{}", "---|".repeat(kinds.len()));
                for map in &maps {
                    for &(n1, n2) in configs.iter() {
                        let q = qmc_of(map, n1 + n2)[p];
                        let cells: Vec<String> = kinds
                            .iter()
                            .map(|&k| {
                                let e = find(map, m, n1, n2, k).err[p];
                                let s = format!(
                                    "{:.3} ({:.2}; {:.2})",
                                    e.0 / q.0,
                                    e.1 / q.1,
                                    e.2.relmse / q.2.relmse
                                );
                                if e.0 < q.0 {
                                    format!("**{s}**")
                                } else {
                                    s
                                }
                            })
                            .collect();
                        println!(
                            "| {map} | {} | {:.3e} / {:.3e} | {} |",
                            config_name(n1, n2),
                            q.0,
                            q.1,
                            cells.join(" | ")
                        );
                    }
                }
            }
        }
    }
    // Summary.
    println!("\n### Summary over the 6 maps (cases = maps × configurations)\n");
    println!("| p | mean | configs | set | beats QMC (RMSE) | median RMSE/QMC | worst RMSE/QMC | median (median-err/QMC) | beats BMC-Sobol (RMSE) | median RMSE/BMC-Sobol | beats QMC (relMSE) | median relMSE/QMC | median (median-rel/QMC) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (p, pn) in pname.iter().enumerate() {
        for m in [Mean::Mix, Mean::MixSobolBound, Mean::Avg] {
            for (configs, kinds, label, sobol_kind) in [
                (&configs_single, &SINGLE_KINDS, "20/40/80", Kind::Sobol),
                (&configs_pair, &PAIR_KINDS, "pairs", Kind::SobolCont),
            ] {
                for &k in kinds.iter() {
                    let mut r_q = Vec::new();
                    let mut r_med = Vec::new();
                    let mut r_s = Vec::new();
                    let mut r_rel = Vec::new();
                    let mut r_medrel = Vec::new();
                    for map in &maps {
                        for &(n1, n2) in configs.iter() {
                            let q = qmc_of(map, n1 + n2)[p];
                            let e = find(map, m, n1, n2, k).err[p];
                            let s = find(map, m, n1, n2, sobol_kind).err[p];
                            r_q.push(e.0 / q.0);
                            r_med.push(e.1 / q.1);
                            r_s.push(e.0 / s.0);
                            r_rel.push(e.2.relmse / q.2.relmse);
                            r_medrel.push(e.2.median_rel / q.2.median_rel);
                        }
                    }
                    let beats = r_q.iter().filter(|&&x| x < 1.0).count();
                    let beats_s = r_s.iter().filter(|&&x| x < 1.0).count();
                    let sob = if k == sobol_kind {
                        "—".to_owned()
                    } else {
                        format!("{beats_s}/{}", r_s.len())
                    };
                    println!(
                        "| {pn} | {} | {label} | {} | {beats}/{} | {:.3} | {:.3} | {:.3} | {sob} | {:.3} | {}/{} | {:.3} | {:.3} |",
                        m.name(),
                        k.name(),
                        r_q.len(),
                        med(&r_q),
                        r_q.iter().cloned().fold(0.0, f64::max),
                        med(&r_med),
                        med(&r_s),
                        r_rel.iter().filter(|&&x| x < 1.0).count(),
                        r_rel.len(),
                        med(&r_rel),
                        med(&r_medrel)
                    );
                }
            }
        }
    }
    // Fitted hyperparameters.
    println!("\n### Fitted ℓ (η) per map and set (held-out rule, diffuse training integrals)\n");
    println!("| map | mean | n | Sobol | Fibonacci | optimised (table ℓ) | greedy | opt. π-rot. (table) | opt. joint (table) | Fib. π-rot. |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let cell = |r: &Row| -> String {
        match r.table {
            Some(t) => format!("{:.3} ({:.0e}) [{t}]", r.ell, r.eta),
            None => format!("{:.3} ({:.0e})", r.ell, r.eta),
        }
    };
    for map in &maps {
        for m in [Mean::Mix, Mean::Avg] {
            for (n, (n1, n2)) in SIZES.iter().zip([(10, 10), (10, 30), (40, 40)]) {
                let s: Vec<String> = SINGLE_KINDS
                    .iter()
                    .map(|&k| cell(find(map, m, *n, 0, k)))
                    .collect();
                let pr: Vec<String> = [Kind::OptPi, Kind::OptJoint, Kind::FibPi]
                    .iter()
                    .map(|&k| cell(find(map, m, n1, n2, k)))
                    .collect();
                println!(
                    "| {map} | {} | {n} / {} | {} | {} |",
                    m.name(),
                    config_name(n1, n2),
                    s.join(" | "),
                    pr.join(" | ")
                );
            }
        }
    }
    // Calibration.
    println!("\n### Calibration (BMC, Sobol, diffuse; |error| / σ per channel, pooled over RGB × normals)\n");
    println!("| map | n | mean | ℓ | plan σ: within 1σ | within 2σ | median abs(e)/σ | ML σ: within 1σ | within 2σ | median abs(e)/σ | rank corr. (abs(e), ML σ) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for c in calib {
        println!(
            "| {} | {} | {} | {:.3} | {:.1}% | {:.1}% | {:.2} | {:.1}% | {:.1}% | {:.2} | {:.2} |",
            c.map,
            c.n,
            c.mean.name(),
            c.ell,
            100.0 * frac_within(&c.plan, 1.0),
            100.0 * frac_within(&c.plan, 2.0),
            med(&c.plan),
            100.0 * frac_within(&c.ml, 1.0),
            100.0 * frac_within(&c.ml, 2.0),
            med(&c.ml),
            c.spearman
        );
    }
    println!("\n| pooled over maps | n | mean | plan σ: within 1σ | within 2σ | median abs(e)/σ | 68th / 95th pct of abs(e)/σ | ML σ: within 1σ | within 2σ | median abs(e)/σ | 68th / 95th pct of abs(e)/σ |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for m in [Mean::Avg, Mean::Mix] {
        for n in SIZES {
            let sel: Vec<&Calib> = calib.iter().filter(|c| c.mean == m && c.n == n).collect();
            let plan: Vec<f64> = sel.iter().flat_map(|c| c.plan.iter().copied()).collect();
            let ml: Vec<f64> = sel.iter().flat_map(|c| c.ml.iter().copied()).collect();
            println!(
                "| all | {n} | {} | {:.1}% | {:.1}% | {:.2} | {:.2} / {:.2} | {:.1}% | {:.1}% | {:.2} | {:.2} / {:.2} |",
                m.name(),
                100.0 * frac_within(&plan, 1.0),
                100.0 * frac_within(&plan, 2.0),
                med(&plan),
                quantile(&plan, 0.6827),
                quantile(&plan, 0.9545),
                100.0 * frac_within(&ml, 1.0),
                100.0 * frac_within(&ml, 2.0),
                med(&ml),
                quantile(&ml, 0.6827),
                quantile(&ml, 0.9545)
            );
        }
    }
}

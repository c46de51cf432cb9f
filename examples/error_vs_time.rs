//! RMSE against wall time per shading point and against the sample count, for MC, QMC, BMC and
//! the adaptive variants, on seeded SG-mixture environments (exact integrals) and on the bundled
//! environment maps (dense reference).
//!
//! * Measure: diffuse, `SgMeasure::diffuse(1)`; 256 Fibonacci normals over the sphere.
//! * MC: `UniformRandom` (cosine map, a different seed per normal); QMC: Sobol and Fibonacci
//!   (cosine map for Sobol); BMC: Sobol and Fibonacci (uniform map); AQMC and ABMC: two levels
//!   n/2 + n/2, `ColorEntropy::new(0.1)` (refine where the colour contrast of level 1 is high).
//! * Hyperparameters: SG mixtures — fixed ℓ = 0.35, σf = 1, the default noise ratio, prior mean
//!   the mixture's constant term (documented choice); maps — the crate's default rule,
//!   `EnvironmentPrior::from_fn` with default options (mixture mean, fitted ℓ and noise), the
//!   BMC plan being `EnvironmentPrior::plan` (zero-mean BMC on the residual of the mixture).
//! * Reference for maps: 16 384 Owen-scrambled Sobol cosine samples per normal.
//! * Time per shading point: the wall time of the apply loop (radiance lookups + estimate) over
//!   all normals, divided by their number, best of 3 repetitions; plans are built beforehand.
//!
//! Besides the relative RMSE (of the channel mean), every estimator reports the image metrics of
//! `examples/common/metrics.rs` over the shading points: relMSE on luminance (ε = 1e-2·mean(r)²)
//! and the median / 99th percentile of the relative luminance error |x − r|/r.
//!
//! Prints the tables, the sample count and time BMC (Sobol) needs to match QMC (Sobol) at 40 and
//! 80 samples (log–log interpolation of RMSE vs n), and writes `out/error_vs_time_<env>_{n,t}.png`.
//!
//! Run: `cargo run --release --example error_vs_time` (≈ 1 min on 2 cores).

mod common;

use std::time::Instant;

use adaptive_bmc::envprior::{EnvPriorOptions, EnvironmentPrior};
use adaptive_bmc::prelude::*;
use common::metrics::ErrorStats;
use common::plot::{write_plot, PlotSpec, Series};
use glam::DVec3;

const NORMALS: usize = 256;
const BUDGETS: [usize; 6] = [8, 16, 32, 64, 128, 256];

fn fib_normal(k: usize, m: usize) -> DVec3 {
    let z = 1.0 - (2.0 * k as f64 + 1.0) / m as f64;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = k as f64 * std::f64::consts::PI * (3.0 - 5f64.sqrt());
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// One estimator: a closure from (normal index, frame, radiance) to the estimate.
type Estimator<'a> = Box<dyn Fn(usize, &Frame, &dyn Fn(DVec3) -> DVec3) -> DVec3 + 'a>;

struct Curve {
    name: String,
    /// (n, rmse, seconds per shading point)
    points: Vec<(usize, f64, f64)>,
    /// The per-shading-point error summary at each n (same order as `points`).
    stats: Vec<ErrorStats>,
}

fn measure_curve(
    est: &Estimator<'_>,
    frames: &[Frame],
    exact: &[DVec3],
    f: &dyn Fn(DVec3) -> DVec3,
) -> (f64, f64, ErrorStats) {
    let mut best = f64::INFINITY;
    let mut out = vec![DVec3::ZERO; frames.len()];
    for _ in 0..3 {
        let t = Instant::now();
        for (k, fr) in frames.iter().enumerate() {
            out[k] = est(k, fr, f);
        }
        best = best.min(t.elapsed().as_secs_f64() / frames.len() as f64);
    }
    // RMSE of the luminance-like mean of the channels, relative to the mean exact value.
    let mut se = 0.0;
    let mut scale = 0.0;
    for (e, x) in out.iter().zip(exact) {
        let d = (*e - *x).dot(DVec3::ONE) / 3.0;
        se += d * d;
        scale += x.dot(DVec3::ONE) / 3.0;
    }
    let rmse = (se / frames.len() as f64).sqrt() / (scale / frames.len() as f64);
    (rmse, best, ErrorStats::of(&out, exact, None))
}

fn estimators<'a>(
    n: usize,
    measure: &SgMeasure,
    bmc_prior: &dyn Fn(&[PointSet]) -> Estimator<'a>,
) -> Vec<(&'static str, Estimator<'a>)> {
    let mut v: Vec<(&'static str, Estimator<'a>)> = Vec::new();
    let qmc_of = |set: PointSet| -> Estimator<'a> {
        let q = QmcQuadrature::new(measure, vec![set]).unwrap();
        Box::new(move |_, fr, f| q.integrate(fr, f).unwrap().mean)
    };
    let mc: Vec<QmcQuadrature> = (0..8)
        .map(|s| {
            let set = UniformRandom::new(HemisphereMap::Cosine, 1000 + s)
                .generate(n)
                .unwrap();
            QmcQuadrature::new(measure, vec![set]).unwrap()
        })
        .collect();
    v.push((
        "MC",
        Box::new(move |k, fr, f| mc[k % 8].integrate(fr, f).unwrap().mean),
    ));
    v.push((
        "QMC Sobol",
        qmc_of(Sobol::new(HemisphereMap::Cosine).generate(n).unwrap()),
    ));
    v.push(("QMC Fibonacci", qmc_of(Fibonacci.generate(n).unwrap())));
    v.push((
        "BMC Sobol",
        bmc_prior(&[Sobol::new(HemisphereMap::Uniform).generate(n).unwrap()]),
    ));
    v.push((
        "BMC Fibonacci",
        bmc_prior(&[Fibonacci.generate(n).unwrap()]),
    ));
    let crit = ColorEntropy::new(0.1).unwrap();
    let levels_q = Sobol::new(HemisphereMap::Cosine)
        .levels(&[n / 2, n / 2])
        .unwrap();
    let aq = QmcQuadrature::new(measure, levels_q).unwrap();
    v.push((
        "AQMC",
        Box::new(move |_, fr, f| {
            let mut s = Vec::new();
            integrate_adaptive(&aq, fr, f, &crit, &mut s)
                .unwrap()
                .estimate
                .mean
        }),
    ));
    let levels_b = Sobol::new(HemisphereMap::Uniform)
        .levels(&[n / 2, n / 2])
        .unwrap();
    v.push(("ABMC", bmc_prior(&levels_b)));
    v
}

/// Interpolates (in log–log) the n and time at which `curve` reaches `target` RMSE.
fn match_at(curve: &Curve, target: f64) -> Option<(f64, f64)> {
    for w in curve.points.windows(2) {
        let ((n0, e0, t0), (n1, e1, t1)) = (w[0], w[1]);
        if (e0 - target) * (e1 - target) <= 0.0 && e0 != e1 {
            let a = (target.ln() - e0.ln()) / (e1.ln() - e0.ln());
            let n = ((n0 as f64).ln() + a * ((n1 as f64).ln() - (n0 as f64).ln())).exp();
            let t = (t0.ln() + a * (t1.ln() - t0.ln())).exp();
            return Some((n, t));
        }
    }
    if curve.points.first().is_some_and(|p| p.1 <= target) {
        let p = curve.points[0];
        return Some((p.0 as f64, p.2));
    }
    None
}

fn qmc_rmse_at(curve: &Curve, n: f64) -> f64 {
    for w in curve.points.windows(2) {
        let ((n0, e0, _), (n1, e1, _)) = (w[0], w[1]);
        if (n0 as f64) <= n && n <= n1 as f64 {
            let a = (n.ln() - (n0 as f64).ln()) / ((n1 as f64).ln() - (n0 as f64).ln());
            return (e0.ln() + a * (e1.ln() - e0.ln())).exp();
        }
    }
    f64::NAN
}

fn qmc_time_at(curve: &Curve, n: f64) -> f64 {
    for w in curve.points.windows(2) {
        let ((n0, _, t0), (n1, _, t1)) = (w[0], w[1]);
        if (n0 as f64) <= n && n <= n1 as f64 {
            let a = (n.ln() - (n0 as f64).ln()) / ((n1 as f64).ln() - (n0 as f64).ln());
            return (t0.ln() + a * (t1.ln() - t0.ln())).exp();
        }
    }
    f64::NAN
}

fn report(env_name: &str, curves: &[Curve]) {
    println!("\n## {env_name}: relative RMSE (per shading point: µs)");
    print!("{:<14}", "n");
    for n in BUDGETS {
        print!(" {:>18}", n);
    }
    println!();
    for c in curves {
        print!("{:<14}", c.name);
        for &(_, e, t) in &c.points {
            print!(" {:>9.2e} ({:>5.2})", e, t * 1e6);
        }
        println!();
    }
    println!("\n## {env_name}: relMSE / median relative error / p99 relative error (luminance)");
    print!("{:<14}", "n");
    for n in BUDGETS {
        print!(" {:>26}", n);
    }
    println!();
    for c in curves {
        print!("{:<14}", c.name);
        for s in &c.stats {
            print!(
                " {:>8.2e}/{:>8.2e}/{:>8.2e}",
                s.relmse, s.median_rel, s.p99_rel
            );
        }
        println!();
    }
    let find = |name: &str| curves.iter().find(|c| c.name == name).unwrap();
    let (q, b) = (find("QMC Sobol"), find("BMC Sobol"));
    for nq in [40.0, 80.0] {
        let target = qmc_rmse_at(q, nq);
        let tq = qmc_time_at(q, nq);
        match match_at(b, target) {
            Some((nb, tb)) => println!(
                "{env_name}: QMC Sobol at n = {nq}: RMSE {target:.2e} in {:.2} µs; BMC Sobol matches it at n ≈ {nb:.1} in {:.2} µs ({:.2}× the samples, {:.2}× the time)",
                tq * 1e6,
                tb * 1e6,
                nb / nq,
                tb / tq
            ),
            None => println!("{env_name}: BMC Sobol does not reach QMC's RMSE at n = {nq} ({target:.2e}) within n ≤ 256"),
        }
    }
    let colors = [
        [120, 120, 120],
        [31, 119, 180],
        [23, 190, 207],
        [214, 39, 40],
        [255, 127, 14],
        [44, 160, 44],
        [148, 103, 189],
    ];
    let _ = std::fs::create_dir_all("out");
    for (suffix, xlabel, by_time) in [
        ("n", "samples per shading point (log2)", false),
        ("t", "wall time per shading point, µs (log10)", true),
    ] {
        let series: Vec<Series> = curves
            .iter()
            .zip(colors.iter().cycle())
            .map(|(c, &col)| {
                let pts = c
                    .points
                    .iter()
                    .map(|&(n, e, t)| {
                        let x = if by_time {
                            (t * 1e6).log10()
                        } else {
                            (n as f64).log2()
                        };
                        (x, e)
                    })
                    .collect();
                Series::new(c.name.clone(), pts).color(col)
            })
            .collect();
        let spec = PlotSpec {
            title: format!("{env_name}: relative RMSE, diffuse, {NORMALS} normals"),
            x_label: xlabel.to_owned(),
            y_label: "relative RMSE".to_owned(),
            log_y: true,
            ..PlotSpec::default()
        };
        let path = format!("out/error_vs_time_{env_name}_{suffix}.png");
        match write_plot(&path, &spec, &series) {
            Ok(_) => println!("wrote {path}"),
            Err(e) => println!("could not write {path}: {e}"),
        }
    }
}

fn run_env(
    name: &str,
    f: &dyn Fn(DVec3) -> DVec3,
    exact: &[DVec3],
    frames: &[Frame],
    bmc_prior: &dyn Fn(&[PointSet]) -> Estimator<'static>,
) {
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let mut curves: Vec<Curve> = Vec::new();
    for n in BUDGETS {
        for (i, (label, est)) in estimators(n, &measure, bmc_prior).into_iter().enumerate() {
            let (rmse, t, stats) = measure_curve(&est, frames, exact, f);
            if curves.len() <= i {
                curves.push(Curve {
                    name: label.to_owned(),
                    points: Vec::new(),
                    stats: Vec::new(),
                });
            }
            curves[i].points.push((n, rmse, t));
            curves[i].stats.push(stats);
        }
    }
    report(name, &curves);
}

fn main() {
    let t0 = Instant::now();
    let frames: Vec<Frame> = (0..NORMALS)
        .map(|k| Frame::from_normal(fib_normal(k, NORMALS)).unwrap())
        .collect();
    let measure = SgMeasure::diffuse(1.0).unwrap();
    // Seeded SG-mixture environments with exact integrals.
    for seed in [1u64, 2] {
        let env = SgMixture::random(seed, 8, (2.0, 50.0));
        let exact: Vec<DVec3> = frames
            .iter()
            .map(|fr| env.transformed(|d| fr.to_local(d)).integral(&measure))
            .collect();
        let constant = env.lobes()[0].color; // the mixture's constant term (sharpness 0)
        let m2 = measure.clone();
        let bmc_prior = move |levels: &[PointSet]| -> Estimator<'static> {
            let prior = GpPrior::new(SeKernel::new(0.35, 1.0).unwrap(), ConstantMean(constant));
            let plan = BmcQuadrature::builder(prior, m2.clone())
                .levels(levels.to_vec())
                .with_variance(false)
                .build()
                .unwrap();
            let crit = ColorEntropy::new(0.1).unwrap();
            Box::new(move |_, fr, f| {
                let mut s = Vec::new();
                integrate_adaptive(&plan, fr, f, &crit, &mut s)
                    .unwrap()
                    .estimate
                    .mean
            })
        };
        let envf = env.clone();
        run_env(
            &format!("sgmix{seed}"),
            &move |d| envf.value(d),
            &exact,
            &frames,
            &bmc_prior,
        );
    }
    // Bundled maps.
    let dir = common::envmap::bundled_dir();
    let mut maps: Vec<_> = std::fs::read_dir(&dir)
        .map(|r| {
            r.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "hdr" || x == "exr"))
                .collect()
        })
        .unwrap_or_default();
    maps.sort();
    for path in maps {
        let name = path.file_stem().unwrap().to_string_lossy().to_string();
        let map = match common::envmap::EnvMap::load(&path) {
            Ok(m) => m.downsample(2),
            Err(e) => {
                println!("skipping {}: {e}", path.display());
                continue;
            }
        };
        let f = |d: DVec3| map.lookup(d);
        let reference = QmcQuadrature::new(
            &measure,
            vec![Sobol::owen(HemisphereMap::Cosine, 99)
                .generate(16384)
                .unwrap()],
        )
        .unwrap();
        let exact: Vec<DVec3> = frames
            .iter()
            .map(|fr| reference.integrate(fr, f).unwrap().mean)
            .collect();
        let train = Sobol::new(HemisphereMap::Uniform).generate(64).unwrap();
        let ep = match EnvironmentPrior::from_fn(f, &train, &EnvPriorOptions::default()) {
            Ok(p) => std::sync::Arc::new(p),
            Err(e) => {
                println!("skipping {name}: hyperparameter fit failed: {e}");
                continue;
            }
        };
        println!(
            "{name}: fitted ℓ = {:.3}, noise ratio = {:.2e} ({:.1} s so far)",
            ep.hyper.length_scale,
            ep.hyper.noise_ratio,
            t0.elapsed().as_secs_f64()
        );
        let m2 = measure.clone();
        let bmc_prior = move |levels: &[PointSet]| -> Estimator<'static> {
            let cv = ep.plan(m2.clone(), levels.to_vec()).unwrap();
            let crit = ColorEntropy::new(0.1).unwrap();
            Box::new(move |_, fr, f| {
                let at = cv.at(fr);
                let mut s = Vec::new();
                integrate_adaptive(&at, fr, f, &crit, &mut s)
                    .unwrap()
                    .estimate
                    .mean
            })
        };
        run_env(&name, &f, &exact, &frames, &bmc_prior);
    }
    println!("\ntotal {:.1} s", t0.elapsed().as_secs_f64());
}

//! Numerical-stability sweep of the plan build and apply (the long version of `tests/stress.rs`).
//!
//! For n ∈ {8, 32, 128, 512, 1024}, ℓ ∈ {0.02 … 3}, σn/σf ∈ {0, 1e-3, 1e-2, 0.1} and every
//! point-set kind (Sobol, Sobol Owen, Fibonacci, uniform random), builds a diffuse one-level plan
//! and reports: the outcome (weights, or the typed error), the jitter the policy added
//! (`BmcQuadrature::jitter`), the 2-norm condition number of the factored matrix
//! (`BmcQuadrature::condition_number`, n ≤ 512 by default — it is an O(n³) eigen-decomposition),
//! the weight norm `‖w‖₁ / mass`, the relative error of the estimate of 3 seeded smooth SG-mixture
//! environments against their exact integrals (worst over 8 random normals each), and the f32 vs
//! f64 apply difference on the same plan relative to `‖w‖₁ max|Y|`.
//!
//! Run: `cargo run --release --example stress_sweep [-- --cond-max 1024]` (≈ 1–2 min on 2 cores).

use adaptive_bmc::prelude::*;
use glam::DVec3;

#[derive(Clone, Copy, Debug)]
enum Kind {
    Sobol,
    SobolOwen,
    Fibonacci,
    Random,
}

fn points(kind: Kind, n: usize) -> Result<PointSet> {
    let map = HemisphereMap::Uniform;
    match kind {
        Kind::Sobol => Sobol::new(map).generate(n),
        Kind::SobolOwen => Sobol::owen(map, 7).generate(n),
        Kind::Fibonacci => Fibonacci.generate(n),
        Kind::Random => UniformRandom::new(map, 11).generate(n),
    }
}

/// The outcome of one configuration.
struct Row {
    jitter: f64,
    cond: Option<f64>,
    wnorm: f64,
    rel_err: f64,
    f32_diff: f64,
}

fn run(kind: Kind, n: usize, ell: f64, sn: f64, cond_max: usize) -> Result<Row> {
    let kernel = SeKernel::new(ell, 1.0)?;
    let prior = GpPrior::new(kernel, ConstantMean::grey(0.5)).with_noise_variance(sn * sn)?;
    let measure = SgMeasure::diffuse(1.0)?;
    let plan = BmcQuadrature::builder(prior, measure.clone())
        .level(points(kind, n)?)
        .with_variance(false)
        .build()?;
    let w = plan.weights(1)?;
    assert!(w.iter().all(|x| x.is_finite()), "non-finite weight");
    let mass = measure.mass();
    let wnorm = w.iter().map(|x| x.abs()).sum::<f64>() / mass;
    let cond = if n <= cond_max {
        Some(plan.condition_number(1)?)
    } else {
        None
    };
    let (mut rel_err, mut f32_diff) = (0.0f64, 0.0f64);
    for seed in 0..3u64 {
        let env = SgMixture::random(seed, 6, (1.0, 10.0));
        for k in 0..8u64 {
            let nrm = fib_normal(k as usize, 8);
            let frame = Frame::from_normal(nrm)?;
            let local = env.transformed(|d| frame.to_local(d));
            let exact = local.integral(&measure);
            let ys: Vec<DVec3> = plan.directions().iter().map(|&d| local.value(d)).collect();
            let est = plan.estimate_rgb(&ys)?.mean;
            rel_err = rel_err.max(((est - exact) / exact).abs().max_element());
            let ys32: Vec<glam::Vec3> = ys.iter().map(|y| y.as_vec3()).collect();
            let e32 = plan.estimate_rgb_f32(&ys32)?.mean.as_dvec3();
            let ymax = ys.iter().map(|y| y.max_element()).fold(0.0, f64::max);
            f32_diff = f32_diff.max((e32 - est).abs().max_element() / (wnorm * mass * ymax));
        }
    }
    Ok(Row {
        jitter: plan.jitter(),
        cond,
        wnorm,
        rel_err,
        f32_diff,
    })
}

/// Normal `k` of `m` Fibonacci directions over the whole sphere.
fn fib_normal(k: usize, m: usize) -> DVec3 {
    let z = 1.0 - (2.0 * k as f64 + 1.0) / m as f64;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = k as f64 * std::f64::consts::PI * (3.0 - 5f64.sqrt());
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cond_max = args
        .iter()
        .position(|a| a == "--cond-max")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(512usize);
    let ns = [8usize, 32, 128, 512, 1024];
    let ells = [0.02, 0.05, 0.1, 0.3, 1.0, 3.0];
    let sns = [0.0, 1e-3, 1e-2, 0.1];
    let kinds = [Kind::Sobol, Kind::SobolOwen, Kind::Fibonacci, Kind::Random];
    println!(
        "{:<10} {:>5} {:>5} {:>6} | {:<22} {:>8} {:>9} {:>8} {:>9} {:>9}",
        "kind", "n", "ell", "sn", "outcome", "jitter", "cond", "|w|1/m", "rel_err", "f32_diff"
    );
    let (mut ok, mut err, mut jittered) = (0, 0, 0);
    let (mut worst_f32, mut worst_cond) = (0.0f64, 0.0f64);
    for kind in kinds {
        for &n in &ns {
            for &ell in &ells {
                for &sn in &sns {
                    let t = std::time::Instant::now();
                    match run(kind, n, ell, sn, cond_max) {
                        Ok(r) => {
                            ok += 1;
                            if r.jitter > 0.0 {
                                jittered += 1;
                            }
                            worst_f32 = worst_f32.max(r.f32_diff);
                            if let Some(c) = r.cond {
                                worst_cond = worst_cond.max(c);
                            }
                            println!(
                                "{:<10} {:>5} {:>5} {:>6} | {:<22} {:>8.1e} {:>9} {:>8.2} {:>9.2e} {:>9.2e}  ({:.0} ms)",
                                format!("{kind:?}"),
                                n,
                                ell,
                                sn,
                                "weights",
                                r.jitter,
                                r.cond.map_or("-".into(), |c| format!("{c:.2e}")),
                                r.wnorm,
                                r.rel_err,
                                r.f32_diff,
                                t.elapsed().as_secs_f64() * 1e3
                            );
                        }
                        Err(e) => {
                            err += 1;
                            let name = format!("{e:?}");
                            let name = name.split([' ', '{', '(']).next().unwrap_or("").to_string();
                            println!(
                                "{:<10} {:>5} {:>5} {:>6} | {:<22} {e}",
                                format!("{kind:?}"),
                                n,
                                ell,
                                sn,
                                name
                            );
                        }
                    }
                }
            }
        }
    }
    println!(
        "\n{ok} configurations with weights ({jittered} needed jitter), {err} typed errors; \
         worst condition number {worst_cond:.2e}; worst f32-vs-f64 difference {worst_f32:.2e} of ‖w‖₁·max|Y|"
    );
}

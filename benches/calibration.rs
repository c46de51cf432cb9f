//! Cost of the calibrated standard deviation on top of the estimate, per shading point,
//! environment lookups included (a 512×256 lat-long f32 map, bilinear), for n = 16, 40, 80:
//!
//! * `estimate`: n lookups + `BmcQuadrature::estimate_rgb` (diffuse, constant weights);
//! * `calibrated`: the same + `Calibrator::calibrate` (the residuals' quadratic form
//!   `‖L⁻¹ r‖²` per channel: one fused 3-channel forward substitution, n²/2 multiply-adds per
//!   channel);
//! * `luminance`: the same + `Calibrator::calibrate_luminance` (the luminance σ only: one
//!   forward substitution of the combined residual, four accumulators per row).
//!
//! The ratios `calibrated / estimate` of this run are printed at the end (from criterion's
//! estimates), and again from interleaved batches (robust to a loaded machine). Run: `cargo bench --bench calibration` (< 1 min).
//!
//! Instruction counts (independent of the load): with `CALIB_COUNTS=<n>` the binary instead
//! shades the 256 points once per variant (after a warm-up pass) in the functions
//! `run_estimate`, `run_calibrated` and `run_luminance`, for callgrind:
//!
//! ```text
//! cargo bench --bench calibration --no-run
//! CALIB_COUNTS=40 valgrind --tool=callgrind --toggle-collect='calibration::run_*' \
//!     target/release/deps/calibration-<hash>
//! callgrind_annotate --inclusive=yes callgrind.out.<pid> | grep run_   # Ir / 256 per point
//! ```

use std::hint::black_box;
use std::time::Duration;

use adaptive_bmc::prelude::*;
use criterion::{criterion_group, Criterion};
use glam::DVec3;

mod support;
use support::{shading_points, LatLong};

const SIZES: [usize; 3] = [16, 40, 80];

/// The diffuse plan of the bench (ℓ = 0.4, σn² = 1e-3 σf², constant mean, Sobol cosine points).
fn plan(n: usize) -> BmcQuadrature {
    let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.3))
        .with_noise_variance(1e-3)
        .unwrap();
    BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .level(Sobol::new(HemisphereMap::Cosine).generate(n).unwrap())
        .build()
        .unwrap()
}

/// The shading frames of the bench (the normals of the shared shading points).
fn frames() -> Vec<Frame> {
    shading_points()
        .iter()
        .map(|(n, _)| Frame::from_normal(*n).unwrap())
        .collect()
}

fn bench_calibration(c: &mut Criterion) {
    let map = LatLong::synthetic();
    let frames = frames();
    let mut group = c.benchmark_group("calibration");
    group
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1500))
        .sample_size(20);
    for n in SIZES {
        let plan = plan(n);
        let cal = Calibrator::default();
        let mut values: Vec<DVec3> = Vec::with_capacity(n);
        let mut k = 0usize;
        let fill = |k: usize, values: &mut Vec<DVec3>| {
            let f = &frames[k];
            values.clear();
            values.extend(
                plan.directions()
                    .iter()
                    .map(|&d| map.lookup64(f.to_world(d))),
            );
        };
        group.bench_function(format!("estimate/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                fill(k, &mut values);
                black_box(plan.estimate_rgb(&values).unwrap())
            })
        });
        group.bench_function(format!("calibrated/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                fill(k, &mut values);
                black_box(cal.calibrate(&plan, &values).unwrap())
            })
        });
        group.bench_function(format!("luminance/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                fill(k, &mut values);
                black_box(cal.calibrate_luminance(&plan, &values).unwrap())
            })
        });
    }
    group.finish();
}

/// Interleaved ratios, robust to a loaded machine: batches of the three variants over the 256
/// shading points alternate (estimate, calibrated, luminance, estimate, …) 200 times, and the
/// median over batches of each variant's time over the neighbouring estimate batch is printed
/// (adjacent batches see the same load).
fn interleaved(_: &mut Criterion) {
    let map = LatLong::synthetic();
    let frames = frames();
    println!("\ninterleaved batches (median ratio to the estimate, 200 × 256 points):");
    for n in SIZES {
        let plan = plan(n);
        let cal = Calibrator::default();
        let mut values: Vec<DVec3> = Vec::with_capacity(n);
        let mut batch = |variant: usize| {
            let t = std::time::Instant::now();
            for f in &frames {
                values.clear();
                values.extend(
                    plan.directions()
                        .iter()
                        .map(|&d| map.lookup64(f.to_world(d))),
                );
                match variant {
                    0 => {
                        let _ = black_box(plan.estimate_rgb(&values).unwrap());
                    }
                    1 => {
                        let _ = black_box(cal.calibrate(&plan, &values).unwrap());
                    }
                    _ => {
                        let _ = black_box(cal.calibrate_luminance(&plan, &values).unwrap());
                    }
                }
            }
            t.elapsed().as_secs_f64()
        };
        let (mut rgb, mut lum) = (Vec::new(), Vec::new());
        for _ in 0..200 {
            let e0 = batch(0);
            let c = batch(1);
            let y = batch(2);
            let e1 = batch(0);
            let e = 0.5 * (e0 + e1);
            rgb.push(c / e);
            lum.push(y / e);
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        println!(
            "  n = {n:>2}: calibrated (RGB) {:.3}, luminance σ {:.3}",
            median(&mut rgb),
            median(&mut lum)
        );
    }
}

/// Prints `calibrated / estimate` per n from this run's criterion estimates.
fn report(_: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .map(|t| t.join("criterion").join("calibration"));
    let Some(dir) = dir else { return };
    let mean = |id: &str| -> Option<f64> {
        let s = std::fs::read_to_string(dir.join(id).join("new").join("estimates.json")).ok()?;
        let v: serde_json::Value = serde_json::from_str(&s).ok()?;
        v["mean"]["point_estimate"].as_f64()
    };
    println!("\ncalibrated σ on top of the estimate (lookups included), this run:");
    for n in SIZES {
        if let (Some(e), Some(c), Some(y)) = (
            mean(&format!("estimate_n={n}")),
            mean(&format!("calibrated_n={n}")),
            mean(&format!("luminance_n={n}")),
        ) {
            println!(
                "  n = {n:>2}: estimate {e:7.1} ns, calibrated (RGB) {c:7.1} ns (ratio {:.3}), \
                 luminance σ {y:7.1} ns (ratio {:.3})",
                c / e,
                y / e
            );
        }
    }
}

/// Shades every frame once with one variant (0 estimate, 1 RGB σ, 2 luminance σ).
fn shade_all(
    variant: usize,
    plan: &BmcQuadrature,
    map: &LatLong,
    frames: &[Frame],
    values: &mut Vec<DVec3>,
) -> f64 {
    let cal = Calibrator::default();
    let mut sum = 0.0;
    for f in frames {
        values.clear();
        values.extend(
            plan.directions()
                .iter()
                .map(|&d| map.lookup64(f.to_world(d))),
        );
        sum += match variant {
            0 => plan.estimate_rgb(values).unwrap().mean.x,
            1 => cal.calibrate(plan, values).unwrap().variance.x,
            _ => cal.calibrate_luminance(plan, values).unwrap().variance,
        };
    }
    sum
}

#[inline(never)]
fn run_estimate(p: &BmcQuadrature, m: &LatLong, f: &[Frame], v: &mut Vec<DVec3>) -> f64 {
    shade_all(0, p, m, f, v)
}

#[inline(never)]
fn run_calibrated(p: &BmcQuadrature, m: &LatLong, f: &[Frame], v: &mut Vec<DVec3>) -> f64 {
    shade_all(1, p, m, f, v)
}

#[inline(never)]
fn run_luminance(p: &BmcQuadrature, m: &LatLong, f: &[Frame], v: &mut Vec<DVec3>) -> f64 {
    shade_all(2, p, m, f, v)
}

/// The `CALIB_COUNTS=<n>` mode (module docs): one pass per variant after a warm-up pass.
fn counts(n: usize) {
    let (map, frames, plan) = (LatLong::synthetic(), frames(), plan(n));
    let mut values = Vec::with_capacity(n);
    for variant in 0..3 {
        black_box(shade_all(variant, &plan, &map, &frames, &mut values));
    }
    black_box(run_estimate(&plan, &map, &frames, &mut values));
    black_box(run_calibrated(&plan, &map, &frames, &mut values));
    black_box(run_luminance(&plan, &map, &frames, &mut values));
}

criterion_group!(benches, bench_calibration, report, interleaved);

fn main() {
    if let Some(n) = std::env::var("CALIB_COUNTS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        counts(n);
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}

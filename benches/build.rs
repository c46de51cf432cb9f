//! Build-time micro benches: the SG hemisphere integral (exact and fast routes), the kernel
//! embeddings of `n` points against a diffuse and a glossy measure, and the plan build
//! (Gram matrix, jittered Cholesky, embeddings, weights) for n = 16…1024 with one and two levels.
//!
//! Run: `cargo bench --bench build` (< 1 min). Target (measured, not asserted): one-level
//! build at n = 256 under 20 ms. Results are recorded in `docs/performance.md`.

use std::hint::black_box;
use std::time::Duration;

use adaptive_bmc::hemisphere::{hemisphere_cosine_integral, hemisphere_integral};
use adaptive_bmc::measure::KernelEmbedding;
use adaptive_bmc::prelude::*;
use criterion::{criterion_group, criterion_main, Criterion};
use glam::DVec3;

fn bench_sg_integral(c: &mut Criterion) {
    let mut group = c.benchmark_group("sg_integral");
    group
        .warm_up_time(Duration::from_millis(200))
        .measurement_time(Duration::from_millis(800))
        .sample_size(20);
    // 64 (sharpness, cos) pairs covering broad to sharp lobes above and below the horizon.
    let args: Vec<(f64, f64)> = (0..64)
        .map(|i| {
            let lambda = 10f64.powf(-1.0 + 4.0 * (i % 8) as f64 / 7.0);
            let c = -0.9 + 1.8 * (i / 8) as f64 / 7.0;
            (lambda, c)
        })
        .collect();
    for route in [Route::Exact, Route::Fast] {
        group.bench_function(format!("hemisphere/{route:?}/x64"), |b| {
            b.iter(|| {
                let mut s = 0.0;
                for &(l, c) in &args {
                    s += hemisphere_integral(black_box(l), black_box(c), route);
                }
                black_box(s)
            })
        });
        group.bench_function(format!("hemisphere_cosine/{route:?}/x64"), |b| {
            b.iter(|| {
                let mut s = 0.0;
                for &(l, c) in &args {
                    s += hemisphere_cosine_integral(black_box(l), black_box(c), route);
                }
                black_box(s)
            })
        });
    }
    group.finish();
}

fn bench_embedding(c: &mut Criterion) {
    let mut group = c.benchmark_group("embedding");
    group
        .warm_up_time(Duration::from_millis(200))
        .measurement_time(Duration::from_millis(800))
        .sample_size(20);
    let kernel = SeKernel::new(0.4, 1.0).unwrap();
    let lobe = SphericalGaussian::new(DVec3::new(0.6, 0.0, 0.8), 100.0, 1.0).unwrap();
    for n in [16usize, 64, 256] {
        let pts = Sobol::new(HemisphereMap::Uniform).generate(n).unwrap();
        for route in [Route::Exact, Route::Fast] {
            let measures = [
                (
                    "diffuse",
                    SgMeasure::diffuse(1.0).unwrap().with_route(route),
                ),
                ("glossy", SgMeasure::glossy(lobe).with_route(route)),
            ];
            for (name, m) in &measures {
                group.bench_function(format!("{name}/{route:?}/n={n}"), |b| {
                    b.iter(|| {
                        let mut s = 0.0;
                        for &x in pts.directions() {
                            s += kernel.kernel_mean(black_box(m), x);
                        }
                        black_box(s)
                    })
                });
            }
        }
    }
    group.finish();
}

fn bench_plan_build(c: &mut Criterion) {
    let mut group = c.benchmark_group("plan_build");
    group
        .warm_up_time(Duration::from_millis(200))
        .measurement_time(Duration::from_secs(1))
        .sample_size(10);
    let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.3));
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let gen = Sobol::new(HemisphereMap::Uniform);
    for n in [16usize, 64, 256, 1024] {
        let one = gen.generate(n).unwrap();
        group.bench_function(format!("one_level/n={n}"), |b| {
            b.iter(|| {
                black_box(
                    BmcQuadrature::builder(prior.clone(), measure.clone())
                        .level(one.clone())
                        .with_variance(false)
                        .build()
                        .unwrap(),
                )
            })
        });
        let two = gen.levels(&[n / 2, n / 2]).unwrap();
        group.bench_function(format!("two_levels/n={}+{}", n / 2, n / 2), |b| {
            b.iter(|| {
                black_box(
                    BmcQuadrature::builder(prior.clone(), measure.clone())
                        .levels(two.clone())
                        .with_variance(false)
                        .build()
                        .unwrap(),
                )
            })
        });
    }
    // The variance V0 (a 2D rule) is a separate, optional cost.
    let set = gen.generate(256).unwrap();
    group.bench_function("one_level_with_variance/n=256", |b| {
        b.iter(|| {
            black_box(
                BmcQuadrature::builder(prior.clone(), measure.clone())
                    .level(set.clone())
                    .with_variance(true)
                    .build()
                    .unwrap(),
            )
        })
    });
    group.finish();
}

criterion_group!(
    benches,
    bench_sg_integral,
    bench_embedding,
    bench_plan_build
);
criterion_main!(benches);

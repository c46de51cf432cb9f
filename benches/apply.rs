//! Per-shading-point apply cost, including the samples' radiance lookups from a synthetic
//! 512×256 lat-long RGB f32 map with bilinear filtering, so the ratios show what a renderer sees.
//!
//! For n = 16, 40, 80: QMC mean (f32 weights); BMC diffuse (constant f32 weights, lookups fused
//! into the sum by `integrate_rgb_f32`; `bmc_diffuse_two_pass`: fill the values, then
//! `estimate_rgb_f32`); BMC glossy
//! tabulated (`render_f32`, table pre-filled); BMC glossy on the fly (`render_f32`, fast route).
//! The library's f64 paths on the same samples: `QmcQuadrature::estimate_rgb` (mean and sample
//! variance) and `BmcQuadrature::estimate_rgb`. Two levels of n/2 + n/2: BMC diffuse level 2
//! with the precomputed constant weights, and BMC glossy on the fly refined to level 2 (the
//! reuse of level 1's whitened embeddings, `criterion = Always`).
//! Shading points cycle through 256 random (normal, view) pairs.
//!
//! Run: `cargo bench --bench apply` (< 2 min).

use std::hint::black_box;
use std::time::Duration;

use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::{Always, Never};
use criterion::{criterion_group, criterion_main, Criterion};
use glam::{DVec3, Vec3};

mod support;
use support::{
    frames32, phong_plan, points32, shading_points, two_level_diffuse, Diffuse, LatLong,
};

fn bench_apply(c: &mut Criterion) {
    let map = LatLong::synthetic();
    let points = shading_points();
    let points32 = points32(&points);
    let frames = frames32(&points);
    let mut group = c.benchmark_group("apply");
    group
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1500))
        .sample_size(20);
    for n in [16usize, 40, 80] {
        let Diffuse {
            qmc,
            qmc_w,
            bmc,
            dirs32,
        } = Diffuse::new(n);
        let tab = phong_plan(bmc.clone(), GlossyMode::Tabulated);
        let otf = phong_plan(bmc.clone(), GlossyMode::OnTheFly);
        let mut scratch = GlossyScratch::new();
        // Pre-fill the table bins these views touch (a renderer's first frame).
        for &(nn, wo) in &points32 {
            let _ = tab.render_f32(nn, wo, |d| map.lookup(d), &Never, &mut scratch);
        }
        let mut k = 0usize;
        group.bench_function(format!("qmc_mean/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                let [t, bt, nn] = frames[k];
                let mut acc = Vec3::ZERO;
                for (d, &w) in dirs32.iter().zip(&qmc_w) {
                    acc += w * map.lookup(t * d.x + bt * d.y + nn * d.z);
                }
                black_box(acc)
            })
        });
        let mut values: Vec<Vec3> = Vec::with_capacity(n);
        group.bench_function(format!("bmc_diffuse/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                black_box(
                    bmc.integrate_rgb_f32(1, frames[k], |d| map.lookup(d))
                        .unwrap()
                        .mean,
                )
            })
        });
        group.bench_function(format!("bmc_diffuse_two_pass/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                let [t, bt, nn] = frames[k];
                values.clear();
                values.extend(
                    dirs32
                        .iter()
                        .map(|d| map.lookup(t * d.x + bt * d.y + nn * d.z)),
                );
                black_box(bmc.estimate_rgb_f32(&values).unwrap().mean)
            })
        });
        group.bench_function(format!("bmc_glossy_tabulated/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                let (nn, wo) = points32[k];
                black_box(
                    tab.render_f32(nn, wo, |d| map.lookup(d), &Never, &mut scratch)
                        .unwrap()
                        .estimate
                        .mean,
                )
            })
        });
        group.bench_function(format!("bmc_glossy_on_the_fly/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                let (nn, wo) = points32[k];
                black_box(
                    otf.render_f32(nn, wo, |d| map.lookup(d), &Never, &mut scratch)
                        .unwrap()
                        .estimate
                        .mean,
                )
            })
        });
        // The library's f64 estimators on the same samples (lookups included).
        let mut values64: Vec<DVec3> = Vec::with_capacity(n);
        group.bench_function(format!("qmc_estimate_rgb_f64/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                let [t, bt, nn] = frames[k];
                values64.clear();
                values64.extend(
                    dirs32
                        .iter()
                        .map(|d| map.lookup(t * d.x + bt * d.y + nn * d.z).as_dvec3()),
                );
                black_box(qmc.estimate_rgb(&values64).unwrap().mean)
            })
        });
        group.bench_function(format!("bmc_estimate_rgb_f64/n={n}"), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                let [t, bt, nn] = frames[k];
                values64.clear();
                values64.extend(
                    dirs32
                        .iter()
                        .map(|d| map.lookup(t * d.x + bt * d.y + nn * d.z).as_dvec3()),
                );
                black_box(bmc.estimate_rgb(&values64).unwrap().mean)
            })
        });
        // Two levels n/2 + n/2: level-2 estimates after a level-1 estimate.
        let bmc2 = two_level_diffuse(n / 2, n / 2);
        let dirs2: Vec<Vec3> = bmc2.directions().iter().map(|d| d.as_vec3()).collect();
        group.bench_function(format!("bmc_diffuse_level2/n={}+{}", n / 2, n / 2), |b| {
            b.iter(|| {
                k = (k + 1) & 255;
                let [t, bt, nn] = frames[k];
                values.clear();
                values.extend(
                    dirs2[..n / 2]
                        .iter()
                        .map(|d| map.lookup(t * d.x + bt * d.y + nn * d.z)),
                );
                let e1 = bmc2.estimate_rgb_f32(&values).unwrap().mean;
                values.extend(
                    dirs2[n / 2..]
                        .iter()
                        .map(|d| map.lookup(t * d.x + bt * d.y + nn * d.z)),
                );
                black_box((e1, bmc2.estimate_rgb_f32(&values).unwrap().mean))
            })
        });
        let otf2 = phong_plan(bmc2.clone(), GlossyMode::OnTheFly);
        group.bench_function(
            format!("bmc_glossy_on_the_fly_level2/n={}+{}", n / 2, n / 2),
            |b| {
                b.iter(|| {
                    k = (k + 1) & 255;
                    let (nn, wo) = points32[k];
                    black_box(
                        otf2.render_f32(nn, wo, |d| map.lookup(d), &Always, &mut scratch)
                            .unwrap()
                            .estimate
                            .mean,
                    )
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, bench_apply);
criterion_main!(benches);

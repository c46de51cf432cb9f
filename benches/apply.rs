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
use std::sync::Arc;
use std::time::Duration;

use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::{Always, Never};
use criterion::{criterion_group, criterion_main, Criterion};
use glam::{DVec3, Vec3};
use rand::{Rng, SeedableRng};

/// A lat-long RGB f32 environment map with bilinear lookup.
struct LatLong {
    w: usize,
    h: usize,
    texels: Vec<Vec3>,
}

impl LatLong {
    fn synthetic(w: usize, h: usize) -> Self {
        let env = SgMixture::random(42, 12, (2.0, 60.0));
        let mut texels = Vec::with_capacity(w * h);
        for j in 0..h {
            let theta = (j as f64 + 0.5) / h as f64 * std::f64::consts::PI;
            for i in 0..w {
                let phi =
                    (i as f64 + 0.5) / w as f64 * std::f64::consts::TAU - std::f64::consts::PI;
                let d = DVec3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                );
                texels.push(env.value(d).as_vec3());
            }
        }
        Self { w, h, texels }
    }

    #[inline]
    fn lookup(&self, d: Vec3) -> Vec3 {
        let u = (d.y.atan2(d.x) * std::f32::consts::FRAC_1_PI * 0.5 + 0.5) * self.w as f32 - 0.5;
        let v = d.z.clamp(-1.0, 1.0).acos() * std::f32::consts::FRAC_1_PI * self.h as f32 - 0.5;
        let (x0, y0) = (u.floor(), v.floor());
        let (fx, fy) = (u - x0, v - y0);
        let xi = |x: f32| (x as isize).rem_euclid(self.w as isize) as usize;
        let yi = |y: f32| (y as isize).clamp(0, self.h as isize - 1) as usize;
        let (xa, xb, ya, yb) = (xi(x0), xi(x0 + 1.0), yi(y0), yi(y0 + 1.0));
        let t = |x: usize, y: usize| self.texels[y * self.w + x];
        let top = t(xa, ya) * (1.0 - fx) + t(xb, ya) * fx;
        let bot = t(xa, yb) * (1.0 - fx) + t(xb, yb) * fx;
        top * (1.0 - fy) + bot * fy
    }
}

fn shading_points() -> Vec<(DVec3, DVec3)> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    (0..256)
        .map(|_| {
            let n = DVec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize();
            let f = Frame::from_normal(n).unwrap();
            let c: f64 = rng.random_range(0.05..1.0);
            let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let s = (1.0 - c * c).sqrt();
            (n, f.to_world(DVec3::new(s * phi.cos(), s * phi.sin(), c)))
        })
        .collect()
}

fn bench_apply(c: &mut Criterion) {
    let map = LatLong::synthetic(512, 256);
    let points = shading_points();
    let points32: Vec<(Vec3, Vec3)> = points
        .iter()
        .map(|(n, v)| (n.as_vec3(), v.as_vec3()))
        .collect();
    let mut group = c.benchmark_group("apply");
    group
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1500))
        .sample_size(20);
    for n in [16usize, 40, 80] {
        let points_set = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
        let diffuse = SgMeasure::diffuse(1.0).unwrap();
        let qmc = QmcQuadrature::new(&diffuse, vec![points_set.clone()]).unwrap();
        let qmc_w: Vec<f32> = qmc.weights(1).unwrap().iter().map(|&w| w as f32).collect();
        let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.0));
        let bmc = Arc::new(
            BmcQuadrature::builder(prior, diffuse)
                .level(points_set)
                .with_variance(false)
                .build()
                .unwrap(),
        );
        let dirs32: Vec<Vec3> = bmc.directions().iter().map(|d| d.as_vec3()).collect();
        let frames: Vec<[Vec3; 3]> = points
            .iter()
            .map(|(nn, _)| {
                let f = Frame::from_normal(*nn).unwrap();
                [
                    f.tangent().as_vec3(),
                    f.bitangent().as_vec3(),
                    f.normal().as_vec3(),
                ]
            })
            .collect();
        let phong: Arc<dyn ViewMeasure> = Arc::new(PhongLobe::new(100.0, 1.0).unwrap());
        let tab = GlossyPlan::builder(bmc.clone(), phong.clone())
            .build()
            .unwrap();
        let otf = GlossyPlan::builder(bmc.clone(), phong)
            .mode(GlossyMode::OnTheFly)
            .build()
            .unwrap();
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
        let levels = Sobol::new(HemisphereMap::Cosine)
            .levels(&[n / 2, n / 2])
            .unwrap();
        let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.0));
        let bmc2 = Arc::new(
            BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
                .levels(levels)
                .with_variance(false)
                .build()
                .unwrap(),
        );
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
        let phong: Arc<dyn ViewMeasure> = Arc::new(PhongLobe::new(100.0, 1.0).unwrap());
        let otf2 = GlossyPlan::builder(bmc2.clone(), phong)
            .mode(GlossyMode::OnTheFly)
            .build()
            .unwrap();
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

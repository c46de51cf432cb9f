//! Glossy (view-dependent) plans: table vs on-the-fly, on-the-fly vs a direct build, convergence
//! on SG-mixture environments, the plan cache, thread safety, the f32 path and decorrelation.

use std::sync::Arc;

use adaptive_bmc::cache::{CacheStats, PlanCache, PlanSpec};
use adaptive_bmc::prelude::*;
use adaptive_bmc::quadrature::{GlossyPlanBuilder, Interpolation};
use adaptive_bmc::refine::{Always, Never};
use glam::{DVec3, Vec3};
use rand::{Rng, SeedableRng};

const ELL: f64 = 0.35;

fn prior() -> GpPrior<SeKernel, ConstantMean> {
    GpPrior::new(SeKernel::new(ELL, 1.0).unwrap(), ConstantMean::grey(0.0))
}

fn base(sizes: &[usize]) -> Arc<BmcQuadrature> {
    Arc::new(
        BmcQuadrature::builder(prior(), SgMeasure::diffuse(1.0).unwrap())
            .levels(Sobol::new(HemisphereMap::Uniform).levels(sizes).unwrap())
            .with_variance(false)
            .build()
            .unwrap(),
    )
}

fn glossy(base: &Arc<BmcQuadrature>, m: f64) -> GlossyPlanBuilder {
    GlossyPlan::builder(base.clone(), Arc::new(PhongLobe::new(m, 1.0).unwrap()))
}

/// A random view above the horizon of `n` and its exact integral for `env`.
fn random_view(rng: &mut impl Rng, n: DVec3) -> DVec3 {
    let frame = Frame::from_normal(n).unwrap();
    let c: f64 = rng.random_range(0.02..1.0);
    let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let s = (1.0 - c * c).sqrt();
    frame.to_world(DVec3::new(s * phi.cos(), s * phi.sin(), c))
}

fn exact(env: &SgMixture, phong: &PhongLobe, n: DVec3, wo: DVec3) -> DVec3 {
    let (frame, cos) = canonical_frame(n, wo).unwrap();
    env.transformed(|d| frame.to_local(d))
        .integral(&phong.measure(cos).unwrap())
}

fn rel(a: DVec3, b: DVec3) -> f64 {
    ((a - b) / b).abs().max_element()
}

#[test]
fn tabulated_matches_on_the_fly() {
    let b = base(&[40, 40]);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let envs: Vec<SgMixture> = (0..3)
        .map(|s| SgMixture::random(s, 8, (1.0, 20.0)))
        .collect();
    let ys: Vec<Vec<DVec3>> = envs
        .iter()
        .map(|e| b.directions().iter().map(|&d| e.value(d)).collect())
        .collect();
    let mut worst_table: f64 = 0.0;
    let mut worst_fast: f64 = 0.0;
    for m in [10.0, 100.0, 1000.0] {
        let plan = glossy(&b, m).route(Route::Exact).build().unwrap();
        let fast = glossy(&b, m).build().unwrap();
        let mut worst_m: f64 = 0.0;
        for _ in 0..100 {
            let cos: f64 = rng.random_range(0.0..1.0);
            for y in &ys {
                for level in 1..=2 {
                    let n = b.level_end(level);
                    let t = plan
                        .estimate_local(GlossyMode::Tabulated, cos, &y[..n])
                        .unwrap();
                    let f = plan
                        .estimate_local(GlossyMode::OnTheFly, cos, &y[..n])
                        .unwrap();
                    let g = fast
                        .estimate_local(GlossyMode::OnTheFly, cos, &y[..n])
                        .unwrap();
                    worst_m = worst_m.max(rel(t.mean, f.mean));
                    worst_fast = worst_fast.max(rel(g.mean, f.mean));
                }
            }
        }
        let stats = plan.table_stats().unwrap();
        println!(
            "m = {m}: {} intervals, {} bins filled, probe bound {:.2e}, worst table vs exact {worst_m:.2e}",
            stats.intervals, stats.bins_filled, stats.measured_error
        );
        assert!(stats.measured_error <= adaptive_bmc::quadrature::DEFAULT_TABLE_TARGET);
        worst_table = worst_table.max(worst_m);
    }
    println!("worst tabulated vs on-the-fly (exact): {worst_table:.2e}; fast vs exact route: {worst_fast:.2e}");
    assert!(worst_table <= 1e-4, "{worst_table:e}");
    assert!(worst_fast <= 1e-3, "{worst_fast:e}");
}

#[test]
fn linear_table_and_fixed_resolution() {
    let b = base(&[24]);
    let exact = glossy(&b, 50.0).route(Route::Exact).build().unwrap();
    let coarse = glossy(&b, 50.0)
        .interpolation(Interpolation::Linear)
        .table_intervals(4)
        .build()
        .unwrap();
    let auto_linear = glossy(&b, 50.0)
        .interpolation(Interpolation::Linear)
        .table_target(1e-3)
        .build()
        .unwrap();
    let mut e_coarse: f64 = 0.0;
    let mut e_auto: f64 = 0.0;
    for i in 0..50 {
        let cos = (i as f64 + 0.5) / 50.0;
        let w = exact.weights_by(GlossyMode::OnTheFly, cos, 1).unwrap();
        let norm: f64 = w.iter().map(|x| x.abs()).sum();
        let d = |p: &GlossyPlan| {
            let v = p.weights_by(GlossyMode::Tabulated, cos, 1).unwrap();
            v.iter().zip(&w).map(|(a, b)| (a - b).abs()).sum::<f64>() / norm
        };
        e_coarse = e_coarse.max(d(&coarse));
        e_auto = e_auto.max(d(&auto_linear));
    }
    println!(
        "linear: 4 intervals {e_coarse:.2e}; auto ({} intervals) {e_auto:.2e}",
        auto_linear.table_stats().unwrap().intervals
    );
    assert_eq!(coarse.table_stats().unwrap().intervals, 4);
    assert!(
        e_coarse > 1e-3,
        "a 4-interval linear table should be visibly off: {e_coarse:e}"
    );
    assert!(e_auto < 5e-3, "{e_auto:e}");
    assert!(glossy(&b, 50.0).table_intervals(2).build().is_err());
    assert!(glossy(&b, 50.0).table_target(0.0).build().is_err());
}

#[test]
fn on_the_fly_exact_route_equals_direct_build() {
    let sizes = [12, 20, 16];
    let b = base(&sizes);
    let levels = Sobol::new(HemisphereMap::Uniform).levels(&sizes).unwrap();
    let mut worst: f64 = 0.0;
    for m in [10.0, 300.0] {
        let phong = PhongLobe::new(m, 0.8).unwrap();
        let plan = GlossyPlan::builder(b.clone(), Arc::new(phong))
            .mode(GlossyMode::OnTheFly)
            .route(Route::Exact)
            .build()
            .unwrap();
        for cos in [1.0, 0.9, 0.5, 0.1, 0.01] {
            let direct = BmcQuadrature::builder(prior(), phong.measure(cos).unwrap())
                .levels(levels.clone())
                .with_variance(false)
                .build()
                .unwrap();
            for level in 1..=3 {
                let a = plan.weights(cos, level).unwrap();
                let d = direct.weights(level).unwrap();
                let scale = d.iter().fold(0.0f64, |s, x| s.max(x.abs()));
                let e = a
                    .iter()
                    .zip(d)
                    .fold(0.0f64, |s, (x, y)| s.max((x - y).abs()))
                    / scale;
                worst = worst.max(e);
                assert!(e <= 1e-10, "m {m} cos {cos} level {level}: {e:e}");
            }
        }
    }
    println!("on-the-fly (exact route) vs direct build: {worst:.2e}");
}

#[test]
fn glossy_bmc_converges_on_sg_environments() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let n = DVec3::new(0.2, -0.3, 0.9).normalize();
    let views: Vec<DVec3> = (0..12).map(|_| random_view(&mut rng, n)).collect();
    let envs: Vec<SgMixture> = (10..13)
        .map(|s| SgMixture::random(s, 8, (1.0, 20.0)))
        .collect();
    for m in [10.0, 100.0, 1000.0] {
        let phong = PhongLobe::new(m, 1.0).unwrap();
        let mut errs = Vec::new();
        for size in [16, 64, 256] {
            let plan = GlossyPlan::builder(base(&[size]), Arc::new(phong))
                .mode(GlossyMode::OnTheFly)
                .build()
                .unwrap();
            let mut scratch = GlossyScratch::new();
            let mut sum = 0.0;
            let mut count = 0.0;
            for env in &envs {
                for &wo in &views {
                    let r = plan
                        .render(n, wo, |w| env.value(w), &Never, &mut scratch)
                        .unwrap();
                    sum += rel(r.estimate.mean, exact(env, &phong, n, wo)).powi(2);
                    count += 1.0;
                }
            }
            errs.push((sum / count).sqrt());
        }
        println!(
            "m = {m}: relative RMS error n = 16/64/256: {:.2e} {:.2e} {:.2e}",
            errs[0], errs[1], errs[2]
        );
        assert!(errs[1] < errs[0] && errs[2] < errs[1], "m {m}: {errs:?}");
        assert!(errs[2] < 2e-3, "m {m}: {errs:?}");
    }
}

#[test]
fn adaptive_render_refines_and_matches_levels() {
    let b = base(&[20, 20]);
    let phong = PhongLobe::new(40.0, 1.0).unwrap();
    let env = SgMixture::random(3, 8, (1.0, 20.0));
    let (n, wo) = (DVec3::Z, DVec3::new(0.5, 0.1, 0.86).normalize());
    for mode in [GlossyMode::Tabulated, GlossyMode::OnTheFly] {
        let plan = GlossyPlan::builder(b.clone(), Arc::new(phong))
            .mode(mode)
            .with_variance(true)
            .build()
            .unwrap();
        let mut s = GlossyScratch::new();
        let r1 = plan
            .render(n, wo, |w| env.value(w), &Never, &mut s)
            .unwrap();
        let r2 = plan
            .render(n, wo, |w| env.value(w), &Always, &mut s)
            .unwrap();
        assert_eq!((r1.level, r1.evaluations), (1, 20));
        assert_eq!((r2.level, r2.evaluations), (2, 40));
        let e = exact(&env, &phong, n, wo);
        assert!(rel(r2.estimate.mean, e) < rel(r1.estimate.mean, e) * 1.5 + 1e-3);
        // Variance decreases with the level and is positive.
        assert!(r2.estimate.variance.x < r1.estimate.variance.x && r2.estimate.variance.x > 0.0);
        // PosteriorStd with a tiny threshold refines; with a huge one it does not.
        let r = plan
            .render(
                n,
                wo,
                |w| env.value(w),
                &PosteriorStd::new(1e-9).unwrap(),
                &mut s,
            )
            .unwrap();
        assert_eq!(r.level, 2);
        let r = plan
            .render(
                n,
                wo,
                |w| env.value(w),
                &PosteriorStd::new(1e9).unwrap(),
                &mut s,
            )
            .unwrap();
        assert_eq!(r.level, 1);
    }
    // A view below the surface is a typed error.
    let plan = GlossyPlan::builder(b, Arc::new(phong)).build().unwrap();
    let mut s = GlossyScratch::new();
    assert!(matches!(
        plan.render(DVec3::Z, -DVec3::Z, |_| DVec3::ONE, &Never, &mut s),
        Err(Error::BelowHorizon { .. })
    ));
}

#[test]
fn f32_path_matches_f64() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let b = base(&[40, 40]);
    let mut worst: f64 = 0.0;
    for mode in [GlossyMode::Tabulated, GlossyMode::OnTheFly] {
        for m in [10.0, 100.0, 1000.0] {
            let plan = GlossyPlan::builder(b.clone(), Arc::new(PhongLobe::new(m, 1.0).unwrap()))
                .mode(mode)
                .build()
                .unwrap();
            let mut s = GlossyScratch::new();
            for seed in 0..3 {
                let env = SgMixture::random(seed, 8, (1.0, 20.0));
                for _ in 0..20 {
                    let n = DVec3::new(rng.random_range(-0.3..0.3), 0.2, 1.0).normalize();
                    let wo = random_view(&mut rng, n);
                    let a = plan
                        .render(n, wo, |w| env.value(w), &Always, &mut s)
                        .unwrap();
                    let f = plan
                        .render_f32(
                            n.as_vec3(),
                            wo.as_vec3(),
                            |w| env.value(w.as_dvec3().normalize()).as_vec3(),
                            &Always,
                            &mut s,
                        )
                        .unwrap();
                    worst = worst.max(rel(f.estimate.mean.as_dvec3(), a.estimate.mean));
                }
            }
        }
    }
    println!("f32 vs f64 render: worst relative difference {worst:.2e}");
    assert!(worst < 1e-4, "{worst:e}");
}

#[test]
fn decorrelation_error() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(21);
    let b = base(&[64]);
    let n = DVec3::Z;
    let views: Vec<DVec3> = (0..60).map(|_| random_view(&mut rng, n)).collect();
    for m in [10.0, 100.0] {
        let phong = PhongLobe::new(m, 1.0).unwrap();
        let mut rms = Vec::new();
        for d in [
            Decorrelation::None,
            Decorrelation::Exact { seed: 3 },
            Decorrelation::AboutLobeAxis { seed: 3 },
        ] {
            let plan = GlossyPlan::builder(b.clone(), Arc::new(phong))
                .decorrelation(d)
                .build()
                .unwrap();
            let mut s = GlossyScratch::new();
            let mut sum = 0.0;
            for seed in 0..3 {
                let env = SgMixture::random(30 + seed, 8, (1.0, 20.0));
                for &wo in &views {
                    let r = plan
                        .render(n, wo, |w| env.value(w), &Never, &mut s)
                        .unwrap();
                    sum += rel(r.estimate.mean, exact(&env, &phong, n, wo)).powi(2);
                }
            }
            rms.push((sum / (3 * views.len()) as f64).sqrt());
        }
        println!(
            "m = {m}: relative RMS error none {:.2e}, exact reflection {:.2e}, about r {:.2e}",
            rms[0], rms[1], rms[2]
        );
        // The reflection is exact: same error level; the rotation about r adds error.
        assert!(rms[1] < 2.0 * rms[0] && rms[0] < 2.0 * rms[1], "{rms:?}");
        assert!(rms[2] > rms[0] && rms[2] < 0.5, "{rms:?}");
    }
    // Exactness of the reflection: a kernel section k(·, x) reflected is integrated exactly.
    let plan = GlossyPlan::builder(b.clone(), Arc::new(PhongLobe::new(30.0, 1.0).unwrap()))
        .decorrelation(Decorrelation::Exact { seed: 1 })
        .route(Route::Exact)
        .mode(GlossyMode::OnTheFly)
        .build()
        .unwrap();
    let kernel = *b.prior().kernel();
    let (nn, wo) = (DVec3::Z, DVec3::new(0.3, 0.5, 0.8).normalize());
    let (frame, cos) = canonical_frame(nn, wo).unwrap();
    let mut s = GlossyScratch::new();
    for k in [0usize, 7, 33] {
        let x = b.directions()[k];
        let measure = PhongLobe::new(30.0, 1.0).unwrap().measure(cos).unwrap();
        // The point or its reflection is a sample of the (possibly reflected) set, whose kernel
        // section the exact-route weights integrate exactly (up to the noise regulariser).
        let mut best = f64::INFINITY;
        for xr in [x, DVec3::new(x.x, -x.y, x.z)] {
            let xw = frame.to_world(xr);
            let r = plan
                .render(nn, wo, |w| DVec3::splat(kernel.eval(w, xw)), &Never, &mut s)
                .unwrap();
            let e = kernel.kernel_mean(&measure, xr);
            best = best.min((r.estimate.mean.x - e).abs() / e);
        }
        assert!(best < 1e-4, "section {k}: {best:e}");
    }
}

#[test]
fn plan_cache_shares_and_counts() {
    let levels = Sobol::new(HemisphereMap::Uniform)
        .levels(&[16, 16])
        .unwrap();
    let spec = PlanSpec::new(prior(), levels).unwrap();
    let cache = PlanCache::new();
    // A diffuse-only scene: one plan, no glossy table.
    let d1 = cache
        .quadrature(&spec, &SgMeasure::diffuse(0.7).unwrap())
        .unwrap();
    let d2 = cache
        .quadrature(&spec, &SgMeasure::diffuse(0.7).unwrap())
        .unwrap();
    assert!(Arc::ptr_eq(&d1, &d2));
    let s = cache.stats();
    assert_eq!(
        (
            s.plans_built,
            s.glossy_plans_built,
            s.glossy_tables_built,
            s.table_bins_filled
        ),
        (1, 0, 0, 0)
    );
    assert!(s.bytes >= d1.bytes());
    // Non-adaptive: one level only, a different plan.
    let flat = cache
        .quadrature(
            &spec.clone().adaptive(false),
            &SgMeasure::diffuse(0.7).unwrap(),
        )
        .unwrap();
    assert_eq!(flat.num_levels(), 1);
    assert!(!Arc::ptr_eq(&d1, &flat));
    // Variances only when asked.
    assert!(d1.variance(1).is_err());
    let with_var = cache
        .quadrature(
            &spec.clone().with_variance(true),
            &SgMeasure::diffuse(0.7).unwrap(),
        )
        .unwrap();
    assert!(with_var.variance(2).unwrap() > 0.0);
    // Glossy materials: shared, lazily tabulated.
    let phong: Arc<dyn ViewMeasure> = Arc::new(PhongLobe::new(50.0, 1.0).unwrap());
    let g1 = cache.glossy(&spec, phong.clone()).unwrap();
    let g2 = cache
        .glossy(&spec, Arc::new(PhongLobe::new(50.0, 1.0).unwrap()))
        .unwrap();
    assert!(Arc::ptr_eq(&g1, &g2));
    assert_eq!(
        cache.stats().glossy_tables_built,
        0,
        "no table before first use"
    );
    let mut s = GlossyScratch::new();
    let _ = g1
        .render(
            DVec3::Z,
            DVec3::new(0.0, 0.6, 0.8),
            |_| DVec3::ONE,
            &Never,
            &mut s,
        )
        .unwrap();
    let st: CacheStats = cache.stats();
    assert_eq!(st.glossy_tables_built, 1);
    let t = g1.table_stats().unwrap();
    assert!(
        st.table_bins_filled > 0 && st.table_bins_filled < t.intervals + 1,
        "{st:?} {t:?}"
    );
    // Another material shares the factor plan (no new BmcQuadrature build).
    let before = cache.stats().plans_built;
    let g3 = cache
        .glossy(&spec, Arc::new(PhongLobe::new(51.0, 1.0).unwrap()))
        .unwrap();
    assert!(!Arc::ptr_eq(&g1, &g3));
    assert!(Arc::ptr_eq(g1.quadrature(), g3.quadrature()));
    assert_eq!(cache.stats().plans_built, before);
    // On the fly: no table.
    let otf = cache
        .glossy(&spec.clone().glossy_mode(GlossyMode::OnTheFly), phong)
        .unwrap();
    let _ = otf
        .render(
            DVec3::Z,
            DVec3::new(0.0, 0.6, 0.8),
            |_| DVec3::ONE,
            &Never,
            &mut s,
        )
        .unwrap();
    assert!(otf.table_stats().is_none());
    assert_eq!(cache.stats().glossy_tables_built, 1);
}

#[test]
fn cache_builds_once_under_contention() {
    let levels = Sobol::new(HemisphereMap::Uniform)
        .levels(&[24, 24])
        .unwrap();
    let spec = PlanSpec::new(prior(), levels).unwrap();
    let cache = PlanCache::new();
    let plans: Vec<Arc<GlossyPlan>> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..4)
            .map(|_| {
                sc.spawn(|| {
                    let p = cache
                        .glossy(&spec, Arc::new(PhongLobe::new(80.0, 1.0).unwrap()))
                        .unwrap();
                    let mut s = GlossyScratch::new();
                    let _ = p
                        .render(
                            DVec3::Z,
                            DVec3::new(0.3, 0.0, 0.95).normalize(),
                            |_| DVec3::ONE,
                            &Never,
                            &mut s,
                        )
                        .unwrap();
                    p
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(plans.windows(2).all(|w| Arc::ptr_eq(&w[0], &w[1])));
    let s = cache.stats();
    assert_eq!(
        (s.plans_built, s.glossy_plans_built, s.glossy_tables_built),
        (1, 1, 1)
    );
}

#[test]
fn concurrent_rendering_is_deterministic() {
    let b = base(&[24, 24]);
    let env = SgMixture::random(4, 8, (1.0, 20.0));
    let mut rng = rand::rngs::StdRng::seed_from_u64(77);
    let points: Vec<(DVec3, DVec3)> = (0..64)
        .map(|_| {
            let n = DVec3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                1.0,
            )
            .normalize();
            (n, random_view(&mut rng, n))
        })
        .collect();
    let make = || {
        GlossyPlan::builder(b.clone(), Arc::new(PhongLobe::new(60.0, 1.0).unwrap()))
            .decorrelation(Decorrelation::AboutLobeAxis { seed: 5 })
            .build()
            .unwrap()
    };
    let render_all = |plan: &GlossyPlan, idx: &[usize]| -> Vec<(usize, [u64; 3], [u32; 3])> {
        let mut s = GlossyScratch::new();
        idx.iter()
            .map(|&i| {
                let (n, wo) = points[i];
                let crit = ColorEntropy::new(0.05).unwrap();
                let a = plan.render(n, wo, |w| env.value(w), &crit, &mut s).unwrap();
                let f = plan
                    .render_f32(
                        n.as_vec3(),
                        wo.as_vec3(),
                        |w| env.value(w.as_dvec3()).as_vec3(),
                        &crit,
                        &mut s,
                    )
                    .unwrap();
                (
                    i,
                    a.estimate.mean.to_array().map(f64::to_bits),
                    f.estimate.mean.to_array().map(f32::to_bits),
                )
            })
            .collect()
    };
    let all: Vec<usize> = (0..points.len()).collect();
    let sequential = render_all(&make(), &all);
    let shared = Arc::new(make());
    let mut parallel: Vec<_> = std::thread::scope(|sc| {
        let hs: Vec<_> = (0..4)
            .map(|t| {
                let shared = shared.clone();
                let idx: Vec<usize> = all.iter().copied().filter(|i| i % 4 == t).collect();
                let render_all = &render_all;
                sc.spawn(move || render_all(&shared, &idx))
            })
            .collect();
        hs.into_iter().flat_map(|h| h.join().unwrap()).collect()
    });
    parallel.sort_by_key(|r| r.0);
    assert_eq!(sequential, parallel);
}

#[test]
fn plan_types_are_send_sync() {
    fn is<T: Send + Sync>() {}
    is::<GlossyPlan>();
    is::<GlossyScratch>();
    is::<GlossyPlanBuilder>();
    is::<PlanCache>();
    is::<PlanSpec>();
    is::<BmcQuadrature>();
    is::<ViewState>();
    is::<PhongLobe>();
    is::<Arc<dyn ViewMeasure>>();
    is::<adaptive_bmc::quadrature::AdaptiveEstimateF32>();
    let _ = Vec3::ZERO;
}

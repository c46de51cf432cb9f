//! Numerical-stability stress suite (issue: performance and numerical stability). The long sweep
//! is `examples/stress_sweep.rs`; measured figures are in `docs/performance.md`.
//!
//! Stated bounds (diffuse measure, prior mean grey(0.5), σf = 1, 3 seeded SG mixtures × 8
//! normals, checked by [`sweep_subset`]):
//! * every configuration yields finite weights (possibly with jitter) or a typed error;
//! * `‖w‖₁ ≤ 100 · mass` and the estimate is finite;
//! * relative error ≤ 1.5 everywhere (the estimator falls back to the prior mean for tiny ℓ),
//!   and ≤ 0.05 where the kernel is resolved (n ≥ 128 and 0.3 ≤ ℓ ≤ 3);
//! * f32 apply vs f64 apply on the same plan: `|Δ| ≤ 2e-5 · ‖w‖₁ · max|Y|` (measured ≤ 1e-5).

use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::Never;
use glam::{DVec3, Vec3};
use proptest::prelude::*;

fn kinds(n: usize) -> Vec<(&'static str, PointSet)> {
    let map = HemisphereMap::Uniform;
    vec![
        ("sobol", Sobol::new(map).generate(n).unwrap()),
        ("sobol_owen", Sobol::owen(map, 7).generate(n).unwrap()),
        ("fibonacci", Fibonacci.generate(n).unwrap()),
        ("random", UniformRandom::new(map, 11).generate(n).unwrap()),
    ]
}

fn fib_normal(k: usize, m: usize) -> DVec3 {
    let z = 1.0 - (2.0 * k as f64 + 1.0) / m as f64;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = k as f64 * std::f64::consts::PI * (3.0 - 5f64.sqrt());
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

struct Outcome {
    jitter: f64,
    wnorm: f64,
    rel_err: f64,
    f32_diff: f64,
}

fn check(set: PointSet, ell: f64, sn: f64) -> Result<Outcome> {
    let prior = GpPrior::new(SeKernel::new(ell, 1.0)?, ConstantMean::grey(0.5))
        .with_noise_variance(sn * sn)?;
    let measure = SgMeasure::diffuse(1.0)?;
    let plan = BmcQuadrature::builder(prior, measure.clone())
        .level(set)
        .with_variance(false)
        .build()?;
    let w = plan.weights(1)?;
    assert!(w.iter().all(|x| x.is_finite()));
    let wnorm = w.iter().map(|x| x.abs()).sum::<f64>() / measure.mass();
    let (mut rel_err, mut f32_diff) = (0.0f64, 0.0f64);
    for seed in 0..3 {
        let env = SgMixture::random(seed, 6, (1.0, 10.0));
        for k in 0..8 {
            let frame = Frame::from_normal(fib_normal(k, 8))?;
            let local = env.transformed(|d| frame.to_local(d));
            let exact = local.integral(&measure);
            let ys: Vec<DVec3> = plan.directions().iter().map(|&d| local.value(d)).collect();
            let est = plan.estimate_rgb(&ys)?.mean;
            assert!(est.is_finite());
            rel_err = rel_err.max(((est - exact) / exact).abs().max_element());
            let ys32: Vec<Vec3> = ys.iter().map(|y| y.as_vec3()).collect();
            let e32 = plan.estimate_rgb_f32(&ys32)?.mean.as_dvec3();
            let ymax = ys.iter().map(|y| y.max_element()).fold(0.0, f64::max);
            f32_diff =
                f32_diff.max((e32 - est).abs().max_element() / (wnorm * measure.mass() * ymax));
        }
    }
    Ok(Outcome {
        jitter: plan.jitter(),
        wnorm,
        rel_err,
        f32_diff,
    })
}

#[test]
fn sweep_subset() {
    let mut jittered = 0;
    for n in [8usize, 32, 128] {
        for (kind, set) in kinds(n) {
            for ell in [0.02, 0.1, 0.3, 1.0, 3.0] {
                for sn in [0.0, 1e-2, 0.1] {
                    match check(set.clone(), ell, sn) {
                        Ok(o) => {
                            let what = format!("{kind} n={n} ell={ell} sn={sn}");
                            assert!(o.wnorm <= 100.0, "{what}: |w|1/mass = {}", o.wnorm);
                            assert!(o.rel_err <= 1.5, "{what}: rel err {}", o.rel_err);
                            if n >= 128 && ell >= 0.3 {
                                assert!(o.rel_err <= 0.05, "{what}: rel err {}", o.rel_err);
                            }
                            assert!(o.f32_diff <= 2e-5, "{what}: f32 diff {}", o.f32_diff);
                            if o.jitter > 0.0 {
                                jittered += 1;
                            }
                        }
                        Err(Error::NotPositiveDefinite { .. }) => {}
                        Err(e) => panic!("{kind} n={n} ell={ell} sn={sn}: unexpected {e}"),
                    }
                }
            }
        }
    }
    // Noise-free broad kernels at n = 128 need the jitter policy (measured: 4 kinds × ℓ = 3).
    assert!(jittered >= 1);
}

#[test]
fn large_set_with_jitter_and_condition_number() {
    // n = 512, ℓ = 1, σn = 0: the policy adds 1e-10 σf² (stress_sweep) and reports it.
    let set = Sobol::new(HemisphereMap::Uniform).generate(512).unwrap();
    let prior = GpPrior::new(SeKernel::new(1.0, 1.0).unwrap(), ConstantMean::grey(0.5))
        .with_noise_variance(0.0)
        .unwrap();
    let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .level(set)
        .with_variance(false)
        .build()
        .unwrap();
    assert!(plan.jitter() > 0.0 && plan.jitter() <= 1e-4);
    // Without jitter the same matrix does not factor: a typed error, never NaN weights.
    let set = Sobol::new(HemisphereMap::Uniform).generate(512).unwrap();
    let prior = GpPrior::new(SeKernel::new(1.0, 1.0).unwrap(), ConstantMean::grey(0.5))
        .with_noise_variance(0.0)
        .unwrap();
    let r = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .level(set)
        .jitter(JitterPolicy::none())
        .build();
    assert!(matches!(r, Err(Error::NotPositiveDefinite { .. })));
    // Condition numbers on a small plan: finite, > 1, and growing with ℓ.
    let cond = |ell: f64| {
        let set = Fibonacci.generate(64).unwrap();
        let prior = GpPrior::new(SeKernel::new(ell, 1.0).unwrap(), ConstantMean::grey(0.0));
        BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
            .level(set)
            .build()
            .unwrap()
            .condition_number(1)
            .unwrap()
    };
    let (a, b) = (cond(0.1), cond(0.5));
    assert!(a.is_finite() && a >= 1.0 && b > a, "{a} {b}");
}

fn plan_from(dirs: Vec<DVec3>, ell: f64) -> Result<BmcQuadrature> {
    let set = PointSet::from_directions(dirs, SampleDensity::Unknown)?;
    let prior = GpPrior::new(SeKernel::new(ell, 1.0)?, ConstantMean::grey(0.0));
    BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
        .level(set)
        .build()
}

#[test]
fn duplicate_and_near_duplicate_directions() {
    let a = DVec3::new(0.3, 0.4, 0.5f64.sqrt()).normalize();
    let r = PointSet::from_directions(vec![a, DVec3::Z, a], SampleDensity::Unknown);
    assert!(matches!(
        r,
        Err(Error::DuplicateDirection {
            first: 0,
            second: 2,
            ..
        })
    ));
    let b = (a + DVec3::new(1e-12, 0.0, 0.0)).normalize();
    let r = PointSet::from_directions(vec![a, b], SampleDensity::Unknown);
    assert!(matches!(r, Err(Error::DuplicateDirection { .. })));
    // Across levels: a level-2 point 1e-12 from a level-1 point.
    let l1 = PointSet::from_directions(vec![a, DVec3::Z], SampleDensity::Unknown).unwrap();
    let l2 = PointSet::from_directions(vec![b], SampleDensity::Unknown).unwrap();
    let prior = GpPrior::new(SeKernel::new(0.3, 1.0).unwrap(), ConstantMean::grey(0.0));
    let r = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .levels([l1, l2])
        .build();
    assert!(matches!(r, Err(Error::DuplicateDirection { .. })), "{r:?}");
}

#[test]
fn tiny_cap_and_horizon() {
    // 32 points within a cap of radius 1e-4 rad (pairwise ≥ 1e-6 apart): numerically singular.
    let frame = Frame::from_normal(DVec3::new(0.2, 0.1, 0.97).normalize()).unwrap();
    let cap: Vec<DVec3> = (0..32)
        .map(|i| {
            let r = 1e-4 * ((i + 1) as f64 / 32.0).sqrt();
            let phi = i as f64 * 2.399_963;
            frame.to_world(DVec3::new(r * phi.cos(), r * phi.sin(), 1.0).normalize())
        })
        .collect();
    for ell in [0.05, 0.3, 3.0] {
        match plan_from(cap.clone(), ell) {
            Ok(p) => {
                let w = p.weights(1).unwrap();
                assert!(w.iter().all(|x| x.is_finite()));
                let e = p.estimate_rgb(&vec![DVec3::ONE; 32]).unwrap();
                assert!(e.mean.is_finite());
            }
            Err(e) => assert!(matches!(e, Error::NotPositiveDefinite { .. }), "{e}"),
        }
    }
    // Points on the horizon (z = 0) and just below it (clamped).
    let mut ring: Vec<DVec3> = (0..16)
        .map(|i| {
            let phi = i as f64 * std::f64::consts::TAU / 16.0;
            DVec3::new(phi.cos(), phi.sin(), 0.0)
        })
        .collect();
    ring.push(
        DVec3::new(1.0, 0.0, -1e-13)
            .normalize()
            .rotate_towards(DVec3::Y, 0.1),
    );
    ring.push(DVec3::Z);
    let p = plan_from(ring, 0.4).unwrap();
    let env = SgMixture::random(3, 6, (1.0, 10.0));
    let ys: Vec<DVec3> = p.directions().iter().map(|&d| env.value(d)).collect();
    let e = p.estimate_rgb(&ys).unwrap();
    let exact = env.integral(&SgMeasure::diffuse(1.0).unwrap());
    assert!(e.mean.is_finite());
    assert!(((e.mean - exact) / exact).abs().max_element() < 1.0);
    // Below the tolerance: a typed error.
    let r = PointSet::from_directions(
        vec![DVec3::new(1.0, 0.0, -1e-6).normalize()],
        SampleDensity::Unknown,
    );
    assert!(matches!(r, Err(Error::BelowHorizon { .. })));
}

#[test]
fn lobe_below_horizon_integrates_to_zero() {
    // Measure: a sharp lobe pointing straight down (its hemisphere integral is ~e^{-2λ}).
    for sharp in [10.0, 1e3, 1e6] {
        let lobe = SphericalGaussian::new(-DVec3::Z, sharp, 1.0).unwrap();
        let m = SgMeasure::glossy(lobe);
        let prior = GpPrior::new(SeKernel::new(0.3, 1.0).unwrap(), ConstantMean::grey(0.0));
        let plan = BmcQuadrature::builder(prior, m.clone())
            .level(Sobol::new(HemisphereMap::Uniform).generate(32).unwrap())
            .build()
            .unwrap();
        let e = plan.estimate_rgb(&vec![DVec3::ONE; 32]).unwrap();
        assert!(e.mean.is_finite() && e.variance.is_finite());
        // ∫_H e^{λ(ω·(−z) − 1)} dω ≈ 2π e^{−λ}/λ: 2.9e-5 at λ = 10, 0 below.
        assert!(m.mass() >= 0.0 && m.mass() < 3e-5);
        assert!(
            e.mean.abs().max_element() <= 2.0 * m.mass() + 1e-12,
            "{sharp}: {} vs mass {}",
            e.mean,
            m.mass()
        );
    }
    // Environment: a lobe entirely below the horizon, radiance ~0 at every sample.
    let env = SgMixture::new(vec![adaptive_bmc::prior::RgbLobe {
        shape: SphericalGaussian::new(-DVec3::Z, 1e3, 1.0).unwrap(),
        color: DVec3::ONE,
    }])
    .unwrap();
    let m = SgMeasure::diffuse(1.0).unwrap();
    let plan = BmcQuadrature::builder(
        GpPrior::new(SeKernel::new(0.3, 1.0).unwrap(), ConstantMean::grey(0.0)),
        m.clone(),
    )
    .level(Fibonacci.generate(64).unwrap())
    .build()
    .unwrap();
    let ys: Vec<DVec3> = plan.directions().iter().map(|&d| env.value(d)).collect();
    let e = plan.estimate_rgb(&ys).unwrap().mean;
    assert!(e.is_finite() && e.abs().max_element() < 1e-12, "{e}");
    assert!(env.integral(&m).abs().max_element() < 1e-12);
}

#[test]
fn extreme_sharpness() {
    let axis = DVec3::new(0.3, 0.0, 0.95).normalize();
    for sharp in [1e-6, 1e6] {
        let lobe = SphericalGaussian::new(axis, sharp, 1.0).unwrap();
        let m = SgMeasure::glossy(lobe);
        let prior = GpPrior::new(SeKernel::new(0.3, 1.0).unwrap(), ConstantMean::grey(1.0));
        let plan = BmcQuadrature::builder(prior, m.clone())
            .level(Sobol::new(HemisphereMap::Uniform).generate(64).unwrap())
            .build()
            .unwrap();
        assert!(plan.weights(1).unwrap().iter().all(|w| w.is_finite()));
        // Constant radiance equal to the prior mean: the estimate is the measure's mass.
        let e = plan.estimate_rgb(&vec![DVec3::ONE; 64]).unwrap().mean;
        assert!(
            (e.x - m.mass()).abs() <= 1e-9 * m.mass(),
            "{sharp}: {e} vs {}",
            m.mass()
        );
        // A smooth environment: finite and close to exact.
        let env = SgMixture::random(5, 6, (1.0, 10.0));
        let ys: Vec<DVec3> = plan.directions().iter().map(|&d| env.value(d)).collect();
        let est = plan.estimate_rgb(&ys).unwrap().mean;
        let exact = env.integral(&m);
        assert!(est.is_finite());
        let tol = if sharp > 1.0 { 1.0 } else { 0.05 }; // a 1e6 lobe is a point probe
        assert!(
            ((est - exact) / exact).abs().max_element() < tol,
            "{est} {exact}"
        );
    }
    // The environment side: lobes of sharpness 1e-6 and 1e6 evaluate finitely.
    for sharp in [1e-6, 1e6] {
        let g = SphericalGaussian::new(axis, sharp, 1.0).unwrap();
        assert!(g.eval(DVec3::Z).is_finite());
        let i = SgMeasure::diffuse(1.0).unwrap().sg_integral(&g);
        assert!(i.is_finite() && i > 0.0);
    }
}

#[test]
fn hostile_values() {
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let levels = Sobol::new(HemisphereMap::Cosine).levels(&[16, 16]).unwrap();
    let bmc = BmcQuadrature::builder(
        GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.2)),
        measure.clone(),
    )
    .levels(levels.clone())
    .build()
    .unwrap();
    let qmc = QmcQuadrature::new(&measure, levels).unwrap();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut ys = vec![DVec3::ONE; 16];
        ys[5].y = bad;
        for r in [bmc.estimate_rgb(&ys), qmc.estimate_rgb(&ys)] {
            assert!(
                matches!(r, Err(Error::NonFiniteSample { index: 5, .. })),
                "{r:?}"
            );
        }
        let ys1: Vec<f64> = ys.iter().map(|v| v.y).collect();
        assert!(matches!(
            bmc.estimate(&ys1),
            Err(Error::NonFiniteSample { index: 5, .. })
        ));
        assert!(matches!(
            qmc.estimate(&ys1),
            Err(Error::NonFiniteSample { index: 5, .. })
        ));
        let ys32: Vec<Vec3> = ys.iter().map(|v| v.as_vec3()).collect();
        assert!(matches!(
            bmc.estimate_rgb_f32(&ys32),
            Err(Error::NonFiniteSample { index: 5, .. })
        ));
    }
    // Huge magnitudes: finite or a typed error, never a silent NaN/inf.
    for big in [1e30, 1e300, f64::MAX] {
        let ys = vec![DVec3::splat(big); 32];
        for r in [bmc.estimate_rgb(&ys), qmc.estimate_rgb(&ys)] {
            match r {
                Ok(e) => assert!(e.mean.is_finite() && e.variance.is_finite(), "{big}: {e:?}"),
                Err(e) => assert!(matches!(e, Error::InvalidParameter { .. }), "{e}"),
            }
        }
        let ys32 = vec![Vec3::splat(big as f32); 32];
        match bmc.estimate_rgb_f32(&ys32) {
            Ok(e) => assert!(e.mean.is_finite(), "{big}: {e:?}"),
            Err(e) => assert!(
                matches!(
                    e,
                    Error::InvalidParameter { .. } | Error::NonFiniteSample { .. }
                ),
                "{e}"
            ),
        }
    }
    let e = bmc.estimate_rgb(&vec![DVec3::splat(1e30); 32]).unwrap();
    let wsum: f64 = bmc.weights(2).unwrap().iter().sum();
    assert!((e.mean.x / 1e30 - wsum).abs() < 1e-12 * wsum);
    // Negative radiance: allowed, the estimator is linear.
    let ys = vec![DVec3::splat(-2.0); 32];
    let e = bmc.estimate_rgb(&ys).unwrap().mean;
    assert!(e.is_finite() && e.x < 0.0, "{e}");
    let pos = bmc.estimate_rgb(&vec![DVec3::splat(2.0); 32]).unwrap().mean;
    let zero = bmc.estimate_rgb(&vec![DVec3::ZERO; 32]).unwrap().mean;
    assert!(((pos + e) * 0.5 - zero).abs().max_element() < 1e-12);
}

#[test]
fn f32_glossy_and_level2_consistency() {
    // f32 vs f64 on the same glossy plan, both modes, two levels.
    let base = std::sync::Arc::new(
        BmcQuadrature::builder(
            GpPrior::new(SeKernel::new(0.35, 1.0).unwrap(), ConstantMean::grey(0.3)),
            SgMeasure::diffuse(1.0).unwrap(),
        )
        .levels(
            Sobol::new(HemisphereMap::Uniform)
                .levels(&[24, 24])
                .unwrap(),
        )
        .with_variance(false)
        .build()
        .unwrap(),
    );
    let env = SgMixture::random(9, 6, (1.0, 20.0));
    for mode in [GlossyMode::Tabulated, GlossyMode::OnTheFly] {
        let plan = GlossyPlan::builder(
            base.clone(),
            std::sync::Arc::new(PhongLobe::new(50.0, 1.0).unwrap()),
        )
        .mode(mode)
        .build()
        .unwrap();
        let mut s = GlossyScratch::new();
        for k in 0..16 {
            let n = fib_normal(k, 16);
            let f = Frame::from_normal(n).unwrap();
            let wo = f.to_world(DVec3::new(0.5, 0.1, 0.7).normalize());
            let a = plan
                .render(
                    n,
                    wo,
                    |w| env.value(w),
                    &adaptive_bmc::refine::Always,
                    &mut s,
                )
                .unwrap();
            let b = plan
                .render_f32(
                    n.as_vec3(),
                    wo.as_vec3(),
                    |w| env.value(w.as_dvec3()).as_vec3(),
                    &adaptive_bmc::refine::Always,
                    &mut s,
                )
                .unwrap();
            assert_eq!(a.level, 2);
            let rel = ((b.estimate.mean.as_dvec3() - a.estimate.mean) / a.estimate.mean)
                .abs()
                .max_element();
            assert!(rel < 2e-5, "{mode:?}: {rel}");
            let c = plan
                .render_f32(
                    n.as_vec3(),
                    wo.as_vec3(),
                    |w| env.value(w.as_dvec3()).as_vec3(),
                    &Never,
                    &mut s,
                )
                .unwrap();
            assert!(c.estimate.mean.is_finite());
        }
    }
}

fn unit(v: [f64; 3]) -> DVec3 {
    let d = DVec3::from(v);
    if d.length() > 1e-3 {
        d.normalize()
    } else {
        DVec3::Z
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Fuzz the public constructors and apply calls: no panic, and every result is either a
    /// finite value or a typed error.
    #[test]
    fn fuzz_public_api(
        ell in prop_oneof![Just(f64::NAN), Just(-1.0), Just(0.0), Just(1e-4), 1e-3f64..5.0, Just(f64::INFINITY)],
        sf in prop_oneof![Just(0.0), Just(f64::NAN), 1e-6f64..1e3],
        noise in prop_oneof![Just(-1.0), Just(f64::NAN), Just(0.0), 0.0f64..1.0],
        axis in prop::array::uniform3(-1.0f64..1.0),
        sharp in prop_oneof![Just(f64::NAN), Just(-1.0), Just(0.0), 1e-7f64..1e7, Just(f64::INFINITY)],
        amp in prop_oneof![Just(f64::NAN), -2.0f64..2.0],
        albedo in prop_oneof![Just(f64::NAN), Just(-0.5), 0.0f64..2.0],
        dirs in prop::collection::vec(prop::array::uniform3(-1.2f64..1.2), 0..24),
        vals in prop::collection::vec(prop_oneof![Just(f64::NAN), Just(1e300), -10.0f64..10.0], 0..24),
        threshold in prop_oneof![Just(f64::NAN), Just(-1.0), 0.0f64..1.0],
        normal in prop::array::uniform3(-2.0f64..2.0),
        view in prop::array::uniform3(-2.0f64..2.0),
    ) {
        let _ = ColorEntropy::new(threshold);
        let frame = Frame::from_normal(DVec3::from(normal));
        let _ = canonical_frame(DVec3::from(normal), DVec3::from(view));
        let kernel = SeKernel::new(ell, sf);
        let measure = SgMeasure::diffuse(albedo);
        let lobe = SphericalGaussian::new(DVec3::from(axis), sharp, amp);
        let glossy = lobe.map(SgMeasure::glossy);
        let _ = SgMeasure::uniform();
        // Directions: raw (often invalid) and normalised ones.
        let raw: Vec<DVec3> = dirs.iter().map(|&d| DVec3::from(d)).collect();
        let _ = PointSet::from_directions(raw, SampleDensity::Uniform);
        let norm: Vec<DVec3> = dirs.iter().map(|&d| { let u = unit(d); DVec3::new(u.x, u.y, u.z.abs()) }).collect();
        let set = PointSet::from_directions(norm, SampleDensity::Unknown);
        if let (Ok(k), Ok(set)) = (kernel, set) {
            let prior = GpPrior::new(k, ConstantMean::grey(0.1)).with_noise_variance(noise);
            if let Ok(prior) = prior {
                let ms: Vec<SgMeasure> = [measure.ok(), glossy.ok()].into_iter().flatten().collect();
                for m in ms {
                    let plan = BmcQuadrature::builder(prior.clone(), m.clone()).level(set.clone()).build();
                    let qmc = QmcQuadrature::new(&m, vec![set.clone()]);
                    let ys: Vec<DVec3> = vals.iter().map(|&v| DVec3::new(v, v * 0.5, -v)).collect();
                    let y1: Vec<f64> = vals.clone();
                    let y32: Vec<Vec3> = ys.iter().map(|v| v.as_vec3()).collect();
                    if let Ok(p) = &plan {
                        prop_assert!(p.weights(1).unwrap().iter().all(|w| w.is_finite()));
                        if let Ok(e) = p.estimate_rgb(&ys) { prop_assert!(e.mean.is_finite()); }
                        if let Ok(e) = p.estimate(&y1) { prop_assert!(e.mean.is_finite()); }
                        if let Ok(e) = p.estimate_rgb_f32(&y32) { prop_assert!(e.mean.is_finite()); }
                        if let Ok(f) = &frame {
                            if let Ok(e) = p.integrate(f, |w| DVec3::splat(w.z)) { prop_assert!(e.mean.is_finite()); }
                        }
                    }
                    if let Ok(q) = &qmc {
                        if let Ok(e) = q.estimate_rgb(&ys) { prop_assert!(e.mean.is_finite() && e.variance.is_finite()); }
                        if let Ok(e) = q.estimate(&y1) { prop_assert!(e.mean.is_finite()); }
                    }
                }
            }
        }
    }
}

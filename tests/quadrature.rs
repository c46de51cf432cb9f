//! One-level BMC against independent references: a dense GP computation, exactness on kernel
//! sections, convergence on SG-mixture environments, the variance, and bad input.

mod common;

use adaptive_bmc::prelude::*;
use common::{hemisphere_rule, integrate, rel_err};
use glam::DVec3;
use nalgebra::{DMatrix, DVector};

fn sobol(n: usize) -> PointSet {
    Sobol::new(HemisphereMap::Uniform).generate(n).unwrap()
}

fn glossy() -> SgMeasure {
    let a = DVec3::new(0.5, 0.2, 0.8).normalize();
    SgMeasure::glossy(SphericalGaussian::new(a, 12.0, 1.5).unwrap())
}

/// Dense GP posterior: Î = ∫ (f̄ + k(ω)ᵀ Q⁻¹ r) p dω by a brute-force rule, V = V0 − zᵀQ⁻¹z with z by
/// the same rule. Returns (mean, variance) for channel 0.
fn dense_reference(
    kernel: &SeKernel,
    noise: f64,
    mean: &dyn Fn(DVec3) -> f64,
    measure: &SgMeasure,
    x: &[DVec3],
    y: &[f64],
) -> (f64, f64) {
    let n = x.len();
    let q = DMatrix::from_fn(n, n, |i, j| {
        kernel.eval(x[i], x[j]) + if i == j { noise } else { 0.0 }
    });
    let r = DVector::from_fn(n, |i, _| y[i] - mean(x[i]));
    let lu = q.clone().lu();
    let alpha = lu.solve(&r).unwrap();
    let rule = hemisphere_rule(40, 160, 10);
    let post_mean =
        |w: DVec3| mean(w) + (0..n).map(|i| kernel.eval(x[i], w) * alpha[i]).sum::<f64>();
    let i_hat = integrate(&rule, |w| post_mean(w) * measure.density(w));
    let z = DVector::from_fn(n, |i, _| {
        integrate(&rule, |w| kernel.eval(x[i], w) * measure.density(w))
    });
    let qz = lu.solve(&z).unwrap();
    let v = kernel.kernel_variance(measure) - z.dot(&qz);
    (i_hat, v)
}

#[test]
fn posterior_mean_and_variance_equal_dense_gp() {
    let env = SgMixture::random(3, 5, (1.0, 8.0));
    let mut worst_mean: f64 = 0.0;
    let mut worst_var: f64 = 0.0;
    for (mname, measure) in [
        ("diffuse", SgMeasure::diffuse(0.9).unwrap()),
        ("glossy", glossy()),
    ] {
        for &(ell, noise) in &[(0.4, 1e-4), (0.8, 1e-3)] {
            let kernel = SeKernel::new(ell, 1.3).unwrap();
            for prior_mean in [0.0, 0.35] {
                let prior = GpPrior::new(kernel, ConstantMean::grey(prior_mean))
                    .with_noise_variance(noise)
                    .unwrap();
                let points = sobol(24);
                let plan = BmcQuadrature::builder(prior, measure.clone())
                    .level(points.clone())
                    .build()
                    .unwrap();
                let y: Vec<f64> = points
                    .directions()
                    .iter()
                    .map(|&d| env.value(d).x)
                    .collect();
                let est = plan.estimate(&y).unwrap();
                let (m_ref, v_ref) = dense_reference(
                    &kernel,
                    noise,
                    &|_| prior_mean,
                    &measure,
                    points.directions(),
                    &y,
                );
                let em = rel_err(est.mean, m_ref);
                let ev = rel_err(est.variance, v_ref);
                worst_mean = worst_mean.max(em);
                worst_var = worst_var.max(ev);
                assert!(
                    em <= 1e-8,
                    "{mname} ell={ell}: mean {} vs {m_ref} ({em:e})",
                    est.mean
                );
                assert!(
                    ev <= 1e-8,
                    "{mname} ell={ell}: var {} vs {v_ref} ({ev:e})",
                    est.variance
                );
            }
        }
    }
    // An SG-mixture prior mean too (its integral in closed form).
    let kernel = SeKernel::new(0.5, 1.0).unwrap();
    let mean_env = SgMixture::random(11, 3, (2.0, 6.0));
    let prior = GpPrior::new(kernel, mean_env.clone())
        .with_noise_variance(1e-4)
        .unwrap();
    let measure = glossy();
    let points = sobol(20);
    let plan = BmcQuadrature::builder(prior, measure.clone())
        .level(points.clone())
        .build()
        .unwrap();
    let y: Vec<f64> = points
        .directions()
        .iter()
        .map(|&d| env.value(d).x)
        .collect();
    let est = plan.estimate(&y).unwrap();
    let (m_ref, _) = dense_reference(
        &kernel,
        1e-4,
        &|w| mean_env.value(w).x,
        &measure,
        points.directions(),
        &y,
    );
    assert!(
        rel_err(est.mean, m_ref) <= 1e-8,
        "sg mean prior: {} vs {m_ref}",
        est.mean
    );
    println!("dense-GP check: worst mean {worst_mean:.2e}, worst variance {worst_var:.2e}");
}

#[test]
fn exact_on_kernel_sections() {
    // f = f̄ + Σ α_i k(·, x_i) lies in the span of the kernel sections: BMC with σn → 0 is exact.
    let kernel = SeKernel::new(0.5, 1.0).unwrap();
    let points = Fibonacci.generate(16).unwrap();
    let x = points.directions();
    let alpha: Vec<f64> = (0..x.len())
        .map(|i| ((i * 7 % 5) as f64 - 2.0) * 0.3)
        .collect();
    let fbar = 0.25;
    let f = |w: DVec3| {
        fbar + x
            .iter()
            .zip(&alpha)
            .map(|(&xi, &a)| a * kernel.eval(xi, w))
            .sum::<f64>()
    };
    let rule = hemisphere_rule(40, 160, 10);
    let mut worst: f64 = 0.0;
    for measure in [
        SgMeasure::diffuse(1.0).unwrap(),
        glossy(),
        SgMeasure::uniform(),
    ] {
        let exact = integrate(&rule, |w| f(w) * measure.density(w));
        let prior = GpPrior::new(kernel, ConstantMean::grey(fbar))
            .with_noise_variance(1e-13)
            .unwrap();
        let plan = BmcQuadrature::builder(prior, measure.clone())
            .level(points.clone())
            .build()
            .unwrap();
        let y: Vec<f64> = x.iter().map(|&d| f(d)).collect();
        let est = plan.estimate(&y).unwrap();
        let e = rel_err(est.mean, exact);
        worst = worst.max(e);
        assert!(e <= 1e-9, "{} vs {exact} ({e:e})", est.mean);
    }
    println!("kernel-section exactness: worst relative error {worst:.2e}");
}

#[test]
fn constants_are_integrated_when_prior_mean_matches() {
    let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(2.0));
    let m = SgMeasure::diffuse(0.5).unwrap();
    let plan = BmcQuadrature::builder(prior, m)
        .level(sobol(32))
        .build()
        .unwrap();
    let est = plan.estimate(&[2.0; 32]).unwrap();
    assert!((est.mean - 1.0).abs() < 1e-12, "{}", est.mean);
}

fn bmc_and_qmc_errors(seed: u64, n: usize, ell: f64) -> (f64, f64) {
    let env = SgMixture::random(seed, 6, (2.0, 12.0));
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let exact = env.integral(&measure);
    let points = sobol(n);
    let levels = vec![points.clone()];
    let qmc = QmcQuadrature::new(&measure, levels).unwrap();
    // Prior mean: the environment's average over the sphere is unknown to the method; use the
    // sample mean of the level (a data-driven constant).
    let frame = Frame::default();
    let ys: Vec<DVec3> = points.directions().iter().map(|&d| env.value(d)).collect();
    let avg = ys.iter().sum::<DVec3>() / n as f64;
    let prior = GpPrior::new(SeKernel::new(ell, 1.0).unwrap(), ConstantMean(avg));
    let bmc = BmcQuadrature::builder(prior, measure)
        .level(points)
        .build()
        .unwrap();
    let eb = bmc.integrate(&frame, |w| env.value(w)).unwrap().mean;
    let eq = qmc.integrate(&frame, |w| env.value(w)).unwrap().mean;
    let err = |e: DVec3| ((e - exact) / exact).abs().max_element();
    (err(eb), err(eq))
}

#[test]
fn bmc_converges_and_beats_qmc_on_smooth_environments() {
    let ell = 0.35; // matched to lobes of sharpness 2..12 (1/sqrt(λ) ≈ 0.3..0.7)
    let mut wins = 0;
    let mut ratios = Vec::new();
    for seed in 0..10 {
        let errs: Vec<(f64, f64)> = [16, 64, 256]
            .iter()
            .map(|&n| bmc_and_qmc_errors(seed, n, ell))
            .collect();
        assert!(
            errs[2].0 < errs[0].0,
            "seed {seed}: BMC error did not fall: {errs:?}"
        );
        let (b, q) = errs[1];
        ratios.push(b / q);
        if b < q {
            wins += 1;
        }
    }
    ratios.sort_by(f64::total_cmp);
    println!(
        "BMC/QMC error ratio at n=64 (10 seeds): median {:.3e}, all {ratios:.2?}",
        ratios[5]
    );
    assert!(
        wins >= 9,
        "BMC beat QMC on only {wins}/10 seeds: {ratios:?}"
    );
}

#[test]
fn variance_is_non_negative_and_does_not_grow_with_points() {
    let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::ZERO);
    for measure in [SgMeasure::diffuse(1.0).unwrap(), glossy()] {
        let v0 = SeKernel::new(0.4, 1.0).unwrap().kernel_variance(&measure);
        let mut prev = v0;
        for n in [1, 2, 4, 8, 16, 32, 64, 128] {
            let plan = BmcQuadrature::builder(prior.clone(), measure.clone())
                .level(sobol(n))
                .build()
                .unwrap();
            let v = plan.variance(1).unwrap();
            assert!(
                v >= 0.0 && v <= prev * (1.0 + 1e-12) + 1e-15,
                "n={n}: {v} > {prev}"
            );
            prev = v;
        }
        assert!(
            prev < 1e-3 * v0,
            "variance after 128 points {prev} vs prior {v0}"
        );
    }
}

#[test]
fn rgb_and_scalar_paths_agree_and_f32_is_close() {
    let env = SgMixture::random(5, 4, (1.0, 6.0));
    let points = sobol(40);
    let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(0.2));
    let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .level(points.clone())
        .build()
        .unwrap();
    let rgb: Vec<DVec3> = points.directions().iter().map(|&d| env.value(d)).collect();
    let e = plan.estimate_rgb(&rgb).unwrap();
    for c in 0..3 {
        let s: Vec<f64> = rgb.iter().map(|v| v[c]).collect();
        let ec = plan.estimate(&s).unwrap();
        // scalar path uses the grey prior's red channel = same constant
        assert!((ec.mean - e.mean[c]).abs() < 1e-12);
    }
    let f32v: Vec<glam::Vec3> = rgb.iter().map(|v| v.as_vec3()).collect();
    let e32 = plan.estimate_rgb_f32(&f32v).unwrap();
    assert!(
        ((e32.mean.as_dvec3() - e.mean) / e.mean)
            .abs()
            .max_element()
            < 1e-5
    );
}

#[test]
fn bad_input_gives_typed_errors() {
    let kernel = SeKernel::new(0.5, 1.0).unwrap();
    assert!(matches!(
        SeKernel::new(0.0, 1.0),
        Err(Error::InvalidParameter {
            name: "length_scale",
            ..
        })
    ));
    assert!(matches!(
        SeKernel::new(-1.0, 1.0),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        SeKernel::new(f64::NAN, 1.0),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        SeKernel::new(0.5, 0.0),
        Err(Error::InvalidParameter {
            name: "signal_variance",
            ..
        })
    ));
    let prior = GpPrior::new(kernel, ConstantMean::ZERO);
    assert!(matches!(
        prior.clone().with_noise_variance(-1.0),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        SgMeasure::diffuse(f64::NAN),
        Err(Error::InvalidParameter { .. })
    ));
    // No levels.
    let b = BmcQuadrature::builder(prior.clone(), SgMeasure::diffuse(1.0).unwrap());
    assert!(matches!(b.build(), Err(Error::Missing { .. })));
    // A level-2 point on a level-1 point.
    let a = sobol(8);
    let dup = PointSet::from_directions(
        vec![a.directions()[3], DVec3::new(0.0, 0.6, 0.8)],
        SampleDensity::Unknown,
    )
    .unwrap();
    let r = BmcQuadrature::builder(prior.clone(), SgMeasure::diffuse(1.0).unwrap())
        .level(a.clone())
        .level(dup)
        .build();
    assert!(
        matches!(
            r,
            Err(Error::DuplicateDirection {
                first: 3,
                second: 8,
                ..
            })
        ),
        "{r:?}"
    );
    // Values.
    let plan = BmcQuadrature::builder(prior.clone(), SgMeasure::diffuse(1.0).unwrap())
        .level(a)
        .build()
        .unwrap();
    assert!(matches!(
        plan.estimate(&[1.0; 7]),
        Err(Error::LengthMismatch {
            expected: 8,
            found: 7,
            ..
        })
    ));
    let mut v = [1.0; 8];
    v[5] = f64::NAN;
    assert!(matches!(
        plan.estimate(&v),
        Err(Error::NonFiniteSample { index: 5, .. })
    ));
    let mut v = vec![DVec3::ONE; 8];
    v[2].y = f64::INFINITY;
    assert!(matches!(
        plan.estimate_rgb(&v),
        Err(Error::NonFiniteSample { index: 2, .. })
    ));
    assert!(matches!(
        plan.weights(2),
        Err(Error::LevelOutOfRange {
            level: 2,
            levels: 1
        })
    ));
    // Singular Q without noise and without jitter.
    let prior0 = GpPrior::new(SeKernel::new(1.0, 1.0).unwrap(), ConstantMean::ZERO)
        .with_noise_variance(0.0)
        .unwrap();
    let r = BmcQuadrature::builder(prior0.clone(), SgMeasure::diffuse(1.0).unwrap())
        .level(sobol(256))
        .jitter(JitterPolicy::none())
        .build();
    assert!(
        matches!(r, Err(Error::NotPositiveDefinite { .. })),
        "{:?}",
        r.map(|p| p.jitter())
    );
    // ... and the default policy repairs it, reporting the jitter.
    let plan = BmcQuadrature::builder(prior0, SgMeasure::diffuse(1.0).unwrap())
        .level(sobol(256))
        .build()
        .unwrap();
    assert!(plan.jitter() > 0.0 && plan.jitter() <= 1e-4);
    // A prior mean that is not finite.
    let nan_prior = GpPrior::new(kernel, ConstantMean(DVec3::new(f64::NAN, 0.0, 0.0)));
    let r = BmcQuadrature::builder(nan_prior, SgMeasure::diffuse(1.0).unwrap())
        .level(sobol(4))
        .build();
    assert!(matches!(
        r,
        Err(Error::InvalidParameter {
            name: "prior mean",
            ..
        })
    ));
    let bad = JitterPolicy {
        initial: 1e-10,
        max: 1e-4,
        growth: 0.5,
    };
    let r = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .level(sobol(4))
        .jitter(bad)
        .build();
    assert!(matches!(
        r,
        Err(Error::InvalidParameter {
            name: "jitter.growth",
            ..
        })
    ));
}

#[test]
fn plans_are_send_and_sync() {
    fn is<T: Send + Sync>() {}
    is::<BmcQuadrature>();
    is::<QmcQuadrature>();
    is::<PointSet>();
    is::<SgMeasure>();
    is::<Estimate<DVec3>>();
    is::<ViewState>();
}

/// `ViewState::clone_from` (which reuses the target's buffers, the per-shading-point pattern of
/// copying a level-1 state before refining it) gives a state that estimates exactly like a
/// fresh clone, also over a state begun with another measure and level.
#[test]
fn view_state_clone_from_matches_clone() {
    let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.2));
    let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .levels(
            Sobol::new(HemisphereMap::Uniform)
                .levels(&[12, 20])
                .unwrap(),
        )
        .with_variance(true)
        .build()
        .unwrap();
    let mut base = ViewState::new(true);
    plan.begin_view(&glossy(), &mut base).unwrap();
    let mut other = ViewState::new(false);
    plan.begin_view(
        &SgMeasure::diffuse(0.5).unwrap().plus(&glossy()),
        &mut other,
    )
    .unwrap();
    plan.refine_view(&mut other).unwrap();
    other.clone_from(&base);
    let mut fresh = base.clone();
    let ys: Vec<DVec3> = plan
        .directions()
        .iter()
        .map(|d| DVec3::splat(1.0 + d.z))
        .collect();
    for st in [&mut other, &mut fresh] {
        assert_eq!(st.level(), 1);
        plan.refine_view(st).unwrap();
    }
    let a = plan.estimate_view(&mut other, &ys).unwrap();
    let b = plan.estimate_view(&mut fresh, &ys).unwrap();
    assert_eq!(a, b);
    assert!(a.variance.x > 0.0);
}

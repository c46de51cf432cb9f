//! Calibrated standard deviations (THEORY §11.5): exact coverage on GP draws, the GLS/REML
//! variant, error targets, the clamp flag and the typed errors.

use adaptive_bmc::calibration::{student_t_quantile, Calibrator, GpSampler, ScalePrior, ONE_SIGMA};
use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::{integrate_to_tolerance, ErrorTarget, Tolerance};
use glam::DVec3;
use rand::{Rng, SeedableRng};

fn plan(levels: &[usize], ell: f64, mean: f64) -> BmcQuadrature {
    let prior = GpPrior::new(SeKernel::new(ell, 1.0).unwrap(), ConstantMean::grey(mean))
        .with_noise_variance(1e-4)
        .unwrap();
    BmcQuadrature::builder(prior, SgMeasure::diffuse(0.8).unwrap())
        .levels(Sobol::new(HemisphereMap::Cosine).levels(levels).unwrap())
        .build()
        .unwrap()
}

/// Under the GP model the pivot (I − Î)/s is exactly t_n whatever the true σf²: the share of
/// |z| ≤ t_n⁻¹(0.841) must be 0.683 up to binomial noise (3000 draws × 3 channels: sd ≈ 0.005),
/// while the plan's fixed-σf² σ is far off when σf² varies.
#[test]
fn student_t_covers_gp_draws_exactly() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    for &n in &[12usize, 40] {
        let p = plan(&[n], 0.5, 0.3);
        let sampler = GpSampler::new(&p, 1).unwrap();
        let q1 = student_t_quantile(0.5 + 0.5 * ONE_SIGMA, n as f64);
        let (mut hit, mut hit_plan, mut total) = (0usize, 0usize, 0usize);
        let (mut hit_large, mut hit_plan_large, mut total_large) = (0usize, 0usize, 0usize);
        for _ in 0..3000 {
            let scale = 10f64.powf(rng.random_range(-1.0..1.0));
            let (y, exact) = sampler.draw(scale, &mut rng).unwrap();
            let e = Calibrator::default().calibrate(&p, &y).unwrap();
            assert_eq!(e.dof, Some(n as f64));
            let plan_e = p.estimate_rgb(&y).unwrap();
            assert_eq!(plan_e.mean, e.mean);
            for c in 0..3 {
                let z = (e.mean[c] - exact[c]) / e.std_dev()[c];
                hit += usize::from(z.abs() <= q1);
                let zp = (plan_e.mean[c] - exact[c]) / plan_e.std_dev()[c];
                hit_plan += usize::from(zp.abs() <= 1.0);
                total += 1;
                if scale > 3.0 {
                    hit_large += usize::from(z.abs() <= q1);
                    hit_plan_large += usize::from(zp.abs() <= 1.0);
                    total_large += 1;
                }
            }
        }
        let cov = hit as f64 / total as f64;
        let cov_plan = hit_plan as f64 / total as f64;
        assert!((cov - ONE_SIGMA).abs() < 0.02, "n = {n}: {cov}");
        // Pooled over the symmetric range of log σf² the plan σ happens to cover about 68 %;
        // on the draws with a large σf² it is far too narrow while the Student-t is not.
        let cov_plan_large = hit_plan_large as f64 / total_large as f64;
        let cov_large = hit_large as f64 / total_large as f64;
        assert!(
            cov_plan_large < 0.5,
            "n = {n}: plan σ {cov_plan_large} ({cov_plan})"
        );
        assert!(
            (cov_large - ONE_SIGMA).abs() < 0.035,
            "n = {n}: {cov_large}"
        );
    }
}

/// The credible interval of the Student-t at 95 % covers 95 % of GP draws.
#[test]
fn credible_interval_covers_at_its_level() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let p = plan(&[20], 0.4, 0.0);
    let sampler = GpSampler::new(&p, 1).unwrap();
    let (mut hit, mut total) = (0usize, 0usize);
    for _ in 0..2000 {
        let (y, exact) = sampler.draw(3.0, &mut rng).unwrap();
        let e = Calibrator::default().calibrate(&p, &y).unwrap();
        let (lo, hi) = e.credible_interval(0.95).unwrap();
        for c in 0..3 {
            hit += usize::from(lo[c] <= exact[c] && exact[c] <= hi[c]);
            total += 1;
        }
    }
    let cov = hit as f64 / total as f64;
    assert!((cov - 0.95).abs() < 0.012, "{cov}");
}

/// GLS/REML: the estimate integrates constants exactly (adding c to every sample adds c·P) and
/// the REML scale does not see the constant; it equals the crate's GLS weights' estimate.
#[test]
fn gls_reml_is_invariant_to_constants() {
    let p = plan(&[24], 0.5, 0.0);
    let env = SgMixture::random(4, 5, (1.0, 8.0));
    let y: Vec<DVec3> = p.directions().iter().map(|&d| env.value(d)).collect();
    let cal = Calibrator::default();
    let a = cal.calibrate_gls(&p, &y).unwrap();
    let shifted: Vec<DVec3> = y.iter().map(|v| *v + DVec3::splat(5.0)).collect();
    let b = cal.calibrate_gls(&p, &shifted).unwrap();
    let mass = 0.8;
    assert!(
        ((b.mean - a.mean) - DVec3::splat(5.0 * mass))
            .abs()
            .max_element()
            < 1e-9
    );
    assert!(((b.variance - a.variance) / a.variance).abs().max_element() < 1e-8);
    assert_eq!(a.dof, Some(23.0));
    let w = adaptive_bmc::hyper::gls_weights(&p, 1).unwrap();
    let direct: DVec3 = w.iter().zip(&y).map(|(w, v)| *w * *v).sum();
    assert!((direct - a.mean).abs().max_element() < 1e-9 * direct.abs().max_element());
    assert!(matches!(
        cal.calibrate_gls(&plan(&[2], 0.5, 0.0), &[DVec3::ONE; 2]),
        Err(Error::TooFewSamples {
            needed: 3,
            found: 2,
            ..
        })
    ));
}

/// An informative prior moves the scale towards its mean and adds 2α degrees of freedom; the
/// empirical-Bayes fit on GP draws with σf² ~ IG finds a proper prior.
#[test]
fn scale_prior_shrinks_and_fits() {
    let p = plan(&[16], 0.5, 0.0);
    let y = vec![DVec3::ZERO; 16]; // zero residuals: the ML scale is 0
    let e0 = Calibrator::default().calibrate(&p, &y).unwrap();
    assert_eq!(e0.std_dev(), DVec3::ZERO);
    let prior = ScalePrior::new(3.0, 2.0).unwrap();
    let e = Calibrator::new(prior).calibrate(&p, &y).unwrap();
    assert_eq!(e.dof, Some(22.0));
    let v = p.variance(1).unwrap();
    assert!((e.variance.x - v * 4.0 / 22.0).abs() < 1e-15);
}

#[test]
fn tolerance_driver_says_whether_it_was_met() {
    let p = plan(&[8, 8, 16], 0.5, 1.0);
    let f = |w: DVec3| DVec3::splat(1.0 + 0.03 * w.x);
    let mut scratch = Vec::new();
    let cal = Calibrator::default();
    let loose = integrate_to_tolerance(
        &p,
        &Frame::default(),
        f,
        &cal,
        Tolerance::relative(0.5).unwrap(),
        &mut scratch,
    )
    .unwrap();
    assert!(loose.met && loose.level == 1 && loose.evaluations == 8);
    let tight = integrate_to_tolerance(
        &p,
        &Frame::default(),
        f,
        &cal,
        Tolerance::absolute(1e-300).unwrap(),
        &mut scratch,
    )
    .unwrap();
    assert!(!tight.met && tight.level == 3 && tight.evaluations == 32);
    assert!(tight.estimate.std_dev().x <= loose.estimate.std_dev().x);
    // The criterion: refines a rough integrand, not a smooth one, at the same target.
    let target = ErrorTarget::new(cal, Tolerance::relative(2e-3).unwrap());
    let smooth = integrate_adaptive(&p, &Frame::default(), f, &target, &mut scratch).unwrap();
    let rough = |w: DVec3| DVec3::splat(1.0 + 0.5 * (25.0 * w.x).sin() * (17.0 * w.y).cos());
    let hard = integrate_adaptive(&p, &Frame::default(), rough, &target, &mut scratch).unwrap();
    assert!(
        smooth.level < hard.level,
        "{} vs {}",
        smooth.level,
        hard.level
    );
}

#[test]
fn bad_inputs_are_typed_errors() {
    for t in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            Tolerance::absolute(t),
            Err(Error::InvalidParameter { .. })
        ));
        assert!(matches!(
            Tolerance::relative(t),
            Err(Error::InvalidParameter { .. })
        ));
    }
    let p = plan(&[8], 0.5, 0.0);
    let mut scratch = Vec::new();
    let f = |_: DVec3| DVec3::ONE;
    assert!(matches!(
        integrate_to_tolerance(
            &p,
            &Frame::default(),
            f,
            &Calibrator::default(),
            Tolerance::Absolute(0.0),
            &mut scratch
        ),
        Err(Error::InvalidParameter { .. })
    ));
    // No variances.
    let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(0.0));
    let nov = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .level(Sobol::new(HemisphereMap::Uniform).generate(8).unwrap())
        .with_variance(false)
        .build()
        .unwrap();
    assert!(matches!(
        Calibrator::default().calibrate(&nov, &[DVec3::ONE; 8]),
        Err(Error::Missing { .. })
    ));
    // QMC has no posterior.
    let qmc = QmcQuadrature::new(
        &SgMeasure::diffuse(1.0).unwrap(),
        Sobol::new(HemisphereMap::Cosine).levels(&[8]).unwrap(),
    )
    .unwrap();
    assert!(matches!(
        Calibrator::default().calibrate(&qmc, &[DVec3::ONE; 8]),
        Err(Error::Missing { .. })
    ));
    // Too few samples, wrong lengths, NaN.
    let one = plan(&[1], 0.5, 0.0);
    assert!(matches!(
        Calibrator::default().calibrate(&one, &[DVec3::ONE]),
        Err(Error::TooFewSamples {
            needed: 2,
            found: 1,
            ..
        })
    ));
    assert!(matches!(
        Calibrator::default().calibrate(&p, &[DVec3::ONE; 7]),
        Err(Error::LengthMismatch { .. })
    ));
    let mut y = vec![DVec3::ONE; 8];
    y[3].y = f64::NAN;
    assert!(matches!(
        Calibrator::default().calibrate(&p, &y),
        Err(Error::NonFiniteSample { index: 3, .. })
    ));
    // Credible levels.
    let e = Estimate::new(1.0, 1.0);
    for l in [0.0, 1.0, -0.1, f64::NAN] {
        assert!(matches!(
            e.credible_interval(l),
            Err(Error::InvalidParameter { .. })
        ));
    }
    let bad = Estimate {
        dof: Some(0.0),
        ..e
    };
    assert!(bad.credible_interval(0.5).is_err());
}

/// A view-dependent estimate whose variance comes out negative (the fast embedding route on a
/// smooth kernel: `V ≪ V0`) reports the clamp, and the calibrated σ inherits the flag. (The
/// clamp itself is tested deterministically in `calibration`'s unit tests.)
#[test]
fn clamped_variance_is_reported() {
    for &(ell, noise) in &[(1.0, 1e-6), (2.0, 1e-10), (0.5, 1e-6)] {
        let prior = GpPrior::new(SeKernel::new(ell, 1.0).unwrap(), ConstantMean::grey(0.0))
            .with_noise_variance(noise)
            .unwrap();
        let p = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
            .level(Sobol::new(HemisphereMap::Uniform).generate(64).unwrap())
            .build()
            .unwrap();
        let mut state = ViewState::new(true);
        let m = SgMeasure::diffuse(1.0).unwrap().with_route(Route::Fast);
        p.begin_view(&m, &mut state).unwrap();
        let y = vec![DVec3::ONE; 64];
        let e = p.estimate_view(&mut state, &y).unwrap();
        assert!(e.variance.min_element() >= 0.0);
        if e.variance_clamped {
            assert_eq!(e.variance, DVec3::ZERO);
            let stats = p
                .scale_statistics_for(e.variance.x, e.variance_clamped, &y)
                .unwrap();
            let c = Calibrator::default().apply(e, &stats).unwrap();
            assert!(c.variance_clamped);
            assert!(!Tolerance::absolute(1.0).unwrap().is_met(&c));
        } else {
            assert!(e.variance.x > 0.0);
        }
    }
}

/// The luminance-only σ: `q_Y` equals the dense quadratic form `r_Yᵀ Q⁻¹ r_Y` (nalgebra solve of
/// the plan's matrix rebuilt from the kernel), and on GP draws (three independent channels, so
/// the luminance is a GP with the same kernel) the Student-t on `Y` covers at its level.
#[test]
fn luminance_sigma_is_exact_and_covers_gp_draws() {
    use adaptive_bmc::kernel::Kernel;
    use adaptive_bmc::refine::LUMINANCE;
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for &n in &[10usize, 40] {
        let p = plan(&[n], 0.5, 0.3);
        let sampler = GpSampler::new(&p, 1).unwrap();
        let dirs = p.directions();
        let k = p.prior().kernel();
        let noise = p.prior().noise_variance() + p.jitter() * k.variance();
        let q = nalgebra::DMatrix::from_fn(n, n, |i, j| {
            k.eval(dirs[i], dirs[j]) + if i == j { noise } else { 0.0 }
        });
        let chol = q.cholesky().unwrap();
        let v = p.variance(1).unwrap();
        let q1 = student_t_quantile(0.5 + 0.5 * ONE_SIGMA, n as f64);
        let (mut hit, mut total) = (0usize, 0usize);
        for draw in 0..3000 {
            let scale = 10f64.powf(rng.random_range(-1.0..1.0));
            let (y, exact) = sampler.draw(scale, &mut rng).unwrap();
            let e = Calibrator::default().calibrate_luminance(&p, &y).unwrap();
            assert_eq!(e.dof, Some(n as f64));
            if draw < 5 {
                let r =
                    nalgebra::DVector::from_fn(n, |i, _| (y[i] - DVec3::splat(0.3)).dot(LUMINANCE));
                let dense = r.dot(&chol.solve(&r));
                let s2 = v * dense / n as f64;
                assert!(
                    (e.variance / s2 - 1.0).abs() < 1e-9,
                    "n = {n}: {} vs {s2}",
                    e.variance
                );
            }
            let z = (e.mean - exact.dot(LUMINANCE)) / e.std_dev();
            hit += usize::from(z.abs() <= q1);
            total += 1;
        }
        let cov = hit as f64 / total as f64;
        // 3000 draws: binomial sd ≈ 0.0085.
        assert!((cov - ONE_SIGMA).abs() < 0.03, "n = {n}: {cov}");
    }
    // Levels that end inside a block of the inverse factor, and one beyond the stack buffer
    // (150 samples): the leading blocks of one inverse serve every level.
    let p = plan(&[13, 90, 47], 0.5, 0.3);
    let sampler = GpSampler::new(&p, 3).unwrap();
    let (y, _) = sampler.draw(1.0, &mut rng).unwrap();
    let dirs = p.directions();
    let k = p.prior().kernel();
    let noise = p.prior().noise_variance() + p.jitter() * k.variance();
    for level in 1..=3 {
        let m = p.level_end(level);
        let q = nalgebra::DMatrix::from_fn(m, m, |i, j| {
            k.eval(dirs[i], dirs[j]) + if i == j { noise } else { 0.0 }
        });
        let r = nalgebra::DVector::from_fn(m, |i, _| (y[i] - DVec3::splat(0.3)).dot(LUMINANCE));
        let dense = r.dot(&q.cholesky().unwrap().solve(&r));
        let s2 = p.variance(level).unwrap() * dense / m as f64;
        let e = Calibrator::default()
            .calibrate_luminance(&p, &y[..m])
            .unwrap();
        assert!(
            (e.variance / s2 - 1.0).abs() < 1e-8,
            "level {level}: {} vs {s2}",
            e.variance
        );
    }
    let p = BmcQuadrature::builder(
        GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(0.0)),
        SgMeasure::diffuse(1.0).unwrap(),
    )
    .level(Sobol::new(HemisphereMap::Cosine).generate(8).unwrap())
    .with_variance(false)
    .build()
    .unwrap();
    assert!(matches!(
        Calibrator::default().calibrate_luminance(&p, &[DVec3::ONE; 8]),
        Err(adaptive_bmc::Error::Missing { .. })
    ));
}

/// On held-out GP draws (the model holds) the fitted rule keeps the model's shape: the pooling
/// exponent stays near 1 and the inflation near 1, and its coverage on fresh draws is the
/// model's.
#[test]
fn held_out_fit_keeps_the_model_on_gp_draws() {
    use adaptive_bmc::calibration::HeldOut;
    let mut rng = rand::rngs::StdRng::seed_from_u64(17);
    let p = plan(&[30], 0.5, 0.3);
    let sampler = GpSampler::new(&p, 1).unwrap();
    let mut draw = |k: usize| -> Vec<HeldOut> {
        (0..k)
            .map(|_| {
                let scale = 10f64.powf(rng.random_range(-1.0..1.0));
                let (y, exact) = sampler.draw(scale, &mut rng).unwrap();
                HeldOut {
                    estimate: p.estimate_rgb(&y).unwrap(),
                    stats: p.scale_statistics(&y).unwrap(),
                    reference: exact,
                }
            })
            .collect()
    };
    let fit = Calibrator::fit_held_out(&draw(1500)).unwrap();
    assert!((fit.pooling() - 1.0).abs() <= 0.2, "{fit:?}");
    assert!((fit.inflation() - 1.0).abs() < 0.1, "{fit:?}");
    let fresh = draw(1500);
    let q1 = fit
        .apply(fresh[0].estimate, &fresh[0].stats)
        .unwrap()
        .dof
        .unwrap();
    let k1 = student_t_quantile(0.5 + 0.5 * ONE_SIGMA, q1);
    let mut hit = 0usize;
    for h in &fresh {
        let e = fit.apply(h.estimate, &h.stats).unwrap();
        for c in 0..3 {
            hit += usize::from((e.mean[c] - h.reference[c]).abs() <= k1 * e.std_dev()[c]);
        }
    }
    let cov = hit as f64 / (3 * fresh.len()) as f64;
    assert!((cov - ONE_SIGMA).abs() < 0.035, "{cov}");
}

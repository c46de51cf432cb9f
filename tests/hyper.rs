//! Hyperparameter fitting (`hyper`) and the environment-aware prior (`envprior`).

use adaptive_bmc::envprior::{
    fit_sg_mixture, ControlVariateQmc, EnvFitOptions, MixtureControlVariate,
};
use adaptive_bmc::hyper::{
    self, fibonacci_sphere, gls_weights, leave_one_out, log_likelihood, profile_log_likelihood,
    FitOptions, MeanModel, Rule, TrainingSet,
};
use adaptive_bmc::prelude::*;
use adaptive_bmc::prior::RgbLobe;
use glam::DVec3;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

fn chol(a: &[f64], n: usize) -> Vec<f64> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for p in 0..j {
                s -= l[i * n + p] * l[j * n + p];
            }
            l[i * n + j] = if i == j { s.sqrt() } else { s / l[j * n + j] };
        }
    }
    l
}

fn kmat(x: &[DVec3], ell: f64, eta: f64) -> Vec<f64> {
    let n = x.len();
    let mut k = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            k[i * n + j] = (-(x[i] - x[j]).length_squared() / (2.0 * ell * ell)).exp()
                + if i == j { eta } else { 0.0 };
        }
    }
    k
}

fn solve(a: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
    let l = chol(a, n);
    let mut y = b.to_vec();
    for i in 0..n {
        for p in 0..i {
            y[i] -= l[i * n + p] * y[p];
        }
        y[i] /= l[i * n + i];
    }
    for i in (0..n).rev() {
        for p in i + 1..n {
            y[i] -= l[p * n + i] * y[p];
        }
        y[i] /= l[i * n + i];
    }
    y
}

/// GP draws (grey, same in every channel) on the points for `h` hemispheres: σf² = 4, offset 1.
fn gp_training(points: &PointSet, h: usize, ell: f64, seed: u64) -> TrainingSet {
    let x = points.directions();
    let n = x.len();
    let l = chol(&kmat(x, ell, 1e-8), n);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut values = Vec::with_capacity(h * n);
    for _ in 0..h {
        let e: Vec<f64> = (0..n).map(|_| StandardNormal.sample(&mut rng)).collect();
        for i in 0..n {
            let v: f64 = (0..=i).map(|j| l[i * n + j] * e[j]).sum();
            values.push(DVec3::splat(1.0 + 2.0 * v));
        }
    }
    let normals = fibonacci_sphere(h, 0.3);
    TrainingSet::from_values(points, &normals, values).unwrap()
}

#[test]
fn ml_recovers_the_length_scale_of_gp_draws() {
    let points = Sobol::new(HemisphereMap::Cosine).generate(40).unwrap();
    for &ell in &[0.3, 0.6] {
        for seed in 1..=3u64 {
            let t = gp_training(&points, 48, ell, seed * 17 + 3);
            for mean in [MeanModel::Constant(DVec3::ONE), MeanModel::Gls] {
                let opts = FitOptions {
                    rule: Rule::MaximumLikelihood,
                    mean: mean.clone(),
                    length_scale_bounds: Some((0.05, 3.0)),
                    noise_ratios: vec![1e-8, 1e-6, 1e-4],
                    ..FitOptions::default()
                };
                let fit = hyper::fit(&t, &opts).unwrap();
                let rel = (fit.length_scale / ell).ln().abs();
                assert!(
                    rel < 0.12,
                    "ℓ = {ell}, seed {seed}, {mean:?}: fitted {}",
                    fit.length_scale
                );
                // σf² = 4 (pooled over 48 hemispheres: within 25%).
                assert!(
                    (fit.signal_variance / 4.0 - 1.0).abs() < 0.25,
                    "σf² {}",
                    fit.signal_variance
                );
                // The same for LOO (looser: LOO is noisier).
                let loo = hyper::fit(
                    &t,
                    &FitOptions {
                        rule: Rule::LeaveOneOut,
                        ..opts
                    },
                )
                .unwrap();
                assert!(
                    (loo.length_scale / ell).ln().abs() < 0.25,
                    "LOO ℓ {}",
                    loo.length_scale
                );
            }
        }
    }
}

#[test]
fn closed_form_signal_variance_is_the_numerical_optimum() {
    let points = Sobol::new(HemisphereMap::Uniform).generate(24).unwrap();
    let x = points.directions();
    let y: Vec<f64> = x
        .iter()
        .map(|d| (3.0 * d.x).sin() + d.z * d.y * 2.0)
        .collect();
    let (ell, eta) = (0.45, 1e-5);
    let (ll, s) = profile_log_likelihood(x, &y, ell, eta, false).unwrap();
    // Golden-section maximisation of the full likelihood over log σf².
    let f = |ls: f64| log_likelihood(x, &y, ell, ls.exp(), eta).unwrap();
    let (mut a, mut b) = ((s * 1e-3).ln(), (s * 1e3).ln());
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..200 {
        let (x1, x2) = (b - g * (b - a), a + g * (b - a));
        if f(x1) >= f(x2) {
            b = x2;
        } else {
            a = x1;
        }
    }
    let s_num = (0.5 * (a + b)).exp();
    assert!(
        (s_num / s - 1.0).abs() < 1e-6,
        "closed {s} vs numerical {s_num}"
    );
    assert!(
        (f(s.ln()) - ll).abs() < 1e-9 * ll.abs().max(1.0),
        "{} vs {ll}",
        f(s.ln())
    );
}

#[test]
fn loo_closed_form_matches_brute_force_refits() {
    let points = Fibonacci.generate(9).unwrap();
    let x = points.directions();
    let y: Vec<f64> = x
        .iter()
        .map(|d| 0.7 + (2.0 * d.x).cos() * d.z + 0.3 * d.y)
        .collect();
    let (ell, eta) = (0.6, 1e-4);
    for gls in [false, true] {
        let (ll, s, mu, var) = leave_one_out(x, &y, ell, eta, gls).unwrap();
        let n = x.len();
        let mut ll_bf = 0.0;
        for i in 0..n {
            let xs: Vec<DVec3> = (0..n).filter(|&j| j != i).map(|j| x[j]).collect();
            let ys: Vec<f64> = (0..n).filter(|&j| j != i).map(|j| y[j]).collect();
            let q = kmat(&xs, ell, eta);
            let k: Vec<f64> = xs
                .iter()
                .map(|d| (-(x[i] - *d).length_squared() / (2.0 * ell * ell)).exp())
                .collect();
            let qk = solve(&q, n - 1, &k);
            let kqk: f64 = k.iter().zip(&qk).map(|(a, b)| a * b).sum();
            let (m, v) = if gls {
                let q1 = solve(&q, n - 1, &vec![1.0; n - 1]);
                let a: f64 = q1.iter().sum();
                let mhat = q1.iter().zip(&ys).map(|(a, b)| a * b).sum::<f64>() / a;
                let r: Vec<f64> = ys.iter().map(|v| v - mhat).collect();
                let kq1: f64 = qk.iter().sum();
                let m = mhat + qk.iter().zip(&r).map(|(a, b)| a * b).sum::<f64>();
                (m, s * (1.0 + eta - kqk + (1.0 - kq1).powi(2) / a))
            } else {
                (
                    qk.iter().zip(&ys).map(|(a, b)| a * b).sum(),
                    s * (1.0 + eta - kqk),
                )
            };
            assert!(
                (m - mu[i]).abs() < 1e-7 * (1.0 + m.abs()),
                "gls {gls} i {i}: {m} vs {}",
                mu[i]
            );
            assert!(
                (v / var[i] - 1.0).abs() < 1e-6,
                "gls {gls} i {i}: var {v} vs {}",
                var[i]
            );
            ll_bf += -0.5 * (2.0 * std::f64::consts::PI * v).ln() - (y[i] - m).powi(2) / (2.0 * v);
        }
        assert!(
            (ll - ll_bf).abs() < 1e-7 * ll.abs().max(1.0),
            "gls {gls}: {ll} vs {ll_bf}"
        );
    }
}

fn known_env() -> SgMixture {
    let lobe = |a: DVec3, lam: f64, c: DVec3| RgbLobe {
        shape: SphericalGaussian::from_normalized(a.normalize(), lam, 1.0),
        color: c,
    };
    SgMixture::new(vec![
        lobe(DVec3::Z, 0.0, DVec3::new(0.10, 0.12, 0.15)),
        lobe(
            DVec3::new(0.3, 0.5, 0.6),
            400.0,
            DVec3::new(60.0, 50.0, 40.0),
        ),
        lobe(DVec3::new(-0.7, 0.1, -0.2), 40.0, DVec3::new(1.5, 1.0, 0.5)),
        lobe(DVec3::new(0.1, -0.8, 0.3), 4.0, DVec3::new(0.4, 0.5, 0.6)),
    ])
    .unwrap()
}

#[test]
fn sg_mixture_fit_recovers_a_known_mixture() {
    let env = known_env();
    let opts = EnvFitOptions {
        width: 256,
        height: 128,
        ..EnvFitOptions::default()
    };
    let fit = fit_sg_mixture(|d| env.value(d), &opts).unwrap();
    eprintln!(
        "relative L2 {} integral error {} narrow {}",
        fit.relative_l2, fit.integral_error, fit.narrow_lobes
    );
    assert!(fit.relative_l2 < 0.05, "relative L2 {}", fit.relative_l2);
    assert!(
        fit.integral_error.abs() < 0.01,
        "integral error {}",
        fit.integral_error
    );
    // The sharpest bright lobe sits on the sun.
    let sun = DVec3::new(0.3, 0.5, 0.6).normalize();
    let brightest = fit
        .mixture
        .lobes()
        .iter()
        .max_by(|a, b| a.color.x.total_cmp(&b.color.x))
        .unwrap();
    assert!(
        (brightest.shape.axis() - sun).length() < 0.05,
        "{:?}",
        brightest.shape.axis()
    );
    // Diffuse integrals at several normals within 6 % (the broad lobes only approximate the λ = 4 lobe).
    let measure = SgMeasure::diffuse(1.0).unwrap();
    for n in fibonacci_sphere(12, 0.1) {
        let fr = Frame::from_normal(n).unwrap();
        let exact = env.transformed(|d| fr.to_local(d)).integral(&measure);
        let got = fit
            .mixture
            .transformed(|d| fr.to_local(d))
            .integral(&measure);
        let rel = ((got - exact) / exact).abs().max_element();
        assert!(rel < 0.06, "normal {n:?}: {got:?} vs {exact:?}");
    }
    // Deterministic.
    let again = fit_sg_mixture(|d| env.value(d), &opts).unwrap();
    assert_eq!(again.mixture, fit.mixture);
}

#[test]
fn control_variate_is_exact_for_the_mixture_itself_and_gls_weights_integrate_constants() {
    let env = SgMixture::random(5, 6, (2.0, 30.0));
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let pts = Sobol::new(HemisphereMap::Cosine).generate(32).unwrap();
    let qmc = QmcQuadrature::new(&measure, vec![pts.clone()]).unwrap();
    let cv: ControlVariateQmc = MixtureControlVariate::new(qmc, env.clone(), measure.clone());
    let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::ZERO);
    let plan = BmcQuadrature::builder(prior, measure.clone())
        .level(pts)
        .build()
        .unwrap();
    let bmc = MixtureControlVariate::new(plan.clone(), env.clone(), measure.clone());
    for n in fibonacci_sphere(8, 0.7) {
        let fr = Frame::from_normal(n).unwrap();
        let exact = env.transformed(|d| fr.to_local(d)).integral(&measure);
        for e in [
            cv.integrate_level(&fr, 1, |d| env.value(d)).unwrap().mean,
            bmc.integrate_level(&fr, 1, |d| env.value(d)).unwrap().mean,
        ] {
            assert!((e - exact).abs().max_element() < 1e-12 * (1.0 + exact.max_element()));
        }
        // A constant mixture over a zero-mean plan is BMC with that constant prior mean.
        let c = adaptive_bmc::envprior::constant_mixture(DVec3::splat(0.2)).unwrap();
        let shifted = MixtureControlVariate::new(plan.clone(), c, measure.clone());
        let e = shifted
            .integrate_level(&fr, 1, |d| env.value(d))
            .unwrap()
            .mean;
        let direct = BmcQuadrature::builder(
            GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(0.2)),
            measure.clone(),
        )
        .level(Sobol::new(HemisphereMap::Cosine).generate(32).unwrap())
        .build()
        .unwrap()
        .integrate(&fr, |d| env.value(d))
        .unwrap()
        .mean;
        assert!(
            (e - direct).abs().max_element() < 1e-10,
            "{e:?} vs {direct:?}"
        );
    }
    let w = gls_weights(&plan, 1).unwrap();
    assert!((w.iter().sum::<f64>() - measure.mass()).abs() < 1e-10);
    // The constant's GLS weights sum to 1, reproduce a constant exactly, and correct any
    // measure's weights on the same directions (a glossy lobe here) to integrate constants.
    let g = adaptive_bmc::hyper::gls_constant_weights(&plan, 1).unwrap();
    assert!((g.iter().sum::<f64>() - 1.0).abs() < 1e-10);
    let lobe = SgMeasure::glossy(
        adaptive_bmc::sg::SphericalGaussian::new(DVec3::new(0.6, 0.0, 0.8), 20.0, 1.0).unwrap(),
    );
    let glossy = BmcQuadrature::builder(
        GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::ZERO),
        lobe.clone(),
    )
    .level(Sobol::new(HemisphereMap::Cosine).generate(32).unwrap())
    .build()
    .unwrap();
    let corrected = adaptive_bmc::hyper::gls_correct(glossy.weights(1).unwrap(), &g, lobe.mass());
    assert!((corrected.iter().sum::<f64>() - lobe.mass()).abs() < 1e-10 * lobe.mass());
    let direct = gls_weights(&glossy, 1).unwrap();
    for (a, b) in corrected.iter().zip(&direct) {
        assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
    }
}

#[test]
fn typed_errors_on_bad_input() {
    use adaptive_bmc::envprior::{constant_mixture, fit_on_grid, EnvFitOptions, SphereGrid};
    assert!(matches!(
        constant_mixture(DVec3::new(f64::NAN, 0.0, 0.0)),
        Err(Error::InvalidParameter { .. })
    ));
    let grid = SphereGrid::sample(|_| DVec3::ONE, 16, 8, 1).unwrap();
    let zero_lobes = EnvFitOptions {
        lobes: 0,
        ..EnvFitOptions::default()
    };
    assert!(matches!(
        fit_on_grid(&grid, &zero_lobes),
        Err(Error::InvalidParameter { name: "lobes", .. })
    ));
    let mut short = grid.clone();
    short.values.pop();
    assert!(matches!(
        fit_on_grid(&short, &EnvFitOptions::default()),
        Err(Error::LengthMismatch { .. })
    ));
    let pts = Sobol::new(HemisphereMap::Cosine).generate(8).unwrap();
    assert!(matches!(
        TrainingSet::from_fn(&pts, &[], |_| DVec3::ONE),
        Err(Error::Empty { .. })
    ));
    assert!(matches!(
        TrainingSet::from_fn(&pts, &[DVec3::Z], |d| if d.z > 0.5 {
            DVec3::NAN
        } else {
            DVec3::ONE
        }),
        Err(Error::NonFiniteSample { .. })
    ));
    assert!(matches!(
        TrainingSet::from_values(&pts, &[DVec3::Z, DVec3::X], vec![DVec3::ONE; 8]),
        Err(Error::LengthMismatch {
            expected: 16,
            found: 8,
            ..
        })
    ));
    assert!(matches!(
        TrainingSet::from_fn(&pts, &[DVec3::new(0.0, 0.0, 2.0)], |_| DVec3::ONE),
        Err(Error::NonUnitDirection { index: 0, .. })
    ));
    let t = TrainingSet::from_fn(&pts, &fibonacci_sphere(4, 0.0), |d| d + DVec3::ONE).unwrap();
    let held = FitOptions {
        rule: Rule::HeldOutIntegral,
        ..FitOptions::default()
    };
    assert!(matches!(hyper::fit(&t, &held), Err(Error::Missing { .. })));
    // The default rule (relative held-out) needs references too.
    assert_eq!(Rule::default(), Rule::HeldOutRelative);
    assert!(matches!(
        hyper::fit(&t, &FitOptions::default()),
        Err(Error::Missing { .. })
    ));
    let bad = FitOptions {
        noise_ratios: vec![-1.0],
        rule: Rule::MaximumLikelihood,
        ..FitOptions::default()
    };
    assert!(matches!(
        hyper::fit(&t, &bad),
        Err(Error::InvalidParameter { .. })
    ));
    // Constant data carry no information about ℓ.
    let flat = TrainingSet::from_fn(&pts, &fibonacci_sphere(4, 0.0), |_| DVec3::ONE).unwrap();
    let ml = FitOptions {
        rule: Rule::MaximumLikelihood,
        ..FitOptions::default()
    };
    assert!(matches!(hyper::fit(&flat, &ml), Err(Error::Empty { .. })));
    assert!(matches!(
        fit_sg_mixture(|_| DVec3::splat(f64::NAN), &EnvFitOptions::default()),
        Err(Error::NonFiniteSample { .. })
    ));
    assert!(matches!(
        fit_sg_mixture(
            |_| DVec3::ONE,
            &EnvFitOptions {
                lobes: 4,
                narrow_lobes: 4,
                ..EnvFitOptions::default()
            }
        ),
        Err(Error::InvalidParameter { .. })
    ));
}

#[test]
fn held_out_rule_prefers_a_sensible_length_scale_on_a_smooth_environment() {
    let env = SgMixture::random(11, 8, (1.0, 8.0));
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let pts = Sobol::new(HemisphereMap::Cosine).generate(20).unwrap();
    let normals = fibonacci_sphere(32, 0.2);
    let t = TrainingSet::from_fn(&pts, &normals, |d| env.value(d))
        .unwrap()
        .with_references(&measure, 1024, Some(&env), |d| env.value(d))
        .unwrap();
    // With the exact mixture as control variate the references are exact.
    for (h, r) in t.references().unwrap().iter().enumerate() {
        let exact = env
            .transformed(|d| t.frame(h).to_local(d))
            .integral(&measure);
        assert!((*r - exact).abs().max_element() < 1e-12);
    }
    let fit = hyper::fit(
        &t,
        &FitOptions {
            rule: Rule::HeldOutIntegral,
            mean: MeanModel::Gls,
            ..FitOptions::default()
        },
    )
    .unwrap();
    // Its score is −RMSE and beats plain QMC on the same points.
    let qmc = QmcQuadrature::new(&measure, vec![pts.clone()]).unwrap();
    let mut se = 0.0;
    for (h, r) in t.references().unwrap().iter().enumerate() {
        let e = qmc.estimate_rgb(t.values(h)).unwrap().mean - *r;
        se += e.length_squared() / 3.0;
    }
    let qmc_rmse = (se / t.len() as f64).sqrt();
    assert!(
        -fit.score < qmc_rmse,
        "BMC {} vs QMC {qmc_rmse}",
        -fit.score
    );
    assert!(fit.length_scale > fit.length_scale_bounds.0 && fit.length_scale < 3.0);
}

/// The relative held-out rule's score is −relMSE (luminance, ε = 1e-2·mean(Y(ref))²) of the
/// BMC estimates at the fitted (ℓ, η), computed here independently with a plan.
#[test]
fn relative_held_out_score_is_the_relmse_of_the_fitted_plan() {
    let env = SgMixture::random(5, 8, (1.0, 30.0));
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let pts = Sobol::new(HemisphereMap::Cosine).generate(20).unwrap();
    let normals = fibonacci_sphere(32, 0.2);
    let t = TrainingSet::from_fn(&pts, &normals, |d| env.value(d))
        .unwrap()
        .with_references(&measure, 1024, Some(&env), |d| env.value(d))
        .unwrap();
    let avg = DVec3::splat(0.5);
    let fit = hyper::fit(
        &t,
        &FitOptions {
            mean: MeanModel::Constant(avg),
            ..FitOptions::default()
        },
    )
    .unwrap();
    assert_eq!(fit.rule, Rule::HeldOutRelative);
    let plan = BmcQuadrature::builder(fit.prior(ConstantMean(avg)).unwrap(), measure.clone())
        .level(pts.clone())
        .with_variance(false)
        .build()
        .unwrap();
    let y = |c: DVec3| hyper::luminance(c);
    let refs = t.references().unwrap();
    let mean = refs.iter().map(|r| y(*r)).sum::<f64>() / refs.len() as f64;
    let eps = 1e-2 * mean * mean;
    let rel: f64 = refs
        .iter()
        .enumerate()
        .map(|(h, r)| {
            let e = y(plan.estimate_rgb(t.values(h)).unwrap().mean) - y(*r);
            e * e / (y(*r) * y(*r) + eps)
        })
        .sum::<f64>()
        / refs.len() as f64;
    assert!(
        (rel + fit.score).abs() <= 1e-6 * rel.max(1e-12),
        "relMSE {rel} vs score {}",
        fit.score
    );
}

/// References of a sharp glossy measure are importance-sampled from the lobe: for an SG-mixture
/// radiance (closed-form integral) and no control variate, the references of lobes up to
/// λ = 1000 are within 1 % of the exact integral on every training normal.
#[test]
fn glossy_references_are_importance_sampled() {
    let env = SgMixture::random(7, 8, (2.0, 40.0));
    let pts = Sobol::new(HemisphereMap::Cosine).generate(16).unwrap();
    let normals = fibonacci_sphere(12, 0.3);
    for lambda in [20.0, 150.0, 1000.0] {
        let axis = DVec3::new(0.6, 0.0, 0.8);
        let measure = SgMeasure::glossy(
            adaptive_bmc::sg::SphericalGaussian::new(axis, lambda, lambda / std::f64::consts::TAU)
                .unwrap(),
        );
        let t = TrainingSet::from_fn(&pts, &normals, |d| env.value(d))
            .unwrap()
            .with_references(&measure, 4096, None, |d| env.value(d))
            .unwrap();
        let refs = t.references().unwrap();
        for (h, n) in normals.iter().enumerate() {
            let fr = Frame::from_normal(*n).unwrap();
            let exact = env.transformed(|d| fr.to_local(d)).integral(&measure);
            let e = ((refs[h] - exact).abs() / exact.abs().max(DVec3::splat(1e-12))).max_element();
            assert!(e < 1e-2, "lambda {lambda}, normal {h}: {e:.2e}");
        }
    }
}

/// 12 + 12 cosine-Sobol levels, and the training set of their union on 40 Fibonacci normals
/// under a random SG-mixture environment (`seed`), with diffuse references.
fn two_level_training(seed: u64) -> (Vec<PointSet>, TrainingSet, SgMeasure) {
    let env = SgMixture::random(seed, 8, (1.0, 30.0));
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let levels = Sobol::new(HemisphereMap::Cosine).levels(&[12, 12]).unwrap();
    let union = levels[0].concat(&levels[1]).unwrap();
    let normals = fibonacci_sphere(40, 0.2);
    let t = TrainingSet::from_fn(&union, &normals, |d| env.value(d))
        .unwrap()
        .with_references(&measure, 1024, Some(&env), |d| env.value(d))
        .unwrap();
    (levels, t, measure)
}

/// `−ln(relMSE · median²)` of (estimate, reference) luminance pairs, ε = 1e-2 · mean(r)²
/// (an even number of pairs).
fn balanced_score(pairs: &[(f64, f64)]) -> f64 {
    let mean = pairs.iter().map(|p| p.1).sum::<f64>() / pairs.len() as f64;
    let eps = 1e-2 * mean * mean;
    let mut e: Vec<f64> = pairs
        .iter()
        .map(|(x, r)| (x - r) * (x - r) / (r * r + eps))
        .collect();
    let relmse = e.iter().sum::<f64>() / e.len() as f64;
    e.sort_by(f64::total_cmp);
    let median2 = 0.5 * (e[e.len() / 2 - 1] + e[e.len() / 2]);
    -(relmse.ln() + median2.ln())
}

/// Asserts that `fit.score` is the balanced score of the GLS estimates, with a plan built from
/// the fitted prior on `levels`, of the training hemispheres `h` at the levels
/// `level` ∈ {1, 2} where `scored(h, level)`.
fn assert_score_of_pairs(
    fit: &hyper::FittedHyper,
    levels: &[PointSet],
    t: &TrainingSet,
    measure: &SgMeasure,
    scored: impl Fn(usize, usize) -> bool,
) {
    let plan = BmcQuadrature::builder(fit.prior(ConstantMean::ZERO).unwrap(), measure.clone())
        .levels(levels.iter().cloned())
        .with_variance(false)
        .build()
        .unwrap();
    let refs = t.references().unwrap();
    let (mut pairs, mut rgb) = (Vec::new(), Vec::new());
    for (level, m) in [(1, 12), (2, 24)] {
        let w = hyper::gls_weights(&plan, level).unwrap();
        for (h, r) in refs.iter().enumerate().filter(|(h, _)| scored(*h, level)) {
            let est: DVec3 = w
                .iter()
                .zip(&t.values(h)[..m])
                .map(|(wi, v)| *v * *wi)
                .sum();
            pairs.push((hyper::luminance(est), hyper::luminance(*r)));
            rgb.push((est, *r));
        }
    }
    let expected = balanced_score(&pairs);
    // The public score of any estimator's pairs is the number the fit maximised.
    let public = hyper::balanced_score(&rgb).unwrap();
    for score in [fit.score, public] {
        assert!(
            (expected - score).abs() <= 1e-6 * expected.abs().max(1.0),
            "expected {expected} vs score {score}"
        );
    }
    assert!(matches!(
        hyper::balanced_score(&[]),
        Err(Error::Empty { .. })
    ));
}

/// The balanced held-out rule with two levels: its score is −ln(relMSE · median²) of the
/// estimates at *both* levels of a two-level plan (level 1 on the first points, level 2 on all),
/// pooled, computed here independently with the plan's own weights and the GLS estimate.
#[test]
fn balanced_held_out_score_pools_every_level_of_the_plan() {
    let (levels, t, measure) = two_level_training(9);
    let fit = hyper::fit(
        &t,
        &FitOptions {
            rule: Rule::HeldOutBalanced,
            mean: MeanModel::Gls,
            levels: vec![12, 24],
            ..FitOptions::default()
        },
    )
    .unwrap();
    assert_score_of_pairs(&fit, &levels, &t, &measure, |_, _| true);
    // Level sizes must increase and fit the training set.
    for bad in [vec![12, 12], vec![0, 24], vec![12, 25]] {
        assert!(matches!(
            hyper::fit(
                &t,
                &FitOptions {
                    rule: Rule::HeldOutBalanced,
                    levels: bad,
                    ..FitOptions::default()
                },
            ),
            Err(Error::InvalidParameter { name: "levels", .. })
        ));
    }
}

/// `FitOptions::hemisphere_levels`: each training hemisphere is scored at its own level only
/// (here level 1 for even hemispheres, both levels for odd ones), checked against the score
/// computed independently with the plan's own GLS weights; the entries are validated.
#[test]
fn hemisphere_levels_score_each_hemisphere_at_its_own_level() {
    let (levels, t, measure) = two_level_training(11);
    let per_hemisphere: Vec<usize> = (0..t.len()).map(|h| h % 2).collect();
    let options = FitOptions {
        rule: Rule::HeldOutBalanced,
        mean: MeanModel::Gls,
        levels: vec![12, 24],
        hemisphere_levels: per_hemisphere.clone(),
        ..FitOptions::default()
    };
    let fit = hyper::fit(&t, &options).unwrap();
    let pooled = hyper::fit(
        &t,
        &FitOptions {
            hemisphere_levels: Vec::new(),
            ..options.clone()
        },
    )
    .unwrap();
    assert_score_of_pairs(&fit, &levels, &t, &measure, |h, level| {
        per_hemisphere[h] == level - 1
    });
    // Scoring half the pairs is a different objective from pooling all of them.
    assert!(
        (fit.score - pooled.score).abs() > 1e-3,
        "{} vs {}",
        fit.score,
        pooled.score
    );
    // One entry per hemisphere, each an index into `levels`.
    assert!(matches!(
        hyper::fit(
            &t,
            &FitOptions {
                hemisphere_levels: vec![0; t.len() - 1],
                ..options.clone()
            },
        ),
        Err(Error::LengthMismatch { .. })
    ));
    assert!(matches!(
        hyper::fit(
            &t,
            &FitOptions {
                hemisphere_levels: vec![2; t.len()],
                ..options
            },
        ),
        Err(Error::InvalidParameter {
            name: "hemisphere_levels",
            ..
        })
    ));
}

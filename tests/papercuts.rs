//! Issue 13 §3: the API papercuts — unit tolerance of user directions, QMC and unknown densities,
//! normalised glossy lobes, and the shared double integral `V0`.

use std::f64::consts::{PI, TAU};
use std::sync::Arc;

use adaptive_bmc::measure::cached_kernel_variances;
use adaptive_bmc::prelude::*;
use glam::DVec3;

fn dirs() -> Vec<DVec3> {
    vec![
        DVec3::Z,
        DVec3::new(0.6, 0.0, 0.8),
        DVec3::new(0.0, 0.6, 0.8),
        DVec3::new(-0.48, 0.36, 0.8),
    ]
}

#[test]
fn from_directions_unit_tolerance_is_a_hard_limit() {
    let tol = PointSet::UNIT_TOLERANCE;
    for (scale, ok) in [
        (1.0 + 0.9 * tol, true),
        (1.0 - 0.9 * tol, true),
        (1.0 + 1.1 * tol, false),
        (1.0 - 1.1 * tol, false),
        (1.5, false),
    ] {
        let mut d = dirs();
        d[2] *= scale;
        let r = PointSet::from_directions(d, SampleDensity::Uniform);
        if ok {
            // Accepted and renormalised.
            let set = r.unwrap();
            assert!((set.directions()[2].length() - 1.0).abs() <= 2e-16);
        } else {
            match r {
                Err(Error::NonUnitDirection {
                    index: 2,
                    length,
                    tolerance,
                }) => {
                    assert!((length - scale).abs() < 1e-15);
                    assert_eq!(tolerance, tol);
                }
                other => panic!("scale {scale}: {other:?}"),
            }
        }
    }
}

#[test]
fn qmc_refuses_unknown_density() {
    let m = SgMeasure::diffuse(1.0).unwrap();
    let unknown = PointSet::from_directions(dirs(), SampleDensity::Unknown).unwrap();
    assert_eq!(
        QmcQuadrature::new(&m, vec![unknown.clone()]),
        Err(Error::UnknownDensity { level: 1 })
    );
    // The first offending level is reported.
    let first = Sobol::new(HemisphereMap::Cosine).generate(8).unwrap();
    let second = PointSet::from_directions(
        vec![DVec3::new(0.0, -0.6, 0.8), DVec3::new(0.28, -0.96, 0.0)],
        SampleDensity::Unknown,
    )
    .unwrap();
    assert_eq!(
        QmcQuadrature::new(&m, vec![first.clone(), second]),
        Err(Error::UnknownDensity { level: 2 })
    );
    let msg = Error::UnknownDensity { level: 2 }.to_string();
    assert!(msg.contains("level 2") && msg.contains("density"), "{msg}");
    // Known densities still work, and BMC accepts the unknown set.
    assert!(QmcQuadrature::new(&m, vec![first]).is_ok());
    let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(0.0));
    assert!(BmcQuadrature::builder(prior, m)
        .level(unknown)
        .build()
        .is_ok());
}

/// `∫_H p` by an independent midpoint rule in (θ, φ) on the normal frame.
fn brute_force_mass(p: &SgMeasure, n: usize) -> f64 {
    let (dt, dp) = (0.5 * PI / n as f64, TAU / (2 * n) as f64);
    let mut sum = 0.0;
    for i in 0..n {
        let t = (i as f64 + 0.5) * dt;
        let (st, ct) = t.sin_cos();
        for j in 0..2 * n {
            let f = (j as f64 + 0.5) * dp;
            sum += p.density(DVec3::new(st * f.cos(), st * f.sin(), ct)) * st;
        }
    }
    sum * dt * dp
}

#[test]
fn glossy_normalized_has_unit_mass() {
    // At the pole the mass has a closed form: Hcos(λ, 1) = 2π (λ − 1 + e^{−λ})/λ².
    for lambda in [0.1f64, 1.0, 10.0, 300.0] {
        let p = SgMeasure::glossy_normalized(DVec3::Z, lambda).unwrap();
        let mu = p.terms()[0].lobe.amplitude();
        let closed = TAU * (lambda - 1.0 + (-lambda).exp()) / (lambda * lambda);
        assert!(
            (mu * closed - 1.0).abs() < 1e-13,
            "λ={lambda}: {}",
            mu * closed
        );
        assert!((p.mass() - 1.0).abs() < 1e-13);
    }
    // Tilted and grazing lobes, against the independent midpoint rule.
    for (axis, lambda) in [
        (DVec3::new(0.6, 0.0, 0.8), 20.0),
        (DVec3::new(0.0, 0.995, 0.0998749).normalize(), 5.0),
        (DVec3::new(0.8, 0.0, -0.6), 3.0),
    ] {
        let p = SgMeasure::glossy_normalized(axis, lambda).unwrap();
        let m = brute_force_mass(&p, 800);
        assert!((m - 1.0).abs() < 1e-5, "axis {axis}, λ={lambda}: {m}");
        assert!((p.clone().with_route(Route::Fast).mass() - 1.0).abs() < 1e-12);
    }
    // Any measure can be normalised; the typed errors.
    let mix = SgMeasure::diffuse(0.4).unwrap().plus(&SgMeasure::glossy(
        SphericalGaussian::new(DVec3::Z, 30.0, 2.0).unwrap(),
    ));
    assert!((mix.normalized().unwrap().mass() - 1.0).abs() < 1e-14);
    assert!(matches!(
        SgMeasure::glossy_normalized(-DVec3::Z, 1e5),
        Err(Error::InvalidParameter {
            name: "sharpness",
            ..
        })
    ));
    assert!(matches!(
        SgMeasure::diffuse(0.0).unwrap().normalized(),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(SgMeasure::glossy_normalized(DVec3::new(0.0, 0.0, 2.0), 1.0).is_err());
    assert!(SgMeasure::glossy_normalized(DVec3::Z, f64::NAN).is_err());
}

#[test]
fn double_integral_is_shared_between_plans() {
    // A kernel no other test in this binary uses, so the counts below are this test's own.
    let kernel = SeKernel::new(0.3713, 1.0).unwrap();
    let prior = GpPrior::new(kernel, ConstantMean::grey(0.2));
    let material: Arc<dyn ViewMeasure> = Arc::new(PhongLobe::new(37.0, 0.9).unwrap());
    let env = SgMixture::random(4, 6, (1.0, 20.0));
    let render = |levels: Vec<PointSet>| {
        let base = Arc::new(
            BmcQuadrature::builder(prior.clone(), SgMeasure::diffuse(1.0).unwrap())
                .levels(levels)
                .with_variance(false)
                .build()
                .unwrap(),
        );
        let plan = GlossyPlan::builder(base, material.clone())
            .with_variance(true)
            .build()
            .unwrap();
        let mut scratch = GlossyScratch::new();
        let wo = DVec3::new(0.3, 0.0, 0.954).normalize();
        plan.render(
            DVec3::Z,
            wo,
            |w| env.value(w),
            &adaptive_bmc::refine::Never,
            &mut scratch,
        )
        .unwrap()
        .estimate
        .variance
        .x
    };
    let before = cached_kernel_variances();
    let v1 = render(Sobol::new(HemisphereMap::Cosine).levels(&[12, 12]).unwrap());
    let added = cached_kernel_variances() - before;
    assert!(added >= 2, "the table nodes' V0 are cached ({added})");
    // Another plan with other points but the same kernel and material: the same table nodes,
    // so no new double integral.
    let v2 = render(Fibonacci.levels(&[20]).unwrap());
    assert_eq!(cached_kernel_variances() - before, added);
    assert!(v1 > 0.0 && v2 > 0.0);
    // A different measure (one bit of the amplitude) gets its own entry.
    let m = SgMeasure::diffuse(0.7).unwrap();
    let m2 = SgMeasure::diffuse(f64::from_bits(0.7f64.to_bits() + 1)).unwrap();
    let a = kernel.kernel_variance(&m);
    let n = cached_kernel_variances();
    let b = kernel.kernel_variance(&m2);
    assert_eq!(cached_kernel_variances(), n + 1);
    assert!((a - b).abs() <= 1e-14 * a);
    assert_eq!(kernel.kernel_variance(&m), a);
}

#[test]
fn fused_constant_weight_path_matches_two_pass() {
    use glam::Vec3;
    let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.3));
    let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(0.9).unwrap())
        .levels(Sobol::new(HemisphereMap::Cosine).levels(&[12, 20]).unwrap())
        .build()
        .unwrap();
    let env = SgMixture::random(2, 6, (1.0, 20.0));
    let f = Frame::from_normal(DVec3::new(0.3, -0.5, 0.81).normalize()).unwrap();
    let frame = [
        f.tangent().as_vec3(),
        f.bitangent().as_vec3(),
        f.normal().as_vec3(),
    ];
    let radiance = |w: Vec3| env.value(w.as_dvec3()).as_vec3();
    for level in 1..=2 {
        let n = plan.level_end(level);
        let values: Vec<Vec3> = plan.directions()[..n]
            .iter()
            .map(|d| {
                let d = d.as_vec3();
                radiance(frame[0] * d.x + frame[1] * d.y + frame[2] * d.z)
            })
            .collect();
        let a = plan.integrate_rgb_f32(level, frame, radiance).unwrap();
        let b = plan.estimate_rgb_f32(&values).unwrap();
        assert_eq!(a.mean, b.mean);
        assert_eq!(a.variance, b.variance);
    }
    // Sample 4 of every pass is NaN: the unchecked pass sees a NaN sum, the second pass names it.
    let n = plan.level_end(2);
    let mut calls = 0;
    let r = plan.integrate_rgb_f32(2, frame, |_| {
        calls += 1;
        if calls % n == 5 {
            Vec3::new(0.0, f32::NAN, 0.0)
        } else {
            Vec3::ONE
        }
    });
    assert!(
        matches!(r, Err(Error::NonFiniteSample { index: 4, value }) if value.is_nan()),
        "{r:?}"
    );
    assert_eq!(
        calls,
        n + 5,
        "one pass, and a second one up to the bad sample"
    );
    let r = plan.integrate_rgb_f32(1, frame, |_| Vec3::new(1.0, f32::NEG_INFINITY, 1.0));
    assert!(
        matches!(r, Err(Error::NonFiniteSample { index: 0, value }) if value == f64::NEG_INFINITY),
        "{r:?}"
    );
    assert!(matches!(
        plan.integrate_rgb_f32(3, frame, |_| Vec3::ONE),
        Err(Error::LevelOutOfRange {
            level: 3,
            levels: 2
        })
    ));
}

//! Property tests of spherical Gaussians and their hemisphere integrals.

use adaptive_bmc::hemisphere::{
    hemisphere_cosine_integral, hemisphere_integral, sphere_integral, Route,
};
use adaptive_bmc::sg::SphericalGaussian;
use glam::DVec3;
use proptest::prelude::*;

/// A uniformly distributed unit vector.
fn unit_vector() -> impl Strategy<Value = DVec3> {
    (-1.0f64..=1.0, 0.0f64..std::f64::consts::TAU).prop_map(|(z, phi)| {
        let r = (1.0 - z * z).max(0.0).sqrt();
        DVec3::new(r * phi.cos(), r * phi.sin(), z)
    })
}

/// Sharpness in `[0, 1e6]`: exact 0, uniform, and log-uniform down to 1e-8.
fn sharpness() -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => Just(0.0),
        3 => 0.0f64..=1e6,
        6 => (-8.0f64..=6.0).prop_map(|e| 10f64.powf(e)),
    ]
}

/// Cosine of the axis–normal angle, with extra weight on the horizon and the poles.
fn cosine() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -1.0f64..=1.0,
        1 => -1e-3f64..=1e-3,
        1 => prop_oneof![Just(-1.0), Just(0.0), Just(1.0)],
    ]
}

fn sg() -> impl Strategy<Value = SphericalGaussian> {
    (unit_vector(), sharpness(), -10.0f64..10.0)
        .prop_map(|(a, l, m)| SphericalGaussian::new(a, l, m).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn values_are_finite(g in sg(), h in sg(), v in unit_vector(), n in unit_vector()) {
        let p = g.product(&h);
        let mut vals = vec![
            g.eval(v), p.eval(v), p.sharpness(), p.amplitude(), g.sphere_integral(),
            g.inner_product(&h),
        ];
        vals.extend(p.axis().to_array());
        for route in [Route::Exact, Route::Fast] {
            vals.push(g.hemisphere_integral(n, route));
            vals.push(g.hemisphere_cosine_integral(n, route));
            vals.push(p.hemisphere_integral(n, route));
            vals.push(p.hemisphere_cosine_integral(n, route));
        }
        vals.extend(g.hemisphere_integral_axis_gradient(n).to_array());
        vals.extend(g.hemisphere_cosine_integral_axis_gradient(n).to_array());
        prop_assert!(vals.iter().all(|x| x.is_finite()), "{vals:?}");
        prop_assert!((p.axis().length() - 1.0).abs() < 1e-12);
        prop_assert!(p.sharpness() >= 0.0);
    }

    #[test]
    fn product_is_commutative(g in sg(), h in sg(), v in unit_vector()) {
        let (a, b) = (g.product(&h), h.product(&g));
        prop_assert!((a.sharpness() - b.sharpness()).abs() <= 1e-12 * a.sharpness());
        prop_assert!((a.amplitude() - b.amplitude()).abs() <= 1e-12 * a.amplitude().abs());
        if a.sharpness() > 0.0 {
            prop_assert!((a.axis() - b.axis()).length() <= 1e-12);
        }
        prop_assert!((a.eval(v) - b.eval(v)).abs() <= 1e-12 * a.amplitude().abs());
    }

    #[test]
    fn hemisphere_integrals_are_bounded(lambda in sharpness(), c in cosine()) {
        let s = sphere_integral(lambda);
        for route in [Route::Exact, Route::Fast] {
            let h = hemisphere_integral(lambda, c, route);
            let hc = hemisphere_cosine_integral(lambda, c, route);
            prop_assert!(h >= 0.0 && h <= s * (1.0 + 1e-14), "{route:?}: H = {h}, S = {s}");
            prop_assert!(hc >= 0.0, "{route:?}: Hcos = {hc}");
            if route == Route::Exact {
                prop_assert!(hc <= h, "Hcos = {hc} > H = {h}");
            } else {
                // The fast route's errors are ≤ 1e-5 S; Hcos ≤ H holds up to that.
                prop_assert!(hc <= h + 1e-5 * s, "fast: Hcos = {hc} > H = {h}");
            }
        }
    }

    #[test]
    fn complement_identity(lambda in sharpness(), c in cosine()) {
        let s = sphere_integral(lambda);
        let sum = hemisphere_integral(lambda, c, Route::Exact)
            + hemisphere_integral(lambda, -c, Route::Exact);
        prop_assert!((sum - s).abs() <= 1e-10 * s, "H(c) + H(−c) = {sum}, S = {s}");
    }
}

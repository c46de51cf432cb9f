//! Kernel embeddings z_i and the double integral V0 against independent brute-force quadrature.

mod common;

use adaptive_bmc::prelude::*;
use common::{hemi_dir, hemisphere_rule, integrate, rel_err};
use glam::DVec3;

fn elev(deg: f64, azimuth: f64) -> DVec3 {
    let e = deg.to_radians();
    DVec3::new(e.cos() * azimuth.cos(), e.cos() * azimuth.sin(), e.sin())
}

fn measures() -> Vec<(&'static str, SgMeasure)> {
    let glossy = SphericalGaussian::new(elev(50.0, 0.4), 20.0, 2.0).unwrap();
    let below = SphericalGaussian::new(elev(-10.0, 2.0), 5.0, 1.0).unwrap();
    let lobe = SphericalGaussian::new(elev(70.0, -1.0), 8.0, 0.5).unwrap();
    vec![
        ("uniform", SgMeasure::uniform()),
        ("diffuse", SgMeasure::diffuse(0.7).unwrap()),
        ("glossy", SgMeasure::glossy(glossy)),
        ("glossy_below_horizon", SgMeasure::glossy(below)),
        ("lobe_no_cos", SgMeasure::lobe(lobe)),
        (
            "sum",
            SgMeasure::diffuse(0.3)
                .unwrap()
                .plus(&SgMeasure::glossy(glossy)),
        ),
    ]
}

#[test]
fn kernel_embeddings_match_brute_force() {
    let rule = hemisphere_rule(40, 160, 10);
    let mut worst: f64 = 0.0;
    for (name, m) in measures() {
        for &ell in &[0.3, 0.7, 1.5] {
            let k = SeKernel::new(ell, 1.7).unwrap();
            for s in 0..6 {
                let x = hemi_dir(0.05 + 0.18 * s as f64, 0.37 * s as f64 % 1.0);
                let exact = k.kernel_mean(&m, x);
                let brute = integrate(&rule, |w| k.eval(x, w) * m.density(w));
                let e = rel_err(exact, brute);
                worst = worst.max(e);
                assert!(
                    e <= 1e-10,
                    "{name} ell={ell} x={x}: {exact} vs {brute} ({e:e})"
                );
            }
        }
    }
    println!("worst relative error of z_i vs 2D quadrature: {worst:.2e}");
}

#[test]
fn measure_mass_matches_brute_force() {
    let rule = hemisphere_rule(40, 160, 10);
    for (name, m) in measures() {
        let brute = integrate(&rule, |w| m.density(w));
        let e = rel_err(m.mass(), brute);
        assert!(e < 1e-11, "{name}: {} vs {brute}", m.mass());
    }
}

#[test]
fn double_integral_matches_independent_outer_rule() {
    // Nested check: the library's closed-form inner integral z(ω), an independent outer rule.
    let rule = hemisphere_rule(24, 96, 8);
    let mut worst: f64 = 0.0;
    for (name, m) in measures() {
        for &ell in &[0.4, 1.0] {
            let k = SeKernel::new(ell, 1.0).unwrap();
            let v0 = k.kernel_variance(&m);
            let brute = integrate(&rule, |w| {
                let p = m.density(w);
                if p == 0.0 {
                    0.0
                } else {
                    p * k.kernel_mean(&m, w)
                }
            });
            let e = rel_err(v0, brute);
            worst = worst.max(e);
            assert!(e <= 1e-8, "{name} ell={ell}: {v0} vs {brute} ({e:e})");
        }
    }
    println!("worst relative error of V0 vs nested 2D quadrature: {worst:.2e}");
}

#[test]
fn double_integral_matches_fully_discretised_double_sum() {
    // No closed form at all: Σ_ij k(ω_i, ω_j) p_i p_j W_i W_j on a product rule.
    let rule = hemisphere_rule(12, 24, 6);
    for (name, m, ell) in [
        ("uniform", SgMeasure::uniform(), 1.0),
        ("diffuse", SgMeasure::diffuse(1.0).unwrap(), 0.6),
    ] {
        let k = SeKernel::new(ell, 1.0).unwrap();
        let pw: Vec<(DVec3, f64)> = rule.iter().map(|&(w, wt)| (w, wt * m.density(w))).collect();
        let mut sum = 0.0;
        for &(a, wa) in &pw {
            let mut row = 0.0;
            for &(b, wb) in &pw {
                row += wb * k.eval(a, b);
            }
            sum += wa * row;
        }
        let v0 = k.kernel_variance(&m);
        let e = rel_err(v0, sum);
        assert!(e <= 1e-8, "{name}: {v0} vs {sum} ({e:e})");
    }
}

#[test]
fn diffuse_double_integral_matches_published_values() {
    // THEORY §3.3: V0/σf² = 0.11051, 0.26725, 0.62101 for ℓ = 0.3, 0.5, 1 (ρ = 1).
    let m = SgMeasure::diffuse(1.0).unwrap();
    for (ell, want) in [(0.3, 0.11051), (0.5, 0.26725), (1.0, 0.62101)] {
        let v0 = SeKernel::new(ell, 1.0).unwrap().kernel_variance(&m);
        assert!((v0 - want).abs() < 6e-6, "ell={ell}: {v0} vs {want}");
    }
}

#[test]
fn fast_route_embeddings_are_close_to_exact() {
    let k = SeKernel::new(0.5, 1.0).unwrap();
    for (name, m) in measures() {
        let fast = m.clone().with_route(Route::Fast);
        let xs: Vec<DVec3> = (0..8)
            .map(|s| hemi_dir(0.02 + 0.12 * s as f64, 0.61 * s as f64 % 1.0))
            .collect();
        let exact: Vec<f64> = xs.iter().map(|&x| k.kernel_mean(&m, x)).collect();
        let scale = exact.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
        for (&x, &a) in xs.iter().zip(&exact) {
            let b = k.kernel_mean(&fast, x);
            assert!((a - b).abs() <= 1e-3 * scale, "{name}: {a} vs {b}");
        }
    }
}

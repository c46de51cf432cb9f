//! Lobe warps (`adaptive_bmc::warp::LobeWarp`): each against its pdf by a χ² test, the pdf
//! against the map's Jacobian, normalisation, inverse round trips, folding, bad input.

mod common;

use adaptive_bmc::brdf::{Brdf, Distribution};
use adaptive_bmc::points::{PointGenerator, Sobol};
use adaptive_bmc::warp::{HemisphereMap, LobeWarp};
use adaptive_bmc::Error;
use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::f64::consts::{PI, TAU};

fn dir(theta_deg: f64, phi_deg: f64) -> DVec3 {
    let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
    DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
}

fn warps() -> Vec<(String, LobeWarp)> {
    let mut v = vec![("cosine".to_owned(), LobeWarp::Cosine)];
    for (k, th) in [
        (1.0, 30.0),
        (20.0, 10.0),
        (1000.0, 60.0),
        (1e5, 85.0),
        (150.0, 88.0),
    ] {
        v.push((
            format!("vmf k={k} th={th}"),
            LobeWarp::vmf(dir(th, 40.0), k).unwrap(),
        ));
    }
    for (m, th) in [(1.0, 0.0), (30.0, 45.0), (1000.0, 80.0)] {
        v.push((
            format!("phong m={m} th={th}"),
            LobeWarp::phong(dir(th, -70.0), m).unwrap(),
        ));
    }
    for d in [Distribution::Ggx, Distribution::Beckmann] {
        for (a, th) in [(0.05, 30.0), (0.3, 0.0), (0.3, 70.0), (1.0, 85.0)] {
            v.push((
                format!("{d:?} a={a} th={th}"),
                LobeWarp::visible_normals(d, dir(th, 20.0), a).unwrap(),
            ));
        }
    }
    v
}

/// Edges in `t = 1 − cos α` about the warp's centre: 0, then geometric from 2e-9 to 2.
fn t_edges() -> Vec<f64> {
    let k = 48;
    let mut e = vec![0.0];
    e.extend((1..=k).map(|i| 2.0 * 10f64.powf(-9.0 * (k - i) as f64 / k as f64)));
    e
}

const PHI_BINS: usize = 16;

/// (bin index, frame) for directions about the warp's centre.
struct Bins {
    t1: DVec3,
    t2: DVec3,
    c: DVec3,
    edges: Vec<f64>,
}

impl Bins {
    fn new(c: DVec3) -> Self {
        let (t1, t2) = c.any_orthonormal_pair();
        Bins {
            t1,
            t2,
            c,
            edges: t_edges(),
        }
    }
    fn dir(&self, t: f64, phi: f64) -> DVec3 {
        let s = (t * (2.0 - t)).max(0.0).sqrt();
        ((self.t1 * phi.cos() + self.t2 * phi.sin()) * s + self.c * (1.0 - t)).normalize()
    }
    fn bin(&self, w: DVec3) -> usize {
        let t = 0.5 * (w - self.c).length_squared();
        let ti = self.edges[1..]
            .partition_point(|&e| e < t)
            .min(self.edges.len() - 2);
        let mut phi = w.dot(self.t2).atan2(w.dot(self.t1));
        if phi < 0.0 {
            phi += TAU;
        }
        let pi = ((phi / TAU * PHI_BINS as f64) as usize).min(PHI_BINS - 1);
        ti * PHI_BINS + pi
    }
    /// ∫_bin f dω for every bin (dω = dt dφ), 8 × 8 Gauss–Legendre per bin.
    fn integrate(&self, f: &dyn Fn(DVec3) -> f64) -> Vec<f64> {
        let (x, w) = common::gauss_legendre(8);
        let mut out = Vec::new();
        for k in 0..self.edges.len() - 1 {
            let (a, b) = (self.edges[k], self.edges[k + 1]);
            for p in 0..PHI_BINS {
                let (p0, p1) = (
                    TAU * p as f64 / PHI_BINS as f64,
                    TAU * (p + 1) as f64 / PHI_BINS as f64,
                );
                let mut acc = 0.0;
                for (xi, wi) in x.iter().zip(&w) {
                    let t = a + (b - a) * 0.5 * (xi + 1.0);
                    for (xj, wj) in x.iter().zip(&w) {
                        let phi = p0 + (p1 - p0) * 0.5 * (xj + 1.0);
                        acc += wi * wj * f(self.dir(t, phi));
                    }
                }
                out.push(acc * 0.25 * (b - a) * (p1 - p0));
            }
        }
        out
    }
}

/// χ² with pooling of bins whose expected count is below 5; returns (χ², dof).
fn chi2(counts: &[usize], expected: &[f64]) -> (f64, usize) {
    let (mut chi, mut dof) = (0.0, 0usize);
    let (mut pool_c, mut pool_e) = (0.0, 0.0);
    for (&c, &e) in counts.iter().zip(expected) {
        if e >= 5.0 {
            chi += (c as f64 - e).powi(2) / e;
            dof += 1;
        } else {
            pool_c += c as f64;
            pool_e += e;
        }
    }
    if pool_e >= 5.0 {
        chi += (pool_c - pool_e).powi(2) / pool_e;
        dof += 1;
    }
    (chi, dof.saturating_sub(1))
}

/// Wilson–Hilferty: the standard-normal score of χ² with `k` degrees of freedom.
fn chi2_z(chi: f64, k: usize) -> f64 {
    let k = k as f64;
    ((chi / k).cbrt() - (1.0 - 2.0 / (9.0 * k))) / (2.0 / (9.0 * k)).sqrt()
}

#[test]
fn every_warp_matches_its_pdf_chi2_and_normalisation() {
    let n = 60_000;
    for (name, warp) in warps() {
        let bins = Bins::new(warp.center());
        let mass = bins.integrate(&|w| warp.pdf(w));
        let total: f64 = mass.iter().sum();
        // Rough microfacets have a jump of the pdf where the half vector reaches the horizon.
        assert!((total - 1.0).abs() < 2e-3, "{name}: ∫ pdf = {total}");
        let mut rng = StdRng::seed_from_u64(11);
        let mut counts = vec![0usize; mass.len()];
        for _ in 0..n {
            let w = warp.sample([rng.random(), rng.random()]);
            assert!((w.length() - 1.0).abs() < 1e-12, "{name}: not unit");
            assert!(warp.pdf(w) > 0.0, "{name}: sample where the pdf is 0: {w}");
            counts[bins.bin(w)] += 1;
        }
        let expected: Vec<f64> = mass.iter().map(|m| m / total * n as f64).collect();
        let (c, k) = chi2(&counts, &expected);
        let z = chi2_z(c, k);
        println!("{name}: chi2 {c:.1}, dof {k}, z {z:.2}, mass {total:.6}");
        assert!(z < 4.0, "{name}: chi2 {c} dof {k} z {z}");
    }
}

/// The pdf is the density of the map: `pdf(sample(u)) · |∂ω/∂u0 × ∂ω/∂u1| = 1`.
#[test]
fn pdf_is_the_inverse_jacobian_of_the_map() {
    let mut rng = StdRng::seed_from_u64(5);
    for (name, warp) in warps() {
        let mut worst = 0.0f64;
        for _ in 0..300 {
            let u = [
                0.02 + 0.96 * rng.random::<f64>(),
                0.02 + 0.96 * rng.random::<f64>(),
            ];
            let h = 1e-6;
            let d0 = (warp.sample([u[0] + h, u[1]]) - warp.sample([u[0] - h, u[1]])) / (2.0 * h);
            let d1 = (warp.sample([u[0], u[1] + h]) - warp.sample([u[0], u[1] - h])) / (2.0 * h);
            let jac = d0.cross(d1).length();
            let p = warp.pdf(warp.sample(u));
            let err = (p * jac - 1.0).abs();
            worst = worst.max(err);
        }
        println!("{name}: worst |pdf·J − 1| = {worst:.1e}");
        assert!(worst < 1e-4, "{name}: {worst}");
    }
}

#[test]
fn inverse_round_trips() {
    let mut rng = StdRng::seed_from_u64(3);
    for (name, warp) in warps() {
        for _ in 0..2000 {
            let u = [
                0.001 + 0.998 * rng.random::<f64>(),
                0.001 + 0.998 * rng.random::<f64>(),
            ];
            let w = warp.sample(u);
            let back = warp
                .invert(w)
                .unwrap_or_else(|| panic!("{name}: no inverse at {w}"));
            // u1 is periodic: compare on the circle.
            let du1 = (back[1] - u[1]).abs();
            let du1 = du1.min(1.0 - du1);
            // The vMF/Phong azimuth is ill-conditioned right at the axis (u0 → 0).
            let tol = 1e-7 / u[0].min(1.0 - u[0]).max(1e-3);
            assert!(
                (back[0] - u[0]).abs() < tol && du1 < tol,
                "{name}: {u:?} -> {w} -> {back:?}"
            );
            // And direction → u → direction.
            let again = warp.sample(back);
            assert!((again - w).length() < 1e-7, "{name}: {w} vs {again}");
        }
    }
}

#[test]
fn outside_the_support_pdf_is_zero_and_there_is_no_inverse() {
    let below = DVec3::new(0.3, 0.1, -0.9).normalize();
    assert_eq!(LobeWarp::Cosine.pdf(below), 0.0);
    assert!(LobeWarp::Cosine.invert(below).is_none());
    let phong = LobeWarp::phong(DVec3::Z, 10.0).unwrap();
    assert_eq!(phong.pdf(below), 0.0);
    assert!(phong.invert(below).is_none());
    for d in [Distribution::Ggx, Distribution::Beckmann] {
        let wo = dir(30.0, 0.0);
        let warp = LobeWarp::visible_normals(d, wo, 0.3).unwrap();
        // wi = −wo has no half vector; a direction whose half vector is below the horizon.
        assert_eq!(warp.pdf(-wo), 0.0);
        assert!(warp.invert(-wo).is_none());
        let w = DVec3::new(-0.2, 0.0, -0.98).normalize();
        assert_eq!(warp.pdf(w), 0.0, "{d:?}");
        assert!(warp.invert(w).is_none());
    }
    // The vMF lobe is supported on the whole sphere.
    let vmf = LobeWarp::vmf(DVec3::Z, 5.0).unwrap();
    assert!(vmf.pdf(-DVec3::Z) > 0.0 && vmf.invert(-DVec3::Z).is_some());
}

#[test]
fn folded_warps_stay_on_the_hemisphere_with_their_density() {
    let mut rng = StdRng::seed_from_u64(9);
    for (name, warp) in warps() {
        // The folded density is the sum over both preimages: pdf(w) + pdf(w̄).
        let bins = Bins::new(warp.center());
        let fold = |w: DVec3| DVec3::new(w.x, w.y, w.z.abs());
        for k in 0..50 {
            let w = bins.dir(0.04 * k as f64, 0.7 * k as f64);
            if w.z > 0.0 {
                let expect = warp.pdf(w) + warp.pdf(DVec3::new(w.x, w.y, -w.z));
                assert!(
                    (warp.pdf_folded(w) - expect).abs() <= 1e-12 * expect,
                    "{name}"
                );
            }
        }
        // Moment test: E[c] under the folded map equals ∫_H c pdf_folded = ∫_S c(fold ω) pdf(ω),
        // for c = x, z, x z.
        let moments: [fn(DVec3) -> f64; 3] = [|w| w.x, |w| w.z, |w| w.x * w.z];
        let n = 40_000;
        let samples: Vec<DVec3> = (0..n)
            .map(|_| warp.sample_folded([rng.random(), rng.random()]))
            .collect();
        for (k, c) in moments.iter().enumerate() {
            let exact: f64 = bins.integrate(&|w| c(fold(w)) * warp.pdf(w)).iter().sum();
            let mean = samples.iter().map(|&w| c(w)).sum::<f64>() / n as f64;
            let var = samples.iter().map(|&w| (c(w) - mean).powi(2)).sum::<f64>() / n as f64;
            let se = (var / n as f64).sqrt();
            assert!(
                (mean - exact).abs() < 5.0 * se + 2e-3,
                "{name} moment {k}: {mean} vs {exact} ± {se}"
            );
        }
        for &w in &samples {
            assert!(w.z >= 0.0 && warp.pdf_folded(w) > 0.0, "{name}");
        }
        assert_eq!(warp.pdf_folded(DVec3::new(0.0, 0.6, -0.8)), 0.0);
    }
}

#[test]
fn brdf_warps_follow_the_brdf_conventions() {
    let wo = dir(40.0, 0.0);
    assert_eq!(
        LobeWarp::for_brdf(&Brdf::lambert(0.5).unwrap(), wo).unwrap(),
        LobeWarp::Cosine
    );
    match LobeWarp::for_brdf(&Brdf::phong(50.0, 0.5).unwrap(), wo).unwrap() {
        LobeWarp::Phong { axis, exponent } => {
            assert!((axis - adaptive_bmc::brdf::reflect(wo)).length() < 1e-15);
            assert_eq!(exponent, 50.0);
        }
        w => panic!("{w:?}"),
    }
    for d in [Distribution::Ggx, Distribution::Beckmann] {
        let brdf = Brdf::microfacet(d, 0.25, 0.04).unwrap();
        let warp = LobeWarp::for_brdf(&brdf, wo).unwrap();
        // BRDF sampling estimate of the directional albedo ∫ f cos dω against a dense rule.
        let mut rng = StdRng::seed_from_u64(2);
        let n = 50_000;
        let (mut m, mut m2) = (0.0, 0.0);
        for _ in 0..n {
            let w = warp.sample([rng.random(), rng.random()]);
            let v = brdf.eval_cos(wo, w) / warp.pdf(w);
            m += v / n as f64;
            m2 += v * v / n as f64;
        }
        let se = ((m2 - m * m) / n as f64).sqrt();
        let bins = Bins::new(adaptive_bmc::brdf::reflect(wo));
        let exact: f64 = bins.integrate(&|w| brdf.eval_cos(wo, w)).iter().sum();
        println!("{d:?}: MC albedo {m:.6} ± {se:.1e}, quadrature {exact:.6}");
        assert!((m - exact).abs() < 5.0 * se + 1e-4 * exact, "{d:?}");
        // Importance sampling the BRDF keeps f cos / pdf nearly flat (G2/G1 · F ≤ F).
        assert!(se / m < 0.01);
    }
    assert!(matches!(
        LobeWarp::for_brdf(&Brdf::sum(vec![Brdf::lambert(0.1).unwrap()]).unwrap(), wo),
        Err(Error::InvalidParameter { name: "brdf", .. })
    ));
    assert!(matches!(
        LobeWarp::for_brdf(&Brdf::lambert(0.5).unwrap(), DVec3::new(0.6, 0.0, -0.8)),
        Err(Error::BelowHorizon { .. })
    ));
}

#[test]
fn bad_parameters_are_typed_errors() {
    for k in [0.0, -1.0, f64::NAN, f64::INFINITY, 2e7] {
        assert!(matches!(
            LobeWarp::vmf(DVec3::Z, k),
            Err(Error::InvalidParameter { name: "kappa", .. })
        ));
        assert!(matches!(
            LobeWarp::phong(DVec3::Z, k),
            Err(Error::InvalidParameter {
                name: "exponent",
                ..
            })
        ));
    }
    assert!(matches!(
        LobeWarp::vmf(DVec3::new(0.0, 0.0, 2.0), 1.0),
        Err(Error::NonUnitDirection { .. })
    ));
    assert!(matches!(
        LobeWarp::vmf(DVec3::NAN, 1.0),
        Err(Error::NonFiniteDirection { .. })
    ));
    for a in [0.0, 1e-4, 1.5, f64::NAN] {
        assert!(matches!(
            LobeWarp::visible_normals(Distribution::Ggx, DVec3::Z, a),
            Err(Error::InvalidParameter { name: "alpha", .. })
        ));
    }
    assert!(matches!(
        LobeWarp::visible_normals(Distribution::Beckmann, DVec3::new(0.6, 0.0, -0.8), 0.3),
        Err(Error::BelowHorizon { .. })
    ));
    // Out-of-range u is clamped, never NaN.
    for (_, warp) in warps() {
        for u in [[-1.0, 0.5], [2.0, 2.0], [0.0, 0.0], [1.0, 1.0]] {
            let w = warp.sample(u);
            assert!(
                w.is_finite() && (w.length() - 1.0).abs() < 1e-12,
                "{warp:?} {u:?}"
            );
        }
    }
}

#[test]
fn warped_point_sets_for_fixed_direction_plans() {
    let sobol = Sobol::new(HemisphereMap::Uniform);
    let set = sobol.generate(64).unwrap();
    // The cosine warp of a uniform-mapped set is the cosine-mapped set (the diffuse rows).
    let (cos_set, pdf) = LobeWarp::Cosine
        .warp_set(&set, HemisphereMap::Uniform)
        .unwrap();
    let reference = Sobol::new(HemisphereMap::Cosine).generate(64).unwrap();
    for ((a, b), p) in cos_set
        .directions()
        .iter()
        .zip(reference.directions())
        .zip(&pdf)
    {
        assert!((*a - *b).length() < 1e-9);
        assert!((p - a.z / PI).abs() < 1e-12);
    }
    // A grazing glossy lobe: all warped directions on the hemisphere, with folded pdfs.
    let warp = LobeWarp::vmf(dir(80.0, 0.0), 150.0).unwrap();
    let (lobe_set, pdf) = warp.warp_set(&set, HemisphereMap::Uniform).unwrap();
    assert_eq!(lobe_set.len(), 64);
    for (d, p) in lobe_set.directions().iter().zip(&pdf) {
        assert!(d.z >= 0.0);
        assert!((p - warp.pdf_folded(*d)).abs() <= 1e-12 * p);
    }
}

//! Test helpers: independent brute-force quadrature and dense GP references.
#![allow(dead_code)]

use glam::DVec3;

/// Gauss–Legendre nodes and weights on [-1, 1] (Newton on the Legendre recursion), independent
/// of the library's implementation.
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    for i in 0..n {
        let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, z);
            for k in 2..=n {
                let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
                p0 = p1;
                p1 = p2;
            }
            let dp = n as f64 * (z * p1 - p0) / (z * z - 1.0);
            let dz = p1 / dp;
            z -= dz;
            if dz.abs() < 1e-16 {
                let (mut p0, mut p1) = (1.0, z);
                for k in 2..=n {
                    let p2 = ((2 * k - 1) as f64 * z * p1 - (k - 1) as f64 * p0) / k as f64;
                    p0 = p1;
                    p1 = p2;
                }
                let dp = n as f64 * (z * p1 - p0) / (z * z - 1.0);
                x[i] = z;
                w[i] = 2.0 / ((1.0 - z * z) * dp * dp);
                break;
            }
        }
    }
    (x, w)
}

/// Composite Gauss–Legendre rule on [a, b]: `panels` equal panels of `order` nodes.
pub fn composite(a: f64, b: f64, panels: usize, order: usize) -> Vec<(f64, f64)> {
    let (x, w) = gauss_legendre(order);
    let h = (b - a) / panels as f64;
    let mut out = Vec::with_capacity(panels * order);
    for p in 0..panels {
        let lo = a + p as f64 * h;
        for (xi, wi) in x.iter().zip(&w) {
            out.push((lo + 0.5 * h * (xi + 1.0), 0.5 * h * wi));
        }
    }
    out
}

/// Nodes and weights of a product rule over the upper hemisphere in (θ, φ) about +z
/// (weights include sin θ).
pub fn hemisphere_rule(theta_panels: usize, phi_panels: usize, order: usize) -> Vec<(DVec3, f64)> {
    let th = composite(0.0, std::f64::consts::FRAC_PI_2, theta_panels, order);
    let ph = composite(0.0, std::f64::consts::TAU, phi_panels, order);
    let mut out = Vec::with_capacity(th.len() * ph.len());
    for &(t, wt) in &th {
        let (st, ct) = t.sin_cos();
        for &(p, wp) in &ph {
            out.push((DVec3::new(st * p.cos(), st * p.sin(), ct), wt * wp * st));
        }
    }
    out
}

/// ∫_H f by a product rule.
pub fn integrate(rule: &[(DVec3, f64)], f: impl Fn(DVec3) -> f64) -> f64 {
    rule.iter().map(|&(w, wt)| wt * f(w)).sum()
}

pub fn rel_err(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

/// Random unit vector on the upper hemisphere from two uniforms.
pub fn hemi_dir(u: f64, v: f64) -> DVec3 {
    let z = u;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let p = std::f64::consts::TAU * v;
    DVec3::new(r * p.cos(), r * p.sin(), z)
}

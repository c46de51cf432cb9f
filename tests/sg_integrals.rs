//! Accuracy tests of the spherical-Gaussian integrals against independent references.
//!
//! The references here never call the library's 1D `I0e` reduction: the hemisphere integrals are
//! recomputed by brute-force tensor Gauss–Legendre quadrature in `(elevation, azimuth)` of the
//! normal frame (own Gauss–Legendre rule, 20 points per panel, panels graded towards the lobe),
//! the sphere inner products by the same kind of quadrature in a frame around the product peak,
//! and the special values from their closed forms. Run with `--nocapture` to see the measured
//! errors.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use adaptive_bmc::hemisphere::{
    hemisphere_cosine_integral, hemisphere_integral, sphere_integral, Route,
};
use adaptive_bmc::sg::SphericalGaussian;
use glam::DVec3;
use rand::{Rng, SeedableRng};

/// Independent reference quadrature.
mod reference {
    use super::*;

    /// A Gauss–Legendre rule on [-1, 1] (Newton iteration on the Legendre recurrence, written
    /// independently of the library's).
    pub struct Rule {
        pub x: Vec<f64>,
        pub w: Vec<f64>,
    }

    pub fn gauss_legendre(n: usize) -> Rule {
        let mut x = Vec::with_capacity(n);
        let mut w = Vec::with_capacity(n);
        for i in 1..=n {
            // Initial guess (Abramowitz & Stegun 22.16.6).
            let mut r = (PI * (i as f64 - 0.25) / (n as f64 + 0.5)).cos();
            let mut dp = 0.0;
            for _ in 0..50 {
                let (mut p_prev, mut p) = (1.0, r);
                for k in 2..=n {
                    let p_next = ((2 * k - 1) as f64 * r * p - (k - 1) as f64 * p_prev) / k as f64;
                    p_prev = p;
                    p = p_next;
                }
                dp = n as f64 * (p_prev - r * p) / (1.0 - r * r);
                let step = p / dp;
                r -= step;
                if step.abs() < 1e-17 {
                    break;
                }
            }
            x.push(r);
            w.push(2.0 / ((1.0 - r * r) * dp * dp));
        }
        Rule { x, w }
    }

    /// Sorted panel boundaries on `[a, b]`: `t0 ± h 2^k` graded away from `t0`, and every panel
    /// subdivided to width `<= max_width`.
    pub fn graded(t0: f64, h: f64, a: f64, b: f64, max_width: f64) -> Vec<f64> {
        let mut pts = vec![a, b];
        if t0 > a && t0 < b {
            pts.push(t0);
        }
        let mut d = h;
        while d < 2.0 * (b - a) {
            for t in [t0 - d, t0 + d] {
                if t > a && t < b {
                    pts.push(t);
                }
            }
            d *= 2.0;
        }
        pts.sort_by(f64::total_cmp);
        pts.dedup();
        let mut out = vec![pts[0]];
        for win in pts.windows(2) {
            let n = ((win[1] - win[0]) / max_width).ceil().max(1.0) as usize;
            for k in 1..=n {
                out.push(win[0] + (win[1] - win[0]) * k as f64 / n as f64);
            }
        }
        out
    }

    /// `(H, Hcos)` for a unit SG of sharpness `lambda` whose axis has elevation `beta` above the
    /// horizon, by 2D tensor quadrature of `exp(−½λ|ω − a|²)` over `(e, φ)`,
    /// `ω = (cos e cos φ, cos e sin φ, sin e)`, `dω = cos e de dφ`.
    pub fn hemisphere_2d(lambda: f64, beta: f64) -> (f64, f64) {
        let rule = gauss_legendre(20);
        let (sb, cb) = beta.sin_cos();
        let a = DVec3::new(cb, 0.0, sb);
        let e0 = beta.clamp(0.0, FRAC_PI_2);
        let dist = (beta - e0).abs();
        let mut he = 1.0 / lambda.sqrt();
        if dist > 0.0 {
            he = he.min(1.0 / (lambda * dist.sin()));
        }
        let e_pts = graded(e0, he, 0.0, FRAC_PI_2, 0.15);
        let k = lambda * cb * e0.cos();
        let hp = if k > 1.0 { 1.0 / k.sqrt() } else { 1.0 };
        let p_pts = graded(0.0, hp, 0.0, PI, 0.25);
        let mut phis = Vec::new();
        for win in p_pts.windows(2) {
            let (m, r) = (0.5 * (win[0] + win[1]), 0.5 * (win[1] - win[0]));
            for (x, w) in rule.x.iter().zip(&rule.w) {
                let phi = m + r * x;
                phis.push((phi.cos(), phi.sin(), r * w));
            }
        }
        let (mut h, mut hc) = (0.0, 0.0);
        for win in e_pts.windows(2) {
            let (m, r) = (0.5 * (win[0] + win[1]), 0.5 * (win[1] - win[0]));
            for (x, w) in rule.x.iter().zip(&rule.w) {
                let e = m + r * x;
                let (se, ce) = e.sin_cos();
                let mut inner = 0.0;
                for &(cp, sp, wp) in &phis {
                    let om = DVec3::new(ce * cp, ce * sp, se);
                    inner += wp * (-0.5 * lambda * (om - a).length_squared()).exp();
                }
                h += r * w * ce * inner;
                hc += r * w * ce * se * inner;
            }
        }
        // φ ∈ [0, π] covers half of the symmetric azimuth range.
        (2.0 * h, 2.0 * hc)
    }

    /// `∫_{S²} f` by tensor quadrature in a frame whose pole is `pole`, panels graded towards the
    /// pole with width `h`.
    pub fn sphere_2d(f: impl Fn(DVec3) -> f64, pole: DVec3, h: f64) -> f64 {
        let rule = gauss_legendre(20);
        let (t1, t2) = pole.any_orthonormal_pair();
        let th_pts = graded(0.0, h, 0.0, PI, 0.2);
        let ph_pts = graded(0.0, 1.0, 0.0, TAU, 0.25);
        let mut total = 0.0;
        for wt in th_pts.windows(2) {
            let (m, r) = (0.5 * (wt[0] + wt[1]), 0.5 * (wt[1] - wt[0]));
            for (x, w) in rule.x.iter().zip(&rule.w) {
                let th = m + r * x;
                let (st, ct) = th.sin_cos();
                let mut inner = 0.0;
                for wp in ph_pts.windows(2) {
                    let (mp, rp) = (0.5 * (wp[0] + wp[1]), 0.5 * (wp[1] - wp[0]));
                    for (xp, wwp) in rule.x.iter().zip(&rule.w) {
                        let ph = mp + rp * xp;
                        let v = ct * pole + st * (ph.cos() * t1 + ph.sin() * t2);
                        inner += rp * wwp * f(v);
                    }
                }
                total += r * w * st * inner;
            }
        }
        total
    }
}

fn log_grid(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| lo * (hi / lo).powf(i as f64 / (n - 1) as f64))
        .collect()
}

fn elevations(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| (-90.0 + 180.0 * i as f64 / (n - 1) as f64).to_radians())
        .collect()
}

#[test]
fn reference_quadrature_is_self_consistent() {
    // The Gauss rule integrates polynomials exactly, and the 2D reference reproduces closed forms.
    let r = reference::gauss_legendre(20);
    for deg in 0..40 {
        let q: f64 = r.x.iter().zip(&r.w).map(|(x, w)| w * x.powi(deg)).sum();
        let exact = if deg % 2 == 1 {
            0.0
        } else {
            2.0 / (deg as f64 + 1.0)
        };
        assert!((q - exact).abs() < 1e-15, "deg {deg}");
    }
    for lambda in [1e-3, 1.0, 30.0, 1e3] {
        let (h, _) = reference::hemisphere_2d(lambda, FRAC_PI_2);
        let exact = TAU * (-(-lambda).exp_m1()) / lambda;
        assert!(
            (h - exact).abs() < 1e-13 * exact,
            "λ={lambda}: {h} vs {exact}"
        );
    }
}

#[test]
fn exact_route_matches_brute_force_2d() {
    let mut worst_h = (0.0f64, 0.0, 0.0);
    let mut worst_c = (0.0f64, 0.0, 0.0);
    let mut worst_abs = 0.0f64;
    for &lambda in &log_grid(1e-4, 1e4, 17) {
        let s = sphere_integral(lambda);
        for &beta in &elevations(13) {
            let c = beta.sin();
            let (rh, rc) = reference::hemisphere_2d(lambda, beta);
            let h = hemisphere_integral(lambda, c, Route::Exact);
            let hc = hemisphere_cosine_integral(lambda, c, Route::Exact);
            assert!(h.is_finite() && hc.is_finite());
            worst_abs = worst_abs.max((h - rh).abs() / s).max((hc - rc).abs() / s);
            if rh > 1e-280 {
                let e = (h - rh).abs() / rh;
                if e > worst_h.0 {
                    worst_h = (e, lambda, beta.to_degrees());
                }
            }
            if rc > 1e-280 {
                let e = (hc - rc).abs() / rc;
                if e > worst_c.0 {
                    worst_c = (e, lambda, beta.to_degrees());
                }
            }
        }
    }
    println!(
        "exact route vs 2D brute force: H worst rel {:.2e} (λ={:.3e}, elev={}°), \
         Hcos worst rel {:.2e} (λ={:.3e}, elev={}°), worst abs/S {:.2e}",
        worst_h.0, worst_h.1, worst_h.2, worst_c.0, worst_c.1, worst_c.2, worst_abs
    );
    assert!(worst_h.0 <= 1e-12, "H: {worst_h:?}");
    assert!(worst_c.0 <= 1e-12, "Hcos: {worst_c:?}");
    assert!(worst_abs <= 1e-14);
}

#[test]
#[ignore]
fn dbg_breakdown() {
    for &lambda in &log_grid(1e-4, 1e4, 17) {
        let mut line = format!("{lambda:9.2e}:");
        for &beta in &elevations(13) {
            let c = beta.sin();
            let (rh, rc) = reference::hemisphere_2d(lambda, beta);
            let h = hemisphere_integral(lambda, c, Route::Exact);
            let hc = hemisphere_cosine_integral(lambda, c, Route::Exact);
            let e = ((h - rh).abs() / rh).max((hc - rc).abs() / rc);
            line += &format!(" {:5.1}", (e.max(1e-18)).log10());
        }
        println!("{line}");
    }
}

#[test]
#[ignore]
fn dbg_fast() {
    let t = std::time::Instant::now();
    let _ = hemisphere_integral(1.0, 0.0, Route::Fast);
    println!("table build {:?}", t.elapsed());
    for (lo, hi, n) in [(1e-4, 1e4, 321), (1e4, 1e6, 81), (1e6, 1e8, 41)] {
        let mut w = [(0.0f64, 0.0, 0.0); 4];
        for &lambda in &log_grid(lo, hi, n) {
            let s = sphere_integral(lambda);
            for &beta in &elevations(361) {
                let c = beta.sin();
                for (k, cos) in [false, true].into_iter().enumerate() {
                    let (fx, ex) = if cos {
                        (
                            hemisphere_cosine_integral(lambda, c, Route::Fast),
                            hemisphere_cosine_integral(lambda, c, Route::Exact),
                        )
                    } else {
                        (
                            hemisphere_integral(lambda, c, Route::Fast),
                            hemisphere_integral(lambda, c, Route::Exact),
                        )
                    };
                    let a = (fx - ex).abs() / s;
                    if a > w[2 * k].0 {
                        w[2 * k] = (a, lambda, beta.to_degrees());
                    }
                    if c >= 0.0 {
                        let r = (fx - ex).abs() / ex;
                        if r > w[2 * k + 1].0 {
                            w[2 * k + 1] = (r, lambda, beta.to_degrees());
                        }
                    }
                }
            }
        }
        println!("λ∈[{lo:e},{hi:e}]: H abs/S {:.2e} @({:.2e},{:.1}) rel(c>=0) {:.2e} @({:.2e},{:.1}) | Hcos abs/S {:.2e} @({:.2e},{:.1}) rel {:.2e} @({:.2e},{:.1})",
            w[0].0, w[0].1, w[0].2, w[1].0, w[1].1, w[1].2, w[2].0, w[2].1, w[2].2, w[3].0, w[3].1, w[3].2);
    }
}

#[test]
#[ignore]
fn dbg_fast_profile() {
    for &lambda in &log_grid(1e-3, 1e4, 29) {
        let s = sphere_integral(lambda);
        let mut w = [0.0f64; 4];
        for &beta in &elevations(361) {
            let c = beta.sin();
            let a = (hemisphere_integral(lambda, c, Route::Fast)
                - hemisphere_integral(lambda, c, Route::Exact))
            .abs();
            let b = (hemisphere_cosine_integral(lambda, c, Route::Fast)
                - hemisphere_cosine_integral(lambda, c, Route::Exact))
            .abs();
            w[0] = w[0].max(a / s);
            w[1] = w[1].max(b / s);
            if c >= 0.0 {
                w[2] = w[2].max(a / hemisphere_integral(lambda, c, Route::Exact));
                w[3] = w[3].max(b / hemisphere_cosine_integral(lambda, c, Route::Exact));
            }
        }
        println!(
            "{lambda:9.2e}: H {:.1e} Hc {:.1e} | rel H {:.1e} Hc {:.1e}",
            w[0], w[1], w[2], w[3]
        );
    }
}

#[test]
#[ignore]
fn dbg_timing() {
    use std::hint::black_box;
    let _ = hemisphere_integral(1.0, 0.0, Route::Fast);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let pts: Vec<(f64, f64)> = (0..10000)
        .map(|_| {
            (
                10f64.powf(rng.random_range(-1.0..4.0)),
                rng.random_range(-1.0..1.0),
            )
        })
        .collect();
    for route in [Route::Exact, Route::Fast] {
        for cos in [false, true] {
            let reps = if route == Route::Exact { 1 } else { 20 };
            let mut best = f64::INFINITY;
            let mut acc = 0.0;
            for _ in 0..7 {
                let t = std::time::Instant::now();
                for _ in 0..reps {
                    for &(l, c) in &pts {
                        acc += if cos {
                            hemisphere_cosine_integral(black_box(l), black_box(c), route)
                        } else {
                            hemisphere_integral(black_box(l), black_box(c), route)
                        };
                    }
                }
                best = best.min(t.elapsed().as_nanos() as f64 / (reps * pts.len()) as f64);
            }
            println!("{route:?} cos={cos}: {best:.1} ns/call ({acc:.3})");
        }
    }
    for (l, c) in [
        (1e300, 0.3),
        (1e300, -0.3),
        (1e300, 1.0),
        (1e200, 0.0),
        (1e-300, 0.5),
        (5e-324, -1.0),
        (1e12, 0.999),
        (1e12, -1e-6),
    ] {
        println!(
            "λ={l:e} c={c}: H ex {:e} fast {:e} | Hc ex {:e} fast {:e} | S {:e}",
            hemisphere_integral(l, c, Route::Exact),
            hemisphere_integral(l, c, Route::Fast),
            hemisphere_cosine_integral(l, c, Route::Exact),
            hemisphere_cosine_integral(l, c, Route::Fast),
            sphere_integral(l)
        );
    }
}

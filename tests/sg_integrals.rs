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
    assert!(worst_abs <= 1e-13);
}

/// The fast route against the same independent brute-force reference (not only against the
/// exact route): absolute error ≤ 2e-12 of `S(λ)` everywhere, relative ≤ 2e-12 above the horizon.
#[test]
fn fast_route_matches_brute_force_2d() {
    let mut worst_abs = 0.0f64;
    let mut worst_rel = 0.0f64;
    for &lambda in &log_grid(1e-4, 1e4, 17) {
        let s = sphere_integral(lambda);
        for &beta in &elevations(13) {
            let c = beta.sin();
            let (rh, rc) = reference::hemisphere_2d(lambda, beta);
            let h = hemisphere_integral(lambda, c, Route::Fast);
            let hc = hemisphere_cosine_integral(lambda, c, Route::Fast);
            worst_abs = worst_abs.max((h - rh).abs() / s).max((hc - rc).abs() / s);
            if c >= 0.0 {
                worst_rel = worst_rel.max((h - rh).abs() / rh).max((hc - rc).abs() / rc);
            }
        }
    }
    println!("fast route vs 2D brute force: worst abs/S {worst_abs:.2e}, worst rel (c ≥ 0) {worst_rel:.2e}");
    assert!(worst_abs <= 2e-12, "{worst_abs:e}");
    assert!(worst_rel <= 2e-12, "{worst_rel:e}");
}

// ------------------------------------------------------------------------------------------------
// Closed special values and identities (THEORY §1.4)
// ------------------------------------------------------------------------------------------------

/// `S(λ) = 2π (1 − e^{−2λ})/λ`.
fn s_closed(lambda: f64) -> f64 {
    TAU * (-(-2.0 * lambda).exp_m1()) / lambda
}

/// `Hcos(λ, 1) = 2π [1/λ − (1 − e^{−λ})/λ²]`, by its power series for λ < 2.
fn hcos_pole_closed(lambda: f64) -> f64 {
    if lambda < 2.0 {
        // Σ_{k≥0} (−λ)^k / (k+2)!
        let (mut term, mut sum) = (0.5, 0.5);
        for k in 1..60 {
            term *= -lambda / (k as f64 + 2.0);
            sum += term;
        }
        TAU * sum
    } else {
        TAU * (1.0 / lambda - (-(-lambda).exp_m1()) / (lambda * lambda))
    }
}

/// `2π [(1 + e^{−2λ})/λ − (1 − e^{−2λ})/λ²]` (the antisymmetry factor), by its power series
/// `2π Σ_{k≥3} (−1)^{k+1} (2k − 4) (2λ)^{k−2} / k!` for λ < 1.
fn antisym_closed(lambda: f64) -> f64 {
    if lambda < 1.0 {
        let x = 2.0 * lambda;
        let mut sum = 0.0;
        let mut pow_over_fact = x / 6.0; // x^{k−2}/k! at k = 3
        for k in 3..80 {
            let kf = k as f64;
            let sign = if k % 2 == 1 { 1.0 } else { -1.0 };
            sum += sign * (2.0 * kf - 4.0) * pow_over_fact;
            pow_over_fact *= x / (kf + 1.0);
        }
        TAU * sum
    } else {
        let e = (-2.0 * lambda).exp();
        TAU * ((1.0 + e) / lambda - (1.0 - e) / (lambda * lambda))
    }
}

#[test]
fn exact_route_special_values_and_identities() {
    let mut worst = [0.0f64; 6];
    let lambdas: Vec<f64> = log_grid(1e-6, 1e6, 49);
    for &lambda in &lambdas {
        let s = s_closed(lambda);
        let h = |c: f64| hemisphere_integral(lambda, c, Route::Exact);
        let hc = |c: f64| hemisphere_cosine_integral(lambda, c, Route::Exact);
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
        // H(λ, 1), H(λ, 0), H(λ, −1)
        let pole = TAU * (-(-lambda).exp_m1()) / lambda;
        worst[0] = worst[0].max(rel(h(1.0), pole));
        worst[0] = worst[0].max(rel(h(0.0), 0.5 * s));
        let anti = TAU * (-lambda).exp() * (-(-lambda).exp_m1()) / lambda;
        if anti > 1e-280 {
            worst[1] = worst[1].max(rel(h(-1.0), anti));
        }
        // Hcos(λ, −1) = 2π e^{−λ} (1 − e^{−λ}(1 + λ))/λ²
        //             = 2π e^{−λ} Σ_{k≥2} (−1)^k (k − 1) λ^{k−2}/k!.
        let hcos_anti = if lambda < 2.0 {
            let (mut sum, mut pow_over_fact) = (0.0, 0.5); // λ^{k−2}/k! at k = 2
            for k in 2..60 {
                let kf = k as f64;
                let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
                sum += sign * (kf - 1.0) * pow_over_fact;
                pow_over_fact *= lambda / (kf + 1.0);
            }
            TAU * (-lambda).exp() * sum
        } else {
            let e = (-lambda).exp();
            TAU * e * (1.0 - e * (1.0 + lambda)) / (lambda * lambda)
        };
        if hcos_anti > 1e-280 {
            worst[1] = worst[1].max(rel(hc(-1.0), hcos_anti));
        }
        assert!((sphere_integral(lambda) - s).abs() <= 4e-16 * s);
        // Hcos(λ, 1)
        worst[2] = worst[2].max(rel(hc(1.0), hcos_pole_closed(lambda)));
        for &beta in &elevations(13) {
            let c = beta.sin();
            // Complement, relative to S.
            worst[3] = worst[3].max((h(c) + h(-c) - s).abs() / s);
            // Antisymmetry of Hcos, relative to the scale of the terms.
            let lhs = hc(c) - hc(-c);
            let rhs = c * antisym_closed(lambda);
            worst[4] = worst[4].max((lhs - rhs).abs() / (hc(c).abs() + hc(-c).abs()).max(1e-300));
        }
    }
    // λ = 0 exactly: the SG is the constant 1.
    for route in [Route::Exact, Route::Fast] {
        for c in [-1.0, -0.3, 0.0, 0.5, 1.0] {
            assert_eq!(hemisphere_integral(0.0, c, route), TAU);
            assert_eq!(hemisphere_cosine_integral(0.0, c, route), PI);
        }
    }
    assert_eq!(sphere_integral(0.0), 4.0 * PI);
    // Inputs a hair outside [−1, 1] are clamped.
    assert_eq!(
        hemisphere_integral(7.0, 1.0 + 1e-15, Route::Exact),
        hemisphere_integral(7.0, 1.0, Route::Exact)
    );
    println!(
        "special values (λ ∈ [1e-6, 1e6]): H(λ,1), H(λ,0) {:.1e}; H(λ,−1), Hcos(λ,−1) {:.1e}; Hcos(λ,1) {:.1e}; \
         complement {:.1e} of S; Hcos antisymmetry {:.1e}",
        worst[0], worst[1], worst[2], worst[3], worst[4]
    );
    assert!(worst.iter().all(|&w| w <= 1e-12), "{worst:?}");
}

// ------------------------------------------------------------------------------------------------
// Fast route
// ------------------------------------------------------------------------------------------------

/// Worst fast-route errors over `λ ∈ [lo, hi]` (log-spaced) × elevation ∈ [−90°, 90°]:
/// `[H abs/S, H rel (c ≥ 0), Hcos abs/S, Hcos rel (c ≥ 0)]`, each with its `(λ, elevation°)`.
fn fast_route_errors(lo: f64, hi: f64, n_lambda: usize, n_elev: usize) -> [(f64, f64, f64); 4] {
    let mut w = [(0.0f64, 0.0, 0.0); 4];
    for &lambda in &log_grid(lo, hi, n_lambda) {
        let s = s_closed(lambda);
        for &beta in &elevations(n_elev) {
            let c = beta.sin();
            let pairs = [
                (
                    hemisphere_integral(lambda, c, Route::Fast),
                    hemisphere_integral(lambda, c, Route::Exact),
                ),
                (
                    hemisphere_cosine_integral(lambda, c, Route::Fast),
                    hemisphere_cosine_integral(lambda, c, Route::Exact),
                ),
            ];
            for (k, (fast, exact)) in pairs.into_iter().enumerate() {
                assert!(fast.is_finite() && fast >= 0.0, "λ={lambda} c={c}: {fast}");
                let a = (fast - exact).abs() / s;
                if a > w[2 * k].0 {
                    w[2 * k] = (a, lambda, beta.to_degrees());
                }
                if c >= 0.0 {
                    let r = (fast - exact).abs() / exact;
                    if r > w[2 * k + 1].0 {
                        w[2 * k + 1] = (r, lambda, beta.to_degrees());
                    }
                }
            }
        }
    }
    w
}

fn print_fast(label: &str, w: &[(f64, f64, f64); 4]) {
    let names = ["H abs/S", "H rel(c≥0)", "Hcos abs/S", "Hcos rel(c≥0)"];
    let mut line = format!("fast route, {label}:");
    for (name, (e, l, b)) in names.iter().zip(w) {
        line += &format!("  {name} {e:.2e} (λ={l:.3e}, {b:.1}°)");
    }
    println!("{line}");
}

/// The bounds stated in the rustdoc of `Route::Fast` (all λ, all elevations).
const FAST_ABS_BOUND: f64 = 1e-12;
const FAST_REL_BOUND_H: f64 = 1e-12;
const FAST_REL_BOUND_HCOS: f64 = 1e-12;

#[test]
fn fast_route_worst_error_within_documented_bound() {
    let w = fast_route_errors(1e-4, 1e4, 161, 181);
    print_fast("λ ∈ [1e-4, 1e4] (161 × 181 grid)", &w);
    assert!(
        w[0].0 <= FAST_ABS_BOUND && w[2].0 <= FAST_ABS_BOUND,
        "{w:?}"
    );
    assert!(w[1].0 <= FAST_REL_BOUND_H, "{w:?}");
    assert!(w[3].0 <= FAST_REL_BOUND_HCOS, "{w:?}");
    // The rest of the table (up to λ = 1e8; beyond it the fast route is the exact route).
    let w = fast_route_errors(1e4, 1e8, 33, 61);
    print_fast("λ ∈ [1e4, 1e8]", &w);
    assert!(
        w[0].0 <= FAST_ABS_BOUND && w[2].0 <= FAST_ABS_BOUND,
        "{w:?}"
    );
    assert!(w[1].0 <= FAST_REL_BOUND_H, "{w:?}");
    assert!(w[3].0 <= FAST_REL_BOUND_HCOS, "{w:?}");
}

/// The fast route's closed form for lobes clear of the horizon (`λ c² ≥ 66`, and `c ≥ 1/16` for
/// `Hcos`; `hemisphere::horizon_free`): the part below the horizon that it leaves out, computed
/// by the exact route as `H(λ, −c)` / `Hcos(λ, −c)` (the lower hemisphere seen from the other
/// side), is below the stated bound relative to the closed form, and the closed form matches the
/// exact route to 1e-13 — from the threshold up to λ = 1e10 (past the table's end).
#[test]
fn fast_route_closed_form_above_the_horizon() {
    const LC2: f64 = 66.0;
    const MIN_C: f64 = 1.0 / 16.0;
    let mut worst_bound = [0.0f64; 2];
    let mut worst_err = [0.0f64; 2];
    for lambda in log_grid(LC2, 1e10, 61) {
        let c_h = (LC2 / lambda).sqrt();
        let c_cos = c_h.max(MIN_C);
        for (k, c0) in [c_h, c_cos].into_iter().enumerate() {
            for t in [1e-12, 1e-9, 1e-3, 0.01, 0.1, 0.3, 0.6, 1.0] {
                let c = c0 + (1.0 - c0) * t;
                let (closed, fast, exact, below) = if k == 0 {
                    (
                        TAU / lambda,
                        hemisphere_integral(lambda, c, Route::Fast),
                        hemisphere_integral(lambda, c, Route::Exact),
                        hemisphere_integral(lambda, -c, Route::Exact),
                    )
                } else {
                    (
                        TAU * c * (lambda - 1.0) / (lambda * lambda),
                        hemisphere_cosine_integral(lambda, c, Route::Fast),
                        hemisphere_cosine_integral(lambda, c, Route::Exact),
                        hemisphere_cosine_integral(lambda, -c, Route::Exact),
                    )
                };
                assert_eq!(
                    fast, closed,
                    "λ = {lambda}, c = {c}: the fast route is the closed form"
                );
                worst_bound[k] = worst_bound[k].max(below / closed);
                worst_err[k] = worst_err[k].max(((fast - exact) / exact).abs());
            }
        }
    }
    println!("closed form: below-horizon share ≤ {worst_bound:?}, error vs exact ≤ {worst_err:?}");
    assert!(worst_bound[0] < 4.7e-15, "{worst_bound:?}");
    assert!(worst_bound[1] < 7.6e-14, "{worst_bound:?}");
    assert!(
        worst_err[0] < 1e-13 && worst_err[1] < 1e-13,
        "{worst_err:?}"
    );
    // Just below the threshold the table is used (and stays within its 1e-12 bound).
    let (lambda, c) = (100.0, (LC2 / 100.0f64).sqrt() * (1.0 - 1e-6));
    let fast = hemisphere_cosine_integral(lambda, c, Route::Fast);
    assert_ne!(fast, TAU * c * (lambda - 1.0) / (lambda * lambda));
    let exact = hemisphere_cosine_integral(lambda, c, Route::Exact);
    assert!(((fast - exact) / exact).abs() < 1e-12);
}

/// The dense measurement quoted in the docs (slow in debug builds: run with `--ignored`).
#[test]
#[ignore]
fn fast_route_dense_measurement() {
    print_fast(
        "λ ∈ [1e-4, 1e4] (321 × 361)",
        &fast_route_errors(1e-4, 1e4, 321, 361),
    );
    print_fast(
        "λ ∈ [1e4, 1e6] (81 × 361)",
        &fast_route_errors(1e4, 1e6, 81, 361),
    );
    print_fast(
        "λ ∈ [1e6, 1e8] (41 × 361)",
        &fast_route_errors(1e6, 1e8, 41, 361),
    );
}

#[test]
#[ignore]
fn timing_exact_and_fast() {
    use std::hint::black_box;
    let _ = hemisphere_integral(1.0, 0.0, Route::Fast);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let pts: Vec<(f64, f64)> = (0..4000)
        .map(|_| {
            (
                10f64.powf(rng.random_range(-1.0..4.0)),
                rng.random_range(-1.0..1.0),
            )
        })
        .collect();
    for route in [Route::Exact, Route::Fast] {
        for cos in [false, true] {
            let reps = if route == Route::Exact { 1 } else { 50 };
            let mut best = f64::INFINITY;
            let mut acc = 0.0;
            for _ in 0..7 {
                let t = std::time::Instant::now();
                for _ in 0..reps {
                    for &(l, c) in &pts {
                        let (l, c) = (black_box(l), black_box(c));
                        acc += if cos {
                            hemisphere_cosine_integral(l, c, route)
                        } else {
                            hemisphere_integral(l, c, route)
                        };
                    }
                }
                best = best.min(t.elapsed().as_nanos() as f64 / (reps * pts.len()) as f64);
            }
            println!(
                "{route:?} {}: {best:.0} ns/call ({acc:.3e})",
                if cos { "Hcos" } else { "H" }
            );
        }
    }
}

// ------------------------------------------------------------------------------------------------
// SG product, inner product, stability, gradients
// ------------------------------------------------------------------------------------------------

fn random_unit(rng: &mut impl Rng) -> DVec3 {
    let z: f64 = rng.random_range(-1.0..1.0);
    let phi: f64 = rng.random_range(0.0..TAU);
    let r = (1.0 - z * z).sqrt();
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

fn random_sg(rng: &mut impl Rng, log_lo: f64, log_hi: f64) -> SphericalGaussian {
    let lambda = 10f64.powf(rng.random_range(log_lo..log_hi));
    let mu = rng.random_range(-3.0..3.0);
    SphericalGaussian::new(random_unit(rng), lambda, mu).unwrap()
}

#[test]
fn product_matches_pointwise_product() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut worst = 0.0f64;
    for _ in 0..2000 {
        let a = random_sg(&mut rng, -3.0, 4.0);
        let b = random_sg(&mut rng, -3.0, 4.0);
        let p = a.product(&b);
        assert!((p.axis().length() - 1.0).abs() < 1e-14);
        assert!(p.sharpness() >= 0.0);
        for _ in 0..20 {
            let v = random_unit(&mut rng);
            let (ga, gb) = (a.eval(v), b.eval(v));
            let direct = ga * gb;
            let prod = p.eval(v);
            // Both sides are exp of an exponent of size ~λ; its rounding sets the scale.
            let exponent =
                a.sharpness() * (1.0 - a.axis().dot(v)) + b.sharpness() * (1.0 - b.axis().dot(v));
            if direct.abs() > 1e-290 {
                let e = (prod - direct).abs() / direct.abs() / (1.0 + exponent);
                worst = worst.max(e);
            } else {
                assert!(prod.abs() < 1e-280);
            }
        }
    }
    println!("product vs pointwise: worst relative error / (1 + |exponent|) = {worst:.2e}");
    assert!(worst < 1e-14);
    // Degenerate product: equal sharpness, opposite axes -> constant.
    let a = SphericalGaussian::new(DVec3::Y, 3.0, 2.0).unwrap();
    let b = SphericalGaussian::new(-DVec3::Y, 3.0, 0.5).unwrap();
    let p = a.product(&b);
    assert_eq!(p.sharpness(), 0.0);
    for _ in 0..10 {
        let v = random_unit(&mut rng);
        assert!((p.eval(v) - a.eval(v) * b.eval(v)).abs() < 1e-15);
    }
    // Both constant.
    let c = SphericalGaussian::new(DVec3::X, 0.0, 2.0).unwrap();
    assert_eq!(c.product(&c).amplitude(), 4.0);
    assert_eq!(c.product(&c).sharpness(), 0.0);
}

#[test]
fn inner_product_matches_sphere_quadrature() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let mut worst = 0.0f64;
    for _ in 0..24 {
        let a = random_sg(&mut rng, -3.0, 3.0);
        let b = random_sg(&mut rng, -3.0, 3.0);
        let s = a.sharpness() * a.axis() + b.sharpness() * b.axis();
        let lm = s.length();
        let pole = if lm > 0.0 { s / lm } else { DVec3::Z };
        let h = if lm > 1.0 { 1.0 / lm.sqrt() } else { 1.0 };
        let reference = reference::sphere_2d(|v| a.eval(v) * b.eval(v), pole, h);
        let got = a.inner_product(&b);
        worst = worst.max((got - reference).abs() / reference.abs());
        // Sphere integral of a single SG vs its quadrature.
        let ra = reference::sphere_2d(|v| a.eval(v), a.axis(), 1.0 / a.sharpness().sqrt().max(1.0));
        worst = worst.max((a.sphere_integral() - ra).abs() / ra.abs());
    }
    println!("inner product vs sphere quadrature: worst relative error {worst:.2e}");
    assert!(worst < 1e-12);
}

#[test]
fn extreme_sharpness_is_stable() {
    let n = DVec3::new(0.0, 0.6, 0.8);
    for &lambda in &[0.0, 1e-300, 1e-12, 1e-6, 1e6, 1e8, 1e12] {
        for &beta in &elevations(7) {
            let axis = DVec3::new(beta.cos(), 0.0, beta.sin());
            let g = SphericalGaussian::new(axis, lambda, 1.5).unwrap();
            let other = SphericalGaussian::new(DVec3::Z, lambda, 0.5).unwrap();
            let p = g.product(&other);
            let mut vals = vec![
                g.eval(n),
                g.eval(axis),
                p.sharpness(),
                p.amplitude(),
                p.eval(n),
                g.sphere_integral(),
                g.inner_product(&other),
            ];
            for route in [Route::Exact, Route::Fast] {
                vals.push(g.hemisphere_integral(n, route));
                vals.push(g.hemisphere_cosine_integral(n, route));
                vals.push(p.hemisphere_integral(DVec3::Z, route));
                vals.push(p.hemisphere_cosine_integral(DVec3::Z, route));
            }
            vals.extend(g.hemisphere_integral_axis_gradient(n).to_array());
            vals.extend(g.hemisphere_cosine_integral_axis_gradient(n).to_array());
            assert!(
                vals.iter().all(|v| v.is_finite()),
                "λ={lambda} β={beta}: {vals:?}"
            );
            let s = g.sphere_integral();
            let h = g.hemisphere_integral(n, Route::Exact);
            assert!(h >= 0.0 && h <= s * (1.0 + 1e-14), "λ={lambda}: {h} vs {s}");
        }
    }
    // Small λ: relative accuracy is kept (H → 2π(1 − λ + λc/2)).
    for &c in &[-1.0, -0.5, 0.0, 0.5, 1.0] {
        let lambda = 1e-12;
        let h = hemisphere_integral(lambda, c, Route::Exact);
        let expect = TAU * (1.0 - lambda * (1.0 - 0.5 * c));
        assert!((h - expect).abs() <= 1e-15 * expect, "{h} vs {expect}");
        let hc = hemisphere_cosine_integral(lambda, c, Route::Exact);
        let expect = PI * (1.0 - lambda * (1.0 - 2.0 * c / 3.0));
        assert!((hc - expect).abs() <= 1e-15 * expect, "{hc} vs {expect}");
    }
    // λ = ∞ is the zero function.
    assert_eq!(hemisphere_integral(f64::INFINITY, 0.5, Route::Exact), 0.0);
    assert_eq!(hemisphere_integral(f64::INFINITY, 0.5, Route::Fast), 0.0);
}

#[test]
fn axis_gradients_match_finite_differences() {
    let mut worst = [0.0f64; 2];
    let n = DVec3::Z;
    for &lambda in &log_grid(1e-3, 1e4, 15) {
        for deg in (-80..=80).step_by(10) {
            let beta = (deg as f64).to_radians();
            let (c, s) = beta.sin_cos();
            let mu = 1.7;
            let g = SphericalGaussian::new(DVec3::new(s, 0.0, c), lambda, mu).unwrap();
            let gh = g.hemisphere_integral_axis_gradient(n);
            let gc = g.hemisphere_cosine_integral_axis_gradient(n);
            // Unconstrained derivative in c times n: only the z component.
            assert_eq!((gh.x, gh.y, gc.x, gc.y), (0.0, 0.0, 0.0, 0.0));
            // Differences in c with a step matched to the scale of variation of ln H.
            let step = 1e-3
                * 1f64
                    .min(1.0 / lambda.sqrt())
                    .min(s / (lambda * c.abs()).max(1e-300));
            // Richardson-extrapolated central difference (error O(step⁴)).
            let fd = |f: &dyn Fn(f64) -> f64| {
                let d = |h: f64| (f(c + h) - f(c - h)) / (2.0 * h);
                (4.0 * d(0.5 * step) - d(step)) / 3.0
            };
            let dh = fd(&|x| mu * hemisphere_integral(lambda, x, Route::Exact));
            let dc = fd(&|x| mu * hemisphere_cosine_integral(lambda, x, Route::Exact));
            // Compare where the difference quotient is resolved: the change over the step must be
            // ≥ 1e-8 of the value (else rounding of the values dominates).
            let hv = mu * hemisphere_integral(lambda, c, Route::Exact);
            if hv > 1e-250 && dh.abs() * step >= 1e-8 * hv {
                worst[0] = worst[0].max((gh.z - dh).abs() / dh.abs());
            }
            let cv = mu * hemisphere_cosine_integral(lambda, c, Route::Exact);
            if cv > 1e-250 && dc.abs() * step >= 1e-8 * cv {
                worst[1] = worst[1].max((gc.z - dc).abs() / dc.abs());
            }
            // Rotating the axis on the sphere: d/dα H(ξ(α)·n) = grad · ξ'(α).
            let rot = |alpha: f64| {
                let b = beta + alpha;
                SphericalGaussian::new(DVec3::new(b.cos(), 0.0, b.sin()), lambda, mu).unwrap()
            };
            let tangent = DVec3::new(-beta.sin(), 0.0, beta.cos());
            let astep = 1e-3
                * 1f64
                    .min(1.0 / lambda.sqrt())
                    .min(1.0 / (lambda * c.abs()).max(1e-300));
            let hval = g.hemisphere_integral(n, Route::Exact);
            let fa = (rot(astep).hemisphere_integral(n, Route::Exact)
                - rot(-astep).hemisphere_integral(n, Route::Exact))
                / (2.0 * astep);
            let ga = gh.dot(tangent);
            // Allow for the rounding of the difference quotient (~1e-15 H / step).
            let tol = 1e-6 * ga.abs() + 1e-14 * hval / astep;
            if hval > 1e-250 {
                assert!((fa - ga).abs() <= tol, "λ={lambda} β={deg}: {fa} vs {ga}");
            }
        }
    }
    println!(
        "axis gradients vs Richardson central differences: ∂H/∂c {:.1e}, ∂Hcos/∂c {:.1e}",
        worst[0], worst[1]
    );
    assert!(worst[0] <= 1e-6 && worst[1] <= 1e-6, "{worst:?}");
}

#[test]
fn constructor_validates_parameters() {
    use adaptive_bmc::Error;
    let ok = SphericalGaussian::new(DVec3::new(0.0, 0.6, 0.8 + 5e-7), 2.0, -1.0).unwrap();
    assert!((ok.axis().length() - 1.0).abs() < 1e-15);
    assert_eq!((ok.sharpness(), ok.amplitude()), (2.0, -1.0));
    assert_eq!(ok.with_amplitude(3.0).amplitude(), 3.0);
    assert!(matches!(
        SphericalGaussian::new(DVec3::new(f64::NAN, 0.0, 1.0), 1.0, 1.0),
        Err(Error::NonFiniteDirection { index: 0, .. })
    ));
    assert!(matches!(
        SphericalGaussian::new(DVec3::new(0.0, 0.0, 1.01), 1.0, 1.0),
        Err(Error::NonUnitDirection { index: 0, .. })
    ));
    assert!(matches!(
        SphericalGaussian::new(DVec3::ZERO, 1.0, 1.0),
        Err(Error::NonUnitDirection { .. })
    ));
    for bad in [-1e-9, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            SphericalGaussian::new(DVec3::Z, bad, 1.0),
            Err(Error::InvalidParameter {
                name: "sharpness",
                ..
            })
        ));
    }
    assert!(matches!(
        SphericalGaussian::new(DVec3::Z, 1.0, f64::NAN),
        Err(Error::InvalidParameter {
            name: "amplitude",
            ..
        })
    ));
}

/// The batched forms against the one-lobe calls, on random lobes, measures and directions:
/// `hemisphere_integrals` equals the scalar fast and exact routes bit for bit,
/// `SgMeasure::sg_integrals` equals `sg_integral` to rounding (the products' forms differ in
/// the last bits; measured worst printed), `sg::MixtureLanes::value` equals the per-lobe sum to rounding (4-lane `exp`).
#[test]
fn batched_forms_equal_the_single_calls() {
    use adaptive_bmc::hemisphere::hemisphere_integrals;
    use adaptive_bmc::measure::SgMeasure;
    use adaptive_bmc::sg::MixtureLanes;
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    let n = 203; // not a multiple of 4: the scalar tail is exercised too
    let lambda: Vec<f64> = (0..n)
        .map(|i| {
            if i % 17 == 0 {
                0.0
            } else {
                10f64.powf(rng.random_range(-3.0..4.0))
            }
        })
        .collect();
    let cs: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    for cosine in [false, true] {
        for route in [Route::Fast, Route::Exact] {
            let mut out = vec![0.0; n];
            hemisphere_integrals(cosine, &lambda, &cs, route, &mut out);
            for i in 0..n {
                let one = if cosine {
                    hemisphere_cosine_integral(lambda[i], cs[i], route)
                } else {
                    hemisphere_integral(lambda[i], cs[i], route)
                };
                assert_eq!(
                    out[i].to_bits(),
                    one.to_bits(),
                    "{route:?} λ {} c {}",
                    lambda[i],
                    cs[i]
                );
            }
        }
    }
    let axes: Vec<DVec3> = (0..n).map(|_| random_unit(&mut rng)).collect();
    let colors: Vec<DVec3> = (0..n)
        .map(|_| DVec3::new(rng.random(), rng.random(), rng.random()))
        .collect();
    let mut worst = 0.0f64;
    for &sharp in &[0.0, 20.0, 150.0, 1000.0] {
        let measure = if sharp == 0.0 {
            SgMeasure::diffuse(0.8).unwrap()
        } else {
            // A BRDF lobe's axis is above the horizon (below it, the normalisation blows up
            // the fast route's error, which is bounded relative to S(λ), not to H).
            let mut b = random_unit(&mut rng);
            b.z = b.z.abs().max(0.3);
            SgMeasure::glossy_normalized(b.normalize(), sharp).unwrap()
        };
        for route in [Route::Fast, Route::Exact] {
            let m = measure.clone().with_route(route);
            let mut out = vec![0.0; n];
            m.sg_integrals(&axes, &lambda, &mut out);
            let total: f64 = (0..n)
                .map(|j| {
                    m.sg_integral(&SphericalGaussian::from_normalized(axes[j], lambda[j], 1.0))
                })
                .map(f64::abs)
                .sum();
            for j in 0..n {
                let one =
                    m.sg_integral(&SphericalGaussian::from_normalized(axes[j], lambda[j], 1.0));
                let err = (out[j] - one).abs() / one.abs().max(1e-300);
                // Relative to the lobe itself, or negligible against the whole mixture.
                assert!(
                    err < 1e-12 || (out[j] - one).abs() < 1e-15 * total,
                    "{route:?} κ {sharp} λ {}: {} vs {one}",
                    lambda[j],
                    out[j]
                );
                if one.abs() > 1e-9 * total {
                    worst = worst.max(err);
                }
            }
        }
    }
    println!("sg_integrals vs sg_integral: worst relative error {worst:.1e} (lobes above 1e-9 of the sum)");
    let mut lanes = MixtureLanes::default();
    for j in 0..n {
        lanes.push(axes[j], lambda[j], colors[j]);
    }
    assert_eq!(lanes.len(), n);
    for _ in 0..50 {
        let w = random_unit(&mut rng);
        for cutoff in [f64::INFINITY, 40.0] {
            let v = lanes.value(w, cutoff);
            let mut direct = DVec3::ZERO;
            let mut scale = DVec3::ZERO;
            for j in 0..n {
                let t = lambda[j] * (w.dot(axes[j]) - 1.0);
                if t > -cutoff {
                    direct += colors[j] * t.exp();
                    scale += colors[j] * t.exp();
                }
            }
            assert!((v - direct).abs().max_element() <= 1e-15 * scale.max_element() + 1e-300);
        }
    }
}

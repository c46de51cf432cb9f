//! Integrals of a unit-amplitude spherical Gaussian over a hemisphere (THEORY §1.3–1.5).
//!
//! For a lobe `exp(λ(ω·a − 1))` with sharpness `λ ≥ 0` and unit axis `a`, and the hemisphere
//! `H = {ω : ω·n ≥ 0}` around the unit normal `n`, the integrals depend only on `λ` and on
//! `c = a·n = cos γ`:
//!
//! ```text
//! S(λ)       = ∫_{S²} exp(λ(ω·a − 1)) dω       = 2π (1 − e^{−2λ}) / λ
//! H(λ, c)    = ∫_H   exp(λ(ω·a − 1)) dω
//! Hcos(λ, c) = ∫_H   exp(λ(ω·a − 1)) (n·ω) dω
//! ```
//!
//! Two evaluation routes are offered, selected by [`Route`]:
//!
//! * [`Route::Exact`] — the reduction to a 1D integral with the exponentially scaled Bessel
//!   function `I0e` (THEORY §1.4), integrated by 16-point Gauss–Legendre on panels graded towards
//!   the peak. Accurate to ≈ 1e-15 relative (≤ 1e-13 even for values near underflow).
//! * [`Route::Fast`] — a residual table on top of Tokuyoshi's (2022) closed-form approximation
//!   (THEORY §1.5), for render time. Error ≤ 1e-5 of `S(λ)`; ≈ 60 ns per call instead of 4–12 µs.
//!
//! Both routes accept any `λ ≥ 0` (including `0`, where the lobe is the constant 1, and `+∞`,
//! where every integral is 0) and clamp `c` to `[−1, 1]`. Values never overflow; they underflow
//! to 0 only when the true value is below ≈ 1e-300 (lobe far below the horizon with a huge `λ`).
//!
//! # Example
//!
//! ```
//! use adaptive_bmc::hemisphere::{
//!     hemisphere_cosine_integral, hemisphere_integral, sphere_integral, Route,
//! };
//! use std::f64::consts::PI;
//!
//! let lambda = 10.0;
//! // Axis on the horizon: exactly half of the sphere integral.
//! let h0 = hemisphere_integral(lambda, 0.0, Route::Exact);
//! assert!((h0 - 0.5 * sphere_integral(lambda)).abs() < 1e-14);
//! // Upper + lower hemisphere = sphere.
//! let c = 0.3;
//! let sum = hemisphere_integral(lambda, c, Route::Exact) + hemisphere_integral(lambda, -c, Route::Exact);
//! assert!((sum - sphere_integral(lambda)).abs() < 1e-14);
//! // λ = 0: the lobe is the constant 1.
//! assert_eq!(hemisphere_integral(0.0, c, Route::Exact), 2.0 * PI);
//! assert_eq!(hemisphere_cosine_integral(0.0, c, Route::Fast), PI);
//! // The fast route agrees with the exact one to ~1e-5 of S(λ).
//! let fast = hemisphere_cosine_integral(lambda, c, Route::Fast);
//! let exact = hemisphere_cosine_integral(lambda, c, Route::Exact);
//! assert!((fast - exact).abs() < 1e-5 * sphere_integral(lambda));
//! ```

use std::f64::consts::{FRAC_PI_4, PI, TAU};
use std::sync::OnceLock;

use crate::special::{erf, i0e, i1e_over_x, integrate_panels, peak_breaks};

/// How the hemisphere integrals [`hemisphere_integral`] and [`hemisphere_cosine_integral`] are
/// evaluated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Route {
    /// Quadrature of the exact 1D reduction (THEORY §1.4).
    ///
    /// `H(λ,c) = 2π ∫_0^{π/2} exp(−2λ sin²((e−β)/2)) I0e(λ cosβ cos e) cos e de` (and the same
    /// with an extra `sin e` for `Hcos`), with `β = asin c` the axis elevation and `e` the
    /// elevation of `ω`. The range is split at 45° and the upper half is integrated in the polar
    /// angle (so that `sin`/`cos` of both the horizon and the pole are exact); each half uses
    /// 16-point Gauss–Legendre panels at the peak and at geometrically growing distances
    /// `2^{j−1} h` from it (`h = min(λ^{−1/2}, 1/(λ sin d))`, `d` the distance from the peak to the
    /// interval), cutting the tail beyond a 60-e-fold decay and skipping a half whose share is
    /// below 1e-17: 2–3 panels at small λ, at most 17 (272 integrand evaluations) at large λ.
    ///
    /// **Accuracy**, measured against an independent brute-force 2D Gauss–Legendre quadrature in
    /// `(elevation, azimuth)` without the Bessel reduction, λ ∈ [1e-4, 1e4] (17 values) ×
    /// elevation ∈ [−90°, 90°] (13 values), see `tests/sg_integrals.rs`: typically 1e-15
    /// relative; worst 5.6e-14 (`H`) and 6.7e-14 (`Hcos`), for values near `e^{−234}`. Against
    /// the closed special values of THEORY §1.4 for λ ∈ [1e-6, 1e6]: `H(λ,1)`, `H(λ,0)`,
    /// `Hcos(λ,1)` ≤ 5e-16; `H(λ,−1)` and `Hcos(λ,−1)` 5.8e-14 (values down to 1e-280); the
    /// complement identity `H(λ,c) + H(λ,−c) = S(λ)` to 5e-16 of `S`, the `Hcos` antisymmetry
    /// identity to 7e-16. The residual error is the conditioning of the exponential, not the
    /// quadrature: a value `≈ e^{−X}` carries a relative error ≈ `X · 1e-16`, and far below the
    /// horizon at large λ a relative perturbation `ε` of `c` itself changes `H` by ≈ `λ |c| ε`.
    ///
    /// Cost ≈ 4 µs per call for λ ≤ 1 (2–3 panels), ≈ 12 µs for λ ≥ 100.
    #[default]
    Exact,
    /// Render-time approximation: a residual table on top of Tokuyoshi's closed-form
    /// approximation (THEORY §1.5–1.6). One call costs one `erf` (two for λ < 72), one `expm1`,
    /// one `log10`, two square roots and a 4×4 bicubic (Catmull-Rom) lookup, without
    /// allocation: ≈ 60 ns per call, ≈ 150–200× cheaper than the exact route.
    ///
    /// **Method.** Both integrals are normalised by their closed-form pole values,
    /// `R = H/H(λ,1)` and `Rc = Hcos/Hcos(λ,1)`, and split into a base plus a tabulated residual:
    ///
    /// ```text
    /// t(c) = ½ + ½ erf(sT c)/erf(sT)                  (Tokuyoshi's sigmoid, sT(λ) as in THEORY §1.5)
    /// R  ≈ e^{−λ} + (1 − e^{−λ}) t(c)          + D_H(log10 λ, v)
    /// Rc ≈ c t(c) + Rc(λ,−1) (1 − t(c))        + D_C(log10 λ, v)
    /// Rc(λ,−1) = e^{−λ} (1 − e^{−λ} − λe^{−λ}) / (λ − 1 + e^{−λ})   (closed form)
    /// ```
    ///
    /// Both bases are exact at `c = ±1`. The table coordinate is the algebraic sigmoid
    /// `v = (z/√(6 + z²)) / (sT/√(6 + sT²))`, `z = sT c`, which concentrates nodes in the
    /// transition `|c| ≲ 1/√λ` without starving the tails.
    ///
    /// **Table.** `log10 λ ∈ [−3, 6]` at 16 nodes per decade (145) × 65 nodes in `v ∈ [−1, 1]`,
    /// plus one ghost node on every side: 2 tables × 147 × 67 `f32` = 78 792 bytes (77 KiB).
    /// Built from the exact route the first time the fast route is used (a `OnceLock`;
    /// ≈ 19 700 exact evaluations, ≈ 0.3 s in an optimised build, ≈ 1 s in an unoptimised
    /// one). Outside the table: for `λ < 1e-3` the second-order Taylor series in λ
    /// (relative error < 1e-9); for `λ > 1e6` the residual at `λ = 1e6` scaled by `√(1e6/λ)` (it
    /// decays like `λ^{−1/2}`), whose measured error keeps shrinking (below).
    ///
    /// **Accuracy**, measured against [`Route::Exact`] on 321 log-spaced `λ ∈ [1e-4, 1e4]` ×
    /// 361 axis elevations from −90° to 90° (0.5° steps):
    ///
    /// | integral | worst absolute error / `S(λ)` | worst relative error for `c ≥ 0` |
    /// |----------|--------------------------------|----------------------------------|
    /// | `H`      | 4.3e-6 (at λ ≈ 5)              | 4.6e-6                           |
    /// | `Hcos`   | 7.1e-6 (at λ ≈ 3)              | 3.4e-5 (at λ ≈ 3, `c = 0`)       |
    ///
    /// For `λ ∈ [1e4, 1e8]` the worst errors are 1.4e-9 (`H`) and 1.2e-7 (`Hcos`) of `S(λ)`;
    /// relative for `c ≥ 0`: 1.4e-9 and 1.2e-5 (`Hcos` at `c ≈ 0`, where it is smallest).
    /// `tests/sg_integrals.rs` asserts `|error| ≤ 1e-5 S(λ)` and relative errors (for `c ≥ 0`)
    /// ≤ 1e-5 (`H`) and 5e-5 (`Hcos`). Below the horizon only the absolute error is controlled:
    /// values that are tiny compared to `S(λ)` (lobe far below the horizon) are not relatively
    /// accurate; use [`Route::Exact`] if they matter. Results are clamped to
    /// `[0, H(λ,1)]` and `[0, Hcos(λ,1)]`.
    Fast,
}

/// The full-sphere integral `S(λ) = ∫_{S²} exp(λ(ω·a − 1)) dω = 2π (1 − e^{−2λ}) / λ`.
///
/// Equals `4π` at `λ = 0` and tends to 0 as `λ → ∞`; evaluated with `expm1`, so it is accurate to
/// a few ulps for every `λ ≥ 0`.
///
/// # Panics
///
/// In debug builds, if `lambda` is negative.
///
/// # Example
///
/// ```
/// use adaptive_bmc::hemisphere::sphere_integral;
/// use std::f64::consts::PI;
/// assert_eq!(sphere_integral(0.0), 4.0 * PI);
/// assert!((sphere_integral(1e-12) - 4.0 * PI).abs() < 1e-10);
/// assert!((sphere_integral(1e4) - 2.0 * PI / 1e4).abs() < 1e-18);
/// ```
#[must_use]
pub fn sphere_integral(lambda: f64) -> f64 {
    debug_assert!(
        lambda.is_nan() || lambda >= 0.0,
        "sharpness must be >= 0, got {lambda}"
    );
    if lambda < 1e-8 {
        // 2π(1 − e^{−2λ})/λ = 4π (1 − λ + 2λ²/3 − …)
        return 4.0 * PI * (1.0 - lambda * (1.0 - lambda * (2.0 / 3.0)));
    }
    if lambda == f64::INFINITY {
        return 0.0;
    }
    TAU * (-(-2.0 * lambda).exp_m1()) / lambda
}

/// The hemisphere integral `H(λ, c) = ∫_{ω·n ≥ 0} exp(λ(ω·a − 1)) dω` of a unit-amplitude
/// spherical Gaussian with sharpness `λ ≥ 0` and axis `a`, for `c = a·n` (clamped to `[−1, 1]`).
///
/// `H(0, c) = 2π`; `H(λ, 0) = S(λ)/2`; `0 < H ≤ S(λ)`. See [`Route`] for the evaluation routes
/// and their accuracy.
///
/// # Panics
///
/// In debug builds, if `lambda` is negative.
///
/// # Example
///
/// ```
/// use adaptive_bmc::hemisphere::{hemisphere_integral, Route};
/// use std::f64::consts::PI;
/// let lambda: f64 = 50.0;
/// // Axis at the pole: 2π (1 − e^{−λ}) / λ.
/// let pole = 2.0 * PI * (1.0 - (-lambda).exp()) / lambda;
/// assert!((hemisphere_integral(lambda, 1.0, Route::Exact) - pole).abs() < 1e-15 * pole);
/// ```
#[must_use]
pub fn hemisphere_integral(lambda: f64, c: f64, route: Route) -> f64 {
    match route {
        Route::Exact => exact(lambda, c, Kernel::Plain),
        Route::Fast => fast(lambda, c, false),
    }
}

/// The cosine-weighted hemisphere integral
/// `Hcos(λ, c) = ∫_{ω·n ≥ 0} exp(λ(ω·a − 1)) (n·ω) dω` of a unit-amplitude spherical Gaussian
/// with sharpness `λ ≥ 0` and axis `a`, for `c = a·n` (clamped to `[−1, 1]`).
///
/// `Hcos(0, c) = π`; `Hcos(λ, 1) = 2π [1/λ − (1 − e^{−λ})/λ²]`; `0 < Hcos < H`. See [`Route`] for
/// the evaluation routes and their accuracy.
///
/// # Panics
///
/// In debug builds, if `lambda` is negative.
///
/// # Example
///
/// ```
/// use adaptive_bmc::hemisphere::{hemisphere_cosine_integral, Route};
/// use std::f64::consts::PI;
/// // Antisymmetry: Hcos(λ,c) − Hcos(λ,−c) = 2πc [(1 + e^{−2λ})/λ − (1 − e^{−2λ})/λ²].
/// let (lambda, c): (f64, f64) = (3.0, 0.4);
/// let e = (-2.0 * lambda).exp();
/// let rhs = 2.0 * PI * c * ((1.0 + e) / lambda - (1.0 - e) / (lambda * lambda));
/// let lhs = hemisphere_cosine_integral(lambda, c, Route::Exact)
///     - hemisphere_cosine_integral(lambda, -c, Route::Exact);
/// assert!((lhs - rhs).abs() < 1e-14);
/// ```
#[must_use]
pub fn hemisphere_cosine_integral(lambda: f64, c: f64, route: Route) -> f64 {
    match route {
        Route::Exact => exact(lambda, c, Kernel::Cosine),
        Route::Fast => fast(lambda, c, true),
    }
}

/// `∂H/∂c (λ, c)` in closed form: `2π λ e^{−λ(1 − s)} I1e(λ s)/(λ s)`, `s = √(1 − c²)`.
///
/// Derivation: tilting the hemisphere relative to the lobe only moves its boundary, so
/// `∂H/∂β` is the horizon-circle integral `∮ G cos φ dφ = 2π e^{−λ} I1(λ s)`; `dβ/dc = 1/s`.
pub(crate) fn hemisphere_integral_dc(lambda: f64, c: f64) -> f64 {
    debug_assert!(
        lambda.is_nan() || lambda >= 0.0,
        "sharpness must be >= 0, got {lambda}"
    );
    if lambda == 0.0 || lambda == f64::INFINITY {
        return 0.0;
    }
    let c = c.clamp(-1.0, 1.0);
    let s = ((1.0 - c) * (1.0 + c)).sqrt();
    // 1 − s = c² / (1 + s), cancellation-free.
    TAU * lambda * (-lambda * c * c / (1.0 + s)).exp() * i1e_over_x(lambda * s)
}

/// `∂Hcos/∂c (λ, c) = 2π λ ∫_0^{π/2} exp(−2λ sin²((e−β)/2)) (I1e(x)/x) cos³e de`,
/// `x = λ cosβ cos e`.
///
/// Derivation: tilting the normal by `dβ` towards the axis leaves the boundary term zero (the
/// weight vanishes on the horizon) and changes the weight by the tangential moment
/// `∫_H G (t·ω) dω = 2π ∫ e^{…} I1(λ s cos e) cos²e de`; `dβ/dc = 1/s`. All terms are positive,
/// so the quadrature has no cancellation.
pub(crate) fn hemisphere_cosine_integral_dc(lambda: f64, c: f64) -> f64 {
    if lambda == 0.0 || lambda == f64::INFINITY {
        return 0.0;
    }
    lambda * exact(lambda, c, Kernel::CosineDerivative)
}

/// Which integrand the exact route integrates (all without the 2π of the azimuth, which
/// [`exact`] applies).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kernel {
    /// `H`: weight 1.
    Plain,
    /// `Hcos`: weight `n·ω`.
    Cosine,
    /// `∂Hcos/∂c / λ`: `I1e(x)/x · cos³e` instead of `I0e(x) · cos e`.
    CosineDerivative,
}

/// Exact route: `2π ∫_0^{π/2} …` split at 45°, lower half in elevation, upper half in polar
/// angle.
fn exact(lambda: f64, c: f64, kernel: Kernel) -> f64 {
    debug_assert!(
        lambda.is_nan() || lambda >= 0.0,
        "sharpness must be >= 0, got {lambda}"
    );
    if c.is_nan() || lambda.is_nan() {
        return f64::NAN;
    }
    if lambda == f64::INFINITY {
        return 0.0;
    }
    if lambda <= 0.0 {
        return match kernel {
            Kernel::Plain => TAU,
            Kernel::Cosine => PI,
            // 2π ∫_0^{π/2} ½ cos³e de (I1e(0)/0 = ½).
            Kernel::CosineDerivative => TAU / 3.0,
        };
    }
    let c = c.clamp(-1.0, 1.0);
    // cos β = sin γ, with β the axis elevation and γ its polar angle.
    let s = ((1.0 - c) * (1.0 + c)).sqrt();
    let beta = c.atan2(s);
    let gamma = s.atan2(c);
    // Skip a half whose exponential factor stays below e^{−skip} of the global peak: its share
    // is then < 1e-17 of the total (the bound allows for the I0e and Jacobian factors, which
    // are ≥ λ^{−5/2} at the peak up to a constant).
    let decay = |d: f64| {
        let x = (0.5 * d).sin();
        2.0 * lambda * x * x
    };
    let dist = |lo: f64, hi: f64| (lo - beta).max(beta - hi).max(0.0);
    let peak = decay(dist(0.0, 2.0 * FRAC_PI_4));
    let skip = 43.0 + 2.5 * lambda.ln_1p();
    // Both halves are parameterised by the offset w from the peak (`w = e − β` below the seam,
    // `w = θ − γ` above it). The seam sits at `w = ±(π/4 − β)` in both, computed once, so that a
    // peak on the seam is neither cut nor doubled by the rounding of `β + γ ≈ π/2` (which would
    // cost ≈ 1e-16 √λ relative).
    let seam = FRAC_PI_4 - beta;
    let lower = if decay(dist(0.0, FRAC_PI_4)) - peak >= skip {
        0.0
    } else {
        half_integral(lambda, s, beta, -beta, seam, false, kernel)
    };
    let upper = if decay(dist(FRAC_PI_4, 2.0 * FRAC_PI_4)) - peak >= skip {
        0.0
    } else {
        half_integral(lambda, s, gamma, -gamma, -seam, true, kernel)
    };
    TAU * (lower + upper)
}

/// The integral over one half (≈ 45°) of the reduced integrand in the variable `t` (elevation if
/// `!polar`, polar angle if `polar`), whose exponential factor peaks at `t = p`; the half is
/// `t − p ∈ [w_lo, w_hi]`.
///
/// The integration variable is the offset `u` from the peak clamped into the half (`w0`), so
/// that `t − p = u + w0` is exact however narrow the peak (λ up to 1e300).
fn half_integral(
    lambda: f64,
    s: f64,
    p: f64,
    w_lo: f64,
    w_hi: f64,
    polar: bool,
    kernel: Kernel,
) -> f64 {
    let w0 = w_lo.max(w_hi.min(0.0));
    let t0 = p + w0;
    let delta = w0; // 0 if the peak is inside
    let mut h = 1.0 / lambda.sqrt();
    if delta != 0.0 {
        // The integrand decays from t0 at rate λ sin|δ|.
        let r = 1.0 / (lambda * delta.abs().sin());
        if r < h {
            h = r;
        }
    }
    let half_sq = |u: f64| {
        let x = (0.5 * (u + delta)).sin();
        x * x
    };
    let base = half_sq(0.0);
    let drop = |u: f64| 2.0 * lambda * (half_sq(u) - base);
    let mut lo = w_lo - w0;
    let mut hi = w_hi - w0;
    let mut breaks = peak_breaks(0.0, h, lo, hi);
    // Keep a break only while the exponential factor at the previous (inner) break has decayed by
    // less than TAIL e-folds, and cut the interval at the outermost break if the factor has
    // decayed by TAIL there: the Gaussian (or exponential) tail beyond is below e^{−TAIL} ≈ 1e-26
    // of the peak.
    const TAIL: f64 = 60.0;
    breaks.retain(|&u| drop(0.5 * u) < TAIL);
    if let Some(&first) = breaks.first() {
        if first < 0.0 && drop(first) >= TAIL {
            lo = first;
        }
    }
    if let Some(&last) = breaks.last() {
        if last > 0.0 && drop(last) >= TAIL {
            hi = last;
        }
    }
    let ls = lambda * s;
    integrate_panels(
        |u| {
            let t = t0 + u;
            let (st, ct) = t.sin_cos();
            let (jac, cosw) = if polar { (st, ct) } else { (ct, st) };
            let ex = (-2.0 * lambda * half_sq(u)).exp();
            let x = ls * jac;
            match kernel {
                Kernel::Plain => ex * i0e(x) * jac,
                Kernel::Cosine => ex * i0e(x) * jac * cosw,
                Kernel::CosineDerivative => ex * i1e_over_x(x) * jac * jac * jac,
            }
        },
        lo,
        hi,
        &breaks,
    )
}

// ------------------------------------------------------------------------------------------------
// Fast route
// ------------------------------------------------------------------------------------------------
//
// Both integrals are normalised by their pole value, `R = H/H(λ,1)`, `Rc = Hcos/Hcos(λ,1)`, and
// written as a cheap base approximation plus a tabulated residual:
//
//   t(c)   = ½ + ½ erf(sT c)/erf(sT)                       (Tokuyoshi's sigmoid, exact at c = ±1)
//   R      ≈ e^{−λ} + (1 − e^{−λ}) t          + D_H(log10 λ, v)
//   Rc     ≈ c t + Rc(λ,−1) (1 − t)           + D_C(log10 λ, v)
//
// with `Rc(λ,−1) = e^{−λ}(1 − e^{−λ}(1+λ))/(λ − 1 + e^{−λ})` in closed form, so both bases are
// exact at c = ±1. The table coordinate is the algebraic sigmoid
// `v = (z/√(κ+z²)) / (sT/√(κ+sT²))`, `z = sT c`, which puts nodes in the transition
// |c| ≲ 1/√λ without starving the tails. Both residuals are smooth in (log10 λ, v) and decay
// like λ^{-1/2} for large λ, which is how they are extrapolated above the table.

/// Tokuyoshi's coefficients for `sT(λ)` (THEORY §1.5).
const TOK_A: f64 = 0.651_732_882_690_705_6;
const TOK_B: f64 = 1.341_828_003_314_128_8;
const TOK_C: f64 = 7.221_668_779_895_671;

/// Below this sharpness the fast route uses the second-order Taylor series in λ.
const FAST_LAMBDA_MIN: f64 = 1e-3;
/// Table range in `log10 λ`.
const TABLE_L_MIN: f64 = -3.0;
const TABLE_L_MAX: f64 = 6.0;
const TABLE_LAMBDA_MAX: f64 = 1e6;
/// Nodes per decade of λ.
const TABLE_PER_DECADE: usize = 16;
/// Nodes along the `v` axis (`v ∈ [−1, 1]`).
const TABLE_NV: usize = 65;
/// Shape of the `v` coordinate, `v ∝ z / √(κ + z²)`, `z = sT c`.
const KAPPA: f64 = 6.0;
/// `sT` above which `erf(sT) = 1` in double precision.
const ERF_SATURATED: f64 = 6.0;

const TABLE_NL: usize = ((TABLE_L_MAX - TABLE_L_MIN) as usize) * TABLE_PER_DECADE + 1;
const TABLE_DL: f64 = 1.0 / TABLE_PER_DECADE as f64;
const TABLE_DV: f64 = 2.0 / (TABLE_NV - 1) as f64;
const TABLE_STRIDE: usize = TABLE_NV + 2;
const TABLE_ROWS: usize = TABLE_NL + 2;

/// Tokuyoshi's scale `sT(λ) = λ √((λ/2 + A)/(λ² + Bλ + C))`, overflow-free.
#[inline]
fn tokuyoshi_scale(lambda: f64) -> f64 {
    if lambda <= 1.0 {
        lambda * ((0.5 * lambda + TOK_A) / ((lambda + TOK_B) * lambda + TOK_C)).sqrt()
    } else {
        let r = 1.0 / lambda;
        (0.5 * lambda * (1.0 + 2.0 * TOK_A * r) / ((TOK_C * r + TOK_B) * r + 1.0)).sqrt()
    }
}

/// Per-λ quantities of the fast route (λ ≥ [`FAST_LAMBDA_MIN`], finite).
#[derive(Clone, Copy, Debug)]
struct FastLambda {
    lambda: f64,
    /// `sT(λ)`.
    st: f64,
    /// `sT²`.
    st2: f64,
    /// `e^{−λ} − 1`.
    em1: f64,
    /// `1/erf(sT)`.
    inv: f64,
}

impl FastLambda {
    #[inline]
    fn new(lambda: f64) -> Self {
        let st = tokuyoshi_scale(lambda);
        Self {
            lambda,
            st,
            st2: st * st,
            em1: (-lambda).exp_m1(),
            inv: if st < ERF_SATURATED {
                1.0 / erf(st)
            } else {
                1.0
            },
        }
    }

    /// Table coordinate `v(c) = (z/√(κ+z²)) / (sT/√(κ+sT²))`, `z = sT c`.
    #[inline]
    fn v_of_c(&self, c: f64) -> f64 {
        let z = self.st * c;
        (c * ((KAPPA + self.st2) / z.mul_add(z, KAPPA)).sqrt()).clamp(-1.0, 1.0)
    }

    /// Inverse of [`Self::v_of_c`].
    fn c_of_v(&self, v: f64) -> f64 {
        (v * (KAPPA / (KAPPA + self.st2 * (1.0 - v * v))).sqrt()).clamp(-1.0, 1.0)
    }

    /// Tokuyoshi's sigmoid `t(c) = ½ + ½ erf(sT c)/erf(sT)`.
    #[inline]
    fn sigmoid(&self, c: f64) -> f64 {
        0.5 + 0.5 * erf(self.st * c) * self.inv
    }

    /// `H(λ, 1) = 2π (1 − e^{−λ})/λ`.
    #[inline]
    fn h_pole(&self) -> f64 {
        TAU * -self.em1 / self.lambda
    }

    /// `Hcos(λ, 1) = 2π (λ − 1 + e^{−λ})/λ²` (relative cancellation error ≤ 2e-13 for λ ≥ 1e-3).
    #[inline]
    fn hcos_pole(&self) -> f64 {
        TAU * (self.lambda + self.em1) / (self.lambda * self.lambda)
    }

    /// Base of `R = H/H(λ,1)` for the sigmoid value `t`.
    #[inline]
    fn base_h(&self, t: f64) -> f64 {
        let emx = 1.0 + self.em1;
        emx - self.em1 * t
    }

    /// Base of `Rc = Hcos/Hcos(λ,1)` at `c` for the sigmoid value `t`.
    #[inline]
    fn base_hcos(&self, c: f64, t: f64) -> f64 {
        let emx = 1.0 + self.em1;
        // Rc(λ,−1) = Hcos(λ,−1)/Hcos(λ,1) = e^{−λ}(1 − e^{−λ} − λ e^{−λ})/(λ − 1 + e^{−λ}).
        let rcm = emx * (-self.em1 - self.lambda * emx) / (self.lambda + self.em1);
        c * t + rcm * (1.0 - t)
    }
}

/// A bicubic Catmull-Rom table over `(log10 λ, v)`, padded with one ghost node on every side.
struct Table {
    /// Row-major `TABLE_ROWS × TABLE_STRIDE` values, row = λ node.
    data: Vec<f32>,
}

/// Both residual tables of the fast route.
struct FastTables {
    h: Table,
    hcos: Table,
}

fn fast_tables() -> &'static FastTables {
    static TABLES: OnceLock<FastTables> = OnceLock::new();
    TABLES.get_or_init(build_tables)
}

/// Builds both tables from the exact route (≈ 19 000 exact evaluations, ≈ 0.1 s optimised).
fn build_tables() -> FastTables {
    let mut dh = vec![0.0f64; TABLE_STRIDE];
    let mut dc = vec![0.0f64; TABLE_STRIDE];
    let mut h = Vec::with_capacity(TABLE_ROWS * TABLE_STRIDE);
    let mut hcos = Vec::with_capacity(TABLE_ROWS * TABLE_STRIDE);
    for i in 0..TABLE_ROWS {
        let l = TABLE_L_MIN + (i as f64 - 1.0) * TABLE_DL;
        let fl = FastLambda::new(10f64.powf(l));
        let (hp, hcp) = (fl.h_pole(), fl.hcos_pole());
        for j in 1..=TABLE_NV {
            let v = -1.0 + (j as f64 - 1.0) * TABLE_DV;
            let c = fl.c_of_v(v);
            let t = fl.sigmoid(c);
            dh[j] = exact(fl.lambda, c, Kernel::Plain) / hp - fl.base_h(t);
            dc[j] = exact(fl.lambda, c, Kernel::Cosine) / hcp - fl.base_hcos(c, t);
        }
        for d in [&mut dh, &mut dc] {
            // Quadratic extrapolation into the ghost columns.
            d[0] = 3.0 * d[1] - 3.0 * d[2] + d[3];
            let e = TABLE_NV + 1;
            d[e] = 3.0 * d[e - 1] - 3.0 * d[e - 2] + d[e - 3];
        }
        h.extend(dh.iter().map(|&x| x as f32));
        hcos.extend(dc.iter().map(|&x| x as f32));
    }
    FastTables {
        h: Table { data: h },
        hcos: Table { data: hcos },
    }
}

/// Catmull-Rom weights for the fractional position `t ∈ [0, 1]` between nodes 1 and 2 of a
/// 4-node stencil.
#[inline]
fn catmull_rom(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        0.5 * (-t3 + 2.0 * t2 - t),
        0.5 * (3.0 * t3 - 5.0 * t2 + 2.0),
        0.5 * (-3.0 * t3 + 4.0 * t2 + t),
        0.5 * (t3 - t2),
    ]
}

impl Table {
    /// Interpolated value at `(l, v)`, `l` and `v` clamped to the table range.
    #[inline]
    fn lookup(&self, l: f64, v: f64) -> f64 {
        let fl = ((l - TABLE_L_MIN) * TABLE_PER_DECADE as f64).clamp(0.0, (TABLE_NL - 1) as f64);
        let il = (fl as usize).min(TABLE_NL - 2);
        let tl = fl - il as f64;
        let fv = ((v + 1.0) * (0.5 * (TABLE_NV - 1) as f64)).clamp(0.0, (TABLE_NV - 1) as f64);
        let iv = (fv as usize).min(TABLE_NV - 2);
        let tv = fv - iv as f64;
        let wl = catmull_rom(tl);
        let wv = catmull_rom(tv);
        // Unpadded node (il, iv) is padded (il + 1, iv + 1): the stencil starts at padded (il, iv).
        let mut acc = 0.0;
        for (a, wa) in wl.iter().enumerate() {
            let start = (il + a) * TABLE_STRIDE + iv;
            let row = &self.data[start..start + 4];
            let r = wv[0] * f64::from(row[0])
                + wv[1] * f64::from(row[1])
                + wv[2] * f64::from(row[2])
                + wv[3] * f64::from(row[3]);
            acc += wa * r;
        }
        acc
    }
}

/// Second-order Taylor series of `H` and `Hcos` in λ (used by the fast route for λ < 1e-3;
/// relative error < 3e-9 there).
#[inline]
fn small_lambda_series(lambda: f64, c: f64, cosine: bool) -> f64 {
    if cosine {
        // π − λ(π − 2πc/3) + λ²/2 (5π/4 + πc²/4 − 4πc/3)
        PI * (1.0 - lambda * (1.0 - 2.0 * c / 3.0)
            + 0.5 * lambda * lambda * (1.25 + 0.25 * c * c - 4.0 * c / 3.0))
    } else {
        // 2π − λ(2π − πc) + λ²/2 (8π/3 − 2πc)
        PI * (2.0 - lambda * (2.0 - c) + lambda * lambda * (4.0 / 3.0 - c))
    }
}

fn fast(lambda: f64, c: f64, cosine: bool) -> f64 {
    debug_assert!(
        lambda.is_nan() || lambda >= 0.0,
        "sharpness must be >= 0, got {lambda}"
    );
    if c.is_nan() || lambda.is_nan() {
        return f64::NAN;
    }
    let c = c.clamp(-1.0, 1.0);
    if lambda < FAST_LAMBDA_MIN {
        return small_lambda_series(lambda.max(0.0), c, cosine);
    }
    if lambda == f64::INFINITY {
        return 0.0;
    }
    let tables = fast_tables();
    let fl = FastLambda::new(lambda);
    let t = fl.sigmoid(c);
    let v = fl.v_of_c(c);
    let l = lambda.log10();
    let (table, pole, base) = if cosine {
        (&tables.hcos, fl.hcos_pole(), fl.base_hcos(c, t))
    } else {
        (&tables.h, fl.h_pole(), fl.base_h(t))
    };
    let mut d = table.lookup(l, v);
    if l > TABLE_L_MAX {
        // The residual decays like λ^{-1/2} (leading correction to the Gaussian limit).
        d *= (TABLE_LAMBDA_MAX / lambda).sqrt();
    }
    pole * (base + d).clamp(0.0, 1.0)
}

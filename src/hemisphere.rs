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
//! * [`Route::Fast`] — a piecewise Chebyshev table (degree 11 × 11, f64) of the residual of
//!   Tokuyoshi's (2022) closed-form approximation (THEORY §1.5), for render time. Error ≤ 1e-12
//!   relative (measured worst 4.5e-13), with the closed full-sphere forms for lobes provably
//!   clear of the horizon; ≈ 650 instructions per table call (≈ 350 where the CPU has AVX2 and
//!   FMA, ≈ 200 per lobe in the batched kernel means), ≈ 20 for the closed form, instead of
//!   ≈ 66 000.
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
//! // The fast route agrees with the exact one to 1e-12.
//! let fast = hemisphere_cosine_integral(lambda, c, Route::Fast);
//! let exact = hemisphere_cosine_integral(lambda, c, Route::Exact);
//! assert!((fast - exact).abs() < 1e-12 * exact);
//! ```

use std::f64::consts::{FRAC_PI_4, PI, TAU};
use std::sync::OnceLock;

use glam::DVec3;

use crate::special::{i0e, i1e_over_x, integrate_panels, peak_breaks};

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
    /// Render-time evaluation: a piecewise Chebyshev table of the residual of Tokuyoshi's
    /// closed-form approximation (THEORY §1.5–1.6), accurate to 1e-12. A lobe provably clear of
    /// the horizon (axis `c > 0` with `λc² ≥ 66`, and `c ≥ 1/16` for `Hcos`) takes the
    /// full-sphere closed form `2π/λ` or `2πc(λ − 1)/λ²` instead (its share below the horizon
    /// is < 4.7e-15 resp. < 7.6e-14 of the value; bound and test in `tests/sg_integrals.rs`).
    /// A table call costs one `log10` (one `expm1` for λ ≤ 40), a rational sigmoid, square roots
    /// and a 12 × 12 Chebyshev sum, without allocation: ≈ 650 instructions (callgrind, about
    /// 100× fewer than the exact route); where the CPU has AVX2 and FMA (detected at run time)
    /// the sum runs in 4-lane registers with fused multiply-adds, ≈ 350, and the results may
    /// differ from the portable build's in the last bits.
    ///
    /// **Method.** Both integrals are normalised by their closed-form pole values,
    /// `R = H/H(λ,1)` and `Rc = Hcos/Hcos(λ,1)`, and split into a base plus a tabulated residual:
    ///
    /// ```text
    /// t(c) = ½ + ½ E(sT c)/E(sT)                      (Tokuyoshi's sigmoid, sT(λ) as in THEORY §1.5)
    /// R  = e^{−λ} + (1 − e^{−λ}) t(c)          + D_H(log10 λ, v)
    /// Rc = c t(c) + Rc(λ,−1) (1 − t(c))        + D_C(log10 λ, v)
    /// Rc(λ,−1) = e^{−λ} (1 − e^{−λ} − λe^{−λ}) / (λ − 1 + e^{−λ})   (closed form)
    /// ```
    ///
    /// `E` is a smooth rational stand-in for `erf` (Abramowitz & Stegun 7.1.28, within 3e-7 of
    /// `erf`, no transcendental call): only the residual against the base is tabulated, so the
    /// base needs to be smooth, not exact.
    ///
    /// The table coordinate is the algebraic sigmoid `v = (z/√(6 + z²)) / (sT/√(6 + sT²))`,
    /// `z = sT c`, which concentrates resolution in the transition `|c| ≲ 1/√λ`. The residuals
    /// are entire functions of `(λ, c)`, smooth in `(log10 λ, v)`, and are interpolated by
    /// tensor-product Chebyshev polynomials of degree 11 in each variable on
    /// 44 × 16 cells (`log10 λ ∈ [−3, 8]` in quarter decades × 16 equal cells in `v ∈ [−1, 1]`),
    /// f64 coefficients, 1152 bytes per cell and table. Each cell is computed from the exact
    /// route at its 144 Chebyshev–Gauss nodes the first time a call lands in it (a `OnceLock`
    /// per cell; ≈ 1–3 ms in an optimised build), so a scene pays for the sharpness range it
    /// uses: one shading point touches a few cells (its λ are close). [`prepare_fast_route`]
    /// computes all 2 × 704 cells (1.6 MB, ≈ 1–2 s). Outside the table (`λ < 1e-3` or
    /// `λ ≥ 1e8`) the fast route is the exact route (or the closed form above the horizon).
    ///
    /// **Accuracy of the integrals**, measured against [`Route::Exact`] on 321 log-spaced
    /// `λ ∈ [1e-4, 1e4]` × 361 axis elevations, plus 81 + 41 values of `λ` up to 1e8
    /// (`fast_route_dense_measurement` in `tests/sg_integrals.rs`, which also runs a 161 × 181 and
    /// a 33 × 61 grid and a comparison with an independent 2D brute-force quadrature):
    /// worst absolute error 4.5e-13 of `S(λ)` (`H`) and 1.3e-13 (`Hcos`); relative error for
    /// `c ≥ 0` 4.5e-13 (`H`) and 3.9e-13 (`Hcos`). The tests assert 1e-12 for all four (2e-12
    /// against the brute-force reference). Below the horizon the absolute bound holds; values
    /// that are tiny compared to `S(λ)` (a sharp lobe far below the horizon) are not relatively
    /// accurate. Every kernel embedding of a measure whose lobes lie above the horizon has
    /// `c ≥ 0` (the product of two SGs with axes above the horizon has its axis above it).
    ///
    /// **Accuracy of the estimates.** BMC weights `w = Q⁻¹ z` amplify an error `δz` of the
    /// embeddings: to first order `Î_fast − Î_exact = δzᵀ Q⁻¹ (Y − F̄) + δĪ`, so with
    /// `|δz_i| ≤ ε z_i` (ε = 1e-12, `c ≥ 0`) the estimate moves by at most
    /// `ε (Σ_i |z_i α_i| + |Ī|)`, `α = Q⁻¹ (Y − F̄)`. Measured (`tests/fast_route_estimates.rs`:
    /// 160 plans over ℓ ∈ {0.2, 0.35, 0.797, 2.46}, σn ∈ {1e-3, 1e-2} σf, Sobol/Fibonacci sets
    /// of 16, 40, 80 and 10 + 70 points, cond Q up to 7.3e7, diffuse, an unnormalised glossy
    /// SG and Phong m = 10…1000 up to 85° views; plus the on-the-fly glossy path over both levels
    /// and views to grazing): the estimate with the fast route differs from the exact route's
    /// by at most **4.0e-9** relative (plans) and **1.4e-8** (on-the-fly glossy); the tests
    /// assert 1e-6. Variances `V_l = V0 − |ẑ|²` agree to 4e-10 relative at `V_l/V0 ≈ 1e-6`.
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

/// [`hemisphere_integral`] (or, with `cosine`, [`hemisphere_cosine_integral`]) of many
/// `(λ, c)` pairs at once: `out[i] = H(lambda[i], cs[i])` (`Hcos`). On [`Route::Fast`], where
/// the CPU has AVX2 and FMA, four pairs at a time in 4-lane registers, with the same values as
/// the scalar calls bit for bit (unit test); otherwise one scalar call per pair. The CPU
/// dispatch is made once per batch, so a caller with many lobes per shading point (an
/// SG-mixture prior against a measure: [`SgMeasure::sg_integrals`](crate::measure::SgMeasure::sg_integrals))
/// pays it once.
///
/// # Panics
///
/// If `lambda`, `cs` and `out` differ in length.
///
/// # Example
///
/// ```
/// use adaptive_bmc::hemisphere::{hemisphere_cosine_integral, hemisphere_integrals, Route};
/// let (lambda, cs) = ([0.0, 3.0, 80.0, 500.0, 2.0], [1.0, 0.4, -0.05, 0.7, -1.0]);
/// let mut out = [0.0; 5];
/// hemisphere_integrals(true, &lambda, &cs, Route::Fast, &mut out);
/// for i in 0..5 {
///     assert_eq!(out[i], hemisphere_cosine_integral(lambda[i], cs[i], Route::Fast));
/// }
/// ```
pub fn hemisphere_integrals(
    cosine: bool,
    lambda: &[f64],
    cs: &[f64],
    route: Route,
    out: &mut [f64],
) {
    assert!(
        lambda.len() == cs.len() && cs.len() == out.len(),
        "hemisphere_integrals: slices of different lengths"
    );
    if route == Route::Fast {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA.
            #[allow(unsafe_code)]
            return unsafe { fast_batch_avx2(cosine, lambda, cs, out) };
        }
    }
    let kernel = if cosine {
        Kernel::Cosine
    } else {
        Kernel::Plain
    };
    for ((o, &l), &c) in out.iter_mut().zip(lambda).zip(cs) {
        *o = match route {
            Route::Exact => exact(l, c, kernel),
            Route::Fast => fast_impl::<false>(l, c, cosine),
        };
    }
}

/// [`hemisphere_integrals`] on the fast route, compiled for AVX2 and FMA (callable only where
/// the CPU has them): [`fast_x4`] on each full group of four, [`fast_impl`] on the rest.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fast_batch_avx2(cosine: bool, lambda: &[f64], cs: &[f64], out: &mut [f64]) {
    let n4 = out.len() / 4 * 4;
    let (out4, rest) = out.split_at_mut(n4);
    for ((o, l), c) in out4
        .chunks_exact_mut(4)
        .zip(lambda.chunks_exact(4))
        .zip(cs.chunks_exact(4))
    {
        o.copy_from_slice(&fast_x4(cosine, l, c));
    }
    for ((o, &l), &c) in rest.iter_mut().zip(&lambda[n4..]).zip(&cs[n4..]) {
        *o = fast_impl::<true>(l, c, cosine);
    }
}

/// Computes every cell of the [`Route::Fast`] tables now (≈ 1–2 s once per process in an
/// optimised build, ≈ 20 s unoptimised) instead of on first use; later calls return at once.
/// Thread-safe. Without it each cell (≈ 1–3 ms) is computed when a call first needs it, so
/// a renderer pays only for the cells its sharpness range touches.
///
/// # Example
///
/// ```
/// use adaptive_bmc::hemisphere::{hemisphere_integral, prepare_fast_route, Route};
/// prepare_fast_route();
/// assert!(hemisphere_integral(3.0, 0.5, Route::Fast) > 0.0);
/// ```
pub fn prepare_fast_route() {
    let t = fast_tables();
    t.h.fill();
    t.hcos.fill();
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
//   t(c)   = ½ + ½ E(sT c)/E(sT)                           (Tokuyoshi's sigmoid, exact at c = ±1)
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

/// Table range in `log10 λ`; outside it the fast route evaluates the exact route.
const TABLE_L_MIN: f64 = -3.0;
const TABLE_L_MAX: f64 = 8.0;
/// Chebyshev cells per decade of λ.
const CELLS_PER_DECADE: usize = 4;
/// Chebyshev cells along the `v` axis (`v ∈ [−1, 1]`).
const V_CELLS: usize = 16;
/// Chebyshev nodes per axis and cell (polynomial degree + 1).
const NODES: usize = 12;
/// Shape of the `v` coordinate, `v ∝ z / √(κ + z²)`, `z = sT c`.
const KAPPA: f64 = 6.0;
/// `sT` above which `E(sT) = 1` in double precision (`E` = [`smooth_erf`]).
const ERF_SATURATED: f64 = 6.0;

const L_CELLS: usize = ((TABLE_L_MAX - TABLE_L_MIN) as usize) * CELLS_PER_DECADE;
const CELL_LEN: usize = NODES * NODES;

/// `a·b + c`: fused (one rounding) when `FMA` (only instantiated in the AVX2/FMA build of the
/// fast route), else a product and a sum, as the portable build has always computed it.
#[inline(always)]
fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// The coefficients of [`smooth_erf`]'s polynomial (shared by its 4-lane copy).
const SMOOTH_ERF_A: [f64; 6] = [
    0.070_523_078_4,
    0.042_282_012_3,
    0.009_270_527_2,
    0.000_152_014_3,
    0.000_276_567_2,
    0.000_043_063_8,
];

/// A cheap smooth stand-in for `erf` in the fast route's base sigmoid: Abramowitz & Stegun
/// 7.1.28, `1 − (1 + a₁x + … + a₆x⁶)^{−16}` for `x ≥ 0` (odd extension), within 3e-7 of `erf`.
/// The base only has to be smooth on each table cell (cell edges include `v = 0`) and the same
/// at build and lookup: the table holds the residual against it.
/// With `FMA`, the polynomial's Horner steps are fused.
#[inline(always)]
fn smooth_erf<const FMA: bool>(x: f64) -> f64 {
    const A: [f64; 6] = SMOOTH_ERF_A;
    let y = x.abs();
    // q = p − 1 and 1 − p^{−16} = q (p + 1)(p² + 1)(p⁴ + 1)(p⁸ + 1)/p¹⁶: no cancellation near 0.
    let q = y * madd::<FMA>(
        y,
        madd::<FMA>(
            y,
            madd::<FMA>(y, madd::<FMA>(y, madd::<FMA>(y, A[5], A[4]), A[3]), A[2]),
            A[1],
        ),
        A[0],
    );
    let p = 1.0 + q;
    let p2 = p * p;
    let p4 = p2 * p2;
    let p8 = p4 * p4;
    let e = if p8 < 1e150 {
        (q * (p + 1.0) * (p2 + 1.0) * ((p4 + 1.0) * (p8 + 1.0) / (p8 * p8))).min(1.0)
    } else {
        1.0
    };
    e.copysign(x)
}

/// `log10 x` for the fast route's table coordinate, without a libm call (≈ 35 instructions
/// instead of ≈ 90): `x = 2^e m` with `m ∈ [√½, √2)`, `ln m = 2 atanh s`, `s = (m − 1)/(m + 1)`,
/// `|s| ≤ 0.1716`, by its series to `s¹⁹` (truncation < 1e-16 relative). Within a few ulp of
/// `log10` for positive normal `x` (≤ 4e-15 absolute over the table range, where it matters only
/// through the Chebyshev coordinate: the residual's slope is O(1), far below the table's 1e-12);
/// zero, subnormals and infinity give values far outside the table range, which the caller sends
/// to the exact route.
/// With `FMA`, the series' Horner steps are fused.
#[inline(always)]
fn log10_table<const FMA: bool>(x: f64) -> f64 {
    let bits = x.to_bits();
    let mut e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let mut m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    if m > std::f64::consts::SQRT_2 {
        m *= 0.5;
        e += 1;
    }
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    // 1/3 + s²/5 + … + s¹⁶/19 by Horner, from the innermost term out.
    const INV_ODD: [f64; 9] = [
        1.0 / 3.0,
        1.0 / 5.0,
        1.0 / 7.0,
        1.0 / 9.0,
        1.0 / 11.0,
        1.0 / 13.0,
        1.0 / 15.0,
        1.0 / 17.0,
        1.0 / 19.0,
    ];
    let mut p = INV_ODD[8];
    for &k in INV_ODD[..8].iter().rev() {
        p = madd::<FMA>(s2, p, k);
    }
    let ln_m = madd::<FMA>(2.0 * s * s2, p, 2.0 * s);
    madd::<FMA>(
        e as f64,
        std::f64::consts::LOG10_2,
        ln_m * std::f64::consts::LOG10_E,
    )
}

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

/// Per-λ quantities of the fast route (λ inside the table range).
#[derive(Clone, Copy, Debug)]
struct FastLambda {
    lambda: f64,
    /// `sT(λ)`.
    st: f64,
    /// `sT²`.
    st2: f64,
    /// `e^{−λ} − 1`.
    em1: f64,
    /// `1/E(sT)`.
    inv: f64,
}

impl FastLambda {
    #[inline]
    fn new(lambda: f64) -> Self {
        Self::new_with::<false>(lambda)
    }

    /// [`Self::new`], with [`smooth_erf`]'s Horner steps fused when `FMA`.
    #[inline(always)]
    fn new_with<const FMA: bool>(lambda: f64) -> Self {
        let st = tokuyoshi_scale(lambda);
        Self {
            lambda,
            st,
            st2: st * st,
            // e^{−λ} − 1 rounds to −1 for λ > 38 (e^{−38} < 2^{−54}): the same value, no call.
            // The FMA build takes the fused polynomial (within 2 ε of libm's, shared with
            // the 4-lane route).
            em1: if lambda > 40.0 {
                -1.0
            } else if FMA {
                expm1_fused(-lambda)
            } else {
                (-lambda).exp_m1()
            },
            inv: if st < ERF_SATURATED {
                1.0 / smooth_erf::<FMA>(st)
            } else {
                1.0
            },
        }
    }

    /// Table coordinate `v(c) = (z/√(κ+z²)) / (sT/√(κ+sT²))`, `z = sT c`.
    #[inline]
    fn v_of_c(&self, c: f64) -> f64 {
        let z = self.st * c;
        (c * ((KAPPA + self.st2) / (z * z + KAPPA)).sqrt()).clamp(-1.0, 1.0)
    }

    /// Inverse of [`Self::v_of_c`].
    fn c_of_v(&self, v: f64) -> f64 {
        (v * (KAPPA / (KAPPA + self.st2 * (1.0 - v * v))).sqrt()).clamp(-1.0, 1.0)
    }

    /// Tokuyoshi's sigmoid `t(c) = ½ + ½ E(sT c)/E(sT)`, `E` = [`smooth_erf`].
    #[inline]
    fn sigmoid(&self, c: f64) -> f64 {
        self.sigmoid_with::<false>(c)
    }

    /// [`Self::sigmoid`], with [`smooth_erf`]'s Horner steps fused when `FMA`.
    #[inline(always)]
    fn sigmoid_with<const FMA: bool>(&self, c: f64) -> f64 {
        0.5 + 0.5 * smooth_erf::<FMA>(self.st * c) * self.inv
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

/// One Chebyshev cell: `NODES × NODES` coefficients, row = the `log10 λ` degree.
type Cell = [f64; CELL_LEN];

/// A tensor-product Chebyshev table over `(log10 λ, v)`: `L_CELLS × V_CELLS` cells, each
/// computed from the exact route on first use.
struct Table {
    kernel: Kernel,
    cells: Vec<OnceLock<Box<Cell>>>,
}

/// Both residual tables of the fast route.
struct FastTables {
    h: Table,
    hcos: Table,
}

fn fast_tables() -> &'static FastTables {
    static TABLES: OnceLock<FastTables> = OnceLock::new();
    TABLES.get_or_init(|| {
        let empty = |kernel| Table {
            kernel,
            cells: (0..L_CELLS * V_CELLS).map(|_| OnceLock::new()).collect(),
        };
        FastTables {
            h: empty(Kernel::Plain),
            hcos: empty(Kernel::Cosine),
        }
    })
}

/// `cos(π a (k + ½)/NODES)` for `a, k < NODES`: the Chebyshev polynomials at the Chebyshev–Gauss
/// nodes `x_k = cos(π (k + ½)/NODES)` (`x_k` itself is row 1).
fn chebyshev_matrix() -> &'static [[f64; NODES]; NODES] {
    static M: OnceLock<[[f64; NODES]; NODES]> = OnceLock::new();
    M.get_or_init(|| {
        let mut m = [[0.0; NODES]; NODES];
        for (a, row) in m.iter_mut().enumerate() {
            for (k, x) in row.iter_mut().enumerate() {
                *x = (PI * a as f64 * (k as f64 + 0.5) / NODES as f64).cos();
            }
        }
        m
    })
}

/// The coefficients of cell `(il, iv)` of the residual of `kernel` ([`Kernel::Plain`] or
/// [`Kernel::Cosine`]): `NODES²` exact evaluations at the Chebyshev–Gauss nodes, then the
/// discrete Chebyshev transform in both variables.
fn build_cell(kernel: Kernel, il: usize, iv: usize) -> Box<Cell> {
    let t = chebyshev_matrix();
    let dl = 1.0 / CELLS_PER_DECADE as f64;
    let dv = 2.0 / V_CELLS as f64;
    let mut r = [[0.0; NODES]; NODES];
    for (k, &xl) in t[1].iter().enumerate() {
        let l = TABLE_L_MIN + dl * (il as f64 + 0.5 + 0.5 * xl);
        let fl = FastLambda::new(10f64.powf(l));
        for (j, &xv) in t[1].iter().enumerate() {
            let v = -1.0 + dv * (iv as f64 + 0.5 + 0.5 * xv);
            let c = fl.c_of_v(v);
            let s = fl.sigmoid(c);
            r[k][j] = if kernel == Kernel::Cosine {
                exact(fl.lambda, c, kernel) / fl.hcos_pole() - fl.base_hcos(c, s)
            } else {
                exact(fl.lambda, c, kernel) / fl.h_pole() - fl.base_h(s)
            };
        }
    }
    // Rows first: u[k][b] = Σ_j r[k][j] T_b(x_j); then C[a][b] = Σ_k T_a(x_k) u[k][b].
    let mut u = [[0.0; NODES]; NODES];
    for (uk, rk) in u.iter_mut().zip(&r) {
        for (b, ub) in uk.iter_mut().enumerate() {
            *ub = rk.iter().zip(&t[b]).map(|(x, y)| x * y).sum();
        }
    }
    let mut cell = Box::new([0.0; CELL_LEN]);
    let scale = 1.0 / (NODES * NODES) as f64;
    for a in 0..NODES {
        for b in 0..NODES {
            let sum: f64 = (0..NODES).map(|k| t[a][k] * u[k][b]).sum();
            let fa = if a == 0 { 1.0 } else { 2.0 };
            let fb = if b == 0 { 1.0 } else { 2.0 };
            cell[a * NODES + b] = sum * fa * fb * scale;
        }
    }
    cell
}

impl Table {
    fn cell(&self, il: usize, iv: usize) -> &Cell {
        self.cells[il * V_CELLS + iv].get_or_init(|| build_cell(self.kernel, il, iv))
    }

    /// Computes every cell now.
    fn fill(&self) {
        for il in 0..L_CELLS {
            for iv in 0..V_CELLS {
                let _ = self.cell(il, iv);
            }
        }
    }
}

/// `T_0(x) … T_{NODES−1}(x)`.
#[inline]
fn chebyshev_values(x: f64) -> [f64; NODES] {
    let mut t = [0.0; NODES];
    t[0] = 1.0;
    t[1] = x;
    let x2 = 2.0 * x;
    for k in 2..NODES {
        t[k] = x2 * t[k - 1] - t[k - 2];
    }
    t
}

impl Table {
    /// The interpolant at `(l, v)`, `l` in the table range, `v ∈ [−1, 1]`: the cell and the
    /// local Chebyshev coordinates, then [`tensor_portable`] or, with `FMA`, [`tensor_avx2`].
    #[inline(always)]
    fn lookup<const FMA: bool>(&self, l: f64, v: f64) -> f64 {
        let fl = (l - TABLE_L_MIN) * CELLS_PER_DECADE as f64;
        // `fl ∈ [0, 44)`, `fv ∈ [0, 16]`: the saturating i32 conversion is exact and cheaper
        // than the usize one.
        let il = (fl as i32).min(L_CELLS as i32 - 1);
        let xl = 2.0 * (fl - f64::from(il)) - 1.0;
        let fv = (v + 1.0) * (0.5 * V_CELLS as f64);
        let iv = (fv as i32).min(V_CELLS as i32 - 1);
        let xv = 2.0 * (fv - f64::from(iv)) - 1.0;
        let cell = self.cell(il as usize, iv as usize);
        #[cfg(target_arch = "x86_64")]
        if FMA {
            // SAFETY: `FMA` is only set by `fast`'s dispatch after `has_avx2_fma()`.
            #[allow(unsafe_code)]
            return unsafe { tensor_avx2(cell, xl, xv) };
        }
        tensor_portable(cell, xl, xv)
    }
}

/// `Σ_ab C_ab T_a(xl) T_b(xv)` for one cell, portable (SSE2) version: `u_b = Σ_a T_a(xl) C_ab`
/// row by row, then `Σ_b u_b T_b(xv)` in four independent sums.
#[inline(always)]
fn tensor_portable(cell: &Cell, xl: f64, xv: f64) -> f64 {
    let tl = chebyshev_values(xl);
    let tv = chebyshev_values(xv);
    let mut u = [0.0; NODES];
    for (row, &ta) in cell.chunks_exact(NODES).zip(&tl) {
        for (ub, &c) in u.iter_mut().zip(row) {
            *ub += ta * c;
        }
    }
    let mut acc = [0.0; 4];
    for (k, (&ub, &tb)) in u.iter().zip(&tv).enumerate() {
        acc[k % 4] += ub * tb;
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3])
}

/// [`tensor_portable`] with AVX2 and FMA: the same sums in the same order (`u` in three
/// 4-lane registers, one broadcast of `T_a(xl)` and three fused multiply-adds per row; the dot
/// with `T_b(xv)` in the same four partial sums), each product-and-add fused, so the result may
/// differ from the portable one in the last bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn tensor_avx2(cell: &Cell, xl: f64, xv: f64) -> f64 {
    use std::arch::x86_64::_mm256_loadu_pd;
    let (tl, tv) = chebyshev_values_fma(xl, xv);
    // SAFETY: each chunk is 4 readable f64; the loads are unaligned.
    let tv = [0, 4, 8].map(|i| unsafe { _mm256_loadu_pd(tv[i..i + 4].as_ptr()) });
    tensor_rows_avx2(cell, |a| tl[a], tv)
}

/// [`tensor_avx2`]'s sums from the Chebyshev values: `tl(a) = T_a(xl)` (`a < NODES`), `tv` the
/// `T_b(xv)` four at a time (`b = 0…3, 4…7, 8…11`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
#[allow(unsafe_code)]
fn tensor_rows_avx2(
    cell: &Cell,
    tl: impl Fn(usize) -> f64,
    tv: [std::arch::x86_64::__m256d; 3],
) -> f64 {
    use std::arch::x86_64::{
        __m256d, _mm256_castpd256_pd128, _mm256_extractf128_pd, _mm256_fmadd_pd, _mm256_loadu_pd,
        _mm256_mul_pd, _mm256_set1_pd, _mm_add_pd, _mm_add_sd, _mm_cvtsd_f64, _mm_unpackhi_pd,
    };
    // Four contiguous f64 of `x` from `i` (bounds-checked).
    let load = |x: &[f64], i: usize| -> __m256d {
        let q: &[f64; 4] = x[i..i + 4].try_into().expect("4 lanes");
        // SAFETY: `q` is 4 readable f64; the load is unaligned.
        unsafe { _mm256_loadu_pd(q.as_ptr()) }
    };
    // Row 0 has T_0 = 1: u = C_0· exactly, as in the portable version.
    let (mut u0, mut u1, mut u2) = (load(cell, 0), load(cell, 4), load(cell, 8));
    for a in 1..NODES {
        let t = _mm256_set1_pd(tl(a));
        u0 = _mm256_fmadd_pd(t, load(cell, a * NODES), u0);
        u1 = _mm256_fmadd_pd(t, load(cell, a * NODES + 4), u1);
        u2 = _mm256_fmadd_pd(t, load(cell, a * NODES + 8), u2);
    }
    // Lane k = Σ_j u_{4j+k} T_{4j+k}(xv), the portable version's acc[k].
    let mut acc = _mm256_mul_pd(u0, tv[0]);
    acc = _mm256_fmadd_pd(u1, tv[1], acc);
    acc = _mm256_fmadd_pd(u2, tv[2], acc);
    let s = _mm_add_pd(_mm256_castpd256_pd128(acc), _mm256_extractf128_pd::<1>(acc));
    _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)))
}

/// [`chebyshev_values`] of `xl` and `xv` with the recurrence fused (`2x T_{k−1} − T_{k−2}` as
/// one FMA).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn chebyshev_values_fma(xl: f64, xv: f64) -> ([f64; NODES], [f64; NODES]) {
    let (mut tl, mut tv) = ([1.0; NODES], [1.0; NODES]);
    tl[1] = xl;
    tv[1] = xv;
    let (xl2, xv2) = (2.0 * xl, 2.0 * xv);
    for k in 2..NODES {
        tl[k] = xl2.mul_add(tl[k - 1], -tl[k - 2]);
        tv[k] = xv2.mul_add(tv[k - 1], -tv[k - 2]);
    }
    (tl, tv)
}

/// Whether the CPU has AVX2 and FMA, detected once (then one relaxed load per call).
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx2_fma() -> bool {
    use std::sync::atomic::{AtomicU8, Ordering};
    // 0 = not yet detected, 1 = no, 2 = yes.
    static STATE: AtomicU8 = AtomicU8::new(0);
    match STATE.load(Ordering::Relaxed) {
        0 => {
            let yes = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
            STATE.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
            yes
        }
        s => s == 2,
    }
}

/// `λ c²` from which a lobe counts as clear of the horizon in [`horizon_free`].
pub(crate) const HORIZON_FREE_LC2: f64 = 66.0;
/// The smallest `c` for which [`horizon_free`] takes the closed form of `Hcos`.
pub(crate) const HORIZON_FREE_MIN_C: f64 = 1.0 / 16.0;

/// The full-sphere closed forms `H ≈ 2π/λ`, `Hcos ≈ 2π c (λ − 1)/λ²` when the lobe's axis is
/// above the horizon (`c > 0`) and its mass below the horizon is provably below 1e-13 of the
/// result, else `None`.
///
/// **Bound.** Every direction below the horizon is at least the axis elevation `α = asin c` away
/// from the axis, so the mass below the horizon is at most the mass outside the cap of radius
/// `α`: `L ≤ (2π/λ) e^{−X}`, `X = λ (1 − cos α) = λ c²/(1 + √(1 − c²)) ≥ λ c²/2`. The full-sphere
/// integrals are `S = 2π (1 − e^{−2λ})/λ` and `F = 2πc [(1 + e^{−2λ})/λ − (1 − e^{−2λ})/λ²]`
/// (`H = S − L`, `Hcos = F + L'` with `0 ≤ L' ≤ L`). With `λ c² ≥ 66` (so `X ≥ 33`, `λ ≥ 66`)
/// the relative error of `2π/λ` is `≤ e^{−33}/(1 − e^{−33} − e^{−132}) < 4.7e-15`; with also
/// `c ≥ 1/16`, that of `2πc(λ − 1)/λ²` is `≤ e^{−33} · 16 · 66/65 + e^{−132} < 7.6e-14`.
/// `tests/sg_integrals.rs` checks the bound against the exact route.
#[inline]
fn horizon_free(lambda: f64, c: f64, cosine: bool) -> Option<f64> {
    if c <= 0.0 || lambda * c * c < HORIZON_FREE_LC2 {
        return None;
    }
    if !cosine {
        return Some(TAU / lambda);
    }
    (c >= HORIZON_FREE_MIN_C).then(|| TAU * c * (lambda - 1.0) / (lambda * lambda))
}

/// The fast route, dispatched once per call to the AVX2/FMA build of [`fast_impl`] where the
/// CPU has them.
#[inline]
fn fast(lambda: f64, c: f64, cosine: bool) -> f64 {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { fast_avx2(lambda, c, cosine) };
    }
    fast_impl::<false>(lambda, c, cosine)
}

/// The SG products `k(x, ·) · lobe` of one measure term in `KernelEmbedding::kernel_means`
/// (kernel sharpness `λk`, lobe sharpness `λ` and unit axis `a`), with the per-term constants
/// hoisted: `λm = |λk x + λ a| = √((λk − λ)² + λk λ |x + a|²)`, exponent
/// `−λk λ |x − a|²/(λm + λk + λ)` (THEORY §1.2, the forms of `SphericalGaussian::product` without
/// cancellation; sharpnesses ≤ 1e150, so that the squares cannot overflow).
#[derive(Clone, Copy, Debug)]
pub(crate) struct SectionProducts {
    dl2: f64,
    g2: f64,
    sum: f64,
    a: DVec3,
    lk: f64,
    la: f64,
}

impl SectionProducts {
    pub(crate) fn new(lk: f64, l: f64, a: DVec3) -> Self {
        Self {
            dl2: (lk - l) * (lk - l),
            g2: lk * l,
            sum: lk + l,
            a,
            lk,
            la: l * a.z,
        }
    }

    /// The product lobe at the unit direction `x`: `(λm, c, arg)`, its sharpness, its axis' `z`
    /// and the exponent of its amplitude (`e^{arg}` times the product of the amplitudes); both
    /// constant (`λk = λ = 0`): `(0, 1, 0)`.
    #[inline(always)]
    pub(crate) fn at(&self, x: DVec3) -> (f64, f64, f64) {
        let lm = (self.dl2 + self.g2 * (x + self.a).length_squared()).sqrt();
        let denom = lm + self.sum;
        if denom == 0.0 {
            return (0.0, 1.0, 0.0);
        }
        let arg = -(self.g2 * (x - self.a).length_squared()) / denom;
        if lm > 0.0 {
            (lm, (self.lk * x.z + self.la) / lm, arg)
        } else {
            (0.0, 1.0, arg)
        }
    }
}

/// `out[i] += (mu e^{arg}) · Hcos(λm, c)` (`H` if `!cosine`) with `(λm, c, arg) =
/// products.at(xs[i])`, by [`Route::Fast`] (the kernel means of view-dependent plans), with the
/// CPU dispatch once per batch. The portable build computes each element as
/// `(mu * arg.exp()) * fast(λm, c)`; the AVX2/FMA build four at a time, by [`products_x4`] (the
/// same values as `at`), [`exp_x4`] (within 1 ulp of libm's `exp`) and [`fast_x4`] (the scalar
/// AVX2/FMA fast route's values).
pub(crate) fn accumulate_fast(
    cosine: bool,
    mu: f64,
    products: &SectionProducts,
    xs: &[DVec3],
    out: &mut [f64],
) {
    debug_assert_eq!(xs.len(), out.len());
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { accumulate_fast_avx2(cosine, mu, products, xs, out) };
    }
    for (o, &x) in out.iter_mut().zip(xs) {
        let (l, c, arg) = products.at(x);
        *o += (mu * arg.exp()) * fast_impl::<false>(l, c, cosine);
    }
}

/// [`accumulate_fast`] compiled for AVX2 and FMA (callable only where the CPU has them).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn accumulate_fast_avx2(
    cosine: bool,
    mu: f64,
    products: &SectionProducts,
    xs: &[DVec3],
    out: &mut [f64],
) {
    let n4 = out.len() / 4 * 4;
    let (out4, rest) = out.split_at_mut(n4);
    for (o, x) in out4.chunks_exact_mut(4).zip(xs.chunks_exact(4)) {
        let (lam, cs, arg) = products_x4(products, x);
        let e = exp_x4(&arg);
        let v = fast_x4(cosine, &lam, &cs);
        for ((o, e), v) in o.iter_mut().zip(e).zip(v) {
            *o += (mu * e) * v;
        }
    }
    for (o, &x) in rest.iter_mut().zip(&xs[n4..]) {
        let (l, c, arg) = products.at(x);
        *o += (mu * arg.exp()) * fast_impl::<true>(l, c, cosine);
    }
}

/// The SG product of a unit-amplitude lobe `(a, λj)` with a measure term's lobe `(b, λt)`:
/// `(λm, c, arg)` with `λm = |λj a + λt b|`, `c` the product axis' `z` and the amplitude
/// exponent `arg = −λj λt |a − b|²/(λm + λj + λt)` (the stable form of
/// `SphericalGaussian::product`); a constant term (`λt = 0`) gives `(λj, a.z, 0)`.
#[inline(always)]
fn sg_term_product(a: DVec3, lj: f64, b: DVec3, lt: f64) -> (f64, f64, f64) {
    if lt == 0.0 {
        return (lj, a.z, 0.0);
    }
    let s = a * lj + b * lt;
    let lm = s.length();
    let d = a - b;
    let arg = -(lj * lt * d.dot(d)) / (lm + lj + lt);
    (lm, if lm > 0.0 { s.z / lm } else { 1.0 }, arg)
}

/// `out[j] += mu · e^{arg_j} · Hcos(λm_j, c_j)` (`H` if `!cosine`) for the products
/// ([`sg_term_product`]) of the unit-amplitude lobes `(axes[j], sharpness[j])` with the term
/// lobe `(b, lt)` of amplitude `mu`, by `route`; on the fast route with AVX2/FMA four lobes at a
/// time ([`exp_x4`], [`fast_x4`]; the last 1–3 lobes padded to four), the CPU dispatch once per
/// batch.
pub(crate) fn accumulate_sg_term(
    cosine: bool,
    route: Route,
    (b, lt, mu): (DVec3, f64, f64),
    axes: &[DVec3],
    sharpness: &[f64],
    out: &mut [f64],
) {
    debug_assert!(axes.len() == sharpness.len() && sharpness.len() == out.len());
    #[cfg(target_arch = "x86_64")]
    if route == Route::Fast && has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { accumulate_sg_term_avx2(cosine, (b, lt, mu), axes, sharpness, out) };
    }
    let kernel = if cosine {
        Kernel::Cosine
    } else {
        Kernel::Plain
    };
    for ((o, &a), &lj) in out.iter_mut().zip(axes).zip(sharpness) {
        let (lm, c, arg) = sg_term_product(a, lj, b, lt);
        let h = match route {
            Route::Exact => exact(lm, c, kernel),
            Route::Fast => fast_impl::<false>(lm, c, cosine),
        };
        *o += (mu * arg.exp()) * h;
    }
}

/// [`accumulate_sg_term`] on the fast route compiled for AVX2 and FMA (callable only where the
/// CPU has them): four lobes at a time through [`exp_x4`] and [`fast_x4`] (each lane computed
/// on its own, so the grouping does not change a lane's value).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn accumulate_sg_term_avx2(
    cosine: bool,
    (b, lt, mu): (DVec3, f64, f64),
    axes: &[DVec3],
    sharpness: &[f64],
    out: &mut [f64],
) {
    let n4 = out.len() / 4 * 4;
    let (out4, rest) = out.split_at_mut(n4);
    for ((o, a), l) in out4
        .chunks_exact_mut(4)
        .zip(axes.chunks_exact(4))
        .zip(sharpness.chunks_exact(4))
    {
        let (mut lam, mut cs, mut arg) = ([0.0; 4], [0.0; 4], [0.0; 4]);
        for i in 0..4 {
            (lam[i], cs[i], arg[i]) = sg_term_product(a[i], l[i], b, lt);
        }
        let e = exp_x4(&arg);
        let v = fast_x4(cosine, &lam, &cs);
        for ((o, e), v) in o.iter_mut().zip(e).zip(v) {
            *o += (mu * e) * v;
        }
    }
    if !rest.is_empty() {
        // The last 1–3 lobes as one more group of four, the other lanes the constant lobe
        // (λ = 0, whose route returns at once); their results are dropped.
        let (mut lam, mut cs, mut arg) = ([0.0; 4], [1.0; 4], [0.0; 4]);
        for (i, (&a, &lj)) in axes[n4..].iter().zip(&sharpness[n4..]).enumerate() {
            (lam[i], cs[i], arg[i]) = sg_term_product(a, lj, b, lt);
        }
        let e = exp_x4(&arg);
        let v = fast_x4(cosine, &lam, &cs);
        for ((o, e), v) in rest.iter_mut().zip(e).zip(v) {
            *o += (mu * e) * v;
        }
    }
}

/// `Σ_j (r_j, g_j, b_j) · e^{t_j}`, `t_j = λ_j (w·a_j − 1)`, at each unit direction `w` of
/// `ws` into the same place of `out`, over the lobes `j` of the flat arrays (axis components
/// `ax, ay, az`, sharpness `lam`, colour `r, g, b`, all of one length) whose `t_j > −cutoff`;
/// with AVX2/FMA four lobes at a time in 4-lane registers (`exp` within 2 ulp of libm's; the
/// last 1–3 lobes by masked loads as one more group; four partial sums added at the end), the
/// CPU dispatch and the arrays' setup once per call for all the directions.
pub(crate) fn sg_rgb_sums(lanes: [&[f64]; 7], ws: &[DVec3], cutoff: f64, out: &mut [DVec3]) {
    assert_eq!(ws.len(), out.len(), "sg_rgb_sums: one output per direction");
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { sg_rgb_sums_avx2(lanes, ws, cutoff, out) };
    }
    for (o, &w) in out.iter_mut().zip(ws) {
        *o = sg_rgb_sum_scalar(lanes, w, cutoff);
    }
}

/// [`sg_rgb_sums`] at one direction, one lobe at a time.
#[inline(always)]
fn sg_rgb_sum_scalar(lanes: [&[f64]; 7], w: DVec3, cutoff: f64) -> DVec3 {
    let [ax, ay, az, lam, r, g, b] = lanes;
    let mut v = DVec3::ZERO;
    for j in 0..ax.len() {
        let t = lam[j] * (w.x * ax[j] + w.y * ay[j] + w.z * az[j] - 1.0);
        if t > -cutoff {
            v += DVec3::new(r[j], g[j], b[j]) * t.exp();
        }
    }
    v
}

/// [`sg_rgb_sums`] compiled for AVX2 and FMA (callable only where the CPU has them).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn sg_rgb_sums_avx2(lanes: [&[f64]; 7], ws: &[DVec3], cutoff: f64, out: &mut [DVec3]) {
    use std::arch::x86_64::{
        __m256d, __m256i, _mm256_and_pd, _mm256_castsi256_pd, _mm256_cmp_pd, _mm256_fmadd_pd,
        _mm256_loadu_pd, _mm256_loadu_si256, _mm256_maskload_pd, _mm256_max_pd, _mm256_movemask_pd,
        _mm256_mul_pd, _mm256_set1_epi64x, _mm256_set1_pd, _mm256_setzero_pd, _mm256_storeu_pd,
        _mm256_sub_pd, _CMP_GT_OQ,
    };
    let [ax, ay, az, lam, r, g, b] = lanes;
    let n = ax.len();
    assert!(
        lanes.iter().all(|l| l.len() == n),
        "sg_rgb_sums: arrays of different lengths"
    );
    let k = _mm256_set1_pd;
    let (one, low, neg_cut) = (k(1.0), k(-708.0), k(-cutoff));
    let all = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
    // The last 1–3 lobes as one more group: masked loads (the other lanes read as 0 and are
    // left out by the lane mask).
    let n4 = n / 4 * 4;
    let rest = n - n4;
    const MASKS: [[i64; 4]; 4] = [[0; 4], [-1, 0, 0, 0], [-1, -1, 0, 0], [-1, -1, -1, 0]];
    // SAFETY: `MASKS[rest]` is 4 readable i64 (32 bytes); the load is unaligned.
    let m: __m256i = unsafe { _mm256_loadu_si256(MASKS[rest].as_ptr().cast()) };
    let tail = |x: &[f64]| -> __m256d {
        // SAFETY: lanes `0..rest` of the mask are set, and `x[n4..]` has exactly `rest`
        // readable f64 (`x.len() == n`, asserted above); a masked load does not read the
        // other lanes (they are 0).
        unsafe { _mm256_maskload_pd(x[n4..].as_ptr(), m) }
    };
    let sum = |v: __m256d| {
        let mut q = [0.0; 4];
        // SAFETY: `q` is 4 writable f64; the store is unaligned.
        unsafe { _mm256_storeu_pd(q.as_mut_ptr(), v) };
        (q[0] + q[1]) + (q[2] + q[3])
    };
    for (o, w) in out.iter_mut().zip(ws) {
        let (wx, wy, wz) = (k(w.x), k(w.y), k(w.z));
        let (mut sr, mut sg, mut sb) = (
            _mm256_setzero_pd(),
            _mm256_setzero_pd(),
            _mm256_setzero_pd(),
        );
        // One group of four lobes (`v`: axis x, y, z, sharpness, colour r, g, b); only the
        // lanes set in `lane_mask` count.
        let mut group = |v: [__m256d; 7], lane_mask: __m256d| {
            let [x, y, z, l, cr, cg, cb] = v;
            let dot = _mm256_fmadd_pd(wz, z, _mm256_fmadd_pd(wy, y, _mm256_mul_pd(wx, x)));
            let t = _mm256_mul_pd(l, _mm256_sub_pd(dot, one));
            let keep = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(t, neg_cut), lane_mask);
            if _mm256_movemask_pd(keep) != 0 {
                // The clamp keeps `exp_v` in range: a kept lane below −708 (cutoff > 708)
                // adds e^{−708} ≈ 3e-308 of its colour instead of less.
                let e = _mm256_and_pd(exp_v(_mm256_max_pd(t, low)), keep);
                sr = _mm256_fmadd_pd(cr, e, sr);
                sg = _mm256_fmadd_pd(cg, e, sg);
                sb = _mm256_fmadd_pd(cb, e, sb);
            }
        };
        // Full groups: one offset into the seven arrays, the seven loads spelled out.
        let mut i = 0;
        while i < n4 {
            // SAFETY: `i + 4 ≤ n4 ≤ n` and every array has `n` readable f64 (asserted above);
            // the loads are unaligned.
            let v = unsafe {
                [
                    _mm256_loadu_pd(ax.as_ptr().add(i)),
                    _mm256_loadu_pd(ay.as_ptr().add(i)),
                    _mm256_loadu_pd(az.as_ptr().add(i)),
                    _mm256_loadu_pd(lam.as_ptr().add(i)),
                    _mm256_loadu_pd(r.as_ptr().add(i)),
                    _mm256_loadu_pd(g.as_ptr().add(i)),
                    _mm256_loadu_pd(b.as_ptr().add(i)),
                ]
            };
            group(v, all);
            i += 4;
        }
        if rest > 0 {
            group(
                [
                    tail(ax),
                    tail(ay),
                    tail(az),
                    tail(lam),
                    tail(r),
                    tail(g),
                    tail(b),
                ],
                _mm256_castsi256_pd(m),
            );
        }
        *o = DVec3::new(sum(sr), sum(sg), sum(sb));
    }
}

/// [`SectionProducts::at`] for four directions in 4-lane registers, the same operations in the
/// same order (no fused steps), so the same values bit for bit (unit test).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn products_x4(p: &SectionProducts, x: &[DVec3]) -> ([f64; 4], [f64; 4], [f64; 4]) {
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_and_pd, _mm256_blendv_pd, _mm256_cmp_pd, _mm256_div_pd,
        _mm256_mul_pd, _mm256_set1_pd, _mm256_set_pd, _mm256_setzero_pd, _mm256_sqrt_pd,
        _mm256_storeu_pd, _mm256_sub_pd, _mm256_xor_pd, _CMP_EQ_OQ, _CMP_GT_OQ,
    };
    let lane = |f: fn(&DVec3) -> f64| _mm256_set_pd(f(&x[3]), f(&x[2]), f(&x[1]), f(&x[0]));
    let (xx, xy, xz) = (lane(|v| v.x), lane(|v| v.y), lane(|v| v.z));
    let k = _mm256_set1_pd;
    let len2 = |dx: __m256d, dy: __m256d, dz: __m256d| {
        _mm256_add_pd(
            _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
            _mm256_mul_pd(dz, dz),
        )
    };
    let (ax, ay, az) = (k(p.a.x), k(p.a.y), k(p.a.z));
    let plus = len2(
        _mm256_add_pd(xx, ax),
        _mm256_add_pd(xy, ay),
        _mm256_add_pd(xz, az),
    );
    let minus = len2(
        _mm256_sub_pd(xx, ax),
        _mm256_sub_pd(xy, ay),
        _mm256_sub_pd(xz, az),
    );
    let g2 = k(p.g2);
    let lm = _mm256_sqrt_pd(_mm256_add_pd(k(p.dl2), _mm256_mul_pd(g2, plus)));
    let denom = _mm256_add_pd(lm, k(p.sum));
    let arg = _mm256_div_pd(_mm256_xor_pd(_mm256_mul_pd(g2, minus), k(-0.0)), denom);
    let c = _mm256_div_pd(_mm256_add_pd(_mm256_mul_pd(k(p.lk), xz), k(p.la)), lm);
    let zero = _mm256_setzero_pd();
    let pos = _mm256_cmp_pd::<_CMP_GT_OQ>(lm, zero);
    let constant = _mm256_cmp_pd::<_CMP_EQ_OQ>(denom, zero);
    let store = |v: __m256d| {
        let mut q = [0.0; 4];
        // SAFETY: `q` is 4 writable f64; the store is unaligned.
        unsafe { _mm256_storeu_pd(q.as_mut_ptr(), v) };
        q
    };
    (
        store(_mm256_and_pd(lm, pos)),
        store(_mm256_blendv_pd(k(1.0), c, pos)),
        store(_mm256_blendv_pd(arg, zero, constant)),
    )
}

/// fdlibm's split of ln 2 for the exponential's argument reduction: `LN2_HI` has 32 significant
/// bits (`n · LN2_HI` is exact for the `n` in use).
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
/// The rest of ln 2 after [`LN2_HI`].
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);

/// `1/j!` for `j = 0…13` (the factorials are exact in f64): the exponential's Taylor series.
const INV_FACT: [f64; 14] = {
    let mut t = [1.0; 14];
    let mut f = 1.0;
    let mut j = 1;
    while j < 14 {
        f *= j as f64;
        t[j] = 1.0 / f;
        j += 1;
    }
    t
};

/// `e^x − 1` for `−40 ≤ x ≤ 0` with fused steps (the AVX2/FMA build of the fast route): `x =
/// n ln 2 + r` as in [`exp_v`], `e^r − 1 = r · Σ_{j=1}^{13} r^{j−1}/j!` in fused Horner steps,
/// then `2^n (e^r − 1) + (2^n − 1)` in one fused step (`2^n − 1` is exact). Within 2 ε
/// relative of libm's `expm1` on that range (unit test; measured 1.70 ε); [`expm1_v`] is the same steps in 4-lane registers
/// (the same values bit for bit).
#[inline(always)]
fn expm1_fused(x: f64) -> f64 {
    let n = (x * std::f64::consts::LOG2_E).round_ties_even();
    let r = (-n).mul_add(LN2_LO, (-n).mul_add(LN2_HI, x));
    let mut p = INV_FACT[13];
    for &cj in INV_FACT[1..13].iter().rev() {
        p = p.mul_add(r, cj);
    }
    // 2^n from the bits (n ≥ −58 for x ≥ −40).
    let scale = f64::from_bits(((n as i64 + 1023) as u64) << 52);
    scale.mul_add(r * p, scale - 1.0)
}

/// [`expm1_fused`] for four `x` in 4-lane registers, the same steps (so the same values bit for
/// bit); valid only for lanes with `−40 ≤ x ≤ 0`, other lanes give meaningless values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn expm1_v(xv: std::arch::x86_64::__m256d) -> std::arch::x86_64::__m256d {
    use std::arch::x86_64::{_mm256_fmadd_pd, _mm256_mul_pd, _mm256_set1_pd, _mm256_sub_pd};
    let (r, p, scale) = exp_parts_v::<1>(xv);
    _mm256_fmadd_pd(
        scale,
        _mm256_mul_pd(r, p),
        _mm256_sub_pd(scale, _mm256_set1_pd(1.0)),
    )
}

/// The steps [`exp_v`] and [`expm1_v`] share, four lanes at a time: the Cody–Waite reduction
/// `x = n ln 2 + r` (two-part `ln 2`), `p = Σ_{j=FIRST}^{13} r^{j−FIRST}/j!` in fused Horner
/// steps (`FIRST = 0`: `e^r`; `FIRST = 1`: `(e^r − 1)/r`) and `2^n` from the bits; returns
/// `(r, p, 2^n)`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn exp_parts_v<const FIRST: usize>(
    xv: std::arch::x86_64::__m256d,
) -> (
    std::arch::x86_64::__m256d,
    std::arch::x86_64::__m256d,
    std::arch::x86_64::__m256d,
) {
    use std::arch::x86_64::{
        _mm256_add_pd, _mm256_castpd_si256, _mm256_castsi256_pd, _mm256_fmadd_pd, _mm256_fnmadd_pd,
        _mm256_mul_pd, _mm256_round_pd, _mm256_set1_pd, _mm256_slli_epi64, _MM_FROUND_NO_EXC,
        _MM_FROUND_TO_NEAREST_INT,
    };
    let k = _mm256_set1_pd;
    let n = _mm256_round_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_pd(
        xv,
        k(std::f64::consts::LOG2_E),
    ));
    let r = _mm256_fnmadd_pd(n, k(LN2_LO), _mm256_fnmadd_pd(n, k(LN2_HI), xv));
    let mut p = k(INV_FACT[13]);
    for &cj in INV_FACT[FIRST..13].iter().rev() {
        p = _mm256_fmadd_pd(p, r, k(cj));
    }
    // 2^n from the bits: n + 1023 in the low mantissa bits of 2^52 + n + 1023, shifted into place.
    let scale = _mm256_castsi256_pd(_mm256_slli_epi64::<52>(_mm256_castpd_si256(_mm256_add_pd(
        n,
        k(4_503_599_627_370_496.0 + 1023.0),
    ))));
    (r, p, scale)
}

/// `e^x` for four `x`, within 2 ulp of libm's `exp` for `|x| ≤ 708` (unit test): `x = n ln 2 + r`,
/// `|r| ≤ ½ ln 2` (Cody–Waite, two-part `ln 2`), `e^r` by its Taylor series to `r¹³` (truncation
/// < 1e-17 relative) in fused Horner steps, times `2^n` built from the bits. Other lanes (NaN,
/// `|x| > 708`: overflow, subnormal results and underflow) take libm's `exp`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn exp_x4(x: &[f64]) -> [f64; 4] {
    use std::arch::x86_64::{
        _mm256_and_pd, _mm256_castsi256_pd, _mm256_cmp_pd, _mm256_loadu_pd, _mm256_movemask_pd,
        _mm256_set1_epi64x, _mm256_set1_pd, _mm256_storeu_pd, _CMP_LE_OQ,
    };
    let q: &[f64; 4] = x[..4].try_into().expect("4 lanes");
    // SAFETY: `q` is 4 readable f64; the load is unaligned.
    let xv = unsafe { _mm256_loadu_pd(q.as_ptr()) };
    let mut e = [0.0; 4];
    // SAFETY: `e` is 4 writable f64; the store is unaligned.
    unsafe { _mm256_storeu_pd(e.as_mut_ptr(), exp_v(xv)) };
    let ok = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LE_OQ>(
        _mm256_and_pd(xv, _mm256_castsi256_pd(_mm256_set1_epi64x(i64::MAX))),
        _mm256_set1_pd(708.0),
    ));
    if ok != 0b1111 {
        exp_lanes_libm(&mut e, q, ok);
    }
    e
}

/// libm's `exp` of the lanes of `x` whose bit in `ok` is clear, into `e` ([`exp_x4`]'s other
/// lanes). Kept out of line: inlined, the compiler computed libm's `exp` of three lanes ahead of
/// the lane test in every group of [`accumulate_sg_term_avx2`] (`exp` is a pure intrinsic, so it
/// may be evaluated speculatively), one call per lane that the vector body already covers.
#[cfg(target_arch = "x86_64")]
#[cold]
#[inline(never)]
fn exp_lanes_libm(e: &mut [f64; 4], x: &[f64; 4], ok: i32) {
    for (lane, (e, &x)) in e.iter_mut().zip(x).enumerate() {
        if ok >> lane & 1 == 0 {
            *e = x.exp();
        }
    }
}

/// The 4-lane body of [`exp_x4`] on a register, valid (within 2 ulp of libm's `exp`) only for
/// lanes with `|x| ≤ 708`; other lanes give meaningless values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn exp_v(xv: std::arch::x86_64::__m256d) -> std::arch::x86_64::__m256d {
    let (_, p, scale) = exp_parts_v::<0>(xv);
    std::arch::x86_64::_mm256_mul_pd(p, scale)
}

/// `fast_impl::<true>` for four `(λ, c)` at once, the same value for each (bit for bit): every
/// table lane (`10^{−3} ≤ λ < 10^8`) and every lobe clear of the horizon is computed in 4-lane
/// registers with the scalar route's operations in its order, up to the cell index (for a table
/// lane with λ ≤ 40, `e^{−λ} − 1` by [`expm1_v`], the scalar route's [`expm1_fused`];
/// `1/E(sT)` for `sT < 6`; the Chebyshev values of both cell coordinates); each table lane then
/// sums its own cell ([`tensor_rows_avx2`]); any other lane (NaN, outside the table) calls
/// `fast_impl::<true>`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code)]
fn fast_x4(cosine: bool, lambda: &[f64], cs: &[f64]) -> [f64; 4] {
    use std::arch::x86_64::{
        __m256d, _mm256_add_pd, _mm256_and_pd, _mm256_andnot_pd, _mm256_blendv_pd,
        _mm256_castpd_si256, _mm256_castsi256_pd, _mm256_cmp_pd, _mm256_cvtepi32_pd,
        _mm256_cvttpd_epi32, _mm256_div_pd, _mm256_fmadd_pd, _mm256_fmsub_pd, _mm256_loadu_pd,
        _mm256_max_pd, _mm256_min_pd, _mm256_movemask_pd, _mm256_mul_pd, _mm256_or_pd,
        _mm256_or_si256, _mm256_permute2f128_pd, _mm256_set1_epi64x, _mm256_set1_pd,
        _mm256_setzero_pd, _mm256_sqrt_pd, _mm256_srli_epi64, _mm256_storeu_pd, _mm256_sub_pd,
        _mm256_unpackhi_pd, _mm256_unpacklo_pd, _mm256_xor_pd, _mm_min_epi32, _mm_set1_epi32,
        _mm_storeu_si128, _CMP_GE_OQ, _CMP_GT_OQ, _CMP_LE_OQ, _CMP_LT_OQ, _CMP_ORD_Q,
    };
    let load = |x: &[f64]| -> __m256d {
        let q: &[f64; 4] = x[..4].try_into().expect("4 lanes");
        // SAFETY: `q` is 4 readable f64; the load is unaligned.
        unsafe { _mm256_loadu_pd(q.as_ptr()) }
    };
    let store = |v: __m256d| -> [f64; 4] {
        let mut q = [0.0; 4];
        // SAFETY: `q` is 4 writable f64; the store is unaligned.
        unsafe { _mm256_storeu_pd(q.as_mut_ptr(), v) };
        q
    };
    let k = _mm256_set1_pd;
    let fma = |a, b, c| _mm256_fmadd_pd(a, b, c);
    let (one, zero) = (k(1.0), _mm256_setzero_pd());
    let lam = load(lambda);
    let c_in = load(cs);
    let c = _mm256_min_pd(_mm256_max_pd(c_in, k(-1.0)), one);
    let ordered = _mm256_cmp_pd::<_CMP_ORD_Q>(lam, c_in);
    // The closed forms above the horizon (`horizon_free`).
    let lc2 = _mm256_mul_pd(_mm256_mul_pd(lam, c), c);
    let mut free = _mm256_and_pd(
        _mm256_and_pd(ordered, _mm256_cmp_pd::<_CMP_LT_OQ>(lam, k(f64::INFINITY))),
        _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GT_OQ>(c, zero),
            _mm256_cmp_pd::<_CMP_GE_OQ>(lc2, k(HORIZON_FREE_LC2)),
        ),
    );
    let closed = if cosine {
        free = _mm256_and_pd(free, _mm256_cmp_pd::<_CMP_GE_OQ>(c, k(HORIZON_FREE_MIN_C)));
        _mm256_div_pd(
            _mm256_mul_pd(_mm256_mul_pd(k(TAU), c), _mm256_sub_pd(lam, one)),
            _mm256_mul_pd(lam, lam),
        )
    } else {
        _mm256_div_pd(k(TAU), lam)
    };
    // log10_table::<true>: exponent and mantissa from the bits, the atanh series.
    let bits = _mm256_castpd_si256(lam);
    let mant = _mm256_castsi256_pd(_mm256_or_si256(
        _mm256_castpd_si256(_mm256_and_pd(
            lam,
            _mm256_castsi256_pd(_mm256_set1_epi64x(0x000f_ffff_ffff_ffff)),
        )),
        _mm256_set1_epi64x(0x3ff0_0000_0000_0000),
    ));
    // The biased exponent (≤ 2047 for λ ≥ 0) as f64, exactly: OR it into 2^52's mantissa.
    let two52 = k(4_503_599_627_370_496.0);
    let ebiased = _mm256_sub_pd(
        _mm256_castsi256_pd(_mm256_or_si256(
            _mm256_srli_epi64::<52>(bits),
            _mm256_castpd_si256(two52),
        )),
        two52,
    );
    let big = _mm256_cmp_pd::<_CMP_GT_OQ>(mant, k(std::f64::consts::SQRT_2));
    let m = _mm256_blendv_pd(mant, _mm256_mul_pd(mant, k(0.5)), big);
    let e = _mm256_add_pd(_mm256_sub_pd(ebiased, k(1023.0)), _mm256_and_pd(big, one));
    let s = _mm256_div_pd(_mm256_sub_pd(m, one), _mm256_add_pd(m, one));
    let s2 = _mm256_mul_pd(s, s);
    let mut p = k(1.0 / 19.0);
    for q in [17.0, 15.0, 13.0, 11.0, 9.0, 7.0, 5.0, 3.0] {
        p = fma(s2, p, k(1.0 / q));
    }
    let two_s = _mm256_mul_pd(k(2.0), s);
    let ln_m = fma(_mm256_mul_pd(two_s, s2), p, two_s);
    let l = fma(
        e,
        k(std::f64::consts::LOG10_2),
        _mm256_mul_pd(ln_m, k(std::f64::consts::LOG10_E)),
    );
    // tokuyoshi_scale for λ > 1.
    let r = _mm256_div_pd(one, lam);
    let st = _mm256_sqrt_pd(_mm256_div_pd(
        _mm256_mul_pd(
            _mm256_mul_pd(k(0.5), lam),
            _mm256_add_pd(one, _mm256_mul_pd(k(2.0 * TOK_A), r)),
        ),
        _mm256_add_pd(
            _mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(k(TOK_C), r), k(TOK_B)), r),
            one,
        ),
    ));
    // tokuyoshi_scale for λ ≤ 1.
    let st_small = _mm256_mul_pd(
        lam,
        _mm256_sqrt_pd(_mm256_div_pd(
            _mm256_add_pd(_mm256_mul_pd(k(0.5), lam), k(TOK_A)),
            _mm256_add_pd(_mm256_mul_pd(_mm256_add_pd(lam, k(TOK_B)), lam), k(TOK_C)),
        )),
    );
    let st = _mm256_blendv_pd(st, st_small, _mm256_cmp_pd::<_CMP_LE_OQ>(lam, one));
    let table = _mm256_and_pd(
        ordered,
        _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GE_OQ>(l, k(TABLE_L_MIN)),
            _mm256_cmp_pd::<_CMP_LT_OQ>(l, k(TABLE_L_MAX)),
        ),
    );
    // smooth_erf::<true> of a finite x, the same operations in the same order.
    let sign = k(-0.0);
    let smooth_erf_v = |x: __m256d| {
        const A: [f64; 6] = SMOOTH_ERF_A;
        let y = _mm256_andnot_pd(sign, x);
        let mut h = fma(y, k(A[5]), k(A[4]));
        for &a in A[..4].iter().rev() {
            h = fma(y, h, k(a));
        }
        let q = _mm256_mul_pd(y, h);
        let p1 = _mm256_add_pd(one, q);
        let p2 = _mm256_mul_pd(p1, p1);
        let p4 = _mm256_mul_pd(p2, p2);
        let p8 = _mm256_mul_pd(p4, p4);
        let erf_abs = _mm256_min_pd(
            _mm256_mul_pd(
                _mm256_mul_pd(
                    _mm256_mul_pd(q, _mm256_add_pd(p1, one)),
                    _mm256_add_pd(p2, one),
                ),
                _mm256_div_pd(
                    _mm256_mul_pd(_mm256_add_pd(p4, one), _mm256_add_pd(p8, one)),
                    _mm256_mul_pd(p8, p8),
                ),
            ),
            one,
        );
        let erf_abs = _mm256_blendv_pd(one, erf_abs, _mm256_cmp_pd::<_CMP_LT_OQ>(p8, k(1e150)));
        _mm256_or_pd(erf_abs, _mm256_and_pd(sign, x))
    };
    // FastLambda::new_with::<true>: `e^{−λ} − 1` ([`expm1_v`] on the table lanes with λ ≤ 40,
    // −1 above) and `1/E(sT)` (1 for `sT ≥ 6`).
    let small = _mm256_and_pd(table, _mm256_cmp_pd::<_CMP_LE_OQ>(lam, k(40.0)));
    let em1 = if _mm256_movemask_pd(small) == 0 {
        k(-1.0)
    } else {
        _mm256_blendv_pd(k(-1.0), expm1_v(_mm256_xor_pd(lam, sign)), small)
    };
    let unsaturated = _mm256_cmp_pd::<_CMP_LT_OQ>(st, k(ERF_SATURATED));
    let inv = if _mm256_movemask_pd(_mm256_and_pd(table, unsaturated)) == 0 {
        one
    } else {
        _mm256_blendv_pd(one, _mm256_div_pd(one, smooth_erf_v(st)), unsaturated)
    };
    // The sigmoid t = ½ + ½ E(sT c)/E(sT).
    let x = _mm256_mul_pd(st, c);
    let t = _mm256_add_pd(
        k(0.5),
        _mm256_mul_pd(_mm256_mul_pd(k(0.5), smooth_erf_v(x)), inv),
    );
    // v_of_c, the pole value and the base.
    let z = _mm256_mul_pd(st, c);
    let v = _mm256_mul_pd(
        c,
        _mm256_sqrt_pd(_mm256_div_pd(
            _mm256_add_pd(k(KAPPA), _mm256_mul_pd(st, st)),
            _mm256_add_pd(_mm256_mul_pd(z, z), k(KAPPA)),
        )),
    );
    let v = _mm256_min_pd(_mm256_max_pd(v, k(-1.0)), one);
    let emx = _mm256_add_pd(one, em1);
    let (pole, base) = if cosine {
        // Rc(λ,−1) = e^{−λ}(1 − e^{−λ} − λ e^{−λ})/(λ − 1 + e^{−λ}).
        let lm1 = _mm256_add_pd(lam, em1);
        let rcm = _mm256_div_pd(
            _mm256_mul_pd(
                emx,
                _mm256_sub_pd(_mm256_xor_pd(em1, sign), _mm256_mul_pd(lam, emx)),
            ),
            lm1,
        );
        (
            _mm256_div_pd(_mm256_mul_pd(k(TAU), lm1), _mm256_mul_pd(lam, lam)),
            _mm256_add_pd(
                _mm256_mul_pd(c, t),
                _mm256_mul_pd(rcm, _mm256_sub_pd(one, t)),
            ),
        )
    } else {
        (
            _mm256_div_pd(_mm256_mul_pd(k(TAU), _mm256_xor_pd(em1, sign)), lam),
            _mm256_sub_pd(emx, _mm256_mul_pd(em1, t)),
        )
    };
    // The cells and local coordinates (`Table::lookup`).
    let fl = _mm256_mul_pd(_mm256_sub_pd(l, k(TABLE_L_MIN)), k(CELLS_PER_DECADE as f64));
    let fv = _mm256_mul_pd(_mm256_add_pd(v, one), k(0.5 * V_CELLS as f64));
    let il = _mm_min_epi32(_mm256_cvttpd_epi32(fl), _mm_set1_epi32(L_CELLS as i32 - 1));
    let iv = _mm_min_epi32(_mm256_cvttpd_epi32(fv), _mm_set1_epi32(V_CELLS as i32 - 1));
    let xl = _mm256_sub_pd(
        _mm256_mul_pd(k(2.0), _mm256_sub_pd(fl, _mm256_cvtepi32_pd(il))),
        one,
    );
    let xv = _mm256_sub_pd(
        _mm256_mul_pd(k(2.0), _mm256_sub_pd(fv, _mm256_cvtepi32_pd(iv))),
        one,
    );
    // `chebyshev_values_fma` of the four lanes at once (the same fused steps, so the same
    // values): `T_a(xl)` per lane from memory, `T_b(xv)` transposed into each lane's three
    // registers.
    let chebyshev = |x: __m256d| {
        let mut t = [one; NODES];
        t[1] = x;
        let x2 = _mm256_mul_pd(k(2.0), x);
        for j in 2..NODES {
            t[j] = _mm256_fmsub_pd(x2, t[j - 1], t[j - 2]);
        }
        t
    };
    // (A loop of stores, not `array::map`: the map with this closure was not always inlined,
    // one call per batch.)
    let mut tl = [[0.0; 4]; NODES];
    for (d, v) in tl.iter_mut().zip(chebyshev(xl)) {
        *d = store(v);
    }
    let tvs = chebyshev(xv);
    let mut tv = [[zero; 3]; 4];
    for (q, b) in tvs.chunks_exact(4).enumerate() {
        let lo = _mm256_unpacklo_pd(b[0], b[1]);
        let hi = _mm256_unpackhi_pd(b[0], b[1]);
        let lo2 = _mm256_unpacklo_pd(b[2], b[3]);
        let hi2 = _mm256_unpackhi_pd(b[2], b[3]);
        tv[0][q] = _mm256_permute2f128_pd::<0x20>(lo, lo2);
        tv[1][q] = _mm256_permute2f128_pd::<0x20>(hi, hi2);
        tv[2][q] = _mm256_permute2f128_pd::<0x31>(lo, lo2);
        tv[3][q] = _mm256_permute2f128_pd::<0x31>(hi, hi2);
    }
    let (mut ils, mut ivs) = ([0i32; 4], [0i32; 4]);
    // SAFETY: each array is 4 writable i32 (16 bytes); the stores are unaligned.
    unsafe {
        _mm_storeu_si128(ils.as_mut_ptr().cast(), il);
        _mm_storeu_si128(ivs.as_mut_ptr().cast(), iv);
    }
    let tables = fast_tables();
    let tab = if cosine { &tables.hcos } else { &tables.h };
    let (table, free) = (_mm256_movemask_pd(table), _mm256_movemask_pd(free));
    let mut res = [0.0; 4];
    for (lane, r) in res.iter_mut().enumerate() {
        if (free | table) >> lane & 1 == 0 {
            *r = fast_impl::<true>(lambda[lane], cs[lane], cosine);
        } else if free >> lane & 1 == 0 {
            let cell = tab.cell(ils[lane] as usize, ivs[lane] as usize);
            *r = tensor_rows_avx2(cell, |a| tl[a][lane], tv[lane]);
        }
    }
    // pole · clamp(base + residual, 0, 1) on the table lanes, the closed form on the free ones.
    let sum = _mm256_add_pd(base, load(&res));
    let val = _mm256_mul_pd(pole, _mm256_min_pd(_mm256_max_pd(sum, zero), one));
    let lanes = |m: i32| {
        let b = |i: i32| if m >> i & 1 == 1 { -1.0 } else { 0.0 };
        load(&[b(0), b(1), b(2), b(3)])
    };
    let out = _mm256_blendv_pd(load(&res), val, lanes(table & !free));
    store(_mm256_blendv_pd(out, closed, lanes(free)))
}

/// [`fast_impl`] compiled for AVX2 and FMA (callable only where the CPU has them,
/// [`has_avx2_fma`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fast_avx2(lambda: f64, c: f64, cosine: bool) -> f64 {
    fast_impl::<true>(lambda, c, cosine)
}

/// The fast route; `FMA` selects the AVX2/FMA tensor evaluation (only the table's sum differs,
/// in the last bits; every other operation is the same in both builds).
#[inline(always)]
fn fast_impl<const FMA: bool>(lambda: f64, c: f64, cosine: bool) -> f64 {
    debug_assert!(
        lambda.is_nan() || lambda >= 0.0,
        "sharpness must be >= 0, got {lambda}"
    );
    if c.is_nan() || lambda.is_nan() {
        return f64::NAN;
    }
    let c = c.clamp(-1.0, 1.0);
    if lambda < f64::INFINITY {
        if let Some(v) = horizon_free(lambda, c, cosine) {
            return v;
        }
    }
    let l = log10_table::<FMA>(lambda);
    if !(TABLE_L_MIN..TABLE_L_MAX).contains(&l) {
        let kernel = if cosine {
            Kernel::Cosine
        } else {
            Kernel::Plain
        };
        return exact(lambda, c, kernel);
    }
    let tables = fast_tables();
    let fl = FastLambda::new_with::<FMA>(lambda);
    let t = fl.sigmoid_with::<FMA>(c);
    let v = fl.v_of_c(c);
    let (table, pole, base) = if cosine {
        (&tables.hcos, fl.hcos_pole(), fl.base_hcos(c, t))
    } else {
        (&tables.h, fl.h_pole(), fl.base_h(t))
    };
    pole * (base + table.lookup::<FMA>(l, v)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::{log10_table, smooth_erf};

    /// A xorshift64 stream of uniforms in [−1, 1) (the SIMD tests' random inputs).
    #[cfg(target_arch = "x86_64")]
    fn uniform_stream(mut state: u64) -> impl FnMut() -> f64 {
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
    }

    /// `products_x4` equals `SectionProducts::at` bit for bit (random directions, including
    /// `x = −a` with `λk = λ`, where `λm = 0`, and two constant factors).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn products_x4_equal_scalar_products() {
        use super::{has_avx2_fma, products_x4, SectionProducts};
        use glam::DVec3;
        if !has_avx2_fma() {
            return;
        }
        let mut next = uniform_stream(0x2545_f491_4f6c_dd1d);
        let a = DVec3::new(0.3, -0.2, 0.9).normalize();
        for (lk, l) in [
            (6.25, 100.0),
            (2.0, 2.0),
            (0.0, 0.0),
            (1e3, 0.0),
            (0.0, 40.0),
            (1e6, 3e5),
        ] {
            let p = SectionProducts::new(lk, l, a);
            for i in 0..500 {
                let mut xs = [DVec3::ZERO; 4];
                for x in &mut xs {
                    *x = DVec3::new(next(), next(), next()).normalize_or(DVec3::Z);
                }
                if i == 0 {
                    xs[1] = -a;
                }
                #[allow(unsafe_code)]
                // SAFETY: checked above.
                let (lam, c, arg) = unsafe { products_x4(&p, &xs) };
                for (j, &x) in xs.iter().enumerate() {
                    let (l1, c1, a1) = p.at(x);
                    assert_eq!(
                        (lam[j].to_bits(), c[j].to_bits(), arg[j].to_bits()),
                        (l1.to_bits(), c1.to_bits(), a1.to_bits()),
                        "λk {lk}, λ {l}, x {x}"
                    );
                }
            }
        }
    }

    /// `exp_x4` against libm's `exp`: within 2 ulp where it computes (|x| ≤ 708), libm's value
    /// (bit for bit) elsewhere, NaN for NaN.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn exp_x4_matches_libm() {
        use super::{exp_x4, has_avx2_fma};
        if !has_avx2_fma() {
            return;
        }
        let mut xs: Vec<f64> = (0..200_000)
            .map(|i| -750.0 + 1465.0 * f64::from(i) / 200_000.0)
            .collect();
        xs.extend((0..4000).map(|i| -1e-3 * f64::from(i) / 4000.0));
        xs.extend([
            0.0, -0.0, 708.0, -708.0, -708.5, -745.2, -800.0, 710.0, 1e300,
        ]);
        xs.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e-300, -1e-300]);
        while !xs.len().is_multiple_of(4) {
            xs.push(-1.0);
        }
        let mut worst: f64 = 0.0;
        for q in xs.chunks_exact(4) {
            #[allow(unsafe_code)]
            // SAFETY: checked above.
            let e = unsafe { exp_x4(q) };
            for (&x, &e) in q.iter().zip(&e) {
                let want = x.exp();
                if x.abs() <= 708.0 {
                    worst = worst.max((e - want).abs() / (want * f64::EPSILON));
                } else {
                    assert!(e.to_bits() == want.to_bits() || (e.is_nan() && want.is_nan()));
                }
            }
        }
        assert!(worst <= 2.0, "{worst} ulp");
        eprintln!("exp_x4 vs libm exp: worst {worst:.2} ulp");
    }

    /// `expm1_fused` is within 2 ε relative of libm's `expm1` (measured: 1.70 ε, at
    /// `x ≈ −ln 2 / 2`) on the fast route's range `−40 ≤ x ≤ −10^{−3}` (and on to 0), and `expm1_v`
    /// equals it bit for bit.
    #[test]
    fn expm1_fused_matches_libm() {
        use super::expm1_fused;
        // Log-uniform in λ = −x from 1e-6 to 40, every argument-reduction interval's edges
        // (x = (n ± ½) ln 2) and the ends.
        let mut xs: Vec<f64> = (0..400_000)
            .map(|i| -(10f64.powf(-6.0 + 7.602_059_991 * f64::from(i) / 400_000.0)).min(40.0))
            .collect();
        for n in 0..58 {
            let edge = -(f64::from(n) + 0.5) * std::f64::consts::LN_2;
            xs.extend([edge, edge.next_up(), edge.next_down()].map(|x| x.max(-40.0)));
        }
        xs.extend([-40.0, -38.0, -1e-3, -0.0, 0.0, -1e-300]);
        while !xs.len().is_multiple_of(4) {
            xs.push(-1.0);
        }
        let (mut worst, mut at): (f64, f64) = (0.0, 0.0);
        for &x in &xs {
            let want = x.exp_m1();
            let got = expm1_fused(x);
            if want == 0.0 {
                assert_eq!(got, want, "expm1({x})");
            } else {
                let err = (got - want).abs() / (want.abs() * f64::EPSILON);
                if err > worst {
                    (worst, at) = (err, x);
                }
            }
        }
        eprintln!("expm1_fused vs libm expm1: worst {worst:.2} eps relative at x = {at}");
        assert!(worst <= 2.0, "{worst} eps at {at}");
        #[cfg(target_arch = "x86_64")]
        if super::has_avx2_fma() {
            use std::arch::x86_64::{_mm256_loadu_pd, _mm256_storeu_pd};
            for q in xs.chunks_exact(4) {
                let mut e = [0.0; 4];
                #[allow(unsafe_code)]
                // SAFETY: the CPU has AVX2 and FMA (checked above); `q` and `e` are 4 f64.
                unsafe {
                    _mm256_storeu_pd(e.as_mut_ptr(), super::expm1_v(_mm256_loadu_pd(q.as_ptr())));
                }
                for (&x, &e) in q.iter().zip(&e) {
                    assert_eq!(e.to_bits(), expm1_fused(x).to_bits(), "expm1_v({x})");
                }
            }
        }
    }

    /// The 4-lane `accumulate_sg_term` (four lobes at a time, the tail padded) equals, bit for
    /// bit, every lobe's term computed alone (one lane of `exp_x4` and `fast_x4`) and added for
    /// every lobe, on sharp and broad lobes (some whose product amplitude underflows) against
    /// constant, broad and sharp terms, for every tail length.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn accumulate_sg_term_equals_lobe_by_lobe_terms() {
        use super::{accumulate_sg_term, exp_x4, fast_x4, has_avx2_fma, sg_term_product, Route};
        use glam::DVec3;
        if !has_avx2_fma() {
            return;
        }
        let mut next = uniform_stream(0x1234_5678_9abc_def1);
        let mut draws = move || {
            let v = DVec3::new(next(), next(), next()).normalize_or(DVec3::Z);
            let s =
                [0.0, 2e-3, 0.7, 5.0, 40.0, 300.0, 3000.0, 2e4][(next().abs() * 8.0) as usize % 8];
            (v, s)
        };
        let (mut left_out, mut kept) = (0, 0);
        for n in 0..30 {
            let lobes: Vec<(DVec3, f64)> = (0..n).map(|_| draws()).collect();
            let axes: Vec<DVec3> = lobes.iter().map(|l| l.0).collect();
            let sharpness: Vec<f64> = lobes.iter().map(|l| l.1).collect();
            for (lt, mu) in [(0.0, 0.7), (20.0, 1.3), (1000.0, -0.4), (1e4, 2.0)] {
                let (b, _) = draws();
                for cosine in [false, true] {
                    let mut out = vec![0.25; n];
                    accumulate_sg_term(
                        cosine,
                        Route::Fast,
                        (b, lt, mu),
                        &axes,
                        &sharpness,
                        &mut out,
                    );
                    for j in 0..n {
                        let (l, c, g) = sg_term_product(axes[j], sharpness[j], b, lt);
                        #[allow(unsafe_code)]
                        // SAFETY: the CPU has AVX2 and FMA (checked above).
                        let (e, v) = unsafe {
                            (
                                exp_x4(&[g, 0.0, 0.0, 0.0])[0],
                                fast_x4(cosine, &[l, 0.0, 0.0, 0.0], &[c, 1.0, 1.0, 1.0])[0],
                            )
                        };
                        let want = 0.25 + (mu * e) * v;
                        assert_eq!(out[j].to_bits(), want.to_bits(), "λ {l} c {c} arg {g}");
                        // (An exponent below −746: `e^{arg}` underflows to exactly 0.)
                        if g < -746.0 {
                            left_out += 1;
                        } else {
                            kept += 1;
                        }
                    }
                }
            }
        }
        assert!(left_out > 0 && kept > 0, "{left_out} left out, {kept} kept");
    }

    /// The 4-lane fast route equals the scalar AVX2/FMA one bit for bit (NaN for NaN), on every
    /// branch: NaN, λ = 0, λ ≤ 40, `sT < 6`, table, closed forms, outside the table, `c` clamped.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn fast_x4_equals_scalar_fast_route() {
        use super::{fast_impl, fast_x4, has_avx2_fma};
        if !has_avx2_fma() {
            return;
        }
        let mut lambdas = vec![0.0, 1e-4, 1e-3, 0.5, 1.0, 30.0, 40.0, 41.0, 71.0, 73.0, 1e8];
        lambdas.extend([f64::INFINITY, f64::NAN, 9.99e7, 1.5e8]);
        lambdas.extend((0..400).map(|i| 10f64.powf(-3.5 + 12.0 * f64::from(i) / 400.0)));
        let mut cs = vec![-1.5, -1.0, -0.0, 0.0, 1.0, 1.5, f64::NAN, 1.0 / 16.0];
        cs.extend((0..97).map(|i| -1.0 + 2.0 * f64::from(i) / 96.0));
        let mut n = 0;
        for cosine in [false, true] {
            for (i, &l) in lambdas.iter().enumerate() {
                for (j, &c) in cs.iter().enumerate() {
                    // Four different (λ, c) per call.
                    let ls = [
                        l,
                        lambdas[(i + 7) % lambdas.len()],
                        l,
                        lambdas[(i + 1) % lambdas.len()],
                    ];
                    let cc = [c, c, cs[(j + 3) % cs.len()], cs[(j + 11) % cs.len()]];
                    #[allow(unsafe_code)]
                    // SAFETY: checked above.
                    let v = unsafe { fast_x4(cosine, &ls, &cc) };
                    for k in 0..4 {
                        let w = fast_impl::<true>(ls[k], cc[k], cosine);
                        assert!(
                            v[k].to_bits() == w.to_bits() || (v[k].is_nan() && w.is_nan()),
                            "λ = {:e}, c = {}, cosine {cosine}: {:e} vs {:e}",
                            ls[k],
                            cc[k],
                            v[k],
                            w
                        );
                        n += 1;
                    }
                }
            }
        }
        assert!(n > 100_000);
    }

    /// The AVX2/FMA tensor sum against the portable one on random cells and coordinates (where
    /// the CPU has them): equal to rounding, `≤ 4 ε Σ |C_ab T_a T_b|`.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn tensor_avx2_matches_portable() {
        use super::{has_avx2_fma, tensor_avx2, tensor_portable, Cell, CELL_LEN};
        if !has_avx2_fma() {
            return;
        }
        let mut next = uniform_stream(0x9e37_79b9_7f4a_7c15);
        let mut worst: f64 = 0.0;
        for _ in 0..2000 {
            let mut cell: Cell = [0.0; CELL_LEN];
            for (i, c) in cell.iter_mut().enumerate() {
                *c = next() * 0.5f64.powi((i / 12 + i % 12) as i32);
            }
            let (xl, xv) = (next(), next());
            let p = tensor_portable(&cell, xl, xv);
            #[allow(unsafe_code)]
            // SAFETY: checked above.
            let f = unsafe { tensor_avx2(&cell, xl, xv) };
            let scale: f64 = cell.iter().map(|c| c.abs()).sum();
            worst = worst.max((f - p).abs() / scale);
        }
        assert!(worst < 4.0 * f64::EPSILON, "{worst:e}");
    }

    /// The table coordinate's `log10` against libm's over the table range and beyond (dense in
    /// the mantissa, every octave): within 4e-15 absolute; far outside the range for 0,
    /// subnormals and infinity.
    #[test]
    fn log10_table_matches_libm() {
        let mut worst: f64 = 0.0;
        let mut x = 1e-4;
        while x < 1e9 {
            worst = worst.max((log10_table::<false>(x) - x.log10()).abs());
            worst = worst.max((log10_table::<true>(x) - x.log10()).abs());
            x *= 1.000_37;
        }
        for &x in &[
            1e-3,
            1e8,
            1.0,
            2.0,
            std::f64::consts::SQRT_2,
            0.999_999_999_999,
            7.0e7,
        ] {
            worst = worst.max((log10_table::<false>(x) - f64::log10(x)).abs());
        }
        assert!(worst < 4e-15, "{worst:e}");
        for x in [0.0, 1e-310, f64::INFINITY] {
            let l = log10_table::<false>(x);
            assert!(!(-3.0..8.0).contains(&l), "{x}: {l}");
        }
    }

    #[test]
    fn smooth_erf_is_close_to_erf_odd_and_cancellation_free() {
        let mut worst: f64 = 0.0;
        let mut prev = -1.0;
        for i in 0..=4000 {
            let x = -8.0 + 16.0 * f64::from(i) / 4000.0;
            let e = smooth_erf::<false>(x);
            worst = worst.max((e - libm::erf(x)).abs());
            worst = worst.max((smooth_erf::<true>(x) - libm::erf(x)).abs());
            assert_eq!(e, -smooth_erf::<false>(-x), "odd at {x}");
            assert!(e >= prev - 1e-14, "monotone (to rounding) at {x}");
            prev = e;
        }
        assert!(worst < 3e-7, "{worst:e}");
        // Near 0 it is ≈ 16 a₁ x, with no cancellation (1 − p^{−16} computed as a product).
        for x in [1e-300, 1e-100, 1e-12, 1e-6] {
            let r = smooth_erf::<false>(x) / (16.0 * 0.070_523_078_4 * x);
            assert!((r - 1.0).abs() < 1e-5 * (1.0 + x / 1e-6), "{x}: {r}");
        }
        assert_eq!(smooth_erf::<false>(1e6), 1.0);
        assert_eq!(smooth_erf::<false>(f64::INFINITY), 1.0);
    }
}

//! BRDF lobes as spherical Gaussians (THEORY §1.7, §3.2).
//!
//! A [`Brdf`] describes the reflectance model at a shading point; for a given view direction
//! `wo` (local frame, `n = +z`, `wo.z > 0`) [`Brdf::to_measure`] turns the *known factor* of the
//! illumination integral,
//!
//! ```text
//! p(ω) = f(wo, ω) · max(0, n·ω),
//! ```
//!
//! into an [`SgMeasure`] (a sum of spherical Gaussians, each times the exact clamped cosine), so
//! every BMC quantity (`z`, `V0`, the mass) is a closed-form SG integral. [`Brdf::eval`] is the
//! *true* BRDF (no SG approximation), for references and for the error tables below.
//!
//! | Model | SG form of `p` | Exact? |
//! |---|---|---|
//! | [`Brdf::Lambert`] | [`SgMeasure::diffuse`]: `(ρ/π) max(0, n·ω)` | exact |
//! | [`Brdf::Phong`] | `G(ω; r, m, ρs(m+2)/(2π)) · max(0, n·ω)` | `cos^m α ≈ e^{m(cos α − 1)}` |
//! | [`Brdf::Microfacet`] | one warped NDF lobe `· max(0, n·ω)` (Wang et al. 2009) | approximate |
//! | [`Brdf::SgSum`] | the lobes of an [`SgLobes`] model (e.g. from [`fit_sg_lobes`]) `· max(0, n·ω)` | exact for the model |
//! | [`Brdf::Sum`] | the sum of the parts ([`SgMeasure::plus`]) | as the parts |
//!
//! `r = reflect(wo) = (−wo.x, −wo.y, wo.z)` is the mirror direction of the view.
//!
//! # Phong
//!
//! The normalised Phong BRDF `f = ρs (m+2)/(2π) max(0, r·ω)^m` becomes the SG
//! `G(ω; r, m, ρs(m+2)/(2π))` by `cos^m α ≈ exp(m(cos α − 1))` (same value and curvature at the
//! peak; the SG is slightly wider, since `ln cos α = −α²/2 − α⁴/12 − …` while
//! `cos α − 1 = −α²/2 + α⁴/24 − …`). Measured errors (`tests/brdf.rs`, `phong_errors`; adaptive
//! 1D / graded 2D Gauss–Legendre references):
//!
//! | m | rel. L2 of the lobe (sphere, lobe frame) | lobe integral SG/Phong − 1 | `∫p` error, view 0° | 30° | 60° |
//! |---|---|---|---|---|---|
//! | 10 | 6.14e-2 | +1.00e-1 | +8.0e-2 | +8.0e-2 | +8.9e-2 |
//! | 100 | 6.13e-3 | +1.00e-2 | +9.8e-3 | +9.8e-3 | +9.8e-3 |
//! | 1000 | 6.12e-4 | +1.00e-3 | +1.0e-3 | +1.0e-3 | +1.0e-3 |
//!
//! The lobe-frame numbers are view independent (`∫ SG / ∫ cos^m = (m+1)(1−e^{−2m})/m`); the
//! `∫p` errors are relative errors of the hemispherical integral of `p = f · cos` (the measure's
//! mass) for `ρs = 1`.
//!
//! # Microfacet (GGX / Beckmann)
//!
//! The true BRDF ([`Brdf::eval`]) is the Cook–Torrance microfacet model
//! `f = D(h) F(wo·h) G2(wo, ω) / (4 (n·wo)(n·ω))`, `h = (wo + ω)/|wo + ω|`, with the GGX
//! (Trowbridge–Reitz) or Beckmann NDF `D`, Schlick's Fresnel `F = f0 + (1 − f0)(1 − wo·h)⁵` and
//! the height-correlated Smith masking–shadowing `G2 = 1/(1 + Λ(wo) + Λ(ω))` (Heitz 2014).
//!
//! The SG approximation (Wang et al. 2009):
//!
//! 1. `D(h) ≈ G(h; n, λ_h, 1/(π α²))` with the sharpness of
//!    [`Distribution::ndf_sharpness`]: GGX `λ_h = 2/α² − 2` (Tokuyoshi's mapping; the projected
//!    area `∫ D_SG (n·h) dh` is `1 + O(α²)`: 1.001 at α = 0.05, 1.045 at α = 0.3), Beckmann
//!    `λ_h = 2/α² − 4` (the exact peak curvature of the Beckmann NDF). Both were chosen
//!    numerically against the alternatives `2/α²`, `2/α² − 1`, `2/α² − 2`, `2/α² − 4` (and
//!    `4/α² − 4`, the GGX peak curvature, which halves the GGX lobe's mass): see the
//!    `microfacet_sharpness_mappings` test, whose table is reproduced in the
//!    [`Distribution::ndf_sharpness`] docs.
//! 2. Warp to incident directions: axis `r = reflect(wo)`, `λ_ω = λ_h / (4 (n·wo))` (the
//!    geometric mean of the in-plane and out-of-plane Jacobians of `h ↦ ω` at the lobe centre).
//! 3. Amplitude: `1/(π α²) · F(n·wo) · G2(wo, r) / (4 (n·wo)(n·r))`, i.e. Fresnel, masking–
//!    shadowing and the `1/(4 (n·wo)(n·ω))` factor of the BRDF frozen at the lobe centre
//!    (`ω = r`, `h = n`, `wo·h = n·r = n·wo`). The half-vector Jacobian `dh/dω = 1/(4 (wo·h))`
//!    is *already* the `1/4` of that factor — it is not applied a second time.
//! 4. `p = lobe × max(0, n·ω)` with the **exact** clamped cosine ([`SgMeasure::glossy`], THEORY
//!    §1.7 option (c)).
//!
//! Measured approximation errors of `p` against the true BRDF times the cosine, `f0 = 0.04`
//! (`tests/brdf.rs`, `microfacet_error_table`; graded 16-point Gauss–Legendre product rule in
//! `(θ, φ)`, checked against a rule twice as fine). "∫p" is the relative error of the
//! hemispherical integral `∫ f cos` (the directional albedo); "L2" is
//! `‖p_SG − p‖₂ / ‖p‖₂` over the hemisphere.
//!
//! GGX (`λ_h = 2/α² − 2`):
//!
//! | α | ∫p 0° | ∫p 30° | ∫p 60° | L2 0° | L2 30° | L2 60° |
//! |---|---|---|---|---|---|---|
//! | 0.05 | +0.0001 | −0.0008 | −0.016 | 0.276 | 0.288 | 0.468 |
//! | 0.1 | +0.0012 | −0.0004 | −0.009 | 0.267 | 0.286 | 0.523 |
//! | 0.2 | +0.0071 | +0.010 | +0.087 | 0.232 | 0.278 | 0.626 |
//! | 0.3 | +0.0054 | +0.025 | +0.224 | 0.177 | 0.266 | 0.706 |
//! | 0.5 | −0.067 | +0.011 | +0.518 | 0.092 | 0.222 | 0.871 |
//!
//! Beckmann (`λ_h = 2/α² − 4`):
//!
//! | α | ∫p 0° | ∫p 30° | ∫p 60° | L2 0° | L2 30° | L2 60° |
//! |---|---|---|---|---|---|---|
//! | 0.05 | −0.0000 | +0.0004 | −0.008 | 0.002 | 0.076 | 0.368 |
//! | 0.1 | −0.0004 | +0.0014 | −0.029 | 0.007 | 0.089 | 0.444 |
//! | 0.2 | −0.0076 | −0.0011 | +0.005 | 0.028 | 0.134 | 0.609 |
//! | 0.3 | −0.045 | −0.016 | +0.210 | 0.065 | 0.203 | 0.683 |
//! | 0.5 | −0.221 | −0.060 | +0.974 | 0.211 | 0.293 | 0.985 |
//!
//! Reading the tables: one SG cannot follow the GGX NDF's long tails (L2 of `p` 18–29 % at
//! views ≤ 30° for α ≤ 0.3), but it matches the integral to ≤ 2.5 % there; at grazing views the
//! true lobe is strongly anisotropic (stretched out of the plane of incidence and cut by the
//! horizon), which one isotropic SG cannot follow — beyond ≈ 45° view and α ≳ 0.2 prefer a
//! fitted multi-lobe model ([`fit_sg_lobes`]) per view elevation.
//!
//! # Fitting
//!
//! [`fit_sg_lobes`] fits `Σ_k μ_k exp(λ_k(ω·a_k − 1))` (K = 1..4, `μ_k > 0`) to any BRDF slice
//! `ω ↦ f(wo, ω)` by weighted least squares over a graded product quadrature of the hemisphere
//! (so the objective is the L2 integral), with a deterministic greedy initialisation and
//! Levenberg–Marquardt with analytic Jacobians. The result is an [`SgLobes`] model, stored in a
//! canonical frame (view in the `xz`-plane): for an **isotropic** BRDF the fit for one view
//! elevation serves every view azimuth by a rotation about `n`, which
//! [`SgLobes::lobes_for_view`] applies. Fit one model per view elevation (e.g. a small table over
//! `n·wo`) for other elevations.
//!
//! # Example
//!
//! ```
//! use adaptive_bmc::brdf::{Brdf, Distribution};
//! use adaptive_bmc::measure::Measure;
//! use glam::DVec3;
//!
//! # fn main() -> adaptive_bmc::Result<()> {
//! // A diffuse base plus a GGX coat, seen from 30° off the normal.
//! let brdf = Brdf::lambert(0.5)?.plus(Brdf::microfacet(Distribution::Ggx, 0.2, 0.04)?);
//! let wo = DVec3::new(0.5, 0.0, 0.75f64.sqrt());
//! let p = brdf.to_measure(wo)?;
//! // Closed-form mass ∫ f cos: 0.5 (diffuse) + ≈ 0.038 (specular directional albedo).
//! assert!((p.mass() - 0.538).abs() < 0.005);
//! // The true BRDF, e.g. for a reference render.
//! let wi = DVec3::new(-0.5, 0.0, 0.75f64.sqrt());
//! assert!(brdf.eval(wo, wi) > 0.5 / std::f64::consts::PI);
//! # Ok(())
//! # }
//! ```

// `!(x > 0.0)` is used on purpose: it rejects NaN together with the out-of-range values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::sync::OnceLock;

use glam::DVec3;

use crate::error::{Error, Result};
use crate::linalg::solve_spd;
use crate::measure::{MeasureTerm, SgMeasure};
use crate::points::{Fibonacci, PointGenerator};
use crate::sg::SphericalGaussian;
use crate::special::{gauss_legendre, GaussLegendre};

/// The smallest accepted microfacet roughness `α` (NDF sharpness ≈ `2/α² = 2·10⁶`).
pub const MIN_ROUGHNESS: f64 = 1e-3;

/// The largest accepted Phong exponent (the SG sharpness of the lobe).
pub const MAX_PHONG_EXPONENT: f64 = 1e6;

/// Accepted deviation of the view direction's length from 1.
pub const VIEW_UNIT_TOLERANCE: f64 = 1e-6;

/// The largest number of lobes [`fit_sg_lobes`] fits.
pub const MAX_FIT_LOBES: usize = 4;

/// The mirror direction of `wo` about the normal `n = +z`: `(−wo.x, −wo.y, wo.z)`.
///
/// # Example
/// ```
/// use adaptive_bmc::brdf::reflect;
/// use glam::DVec3;
/// assert_eq!(reflect(DVec3::new(0.6, 0.0, 0.8)), DVec3::new(-0.6, 0.0, 0.8));
/// ```
#[inline]
#[must_use]
pub fn reflect(wo: DVec3) -> DVec3 {
    DVec3::new(-wo.x, -wo.y, wo.z)
}

/// Schlick's Fresnel approximation `F = f0 + (1 − f0)(1 − cos)⁵`, with `cos` clamped to `[0, 1]`.
///
/// # Example
/// ```
/// use adaptive_bmc::brdf::fresnel_schlick;
/// assert_eq!(fresnel_schlick(0.04, 1.0), 0.04);
/// assert_eq!(fresnel_schlick(0.04, 0.0), 1.0);
/// ```
#[inline]
#[must_use]
pub fn fresnel_schlick(f0: f64, cos: f64) -> f64 {
    let c = 1.0 - cos.clamp(0.0, 1.0);
    let c2 = c * c;
    f0 + (1.0 - f0) * (c2 * c2 * c)
}

/// A microfacet normal distribution function (NDF).
///
/// Both are isotropic, parameterised by the roughness `α` (GGX: the Trowbridge–Reitz `α`;
/// Beckmann: the RMS slope `m`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Distribution {
    /// GGX / Trowbridge–Reitz: `D(h) = α² / (π ((n·h)²(α² − 1) + 1)²)`.
    #[default]
    Ggx,
    /// Beckmann: `D(h) = exp(−tan²θ_h/α²) / (π α² cos⁴θ_h)`.
    Beckmann,
}

impl Distribution {
    /// The NDF `D(h)` for `cos_h = n·h` (0 for `cos_h ≤ 0`), normalised so that
    /// `∫ D(h) (n·h) dh = 1` over the hemisphere.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Distribution;
    /// use std::f64::consts::PI;
    /// // Peak value 1/(π α²) for both distributions.
    /// let a = 0.3;
    /// assert!((Distribution::Ggx.ndf(1.0, a) - 1.0 / (PI * a * a)).abs() < 1e-12);
    /// assert!((Distribution::Beckmann.ndf(1.0, a) - 1.0 / (PI * a * a)).abs() < 1e-12);
    /// ```
    #[must_use]
    pub fn ndf(self, cos_h: f64, alpha: f64) -> f64 {
        if !(cos_h > 0.0) {
            return 0.0;
        }
        let c2 = (cos_h * cos_h).min(1.0);
        let a2 = alpha * alpha;
        match self {
            Distribution::Ggx => {
                // (n·h)²(α² − 1) + 1 = α² + sin²θ (1 − α²), cancellation-free near the peak.
                let s2 = 1.0 - c2;
                let d = a2 + s2 * (1.0 - a2);
                a2 / (PI * d * d)
            }
            Distribution::Beckmann => {
                let t2 = (1.0 - c2) / c2;
                (-t2 / a2).exp() / (PI * a2 * c2 * c2)
            }
        }
    }

    /// Smith's auxiliary function `Λ(v)` for a direction with `cos = n·v` (`+∞` for `cos ≤ 0`,
    /// `0` at the pole). `G1 = 1/(1 + Λ)`.
    ///
    /// GGX: `Λ = (√(1 + α² tan²θ) − 1)/2`; Beckmann: `Λ = (erf(a) − 1)/2 + e^{−a²}/(2a√π)`,
    /// `a = 1/(α tanθ)` (both from Heitz 2014, *Understanding the Masking-Shadowing Function*).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Distribution;
    /// assert_eq!(Distribution::Ggx.smith_lambda(1.0, 0.5), 0.0);
    /// // GGX at 60° and α = 1: (√(1 + 3) − 1)/2 = 0.5.
    /// assert!((Distribution::Ggx.smith_lambda(0.5, 1.0) - 0.5).abs() < 1e-15);
    /// ```
    #[must_use]
    pub fn smith_lambda(self, cos: f64, alpha: f64) -> f64 {
        if !(cos > 0.0) {
            return f64::INFINITY;
        }
        let c2 = (cos * cos).min(1.0);
        let s2 = 1.0 - c2;
        if s2 == 0.0 {
            return 0.0;
        }
        match self {
            Distribution::Ggx => {
                let x = alpha * alpha * s2 / c2; // α² tan²θ
                0.5 * x / (1.0 + (1.0 + x).sqrt())
            }
            Distribution::Beckmann => {
                let a = cos / (alpha * s2.sqrt());
                if a > 26.0 {
                    // e^{−a²} underflows relative to 1: Λ < 1e-296.
                    return 0.0;
                }
                // (erf(a) − 1)/2 + e^{−a²}/(2a√π) = (e^{−a²}/(a√π) − erfc(a))/2
                let v = 0.5 * ((-a * a).exp() / (a * PI.sqrt()) - libm::erfc(a));
                v.max(0.0)
            }
        }
    }

    /// The height-correlated Smith masking–shadowing function
    /// `G2(wo, wi) = 1/(1 + Λ(wo) + Λ(wi))`, from the cosines `n·wo` and `n·wi` (0 if either is
    /// `≤ 0`).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Distribution;
    /// assert_eq!(Distribution::Beckmann.masking_shadowing(1.0, 1.0, 0.3), 1.0);
    /// assert_eq!(Distribution::Ggx.masking_shadowing(0.5, 0.0, 0.3), 0.0);
    /// ```
    #[must_use]
    pub fn masking_shadowing(self, cos_o: f64, cos_i: f64, alpha: f64) -> f64 {
        if !(cos_o > 0.0 && cos_i > 0.0) {
            return 0.0;
        }
        1.0 / (1.0 + self.smith_lambda(cos_o, alpha) + self.smith_lambda(cos_i, alpha))
    }

    /// The sharpness `λ_h` of the SG fit `D(h) ≈ (1/(π α²)) exp(λ_h ((n·h) − 1))` of the NDF:
    /// GGX `max(0, 2/α² − 2)`, Beckmann `max(0, 2/α² − 4)`.
    ///
    /// The mappings were chosen numerically (`tests/brdf.rs`, `microfacet_sharpness_mappings`),
    /// by the error of the resulting SG measure `p` (integral and L2, views 0° and 30°) against
    /// the true BRDF × cosine. Relative error of `∫ p` at view 0° / 30°, `f0 = 0.04`, per
    /// candidate `λ_h`:
    ///
    /// | NDF, α | `2/α²` | `2/α² − 1` | `2/α² − 2` | `2/α² − 4` |
    /// |---|---|---|---|---|
    /// | GGX 0.1 | −0.009 / −0.010 | −0.004 / −0.005 | **+0.001 / −0.000** | +0.011 / +0.010 |
    /// | GGX 0.3 | −0.065 / −0.051 | −0.031 / −0.015 | **+0.005 / +0.025** | +0.087 / +0.114 |
    /// | GGX 0.5 | −0.176 / −0.132 | −0.124 / −0.065 | **−0.067 / +0.011** | +0.068 / +0.202 |
    /// | Beckmann 0.1 | −0.020 / −0.018 | −0.015 / −0.014 | −0.010 / −0.009 | **−0.000 / +0.001** |
    /// | Beckmann 0.3 | −0.179 / −0.161 | −0.149 / −0.129 | −0.117 / −0.094 | **−0.045 / −0.016** |
    /// | Beckmann 0.5 | −0.399 / −0.321 | −0.361 / −0.269 | −0.319 / −0.210 | **−0.221 / −0.060** |
    ///
    /// For GGX, `2/α² − 2` is Tokuyoshi's mapping (projected area ≈ 1); the peak-curvature match
    /// `4/α² − 4` loses half of the lobe's mass to the GGX tails (−0.49 at α = 0.1). For
    /// Beckmann, `2/α² − 4` is the exact peak curvature of `D` in `n·h`; Wang et al.'s `2/α²`
    /// is its small-α limit.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Distribution;
    /// assert_eq!(Distribution::Ggx.ndf_sharpness(0.5), 6.0);
    /// assert_eq!(Distribution::Beckmann.ndf_sharpness(0.5), 4.0);
    /// assert_eq!(Distribution::Ggx.ndf_sharpness(1.0), 0.0);
    /// ```
    #[must_use]
    pub fn ndf_sharpness(self, alpha: f64) -> f64 {
        let base = 2.0 / (alpha * alpha);
        match self {
            Distribution::Ggx => (base - 2.0).max(0.0),
            Distribution::Beckmann => (base - 4.0).max(0.0),
        }
    }
}

/// A BRDF model at a shading point, convertible to an SG measure for a view direction.
///
/// All directions are unit vectors in the local frame (`n = +z`). Construct with the checked
/// constructors ([`Brdf::lambert`], [`Brdf::phong`], [`Brdf::microfacet`], [`Brdf::sum`]) or
/// directly; [`Brdf::to_measure`] validates the parameters either way (see [`Brdf::validate`]).
/// The BRDFs are not required to conserve energy (e.g. `albedo + specular ≤ 1` is not enforced).
///
/// See the [module docs](self) for the SG forms and their measured errors.
///
/// # Example
/// ```
/// use adaptive_bmc::brdf::Brdf;
/// use adaptive_bmc::measure::Measure;
/// use glam::DVec3;
/// # fn main() -> adaptive_bmc::Result<()> {
/// let phong = Brdf::phong(100.0, 0.5)?;
/// let p = phong.to_measure(DVec3::Z)?; // normal view: lobe at the pole
/// // The SG lobe integrates to (m+1)(1−e^{−2m})/m ≈ 1.01 times the Phong lobe.
/// assert!((p.mass() / 0.5 - 1.0).abs() < 0.011);
/// assert!(Brdf::phong(f64::NAN, 0.5).is_err());
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum Brdf {
    /// Lambertian `f = ρ/π`.
    Lambert {
        /// The albedo `ρ ≥ 0`.
        albedo: f64,
    },
    /// Normalised Phong `f = ρs (m+2)/(2π) max(0, r·ω)^m` about the mirror direction `r`.
    Phong {
        /// The exponent `m`, in `(0, 1e6]`.
        exponent: f64,
        /// The specular reflectance `ρs ≥ 0` (the lobe's albedo at normal incidence, ignoring
        /// the horizon).
        specular: f64,
    },
    /// Cook–Torrance microfacet BRDF with Smith (height-correlated) masking–shadowing and
    /// Schlick's Fresnel.
    Microfacet {
        /// The normal distribution function.
        distribution: Distribution,
        /// The roughness `α`, in `[1e-3, 1]`.
        roughness: f64,
        /// The Fresnel reflectance at normal incidence, in `[0, 1]`.
        f0: f64,
    },
    /// A sum of SG lobes, e.g. a fitted model ([`fit_sg_lobes`]).
    SgSum(SgLobes),
    /// A sum of BRDFs (e.g. diffuse + specular layers).
    Sum(Vec<Brdf>),
}

impl Brdf {
    /// A Lambertian BRDF.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `albedo` if negative or not finite.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Brdf;
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let b = Brdf::lambert(0.8)?;
    /// assert_eq!(b.eval(DVec3::Z, DVec3::Z), 0.8 / std::f64::consts::PI);
    /// assert!(Brdf::lambert(-0.1).is_err());
    /// # Ok(())
    /// # }
    /// ```
    pub fn lambert(albedo: f64) -> Result<Brdf> {
        let b = Brdf::Lambert { albedo };
        b.validate()?;
        Ok(b)
    }

    /// A normalised Phong BRDF with exponent `m` and specular reflectance `ρs`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `exponent` unless `0 < m ≤ 1e6` (NaN rejected);
    /// `specular` if negative or not finite.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::{reflect, Brdf};
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let b = Brdf::phong(10.0, 1.0)?;
    /// let wo = DVec3::new(0.6, 0.0, 0.8);
    /// // Peak value (m+2)/(2π) at the mirror direction.
    /// assert!((b.eval(wo, reflect(wo)) - 12.0 / (2.0 * std::f64::consts::PI)).abs() < 1e-12);
    /// # Ok(())
    /// # }
    /// ```
    pub fn phong(exponent: f64, specular: f64) -> Result<Brdf> {
        let b = Brdf::Phong { exponent, specular };
        b.validate()?;
        Ok(b)
    }

    /// A microfacet BRDF (GGX or Beckmann NDF, Smith masking–shadowing, Schlick Fresnel).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `roughness` unless `1e-3 ≤ α ≤ 1`; `f0` unless `0 ≤ f0 ≤ 1`.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::{Brdf, Distribution};
    /// assert!(Brdf::microfacet(Distribution::Ggx, 0.3, 0.04).is_ok());
    /// assert!(Brdf::microfacet(Distribution::Ggx, -0.3, 0.04).is_err());
    /// ```
    pub fn microfacet(distribution: Distribution, roughness: f64, f0: f64) -> Result<Brdf> {
        let b = Brdf::Microfacet {
            distribution,
            roughness,
            f0,
        };
        b.validate()?;
        Ok(b)
    }

    /// A sum of BRDFs.
    ///
    /// # Errors
    /// [`Error::Empty`] if `parts` is empty; the first error of [`Brdf::validate`] of a part.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Brdf;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let b = Brdf::sum(vec![Brdf::lambert(0.3)?, Brdf::phong(50.0, 0.2)?])?;
    /// assert!(Brdf::sum(vec![]).is_err());
    /// # Ok(())
    /// # }
    /// ```
    pub fn sum(parts: Vec<Brdf>) -> Result<Brdf> {
        let b = Brdf::Sum(parts);
        b.validate()?;
        Ok(b)
    }

    /// `self + other` (flattening nested sums).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Brdf;
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let b = Brdf::lambert(0.25)?.plus(Brdf::lambert(0.5)?);
    /// assert!((b.eval(DVec3::Z, DVec3::Z) - 0.75 / std::f64::consts::PI).abs() < 1e-15);
    /// # Ok(())
    /// # }
    /// ```
    #[must_use]
    pub fn plus(self, other: Brdf) -> Brdf {
        let mut parts = match self {
            Brdf::Sum(p) => p,
            b => vec![b],
        };
        match other {
            Brdf::Sum(p) => parts.extend(p),
            b => parts.push(b),
        }
        Brdf::Sum(parts)
    }

    /// Checks the parameters (recursively for sums).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the first invalid parameter (`albedo`, `exponent`,
    /// `specular`, `roughness`, `f0`, or the lobes of an [`SgLobes`]); [`Error::Empty`] for an
    /// empty sum.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::{Brdf, Distribution};
    /// use adaptive_bmc::Error;
    /// let b = Brdf::Microfacet { distribution: Distribution::Beckmann, roughness: 0.2, f0: 1.5 };
    /// assert!(matches!(b.validate(), Err(Error::InvalidParameter { name: "f0", .. })));
    /// ```
    pub fn validate(&self) -> Result<()> {
        match self {
            Brdf::Lambert { albedo } => check(
                "albedo",
                *albedo,
                albedo.is_finite() && *albedo >= 0.0,
                "must be finite and >= 0",
            ),
            Brdf::Phong { exponent, specular } => {
                check(
                    "exponent",
                    *exponent,
                    *exponent > 0.0 && *exponent <= MAX_PHONG_EXPONENT,
                    "must be in (0, 1e6]",
                )?;
                check(
                    "specular",
                    *specular,
                    specular.is_finite() && *specular >= 0.0,
                    "must be finite and >= 0",
                )
            }
            Brdf::Microfacet { roughness, f0, .. } => {
                check(
                    "roughness",
                    *roughness,
                    *roughness >= MIN_ROUGHNESS && *roughness <= 1.0,
                    "must be in [1e-3, 1]",
                )?;
                check("f0", *f0, *f0 >= 0.0 && *f0 <= 1.0, "must be in [0, 1]")
            }
            Brdf::SgSum(lobes) => lobes.validate(),
            Brdf::Sum(parts) => {
                if parts.is_empty() {
                    return Err(Error::Empty { what: "BRDF sum" });
                }
                parts.iter().try_for_each(Brdf::validate)
            }
        }
    }

    /// The true BRDF `f(wo, wi)` (no SG approximation; for [`Brdf::SgSum`] the SG model itself).
    ///
    /// `wo`, `wi` are unit vectors in the local frame; the value is 0 unless both are strictly
    /// above the horizon. Parameters are not validated here (invalid ones give NaN or
    /// meaningless values, never a panic): validate once with [`Brdf::validate`].
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::{Brdf, Distribution};
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let b = Brdf::microfacet(Distribution::Ggx, 0.3, 0.04)?;
    /// let (wo, wi) = (DVec3::new(0.6, 0.0, 0.8), DVec3::new(0.0, 0.28, 0.96));
    /// assert!((b.eval(wo, wi) - b.eval(wi, wo)).abs() < 1e-15); // reciprocity
    /// assert_eq!(b.eval(wo, -wi), 0.0);
    /// # Ok(())
    /// # }
    /// ```
    #[must_use]
    pub fn eval(&self, wo: DVec3, wi: DVec3) -> f64 {
        if !(wo.z > 0.0 && wi.z > 0.0) {
            return 0.0;
        }
        match self {
            Brdf::Lambert { albedo } => albedo / PI,
            Brdf::Phong { exponent, specular } => {
                let c = reflect(wo).dot(wi);
                if c <= 0.0 {
                    0.0
                } else {
                    specular * (exponent + 2.0) / TAU * c.min(1.0).powf(*exponent)
                }
            }
            Brdf::Microfacet {
                distribution,
                roughness,
                f0,
            } => microfacet_eval(*distribution, *roughness, *f0, wo, wi),
            Brdf::SgSum(lobes) => lobes.eval(wo, wi),
            Brdf::Sum(parts) => parts.iter().map(|b| b.eval(wo, wi)).sum(),
        }
    }

    /// The true integrand factor `p(ω) = f(wo, ω) · max(0, n·ω)`.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::Brdf;
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let b = Brdf::lambert(1.0)?;
    /// let wi = DVec3::new(0.6, 0.0, 0.8);
    /// assert!((b.eval_cos(DVec3::Z, wi) - 0.8 / std::f64::consts::PI).abs() < 1e-15);
    /// # Ok(())
    /// # }
    /// ```
    #[must_use]
    pub fn eval_cos(&self, wo: DVec3, wi: DVec3) -> f64 {
        self.eval(wo, wi) * wi.z.max(0.0)
    }

    /// The SG measure `p(ω) ≈ f(wo, ω) max(0, n·ω)` for the view `wo` (module docs: forms and
    /// errors). Lambert and [`Brdf::SgSum`] are exact; sums add their parts'
    /// terms ([`SgMeasure::plus`]).
    ///
    /// # Errors
    /// * [`Error::NonFiniteDirection`] / [`Error::NonUnitDirection`] (index 0) for a non-finite
    ///   or non-unit `wo` (tolerance [`VIEW_UNIT_TOLERANCE`]);
    /// * [`Error::BelowHorizon`] (index 0) unless `wo.z > 0`;
    /// * the errors of [`Brdf::validate`].
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::{Brdf, Distribution};
    /// use adaptive_bmc::measure::Measure;
    /// use adaptive_bmc::Error;
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let b = Brdf::microfacet(Distribution::Ggx, 0.1, 0.04)?;
    /// let p = b.to_measure(DVec3::Z)?;
    /// assert!((p.mass() - 0.0396).abs() < 1e-3); // directional albedo ≈ f0 = 0.04
    /// let below = DVec3::new(0.6, 0.0, -0.8);
    /// assert!(matches!(b.to_measure(below), Err(Error::BelowHorizon { .. })));
    /// # Ok(())
    /// # }
    /// ```
    pub fn to_measure(&self, wo: DVec3) -> Result<SgMeasure> {
        let wo = validate_view(wo)?;
        self.validate()?;
        Ok(self.measure_unchecked(wo))
    }

    fn measure_unchecked(&self, wo: DVec3) -> SgMeasure {
        match self {
            Brdf::Lambert { albedo } => {
                SgMeasure::diffuse(*albedo).unwrap_or_else(|_| unreachable_measure())
            }
            Brdf::Phong { exponent, specular } => {
                SgMeasure::glossy(SphericalGaussian::from_normalized(
                    reflect(wo),
                    *exponent,
                    specular * (exponent + 2.0) / TAU,
                ))
            }
            Brdf::Microfacet {
                distribution,
                roughness,
                f0,
            } => SgMeasure::glossy(microfacet_lobe(*distribution, *roughness, *f0, wo)),
            Brdf::SgSum(lobes) => {
                let terms = lobes
                    .lobes_for_view(wo)
                    .into_iter()
                    .map(|lobe| MeasureTerm { lobe, cosine: true })
                    .collect();
                SgMeasure::from_terms(terms).unwrap_or_else(|_| unreachable_measure())
            }
            Brdf::Sum(parts) => {
                let mut it = parts.iter().map(|b| b.measure_unchecked(wo));
                let first = it.next().unwrap_or_else(unreachable_measure);
                it.fold(first, |acc, m| acc.plus(&m))
            }
        }
    }

    /// Fits a K-lobe SG model to this BRDF's slice at `wo` ([`fit_sg_lobes`] on [`Brdf::eval`]).
    ///
    /// # Errors
    /// The errors of [`Brdf::validate`] and of [`fit_sg_lobes`].
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::brdf::{Brdf, Distribution, FitOptions};
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let ggx = Brdf::microfacet(Distribution::Ggx, 0.3, 0.04)?;
    /// let wo = DVec3::new(0.5, 0.0, 0.75f64.sqrt());
    /// let fit = ggx.fit(wo, &FitOptions { lobes: 2, ..FitOptions::default() })?;
    /// assert!(fit.relative_l2_error() < 0.2);
    /// let model = fit.into_brdf(); // Brdf::SgSum, usable for every azimuth at this elevation
    /// # let _ = model;
    /// # Ok(())
    /// # }
    /// ```
    pub fn fit(&self, wo: DVec3, options: &FitOptions) -> Result<SgFit> {
        self.validate()?;
        fit_sg_lobes(|o, i| self.eval(o, i), wo, options)
    }
}

/// Never reached: the measure constructors only fail on inputs validated before.
#[cold]
fn unreachable_measure() -> SgMeasure {
    SgMeasure::uniform()
}

fn check(name: &'static str, value: f64, ok: bool, reason: &'static str) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(Error::InvalidParameter {
            name,
            value,
            reason,
        })
    }
}

/// Validates a view direction: finite, unit (within [`VIEW_UNIT_TOLERANCE`]), strictly above the
/// horizon; returns it renormalised.
fn validate_view(wo: DVec3) -> Result<DVec3> {
    if !wo.is_finite() {
        return Err(Error::NonFiniteDirection {
            index: 0,
            value: wo.to_array(),
        });
    }
    let length = wo.length();
    if !((length - 1.0).abs() <= VIEW_UNIT_TOLERANCE) {
        return Err(Error::NonUnitDirection {
            index: 0,
            length,
            tolerance: VIEW_UNIT_TOLERANCE,
        });
    }
    if !(wo.z > 0.0) {
        return Err(Error::BelowHorizon { index: 0, z: wo.z });
    }
    Ok(wo / length)
}

fn microfacet_eval(dist: Distribution, alpha: f64, f0: f64, wo: DVec3, wi: DVec3) -> f64 {
    let sum = wo + wi;
    let len = sum.length();
    if !(len > 0.0) {
        return 0.0;
    }
    let h = sum / len;
    let d = dist.ndf(h.z, alpha);
    if d == 0.0 {
        return 0.0;
    }
    let f = fresnel_schlick(f0, wo.dot(h));
    let g = dist.masking_shadowing(wo.z, wi.z, alpha);
    d * f * g / (4.0 * wo.z * wi.z)
}

/// The warped SG lobe of the microfacet BRDF for the view `wo` (module docs, steps 1–3).
fn microfacet_lobe(dist: Distribution, alpha: f64, f0: f64, wo: DVec3) -> SphericalGaussian {
    let cos_o = wo.z;
    let lambda = dist.ndf_sharpness(alpha) / (4.0 * cos_o);
    let f = fresnel_schlick(f0, cos_o);
    let g = dist.masking_shadowing(cos_o, cos_o, alpha);
    let amplitude = f * g / (PI * alpha * alpha * 4.0 * cos_o * cos_o);
    SphericalGaussian::from_normalized(reflect(wo), lambda, amplitude)
}

/// Rotation about `n = +z` by the angle with cosine `c` and sine `s`.
#[inline]
fn rotate_z(v: DVec3, c: f64, s: f64) -> DVec3 {
    DVec3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

/// Cosine and sine of the view azimuth (`(1, 0)` for a view at the pole).
fn view_azimuth(wo: DVec3) -> (f64, f64) {
    let r = wo.x.hypot(wo.y);
    if r > 0.0 {
        (wo.x / r, wo.y / r)
    } else {
        (1.0, 0.0)
    }
}

/// A sum of SG lobes `f(wo, ω) = Σ_k G_k(ω)` for one view elevation, stored in the canonical
/// frame where the view lies in the `xz`-plane, `wo = (sin θo, 0, cos θo)`.
///
/// For any view `wo` the lobes are rotated about `n` by the view's azimuth
/// ([`SgLobes::lobes_for_view`]): for an isotropic BRDF this reproduces the fitted slice for
/// every azimuth. The elevation is **not** adapted: the model represents the BRDF at the
/// elevation [`SgLobes::view_cos`] it was built for (fit one model per elevation).
///
/// # Example
/// ```
/// use adaptive_bmc::brdf::SgLobes;
/// use adaptive_bmc::sg::SphericalGaussian;
/// use glam::DVec3;
/// # fn main() -> adaptive_bmc::Result<()> {
/// let wo = DVec3::new(0.0, 0.6, 0.8); // view at azimuth 90°
/// let lobe = SphericalGaussian::new(DVec3::new(0.0, -0.6, 0.8), 50.0, 2.0)?;
/// let model = SgLobes::new(wo, vec![lobe])?;
/// // Stored canonically (view azimuth 0), given back for any azimuth.
/// assert!((model.lobes()[0].axis() - DVec3::new(-0.6, 0.0, 0.8)).length() < 1e-15);
/// let other = DVec3::new(-0.6, 0.0, 0.8);
/// assert!((model.lobes_for_view(other)[0].axis() - DVec3::new(0.6, 0.0, 0.8)).length() < 1e-15);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SgLobes {
    view_cos: f64,
    lobes: Vec<SphericalGaussian>,
}

impl SgLobes {
    /// A model from lobes given for the view `view` (any azimuth; the lobes are stored rotated to
    /// the canonical frame).
    ///
    /// # Errors
    /// The view errors of [`Brdf::to_measure`]; [`Error::Empty`] if `lobes` is empty;
    /// [`Error::InvalidParameter`] `amplitude` if an amplitude is negative or not finite.
    pub fn new(view: DVec3, lobes: Vec<SphericalGaussian>) -> Result<SgLobes> {
        let view = validate_view(view)?;
        let (c, s) = view_azimuth(view);
        let lobes = lobes
            .into_iter()
            .map(|g| {
                SphericalGaussian::from_normalized(
                    rotate_z(g.axis(), c, -s).normalize(),
                    g.sharpness(),
                    g.amplitude(),
                )
            })
            .collect();
        let model = SgLobes {
            view_cos: view.z,
            lobes,
        };
        model.validate()?;
        Ok(model)
    }

    fn validate(&self) -> Result<()> {
        if self.lobes.is_empty() {
            return Err(Error::Empty { what: "SG lobes" });
        }
        for g in &self.lobes {
            check(
                "amplitude",
                g.amplitude(),
                g.amplitude().is_finite() && g.amplitude() >= 0.0,
                "SG BRDF lobes must have finite, non-negative amplitudes",
            )?;
            check(
                "sharpness",
                g.sharpness(),
                g.sharpness().is_finite() && g.sharpness() >= 0.0,
                "must be finite and >= 0",
            )?;
        }
        check(
            "view_cos",
            self.view_cos,
            self.view_cos > 0.0 && self.view_cos <= 1.0,
            "must be in (0, 1]",
        )
    }

    /// `n·wo` of the view elevation the model was built for.
    #[must_use]
    pub fn view_cos(&self) -> f64 {
        self.view_cos
    }

    /// The canonical view `(sin θo, 0, cos θo)` the stored lobes refer to.
    #[must_use]
    pub fn canonical_view(&self) -> DVec3 {
        let c = self.view_cos.min(1.0);
        DVec3::new((1.0 - c * c).max(0.0).sqrt(), 0.0, c)
    }

    /// The lobes in the canonical frame.
    #[must_use]
    pub fn lobes(&self) -> &[SphericalGaussian] {
        &self.lobes
    }

    /// The lobes rotated about `n` to the azimuth of `wo` (its elevation is ignored).
    #[must_use]
    pub fn lobes_for_view(&self, wo: DVec3) -> Vec<SphericalGaussian> {
        let (c, s) = view_azimuth(wo);
        self.lobes
            .iter()
            .map(|g| {
                SphericalGaussian::from_normalized(
                    rotate_z(g.axis(), c, s).normalize(),
                    g.sharpness(),
                    g.amplitude(),
                )
            })
            .collect()
    }

    /// The model's value `Σ_k G_k(wi)` for the view `wo` (rotated as in
    /// [`SgLobes::lobes_for_view`]); 0 unless `wo.z > 0` and `wi.z > 0`.
    #[must_use]
    pub fn eval(&self, wo: DVec3, wi: DVec3) -> f64 {
        if !(wo.z > 0.0 && wi.z > 0.0) {
            return 0.0;
        }
        // Rotate wi into the canonical frame instead of rotating every lobe.
        let (c, s) = view_azimuth(wo);
        let w = rotate_z(wi, c, -s);
        self.lobes.iter().map(|g| g.eval(w)).sum()
    }
}

/// The weighting of the least-squares objective of [`fit_sg_lobes`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum FitWeight {
    /// Plain L2 of the BRDF over the hemisphere: `∫_H (model − f)² dω`.
    #[default]
    Uniform,
    /// L2 of the integrand factor `p = f cos`: `∫_H (model − f)² (n·ω)² dω` (the error that
    /// matters for the measure; de-emphasises grazing directions).
    Cosine,
}

/// Options of [`fit_sg_lobes`].
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct FitOptions {
    /// The (maximal) number of lobes K, `1..=4`. Fewer are returned if the residual vanishes
    /// (relative L2 below `1e-9`) before K lobes are placed.
    pub lobes: usize,
    /// Levenberg–Marquardt iterations per greedy stage (≥ 1).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the objective by less than this fraction (≥ 0).
    pub tolerance: f64,
    /// The objective's weighting.
    pub weight: FitWeight,
}

impl Default for FitOptions {
    /// Two lobes, 200 iterations per stage, tolerance 1e-12, uniform weighting.
    fn default() -> Self {
        FitOptions {
            lobes: 2,
            max_iterations: 200,
            tolerance: 1e-12,
            weight: FitWeight::Uniform,
        }
    }
}

/// The result of [`fit_sg_lobes`].
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SgFit {
    model: SgLobes,
    relative_l2_error: f64,
    iterations: usize,
    nodes: usize,
}

impl SgFit {
    /// The fitted lobes.
    #[must_use]
    pub fn model(&self) -> &SgLobes {
        &self.model
    }

    /// The fitted model as a [`Brdf::SgSum`].
    #[must_use]
    pub fn into_brdf(self) -> Brdf {
        Brdf::SgSum(self.model)
    }

    /// The relative L2 error `‖model − f‖ / ‖f‖` of the fit, over the fit's quadrature of the
    /// hemisphere, with the options' weighting.
    #[must_use]
    pub fn relative_l2_error(&self) -> f64 {
        self.relative_l2_error
    }

    /// The total number of Levenberg–Marquardt iterations (over all greedy stages).
    #[must_use]
    pub fn iterations(&self) -> usize {
        self.iterations
    }

    /// The number of quadrature nodes of the final objective.
    #[must_use]
    pub fn nodes(&self) -> usize {
        self.nodes
    }
}

/// Fits a sum of `K ≤ 4` SG lobes `Σ_k μ_k exp(λ_k(ω·a_k − 1))`, `μ_k > 0`, to the BRDF slice
/// `ω ↦ brdf(wo, ω)` over the upper hemisphere, by weighted least squares.
///
/// **Objective.** `∫_H (model(ω) − f(ω))² w(ω) dω` ([`FitWeight`]), discretised by an 8-point
/// Gauss–Legendre product rule in `(θ, φ)` whose panels are graded geometrically (factor 2)
/// around every lobe (on the lobe's scale `λ^{−1/2}`) on top of a uniform base of 8 × 16 panels.
/// The rule is rebuilt around the lobes at each greedy stage.
///
/// **Initialisation** (deterministic). Lobe 1: the maximum of `f` over the mirror direction, the
/// pole and 2 048 spherical-Fibonacci directions, refined by compass search; amplitude = the
/// peak value; sharpness from the drop of `f` at a distance `δ` around the peak,
/// `λ = ln(f(peak)/f̄(δ)) / (1 − cos δ)` (exact for an SG; `δ` is the smallest of
/// 0.01, 0.02, …, 0.64 rad with a drop of at least `e^{0.5}`). Lobe `k + 1`: the same on the
/// (weighted) residual of the `k`-lobe fit.
///
/// **Optimisation.** Levenberg–Marquardt (Marquardt's diagonal scaling) on
/// `(ln μ_k, ln λ_k, δ1_k, δ2_k)`, where `δ` are rotation angles of the axis in its tangent
/// plane (no polar singularity), with analytic Jacobians; all lobes are refined jointly after
/// each greedy addition. Sharpness is kept in `[1e-6, 1e7]`.
///
/// The fit is done at the given `wo` and stored in the canonical frame ([`SgLobes`]): reuse it
/// for every azimuth of an isotropic BRDF.
///
/// Measured (`tests/brdf.rs`, `fit_recovers_known_two_lobe_sum`, `fit_ggx_slice`): a known
/// 2-lobe SG sum is recovered to ≈ 1e-15 relative L2 (parameters to better than 1e-6). The GGX slice
/// α = 0.3, f0 = 0.04, view 30° (errors checked on an independent rule):
///
/// | K | 1 | 2 | 3 | 4 |
/// |---|---|---|---|---|
/// | [`FitWeight::Uniform`]: rel. L2 of `f` | 0.285 | 0.135 | 0.058 | 0.036 |
/// | [`FitWeight::Cosine`]: rel. L2 of `p = f cos` | 0.146 | 0.083 | 0.035 | 0.017 |
///
/// For comparison, the single warped lobe of [`Brdf::to_measure`] has 0.437 (L2 of `f`) and
/// 0.266 (L2 of `p`) on the same slice. The GGX tails are what limits the fit. Cost (optimised
/// build): ≈ 10⁴ quadrature nodes; K = 1 ≈ 50 ms, K = 4 ≈ 1 s (≈ 160 LM iterations in all) —
/// an offline / per-material step, not a per-shading-point one.
///
/// # Errors
/// * the view errors of [`Brdf::to_measure`];
/// * [`Error::InvalidParameter`] `lobes` unless `1 ≤ K ≤ 4`, `max_iterations` if 0,
///   `tolerance` if negative or NaN;
/// * [`Error::InvalidParameter`] `brdf` if the BRDF returns a non-finite value at a quadrature
///   node (the value is reported) or is not positive anywhere on the search set.
///
/// # Example
/// ```
/// use adaptive_bmc::brdf::{fit_sg_lobes, FitOptions};
/// use adaptive_bmc::sg::SphericalGaussian;
/// use glam::DVec3;
/// # fn main() -> adaptive_bmc::Result<()> {
/// // A BRDF slice that is exactly one SG is recovered.
/// let wo = DVec3::new(0.6, 0.0, 0.8);
/// let truth = SphericalGaussian::new(DVec3::new(-0.6, 0.0, 0.8), 40.0, 3.0)?;
/// let fit = fit_sg_lobes(|_, w| truth.eval(w), wo, &FitOptions { lobes: 1, ..FitOptions::default() })?;
/// assert!(fit.relative_l2_error() < 1e-8);
/// let g = fit.model().lobes()[0];
/// assert!((g.sharpness() - 40.0).abs() < 1e-6 && (g.amplitude() - 3.0).abs() < 1e-6);
/// # Ok(())
/// # }
/// ```
pub fn fit_sg_lobes<F>(brdf: F, wo: DVec3, options: &FitOptions) -> Result<SgFit>
where
    F: Fn(DVec3, DVec3) -> f64,
{
    let wo = validate_view(wo)?;
    check(
        "lobes",
        options.lobes as f64,
        (1..=MAX_FIT_LOBES).contains(&options.lobes),
        "the number of lobes must be in 1..=4",
    )?;
    check(
        "max_iterations",
        options.max_iterations as f64,
        options.max_iterations >= 1,
        "must be at least 1",
    )?;
    check(
        "tolerance",
        options.tolerance,
        options.tolerance >= 0.0,
        "must be >= 0 (and not NaN)",
    )?;
    let weight_fn = |w: DVec3| match options.weight {
        FitWeight::Uniform => 1.0,
        FitWeight::Cosine => w.z * w.z,
    };
    let target = |w: DVec3| brdf(wo, w);

    // --- Lobe 1 at the maximum of f.
    let mut candidates = Fibonacci.generate(2048)?.directions().to_vec();
    candidates.push(reflect(wo));
    candidates.push(DVec3::Z);
    let score = |w: DVec3| {
        let v = target(w);
        if v.is_finite() {
            v * weight_fn(w).sqrt()
        } else {
            f64::NEG_INFINITY
        }
    };
    let (peak, peak_score) = best_of(&candidates, &score);
    if !(peak_score > 0.0) {
        return Err(Error::InvalidParameter {
            name: "brdf",
            value: peak_score,
            reason: "the BRDF slice must be finite and positive somewhere on the hemisphere",
        });
    }
    let (peak, _) = compass_max(peak, &score);
    let mut lobes = vec![init_lobe(&target, peak)];

    let mut iterations = 0;
    let mut rule;
    let mut values;
    loop {
        rule = Rule::around(&lobes, &weight_fn);
        values = rule.nodes.iter().map(|&w| target(w)).collect::<Vec<f64>>();
        if let Some(&bad) = values.iter().find(|v| !v.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "brdf",
                value: bad,
                reason: "the BRDF returned a non-finite value",
            });
        }
        iterations += levenberg_marquardt(&mut lobes, &rule, &values, options);
        if lobes.len() == options.lobes {
            break;
        }
        // Next lobe at the maximum of the weighted residual.
        let norm2 = weighted_norm2(&rule, &values);
        let cost = objective(&lobes, &rule, &values);
        if !(cost > 1e-18 * norm2) {
            break;
        }
        let residual = |w: DVec3| target(w) - model_eval(&lobes, w);
        let rscore = |w: DVec3| residual(w) * weight_fn(w).sqrt();
        let mut cands: Vec<DVec3> = rule.nodes.clone();
        cands.extend(
            lobes
                .iter()
                .map(|l| l.axis.with_z(l.axis.z.max(0.0)).normalize()),
        );
        let (start, s) = best_of(&cands, &rscore);
        if !(s > 0.0) {
            break;
        }
        let (at, _) = compass_max(start, &rscore);
        lobes.push(init_lobe(&residual, at));
    }

    let norm2 = weighted_norm2(&rule, &values);
    let cost = objective(&lobes, &rule, &values);
    let relative_l2_error = if norm2 > 0.0 {
        (cost / norm2).sqrt()
    } else {
        0.0
    };
    let sgs = lobes
        .iter()
        .map(|l| SphericalGaussian::from_normalized(l.axis, l.sharpness, l.amplitude))
        .collect();
    Ok(SgFit {
        model: SgLobes::new(wo, sgs)?,
        relative_l2_error,
        iterations,
        nodes: rule.nodes.len(),
    })
}

/// A lobe being fitted.
#[derive(Clone, Copy, Debug)]
struct Lobe {
    axis: DVec3,
    sharpness: f64,
    amplitude: f64,
}

const MIN_FIT_SHARPNESS: f64 = 1e-6;
const MAX_FIT_SHARPNESS: f64 = 1e7;

impl Lobe {
    #[inline]
    fn eval(&self, w: DVec3) -> f64 {
        self.amplitude * (-0.5 * self.sharpness * (w - self.axis).length_squared()).exp()
    }
}

fn model_eval(lobes: &[Lobe], w: DVec3) -> f64 {
    lobes.iter().map(|l| l.eval(w)).sum()
}

/// An orthonormal tangent basis at a unit vector.
fn tangents(a: DVec3) -> (DVec3, DVec3) {
    a.any_orthonormal_pair()
}

/// Moves `w` by the angles `(d1, d2)` in its tangent plane and back onto the upper hemisphere.
fn nudge_upper(w: DVec3, d1: f64, d2: f64) -> DVec3 {
    let (t1, t2) = tangents(w);
    let v = (w + d1 * t1 + d2 * t2).normalize();
    if v.z < 0.0 {
        v.with_z(0.0).normalize()
    } else {
        v
    }
}

fn best_of(cands: &[DVec3], score: &impl Fn(DVec3) -> f64) -> (DVec3, f64) {
    let mut best = (DVec3::Z, f64::NEG_INFINITY);
    for &c in cands {
        let s = score(c);
        if s > best.1 {
            best = (c, s);
        }
    }
    best
}

/// Deterministic compass search for a local maximum on the upper hemisphere.
fn compass_max(start: DVec3, score: &impl Fn(DVec3) -> f64) -> (DVec3, f64) {
    let mut x = start;
    let mut fx = score(x);
    let mut step = 0.05;
    let dirs = [
        (1.0, 0.0),
        (-1.0, 0.0),
        (0.0, 1.0),
        (0.0, -1.0),
        (0.7, 0.7),
        (-0.7, 0.7),
        (0.7, -0.7),
        (-0.7, -0.7),
    ];
    let mut evals = 0;
    while step > 1e-8 && evals < 2000 {
        let mut improved = false;
        for &(a, b) in &dirs {
            let y = nudge_upper(x, a * step, b * step);
            let fy = score(y);
            evals += 1;
            if fy > fx {
                x = y;
                fx = fy;
                improved = true;
                break;
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    (x, fx)
}

/// Initial lobe at `at` for the function `g` (peak value and sharpness from the drop around it).
fn init_lobe(g: &impl Fn(DVec3) -> f64, at: DVec3) -> Lobe {
    let g0 = g(at);
    let (t1, t2) = tangents(at);
    let mut sharpness = 1.0;
    let mut delta = 0.01;
    for _ in 0..7 {
        let (s, c) = f64::sin_cos(delta);
        let mut sum = 0.0;
        let mut count = 0;
        for (u, v) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let w = c * at + s * (u * t1 + v * t2);
            if w.z < 0.0 {
                continue;
            }
            let gw = g(w);
            let ratio = g0 / gw.max(1e-3 * g0);
            sum += if ratio.is_finite() && ratio > 1.0 {
                ratio.ln()
            } else {
                0.0
            };
            count += 1;
        }
        if count > 0 {
            let drop = sum / f64::from(count);
            sharpness = drop / (1.0 - c);
            if drop >= 0.5 {
                break;
            }
        }
        delta *= 2.0;
    }
    Lobe {
        axis: at,
        sharpness: sharpness.clamp(1e-2, 1e6),
        amplitude: g0,
    }
}

fn gl8() -> &'static GaussLegendre {
    static GL8: OnceLock<GaussLegendre> = OnceLock::new();
    GL8.get_or_init(|| gauss_legendre(8))
}

/// A quadrature rule on the hemisphere: nodes and weights (including `sin θ` and the fit
/// weighting).
struct Rule {
    nodes: Vec<DVec3>,
    weights: Vec<f64>,
}

/// Breakpoints of `[a, b]`: a uniform base of `base` panels, refined around each `(centre, h)`
/// so that the panel width at distance `d` from a centre is about `max(h, d)` (geometric growth
/// by 2), always landing on the centres.
fn graded_breaks(a: f64, b: f64, base: usize, peaks: &[(f64, f64)]) -> Vec<f64> {
    let base_w = (b - a) / base as f64;
    let mut out = vec![a];
    let mut x = a;
    let mut guard = 0;
    while x < b && guard < 10_000 {
        guard += 1;
        let mut step = base_w;
        for &(c, h) in peaks {
            step = step.min(h.max((x - c).abs()));
        }
        // Land exactly on a centre ahead of us instead of stepping over it.
        for &(c, h) in peaks {
            if c > x + 0.25 * h && c < x + step {
                step = c - x;
            }
        }
        // Do not step past the next base break by a sliver.
        x = (x + step).min(b);
        if b - x < 1e-3 * base_w.min(step) {
            x = b;
        }
        out.push(x);
    }
    out
}

impl Rule {
    fn around(lobes: &[Lobe], weight_fn: &impl Fn(DVec3) -> f64) -> Rule {
        let gl = gl8();
        let scale = |l: &Lobe| (1.0 / l.sharpness.max(1e-12).sqrt()).clamp(1e-4, 0.5);
        let theta_peaks: Vec<(f64, f64)> = lobes
            .iter()
            .map(|l| (l.axis.z.clamp(-1.0, 1.0).acos().min(FRAC_PI_2), scale(l)))
            .collect();
        let theta_breaks = graded_breaks(0.0, FRAC_PI_2, 8, &theta_peaks);
        // φ range centred on the sharpest lobe's azimuth so its peak is not cut by the seam.
        let sharpest = lobes
            .iter()
            .max_by(|a, b| a.sharpness.total_cmp(&b.sharpness))
            .map_or(0.0, |l| l.axis.y.atan2(l.axis.x));
        let mut nodes = Vec::new();
        let mut weights = Vec::new();
        for pair in theta_breaks.windows(2) {
            let (lo, hi) = (pair[0], pair[1]);
            let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
            for (xt, wt) in gl.nodes.iter().zip(&gl.weights) {
                let theta = half.mul_add(*xt, mid);
                let (st, ct) = theta.sin_cos();
                let mut phi_peaks = Vec::new();
                for (l, &(tc, h)) in lobes.iter().zip(&theta_peaks) {
                    if tc > 0.5 * h && (theta - tc).abs() < 8.0 * h {
                        let az = l.axis.y.atan2(l.axis.x) - sharpest;
                        let az = (az + PI).rem_euclid(TAU) - PI;
                        phi_peaks.push((az, (h / st.max(1e-6)).min(0.5)));
                    }
                }
                let phi_breaks = graded_breaks(-PI, PI, 16, &phi_peaks);
                for pp in phi_breaks.windows(2) {
                    let (plo, phi_hi) = (pp[0], pp[1]);
                    let (pm, ph) = (0.5 * (plo + phi_hi), 0.5 * (phi_hi - plo));
                    for (xp, wp) in gl.nodes.iter().zip(&gl.weights) {
                        let phi = ph.mul_add(*xp, pm) + sharpest;
                        let (sp, cp) = phi.sin_cos();
                        let w = DVec3::new(st * cp, st * sp, ct);
                        nodes.push(w);
                        weights.push(half * wt * ph * wp * st * weight_fn(w));
                    }
                }
            }
        }
        Rule { nodes, weights }
    }
}

/// `Σ w_i t_i²`: the squared weighted L2 norm of the target on the rule's nodes.
fn weighted_norm2(rule: &Rule, values: &[f64]) -> f64 {
    rule.weights
        .iter()
        .zip(values)
        .map(|(w, t)| w * t * t)
        .sum()
}

fn objective(lobes: &[Lobe], rule: &Rule, values: &[f64]) -> f64 {
    rule.nodes
        .iter()
        .zip(&rule.weights)
        .zip(values)
        .map(|((&w, &wt), &t)| {
            let r = model_eval(lobes, w) - t;
            wt * r * r
        })
        .sum()
}

/// Levenberg–Marquardt on `(ln μ, ln λ, δ1, δ2)` per lobe; returns the number of iterations.
fn levenberg_marquardt(
    lobes: &mut [Lobe],
    rule: &Rule,
    values: &[f64],
    options: &FitOptions,
) -> usize {
    let k = lobes.len();
    let np = 4 * k;
    let norm2: f64 = rule
        .weights
        .iter()
        .zip(values)
        .map(|(w, t)| w * t * t)
        .sum();
    let mut cost = objective(lobes, rule, values);
    let mut damping = 1e-3;
    let mut a = vec![0.0; np * np];
    let mut g = vec![0.0; np];
    let mut jrow = vec![0.0; np];
    let mut iterations = 0;
    for _ in 0..options.max_iterations {
        if !(cost > 1e-30 * norm2) {
            break;
        }
        iterations += 1;
        // Normal equations JᵀWJ, JᵀWr (upper triangle, then mirrored).
        a.iter_mut().for_each(|v| *v = 0.0);
        g.iter_mut().for_each(|v| *v = 0.0);
        let frames: Vec<(DVec3, DVec3)> = lobes.iter().map(|l| tangents(l.axis)).collect();
        for ((&w, &wt), &t) in rule.nodes.iter().zip(&rule.weights).zip(values) {
            if wt == 0.0 {
                continue;
            }
            let mut m = 0.0;
            for (j, (l, (t1, t2))) in lobes.iter().zip(&frames).enumerate() {
                let e = l.eval(w);
                m += e;
                let el = e * l.sharpness;
                jrow[4 * j] = e;
                jrow[4 * j + 1] = el * (w.dot(l.axis) - 1.0);
                jrow[4 * j + 2] = el * w.dot(*t1);
                jrow[4 * j + 3] = el * w.dot(*t2);
            }
            let r = m - t;
            for p in 0..np {
                let jp = wt * jrow[p];
                g[p] += jp * r;
                for q in p..np {
                    a[p * np + q] += jp * jrow[q];
                }
            }
        }
        for p in 0..np {
            for q in 0..p {
                a[p * np + q] = a[q * np + p];
            }
        }
        let max_diag = (0..np).map(|p| a[p * np + p]).fold(0.0, f64::max);
        let mut accepted = None;
        while damping < 1e16 {
            let mut m = a.clone();
            for p in 0..np {
                m[p * np + p] += damping * a[p * np + p] + 1e-14 * max_diag + f64::MIN_POSITIVE;
            }
            let minus_g: Vec<f64> = g.iter().map(|v| -v).collect();
            let Some(step) = solve_spd(&m, np, &minus_g) else {
                damping *= 10.0;
                continue;
            };
            let trial: Vec<Lobe> = lobes
                .iter()
                .zip(&frames)
                .enumerate()
                .map(|(j, (l, (t1, t2)))| {
                    let d = &step[4 * j..4 * j + 4];
                    let dl = [d[0].clamp(-2.0, 2.0), d[1].clamp(-2.0, 2.0)];
                    let (d1, d2) = (d[2], d[3]);
                    let rot = (d1 * d1 + d2 * d2).sqrt();
                    let s = if rot > 0.5 { 0.5 / rot } else { 1.0 };
                    Lobe {
                        axis: (l.axis + s * (d1 * *t1 + d2 * *t2)).normalize(),
                        sharpness: (l.sharpness * dl[1].exp())
                            .clamp(MIN_FIT_SHARPNESS, MAX_FIT_SHARPNESS),
                        amplitude: l.amplitude * dl[0].exp(),
                    }
                })
                .collect();
            let new_cost = objective(&trial, rule, values);
            if new_cost < cost {
                accepted = Some((trial, new_cost));
                damping = (damping / 3.0).max(1e-12);
                break;
            }
            damping *= 4.0;
        }
        match accepted {
            Some((trial, new_cost)) => {
                lobes.copy_from_slice(&trial);
                let decrease = cost - new_cost;
                cost = new_cost;
                if decrease <= options.tolerance * cost.max(1e-300) && decrease <= 1e-6 * cost {
                    break;
                }
            }
            None => break,
        }
    }
    iterations
}

/// A [`Brdf`] is a view-dependent measure for [`GlossyPlan`](crate::quadrature::GlossyPlan): in
/// the canonical frame the view is `wo = (−sin θ, 0, cos θ)` and `p = BRDF × cos` comes from
/// [`Brdf::to_measure`]. Every model here is isotropic, as the trait requires.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let ggx = Brdf::microfacet(Distribution::Ggx, 0.2, 0.04)?;
/// let m = ggx.measure(0.8)?; // view 36.9° off the normal
/// assert!(m.mass() > 0.0);
/// assert_eq!(ggx.key(), Brdf::microfacet(Distribution::Ggx, 0.2, 0.04)?.key());
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
impl Brdf {
    /// The view `cos θ` of the first fitted [`SgLobes`] model in this BRDF, if any.
    fn fitted_view_cos(&self) -> Option<f64> {
        match self {
            Brdf::SgSum(l) => Some(l.view_cos()),
            Brdf::Sum(parts) => parts.iter().find_map(Brdf::fitted_view_cos),
            _ => None,
        }
    }
}

impl crate::quadrature::ViewMeasure for Brdf {
    /// # Errors
    /// As [`Brdf::to_measure`]; [`Error::InvalidParameter`] for a fitted [`Brdf::SgSum`] asked for
    /// another view elevation than it was fitted at (its lobes only rotate with the azimuth).
    fn measure(&self, cos_theta_view: f64) -> Result<SgMeasure> {
        let c = cos_theta_view.clamp(1e-6, 1.0);
        if let Some(view_cos) = self.fitted_view_cos() {
            if (view_cos - c).abs() > 1e-6 {
                return Err(Error::InvalidParameter {
                    name: "cos_theta_view",
                    value: c,
                    reason: "a fitted SG model holds for the view elevation it was fitted at only",
                });
            }
        }
        self.to_measure(DVec3::new(-(1.0 - c * c).max(0.0).sqrt(), 0.0, c))
    }

    fn key(&self) -> u64 {
        // `Debug` prints every f64 with round-trip precision, so it identifies the parameters.
        let mut h = crate::quadrature::KeyHasher::new(0x0062_7264_6600);
        for b in format!("{self:?}").bytes() {
            h.write_u64(u64::from(b));
        }
        h.finish()
    }
}

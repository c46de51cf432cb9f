//! Maps from the unit square `[0,1)²` to the upper hemisphere (`z ≥ 0`, local frame, z = normal),
//! with their densities (per unit solid angle) and inverses; and the lobe warps of BRDFs
//! ([`LobeWarp`]: vMF/SG, Phong, GGX and Beckmann visible normals) for lobe-adapted fixed
//! directions (THEORY §11.6 in `docs/THEORY.md`).
//!
//! Names follow pbrt-v4's `sampling.h` in snake case: `sample_*`, `*_pdf`, `invert_*_sample`.
//!
//! | map | direction | pdf |
//! |-----|-----------|-----|
//! | [`sample_uniform_hemisphere`] | `cosθ = 1 − u0`, `φ = 2π u1` (Lambert cylindrical equal-area) | `1/(2π)` |
//! | [`sample_cosine_hemisphere`] | Shirley–Chiu concentric disk, lifted: `z = √(1 − x² − y²)` (Malley) | `cosθ/π` |
//!
//! Both maps are measure-preserving (solid angle, resp. projected solid angle), so equal-area
//! strata of the square (e.g. the elementary boxes of a (0,2)-net) become strata of equal
//! probability.
//!
//! Inputs outside `[0,1)²` are clamped to `[0,1]` (the azimuth of the uniform map wraps instead),
//! so the output is always a unit vector with `z ≥ 0` for finite inputs.

use std::f64::consts::{FRAC_1_PI, FRAC_PI_2, FRAC_PI_4, PI, TAU};

use glam::DVec3;

/// The largest `f64` below 1, the upper end of the values the inverses return.
const ONE_MINUS_EPSILON: f64 = 1.0 - f64::EPSILON / 2.0;

/// Clamps a coordinate to `[0, 1)`.
#[inline]
fn clamp_unit(u: f64) -> f64 {
    u.clamp(0.0, ONE_MINUS_EPSILON)
}

/// Uniform (solid-angle) sampling of the hemisphere: `cosθ = 1 − u0`, `φ = 2π u1`.
///
/// This is Lambert's cylindrical equal-area map; `u0 = 0` gives the pole `(0, 0, 1)`, `u0 → 1`
/// the horizon. `u0` is clamped to `[0, 1]`. The density is [`uniform_hemisphere_pdf`].
///
/// # Example
///
/// ```
/// use adaptive_bmc::warp::{invert_uniform_hemisphere_sample, sample_uniform_hemisphere};
/// use glam::DVec3;
///
/// assert_eq!(sample_uniform_hemisphere([0.0, 0.3]), DVec3::Z);
/// let w = sample_uniform_hemisphere([0.5, 0.25]);
/// assert!((w - DVec3::new(0.0, 0.75f64.sqrt(), 0.5)).length() < 1e-15);
/// let u = invert_uniform_hemisphere_sample(w);
/// assert!((u[0] - 0.5).abs() < 1e-15 && (u[1] - 0.25).abs() < 1e-15);
/// ```
#[must_use]
#[inline]
pub fn sample_uniform_hemisphere(u: [f64; 2]) -> DVec3 {
    let u0 = u[0].clamp(0.0, 1.0);
    let z = 1.0 - u0;
    // sin²θ = 1 − z² = u0 (2 − u0), accurate near the pole.
    let r = (u0 * (2.0 - u0)).max(0.0).sqrt();
    let (s, c) = (TAU * u[1]).sin_cos();
    DVec3::new(r * c, r * s, z)
}

/// The density of [`sample_uniform_hemisphere`] per unit solid angle: `1/(2π)`.
#[must_use]
#[inline]
pub fn uniform_hemisphere_pdf() -> f64 {
    0.5 * FRAC_1_PI
}

/// Inverse of [`sample_uniform_hemisphere`]: `u0 = 1 − z`, `u1 = φ/(2π)` with `φ ∈ [0, 2π)`.
///
/// The result lies in `[0,1)²` (a direction on the horizon returns `u0` just below 1). At the pole
/// the azimuth is undefined and `u1 = 0`. `w` should be a unit vector with `z ≥ 0`.
#[must_use]
#[inline]
pub fn invert_uniform_hemisphere_sample(w: DVec3) -> [f64; 2] {
    [clamp_unit(1.0 - w.z), azimuth_fraction(w)]
}

/// `φ/(2π) ∈ [0, 1)` for `φ = atan2(y, x)` wrapped to `[0, 2π)`.
#[inline]
fn azimuth_fraction(w: DVec3) -> f64 {
    let mut t = w.y.atan2(w.x) / TAU;
    if t < 0.0 {
        t += 1.0;
    }
    clamp_unit(t)
}

/// Cosine-weighted sampling of the hemisphere: Shirley–Chiu's concentric map of the square onto
/// the unit disk, lifted to the hemisphere (Malley's method), as in pbrt-v4's
/// `SampleCosineHemisphere`.
///
/// We use the concentric map rather than the polar map `cosθ = √(1 − u0)`, `φ = 2π u1` because it
/// distorts strata much less (boxes of a (0,2)-net stay compact instead of becoming long thin
/// annular sectors), while being equally area-preserving. `u = (½, ½)` gives the pole; the
/// boundary of the square maps to the horizon (`u = (0, 0)` gives `(−√½, −√½, 0)`). Both
/// coordinates are clamped to `[0, 1]`. The density is [`cosine_hemisphere_pdf`].
///
/// # Example
///
/// ```
/// use adaptive_bmc::warp::{cosine_hemisphere_pdf, invert_cosine_hemisphere_sample, sample_cosine_hemisphere};
/// use glam::DVec3;
///
/// assert_eq!(sample_cosine_hemisphere([0.5, 0.5]), DVec3::Z);
/// let w = sample_cosine_hemisphere([0.9, 0.3]);
/// assert!((w.length() - 1.0).abs() < 1e-15 && w.z >= 0.0);
/// assert!((cosine_hemisphere_pdf(w.z) - w.z / std::f64::consts::PI).abs() < 1e-15);
/// let u = invert_cosine_hemisphere_sample(w);
/// assert!((u[0] - 0.9).abs() < 1e-12 && (u[1] - 0.3).abs() < 1e-12);
/// ```
#[must_use]
#[inline]
pub fn sample_cosine_hemisphere(u: [f64; 2]) -> DVec3 {
    let [dx, dy] = sample_uniform_disk_concentric(u);
    let z = (1.0 - dx * dx - dy * dy).max(0.0).sqrt();
    DVec3::new(dx, dy, z)
}

/// The density of [`sample_cosine_hemisphere`] per unit solid angle: `max(cosθ, 0)/π`.
#[must_use]
#[inline]
pub fn cosine_hemisphere_pdf(cos_theta: f64) -> f64 {
    cos_theta.max(0.0) * FRAC_1_PI
}

/// Inverse of [`sample_cosine_hemisphere`]: the inverse concentric map of `(w.x, w.y)`.
///
/// The result lies in `[0,1)²`. `w` should be a unit vector with `z ≥ 0` (only `x` and `y` are
/// used).
#[must_use]
#[inline]
pub fn invert_cosine_hemisphere_sample(w: DVec3) -> [f64; 2] {
    let u = invert_uniform_disk_concentric_sample([w.x, w.y]);
    [clamp_unit(u[0]), clamp_unit(u[1])]
}

/// Shirley–Chiu concentric square → disk map (pbrt-v4 `SampleUniformDiskConcentric`).
#[inline]
fn sample_uniform_disk_concentric(u: [f64; 2]) -> [f64; 2] {
    let a = 2.0 * u[0].clamp(0.0, 1.0) - 1.0;
    let b = 2.0 * u[1].clamp(0.0, 1.0) - 1.0;
    if a == 0.0 && b == 0.0 {
        return [0.0, 0.0];
    }
    let (r, theta) = if a.abs() > b.abs() {
        (a, FRAC_PI_4 * (b / a))
    } else {
        (b, FRAC_PI_2 - FRAC_PI_4 * (a / b))
    };
    let (s, c) = theta.sin_cos();
    [r * c, r * s]
}

/// Inverse concentric map (after pbrt-v4 `InvertUniformDiskConcentricSample`, with a fix for
/// `y = −0` on the negative x axis).
#[inline]
fn invert_uniform_disk_concentric_sample(p: [f64; 2]) -> [f64; 2] {
    let [x, y] = p;
    let theta = y.atan2(x); // (−π, π]
    let mut r = x.hypot(y);
    let (ux, uy);
    if theta.abs() < FRAC_PI_4 || theta.abs() > 3.0 * FRAC_PI_4 {
        r = r.copysign(x);
        ux = r;
        // Branch on the sign of θ rather than of y, so that y = −0 (θ = −π) is handled.
        uy = if theta.abs() < FRAC_PI_4 {
            theta * r / FRAC_PI_4
        } else if theta < 0.0 {
            (PI + theta) * r / FRAC_PI_4
        } else {
            (theta - PI) * r / FRAC_PI_4
        };
    } else {
        r = r.copysign(y);
        uy = r;
        ux = if theta < 0.0 {
            -(FRAC_PI_2 + theta) * r / FRAC_PI_4
        } else {
            (FRAC_PI_2 - theta) * r / FRAC_PI_4
        };
    }
    [(ux + 1.0) * 0.5, (uy + 1.0) * 0.5]
}

/// A map from `[0,1)²` to the hemisphere: the uniform (solid-angle) or the cosine-weighted one.
///
/// # Example
///
/// ```
/// use adaptive_bmc::warp::HemisphereMap;
///
/// let map = HemisphereMap::Cosine;
/// let w = map.map([0.2, 0.7]);
/// assert!((map.pdf(w) - w.z / std::f64::consts::PI).abs() < 1e-15);
/// let u = map.invert(w);
/// assert!((u[0] - 0.2).abs() < 1e-12 && (u[1] - 0.7).abs() < 1e-12);
/// assert_eq!(HemisphereMap::default(), HemisphereMap::Uniform);
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum HemisphereMap {
    /// [`sample_uniform_hemisphere`], density `1/(2π)`.
    #[default]
    Uniform,
    /// [`sample_cosine_hemisphere`] (concentric disk + lift), density `cosθ/π`.
    Cosine,
}

impl HemisphereMap {
    /// Maps `u ∈ [0,1)²` to a unit direction with `z ≥ 0`.
    #[must_use]
    #[inline]
    pub fn map(self, u: [f64; 2]) -> DVec3 {
        match self {
            HemisphereMap::Uniform => sample_uniform_hemisphere(u),
            HemisphereMap::Cosine => sample_cosine_hemisphere(u),
        }
    }

    /// The density of [`map`](Self::map) at the unit direction `w`, per unit solid angle; 0 below
    /// the horizon.
    #[must_use]
    #[inline]
    pub fn pdf(self, w: DVec3) -> f64 {
        match self {
            HemisphereMap::Uniform => {
                if w.z >= 0.0 {
                    uniform_hemisphere_pdf()
                } else {
                    0.0
                }
            }
            HemisphereMap::Cosine => cosine_hemisphere_pdf(w.z),
        }
    }

    /// The inverse of [`map`](Self::map): a point of `[0,1)²`.
    #[must_use]
    #[inline]
    pub fn invert(self, w: DVec3) -> [f64; 2] {
        match self {
            HemisphereMap::Uniform => invert_uniform_hemisphere_sample(w),
            HemisphereMap::Cosine => invert_cosine_hemisphere_sample(w),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Lobe warps (THEORY §11.6)
// ---------------------------------------------------------------------------------------------

/// The largest accepted vMF concentration and Phong exponent of a [`LobeWarp`].
pub const MAX_LOBE_SHARPNESS: f64 = 1e7;

/// The smallest accepted microfacet roughness of a [`LobeWarp`] (as [`Brdf::Microfacet`]).
///
/// [`Brdf::Microfacet`]: crate::brdf::Brdf::Microfacet
pub const MIN_WARP_ROUGHNESS: f64 = 1e-3;

/// A sampling warp of a BRDF lobe: a map `u ∈ [0,1)² → ω` on the unit sphere (local frame,
/// `z` = the normal) with its density per unit solid angle and its inverse (THEORY §11.6).
///
/// | variant | density of ω | `u = (0, ·)` gives |
/// |---|---|---|
/// | [`Cosine`](Self::Cosine) | `max(0, cos θ)/π` (concentric map, [`sample_cosine_hemisphere`]) | the horizon |
/// | [`Vmf`](Self::Vmf) | `κ e^{κ(a·ω − 1)} / (2π(1 − e^{−2κ}))` on the sphere | the axis `a` |
/// | [`Phong`](Self::Phong) | `(m+1)/(2π) max(0, a·ω)^m` | the axis `a` |
/// | [`GgxVisible`](Self::GgxVisible), [`BeckmannVisible`](Self::BeckmannVisible) | `G1(wo) D(h) / (4 wo_z)`, `h = (wo + ω)/‖wo + ω‖` | — |
///
/// The vMF lobe is the normalised SG `exp(λ(a·ω − 1))` of the crate ([`SgMeasure::glossy`],
/// the example renderer's glossy materials) with `κ = λ`. Phong matches [`Brdf::Phong`] (lobe
/// `max(0, r·ω)^m` about the mirror direction). The visible-normal warps sample the microfacet
/// normal `h` from the distribution of normals visible from `wo` (GGX: Heitz 2018, *Sampling the
/// GGX Distribution of Visible Normals*; Beckmann: Heitz & d'Eon 2014, *Importance Sampling
/// Microfacet-Based BSDFs using the Distribution of Visible Normals*, with the exact inverse of
/// the slope CDF instead of its fitted initial guess) and reflect `wo` about it; `D`, `Λ` and the
/// roughness `α` are exactly those of [`Distribution`] ([`Brdf::Microfacet`]).
///
/// # Directions below the horizon
///
/// [`sample`](Self::sample) maps `[0,1)²` onto the lobe's whole support, which for vMF, Phong and
/// microfacet lobes near grazing angles reaches below the horizon (`ω_z < 0`). Such directions are
/// returned as they are, and [`pdf`](Self::pdf) is the density on the whole sphere, so the
/// estimator `(1/N) Σ f p / pdf` stays unbiased with `p = 0` below the surface (a renderer's
/// wasted BSDF sample). For fixed point sets on the hemisphere (BMC plans reject `z < 0`),
/// [`sample_folded`](Self::sample_folded) mirrors them about the tangent plane instead, with the
/// exact folded density [`pdf_folded`](Self::pdf_folded) `= pdf(ω) + pdf(ω̄)` (`ω̄` = the mirror
/// image); nothing is wasted and the folded map is still a warp with a known density.
/// [`invert`](Self::invert) returns `None` where the density is 0 (outside the support).
///
/// # Example
///
/// ```
/// use adaptive_bmc::brdf::{Brdf, Distribution};
/// use adaptive_bmc::warp::LobeWarp;
/// use glam::DVec3;
/// # fn main() -> adaptive_bmc::Result<()> {
/// let wo = DVec3::new(0.6, 0.0, 0.8);
/// let brdf = Brdf::microfacet(Distribution::Ggx, 0.2, 0.04)?;
/// let warp = LobeWarp::for_brdf(&brdf, wo)?;
/// let u = [0.3, 0.8];
/// let w = warp.sample(u);
/// assert!((w.length() - 1.0).abs() < 1e-12 && warp.pdf(w) > 0.0);
/// let back = warp.invert(w).expect("inside the support");
/// assert!((back[0] - u[0]).abs() < 1e-9 && (back[1] - u[1]).abs() < 1e-9);
/// // A fixed point set for a BMC plan: fold what falls below the horizon.
/// let vmf = LobeWarp::vmf(DVec3::new(0.99, 0.0, 0.141).normalize(), 50.0)?;
/// let f = vmf.sample_folded([0.9, 0.5]);
/// assert!(f.z >= 0.0 && vmf.pdf_folded(f) >= vmf.pdf(f));
/// # Ok(())
/// # }
/// ```
///
/// [`SgMeasure::glossy`]: crate::measure::SgMeasure::glossy
/// [`Brdf::Phong`]: crate::brdf::Brdf::Phong
/// [`Brdf::Microfacet`]: crate::brdf::Brdf::Microfacet
/// [`Distribution`]: crate::brdf::Distribution
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LobeWarp {
    /// Cosine-weighted hemisphere (the Lambertian lobe).
    Cosine,
    /// A von Mises–Fisher lobe of concentration `kappa` about the unit `axis`.
    Vmf {
        /// The lobe axis (unit).
        axis: DVec3,
        /// The concentration `κ ∈ (0, MAX_LOBE_SHARPNESS]`.
        kappa: f64,
    },
    /// A Phong lobe `max(0, axis·ω)^exponent` (normalised).
    Phong {
        /// The lobe axis (unit), e.g. the mirror direction.
        axis: DVec3,
        /// The exponent `m ∈ (0, MAX_LOBE_SHARPNESS]`.
        exponent: f64,
    },
    /// GGX visible normals for the view `wo`, reflected about them.
    GgxVisible {
        /// The view direction (unit, `wo_z > 0`).
        wo: DVec3,
        /// The GGX roughness `α ∈ [1e-3, 1]`.
        alpha: f64,
    },
    /// Beckmann visible normals for the view `wo`, reflected about them.
    BeckmannVisible {
        /// The view direction (unit, `wo_z > 0`).
        wo: DVec3,
        /// The Beckmann roughness (RMS slope) `α ∈ [1e-3, 1]`.
        alpha: f64,
    },
}

fn check_unit(w: DVec3, index: usize) -> crate::Result<DVec3> {
    if !w.is_finite() {
        return Err(crate::Error::NonFiniteDirection {
            index,
            value: w.to_array(),
        });
    }
    let length = w.length();
    if !((length - 1.0).abs() <= 1e-6) {
        return Err(crate::Error::NonUnitDirection {
            index,
            length,
            tolerance: 1e-6,
        });
    }
    Ok(w / length)
}

fn check_range(name: &'static str, v: f64, ok: bool, reason: &'static str) -> crate::Result<()> {
    if ok {
        Ok(())
    } else {
        Err(crate::Error::InvalidParameter {
            name,
            value: v,
            reason,
        })
    }
}

/// The frame `(t1, t2, a)` of a unit axis (the crate's [`Frame`](crate::frame::Frame) basis).
#[inline]
fn axis_frame(a: DVec3) -> (DVec3, DVec3) {
    a.any_orthonormal_pair()
}

/// `1 − a·ω` computed as `|ω − a|²/2`, accurate near the axis.
#[inline]
fn one_minus_cos(a: DVec3, w: DVec3) -> f64 {
    0.5 * (w - a).length_squared()
}

impl LobeWarp {
    /// A vMF lobe about `axis`.
    ///
    /// # Errors
    /// [`Error::NonFiniteDirection`](crate::Error::NonFiniteDirection) /
    /// [`Error::NonUnitDirection`](crate::Error::NonUnitDirection) (index 0) for the axis;
    /// [`Error::InvalidParameter`](crate::Error::InvalidParameter) `kappa` unless
    /// `0 < κ ≤ 1e7`.
    pub fn vmf(axis: DVec3, kappa: f64) -> crate::Result<Self> {
        let axis = check_unit(axis, 0)?;
        check_range(
            "kappa",
            kappa,
            kappa > 0.0 && kappa <= MAX_LOBE_SHARPNESS,
            "must be in (0, 1e7]",
        )?;
        Ok(LobeWarp::Vmf { axis, kappa })
    }

    /// A Phong lobe about `axis`.
    ///
    /// # Errors
    /// As [`vmf`](Self::vmf), for `exponent`.
    pub fn phong(axis: DVec3, exponent: f64) -> crate::Result<Self> {
        let axis = check_unit(axis, 0)?;
        check_range(
            "exponent",
            exponent,
            exponent > 0.0 && exponent <= MAX_LOBE_SHARPNESS,
            "must be in (0, 1e7]",
        )?;
        Ok(LobeWarp::Phong { axis, exponent })
    }

    /// Visible-normal sampling of a GGX or Beckmann distribution for the view `wo`.
    ///
    /// # Errors
    /// As [`vmf`](Self::vmf) for `wo`, plus [`Error::BelowHorizon`](crate::Error::BelowHorizon)
    /// unless `wo_z > 0`; [`Error::InvalidParameter`](crate::Error::InvalidParameter) `alpha`
    /// unless `1e-3 ≤ α ≤ 1`.
    pub fn visible_normals(
        distribution: crate::brdf::Distribution,
        wo: DVec3,
        alpha: f64,
    ) -> crate::Result<Self> {
        let wo = check_unit(wo, 0)?;
        if !(wo.z > 0.0) {
            return Err(crate::Error::BelowHorizon { index: 0, z: wo.z });
        }
        check_range(
            "alpha",
            alpha,
            (MIN_WARP_ROUGHNESS..=1.0).contains(&alpha),
            "must be in [1e-3, 1]",
        )?;
        Ok(match distribution {
            crate::brdf::Distribution::Ggx => LobeWarp::GgxVisible { wo, alpha },
            crate::brdf::Distribution::Beckmann => LobeWarp::BeckmannVisible { wo, alpha },
        })
    }

    /// The warp a renderer uses to sample `brdf` for the view `wo` (local frame): Lambert →
    /// [`Cosine`](Self::Cosine), Phong → [`Phong`](Self::Phong) about the mirror direction,
    /// microfacet → visible normals, a single-lobe [`Brdf::SgSum`] → [`Vmf`](Self::Vmf) about its
    /// axis with `κ = λ` (view-rotated).
    ///
    /// # Errors
    /// The errors of [`Brdf::validate`] and of [`visible_normals`](Self::visible_normals) for
    /// `wo`; [`Error::InvalidParameter`](crate::Error::InvalidParameter) `brdf` for a sum of
    /// BRDFs or of several SG lobes (no single lobe; warp a component).
    ///
    /// [`Brdf::SgSum`]: crate::brdf::Brdf::SgSum
    /// [`Brdf::validate`]: crate::brdf::Brdf::validate
    pub fn for_brdf(brdf: &crate::brdf::Brdf, wo: DVec3) -> crate::Result<Self> {
        use crate::brdf::Brdf;
        brdf.validate()?;
        let wo = check_unit(wo, 0)?;
        if !(wo.z > 0.0) {
            return Err(crate::Error::BelowHorizon { index: 0, z: wo.z });
        }
        match brdf {
            Brdf::Lambert { .. } => Ok(LobeWarp::Cosine),
            Brdf::Phong { exponent, .. } => Self::phong(crate::brdf::reflect(wo), *exponent),
            Brdf::Microfacet {
                distribution,
                roughness,
                ..
            } => Self::visible_normals(*distribution, wo, *roughness),
            Brdf::SgSum(lobes) => match lobes.lobes_for_view(wo).as_slice() {
                [g] if g.sharpness() > 0.0 => Self::vmf(g.axis(), g.sharpness()),
                [_] => Ok(LobeWarp::Cosine),
                _ => Err(crate::Error::InvalidParameter {
                    name: "brdf",
                    value: lobes.lobes().len() as f64,
                    reason: "an SG sum of several lobes has no single lobe warp",
                }),
            },
            Brdf::Sum(parts) => Err(crate::Error::InvalidParameter {
                name: "brdf",
                value: parts.len() as f64,
                reason: "a sum of BRDFs has no single lobe warp; warp one component",
            }),
        }
    }

    /// Maps `u ∈ [0,1)²` (clamped) to a unit direction; may lie below the horizon (type docs).
    #[must_use]
    pub fn sample(&self, u: [f64; 2]) -> DVec3 {
        let u = [u[0].clamp(0.0, 1.0), u[1].clamp(0.0, 1.0)];
        match *self {
            LobeWarp::Cosine => sample_cosine_hemisphere(u),
            LobeWarp::Vmf { axis, kappa } => {
                // 1 − cos α = −ln(1 + u0 (e^{−2κ} − 1))/κ.
                let t = (-(u[0] * (-2.0 * kappa).exp_m1()).ln_1p() / kappa).clamp(0.0, 2.0);
                around_axis(axis, t, u[1])
            }
            LobeWarp::Phong { axis, exponent } => {
                // cos α = (1 − u0)^{1/(m+1)}.
                let t = (-((-u[0]).ln_1p() / (exponent + 1.0)).exp_m1()).clamp(0.0, 1.0);
                around_axis(axis, t, u[1])
            }
            LobeWarp::GgxVisible { wo, alpha } => reflect_about(wo, ggx_vndf_sample(wo, alpha, u)),
            LobeWarp::BeckmannVisible { wo, alpha } => {
                reflect_about(wo, beckmann_vndf_sample(wo, alpha, u))
            }
        }
    }

    /// The density of [`sample`](Self::sample) per unit solid angle at the unit direction `w`
    /// (on the whole sphere; 0 outside the support).
    #[must_use]
    pub fn pdf(&self, w: DVec3) -> f64 {
        match *self {
            LobeWarp::Cosine => cosine_hemisphere_pdf(w.z),
            LobeWarp::Vmf { axis, kappa } => {
                let t = one_minus_cos(axis, w);
                kappa / (TAU * -(-2.0 * kappa).exp_m1()) * (-kappa * t).exp()
            }
            LobeWarp::Phong { axis, exponent } => {
                let c = axis.dot(w);
                if c <= 0.0 {
                    0.0
                } else {
                    let t = one_minus_cos(axis, w).min(1.0);
                    (exponent + 1.0) / TAU * (exponent * (-t).ln_1p()).exp()
                }
            }
            LobeWarp::GgxVisible { wo, alpha } => {
                vndf_reflected_pdf(crate::brdf::Distribution::Ggx, wo, alpha, w)
            }
            LobeWarp::BeckmannVisible { wo, alpha } => {
                vndf_reflected_pdf(crate::brdf::Distribution::Beckmann, wo, alpha, w)
            }
        }
    }

    /// The inverse of [`sample`](Self::sample): the `u ∈ [0,1)²` with `sample(u) = w`, or `None`
    /// where [`pdf`](Self::pdf) is 0 (outside the support: below the horizon for the cosine,
    /// behind the axis for Phong, invisible or back-facing half vectors for microfacets).
    #[must_use]
    pub fn invert(&self, w: DVec3) -> Option<[f64; 2]> {
        match *self {
            LobeWarp::Cosine => (w.z > 0.0).then(|| invert_cosine_hemisphere_sample(w)),
            LobeWarp::Vmf { axis, kappa } => {
                let t = one_minus_cos(axis, w).min(2.0);
                let u0 = (-kappa * t).exp_m1() / (-2.0 * kappa).exp_m1();
                Some([clamp_unit(u0), axis_azimuth(axis, w)])
            }
            LobeWarp::Phong { axis, exponent } => {
                if axis.dot(w) <= 0.0 {
                    return None;
                }
                let t = one_minus_cos(axis, w).min(1.0);
                let u0 = -((exponent + 1.0) * (-t).ln_1p()).exp_m1();
                Some([clamp_unit(u0), axis_azimuth(axis, w)])
            }
            LobeWarp::GgxVisible { wo, alpha } => {
                half_vector(wo, w).and_then(|h| ggx_vndf_invert(wo, alpha, h))
            }
            LobeWarp::BeckmannVisible { wo, alpha } => {
                half_vector(wo, w).and_then(|h| beckmann_vndf_invert(wo, alpha, h))
            }
        }
    }

    /// [`sample`](Self::sample), with directions below the horizon mirrored to `(x, y, −z)`.
    #[must_use]
    pub fn sample_folded(&self, u: [f64; 2]) -> DVec3 {
        let w = self.sample(u);
        if w.z < 0.0 {
            DVec3::new(w.x, w.y, -w.z)
        } else {
            w
        }
    }

    /// The density of [`sample_folded`](Self::sample_folded): `pdf(w) + pdf(w̄)` for `w_z > 0`
    /// (`w̄ = (x, y, −z)`), `pdf(w)` on the horizon, 0 below it.
    #[must_use]
    pub fn pdf_folded(&self, w: DVec3) -> f64 {
        if w.z < 0.0 {
            0.0
        } else if w.z == 0.0 {
            self.pdf(w)
        } else {
            self.pdf(w) + self.pdf(DVec3::new(w.x, w.y, -w.z))
        }
    }

    /// The warp's "centre": the direction its density concentrates around (the normal for the
    /// cosine, the axis for vMF and Phong, the mirror direction of `wo` for microfacets).
    #[must_use]
    pub fn center(&self) -> DVec3 {
        match *self {
            LobeWarp::Cosine => DVec3::Z,
            LobeWarp::Vmf { axis, .. } | LobeWarp::Phong { axis, .. } => axis,
            LobeWarp::GgxVisible { wo, .. } | LobeWarp::BeckmannVisible { wo, .. } => {
                crate::brdf::reflect(wo)
            }
        }
    }

    /// Pushes a fixed point set through the folded warp: every direction of `set` is taken back to
    /// the unit square by `base` (the map it was generated with, e.g.
    /// [`HemisphereMap::Uniform`] for `Sobol::new(HemisphereMap::Uniform)`), warped by
    /// [`sample_folded`](Self::sample_folded), and returned with its folded density. The result's
    /// density is [`SampleDensity::Unknown`](crate::points::SampleDensity::Unknown): use the
    /// returned pdfs for QMC weights `p / (N pdf)`.
    ///
    /// # Errors
    /// The errors of [`PointSet::from_directions`](crate::points::PointSet::from_directions)
    /// (e.g. two warped directions that coincide).
    pub fn warp_set(
        &self,
        set: &crate::points::PointSet,
        base: HemisphereMap,
    ) -> crate::Result<(crate::points::PointSet, Vec<f64>)> {
        let dirs: Vec<DVec3> = set
            .directions()
            .iter()
            .map(|&d| self.sample_folded(base.invert(d)))
            .collect();
        let pdf = dirs.iter().map(|&d| self.pdf_folded(d)).collect();
        let set =
            crate::points::PointSet::from_directions(dirs, crate::points::SampleDensity::Unknown)?
                .with_nested(set.is_nested());
        Ok((set, pdf))
    }
}

/// The direction at `1 − cos α = t` from `axis` and azimuth `2π u1` in the axis frame.
#[inline]
fn around_axis(axis: DVec3, t: f64, u1: f64) -> DVec3 {
    let (t1, t2) = axis_frame(axis);
    let sin = (t * (2.0 - t)).max(0.0).sqrt();
    let (s, c) = (TAU * u1).sin_cos();
    ((t1 * c + t2 * s) * sin + axis * (1.0 - t)).normalize()
}

/// `φ/(2π)` of `w` about `axis` in the axis frame.
#[inline]
fn axis_azimuth(axis: DVec3, w: DVec3) -> f64 {
    let (t1, t2) = axis_frame(axis);
    azimuth_fraction(DVec3::new(w.dot(t1), w.dot(t2), 0.0))
}

/// `2 (wo·h) h − wo`.
#[inline]
fn reflect_about(wo: DVec3, h: DVec3) -> DVec3 {
    (2.0 * wo.dot(h) * h - wo).normalize()
}

/// The half vector of `wo` and `wi` if it is a front-facing normal visible from `wo`.
#[inline]
fn half_vector(wo: DVec3, wi: DVec3) -> Option<DVec3> {
    let h = (wo + wi).try_normalize()?;
    (h.z > 0.0 && wo.dot(h) > 0.0).then_some(h)
}

/// `G1(wo) D(h) / (4 wo_z)` at `h = half(wo, wi)`: the visible-normal density reflected to `wi`.
fn vndf_reflected_pdf(d: crate::brdf::Distribution, wo: DVec3, alpha: f64, wi: DVec3) -> f64 {
    let Some(h) = half_vector(wo, wi) else {
        return 0.0;
    };
    let g1 = 1.0 / (1.0 + d.smith_lambda(wo.z, alpha));
    g1 * d.ndf(h.z, alpha) / (4.0 * wo.z)
}

/// The stretched view and the orthonormal basis `(T1, T2)` around it.
fn stretched_basis(wo: DVec3, alpha: f64) -> (DVec3, DVec3, DVec3) {
    let vh = DVec3::new(alpha * wo.x, alpha * wo.y, wo.z).normalize();
    let lensq = vh.x * vh.x + vh.y * vh.y;
    let t1 = if lensq > 0.0 {
        DVec3::new(-vh.y, vh.x, 0.0) / lensq.sqrt()
    } else {
        DVec3::X
    };
    let t2 = vh.cross(t1);
    (vh, t1, t2)
}

/// Heitz 2018: the GGX visible normal for `u`.
fn ggx_vndf_sample(wo: DVec3, alpha: f64, u: [f64; 2]) -> DVec3 {
    let (vh, b1, b2) = stretched_basis(wo, alpha);
    let r = u[0].sqrt();
    let (sp, cp) = (TAU * u[1]).sin_cos();
    let t1 = r * cp;
    let mut t2 = r * sp;
    let s = 0.5 * (1.0 + vh.z);
    t2 = (1.0 - s) * (1.0 - t1 * t1).max(0.0).sqrt() + s * t2;
    let nh = b1 * t1 + b2 * t2 + vh * (1.0 - t1 * t1 - t2 * t2).max(0.0).sqrt();
    DVec3::new(alpha * nh.x, alpha * nh.y, nh.z.max(0.0)).normalize()
}

/// The inverse of [`ggx_vndf_sample`] for a visible normal `h`.
fn ggx_vndf_invert(wo: DVec3, alpha: f64, h: DVec3) -> Option<[f64; 2]> {
    let (vh, b1, b2) = stretched_basis(wo, alpha);
    let nh = DVec3::new(h.x / alpha, h.y / alpha, h.z).normalize();
    if nh.dot(vh) < 0.0 {
        return None;
    }
    let t1 = nh.dot(b1);
    let t2 = nh.dot(b2);
    let s = 0.5 * (1.0 + vh.z);
    let t2u = (t2 - (1.0 - s) * (1.0 - t1 * t1).max(0.0).sqrt()) / s;
    let r2 = (t1 * t1 + t2u * t2u).min(1.0);
    let mut phi = t2u.atan2(t1) / TAU;
    if phi < 0.0 {
        phi += 1.0;
    }
    Some([clamp_unit(r2), clamp_unit(phi)])
}

const FRAC_1_SQRT_PI: f64 = 0.564_189_583_547_756_3;

/// The CDF of the visible slope `x` of the unit-roughness Beckmann distribution seen at polar
/// angle θ (`tan_t = tan θ`, `cot_t = cot θ`): `C(x) = N (erfc(−x) + tan θ e^{−x²}/√π)`,
/// `N = 1/(1 + erf(cot θ) + tan θ e^{−cot² θ}/√π)`, for `x ≤ cot θ` (Heitz & d'Eon 2014).
fn beckmann_slope_cdf(x: f64, tan_t: f64, norm: f64) -> f64 {
    norm * (libm::erfc(-x) + tan_t * FRAC_1_SQRT_PI * (-x * x).exp())
}

fn beckmann_norm(tan_t: f64, cot_t: f64) -> f64 {
    let tail = if tan_t > 0.0 {
        tan_t * FRAC_1_SQRT_PI * (-cot_t * cot_t).exp()
    } else {
        0.0
    };
    1.0 / (1.0 + libm::erf(cot_t) + tail)
}

/// `(tan θ, cot θ, cos φ, sin φ)` of the stretched view for the Beckmann warp.
fn beckmann_view(wo: DVec3, alpha: f64) -> (f64, f64, f64, f64) {
    let v = DVec3::new(alpha * wo.x, alpha * wo.y, wo.z).normalize();
    let sin_t = v.x.hypot(v.y);
    let (tan_t, cot_t) = if sin_t > 0.0 {
        (sin_t / v.z, v.z / sin_t)
    } else {
        (0.0, f64::INFINITY)
    };
    let (cp, sp) = if sin_t > 0.0 {
        (v.x / sin_t, v.y / sin_t)
    } else {
        (1.0, 0.0)
    };
    (tan_t, cot_t, cp, sp)
}

/// The `x ≤ x_max` with `cdf(x) = target` for a non-decreasing `cdf` with density `dens`
/// (Newton safeguarded by bisection on a bracket).
fn solve_monotone(
    target: f64,
    mut lo: f64,
    mut hi: f64,
    cdf: impl Fn(f64) -> f64,
    dens: impl Fn(f64) -> f64,
) -> f64 {
    let mut x = 0.5 * (lo + hi);
    for _ in 0..200 {
        let f = cdf(x) - target;
        if f > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        let d = dens(x);
        let mut next = if d > 0.0 { x - f / d } else { f64::NAN };
        if !(next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        if (next - x).abs() <= 1e-15 * (1.0 + x.abs()) || hi - lo <= 1e-15 * (1.0 + x.abs()) {
            return next;
        }
        x = next;
    }
    x
}

/// Heitz & d'Eon 2014: the Beckmann visible normal for `u`, by exact inversion of the slope CDFs.
fn beckmann_vndf_sample(wo: DVec3, alpha: f64, u: [f64; 2]) -> DVec3 {
    let (tan_t, cot_t, cp, sp) = beckmann_view(wo, alpha);
    let norm = beckmann_norm(tan_t, cot_t);
    let x_max = cot_t.min(40.0);
    let sx = solve_monotone(
        u[0].clamp(1e-300, ONE_MINUS_EPSILON),
        -40.0,
        x_max,
        |x| beckmann_slope_cdf(x, tan_t, norm),
        |x| 2.0 * norm * FRAC_1_SQRT_PI * (-x * x).exp() * (1.0 - x * tan_t).max(0.0),
    );
    // y | x is Gaussian: (1 + erf(y))/2 = u1.
    let sy = solve_monotone(
        u[1].clamp(1e-300, ONE_MINUS_EPSILON),
        -40.0,
        40.0,
        |y| 0.5 * libm::erfc(-y),
        |y| FRAC_1_SQRT_PI * (-y * y).exp(),
    );
    // Rotate into the view's azimuth, unstretch, and turn slopes into a normal.
    let (rx, ry) = (cp * sx - sp * sy, sp * sx + cp * sy);
    DVec3::new(-alpha * rx, -alpha * ry, 1.0).normalize()
}

/// The inverse of [`beckmann_vndf_sample`] for a visible normal `h`.
fn beckmann_vndf_invert(wo: DVec3, alpha: f64, h: DVec3) -> Option<[f64; 2]> {
    let (tan_t, cot_t, cp, sp) = beckmann_view(wo, alpha);
    let rx = -h.x / (alpha * h.z);
    let ry = -h.y / (alpha * h.z);
    let (sx, sy) = (cp * rx + sp * ry, -sp * rx + cp * ry);
    if sx > cot_t {
        return None;
    }
    let norm = beckmann_norm(tan_t, cot_t);
    Some([
        clamp_unit(beckmann_slope_cdf(sx, tan_t, norm)),
        clamp_unit(0.5 * libm::erfc(-sy)),
    ])
}

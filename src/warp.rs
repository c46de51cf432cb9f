//! Maps from the unit square `[0,1)²` to the upper hemisphere (`z ≥ 0`, local frame, z = normal),
//! with their densities (per unit solid angle) and inverses.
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

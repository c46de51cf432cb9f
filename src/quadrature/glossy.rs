//! View-dependent (glossy) quadrature plans: [`GlossyPlan`].
//!
//! # Why one table axis suffices
//!
//! For an isotropic lobe about the mirror direction `r` of the view, rotate the shading frame
//! about the normal so that its tangent points along the projection of `r` onto the tangent plane
//! ([`canonical_frame`]). The kernel is isotropic, so the sample set's Gram matrix `Q` (and its
//! Cholesky factor) is the same in every such frame, and in that frame the measure — and with it
//! every embedding `z_i`, weight and variance — depends only on the elevation `θr` of the lobe
//! axis, i.e. on `cos θ` of the view (THEORY §3.2). A material is therefore described by a
//! [`ViewMeasure`]: `cos θ_view ↦` the [`SgMeasure`] in the canonical frame, where the view is
//! `wo = (−sin θ, 0, cos θ)` and the mirror direction `r = (sin θ, 0, cos θ)`.
//!
//! # Two apply modes ([`GlossyMode`])
//!
//! * **On the fly**: per shading point, `N_l` closed-form embeddings with [`Route::Fast`] (by
//!   default), the whitening of each new level's rows against the shared factor (the level-2
//!   reuse of [`ViewState`]) and the weights, both as mat-vecs with the factor's precomputed
//!   inverse: `O(N_l²)` per level.
//! * **Tabulated**: the weights (f64 and f32), offsets and variance terms of every level are
//!   stored on a grid over the view coordinate `x = √((1 − cos θ)/(1 − GRAZING_COS)) ∈ [0, 1]`
//!   (`∝ sin(θ/2)`: one square root per shading point, no `acos`) and interpolated
//!   (Catmull–Rom cubic by default, quadratic end conditions; or linear), so a shading point
//!   costs `O(N)` — four multiply-adds per weight plus the dot product (the f32 path reads them
//!   from one per-interval copy of its four nodes' f32 weights, interleaved four to a vector
//!   register and built on first use, so a point resolves one interval, not four nodes). The grid is uniform in
//!   `s` with `x = (1+α)s − αs²`, α = 0.9 (19× finer in `x` at grazing than at normal incidence,
//!   ≈ 14× in `θ`, where sharp lobes clipped by the horizon change fastest). Grid nodes (*bins*) are computed on first
//!   use (one [`OnceLock`] per node, exact route, f64), so a scene builds only the bins its views
//!   touch. The resolution is chosen automatically when the table is first needed: starting at 8
//!   intervals, the interpolated weights at 12 probe midpoints (denser towards grazing, including
//!   the first and last interval) are compared against exact weights, and the grid is doubled
//!   (reusing the computed nodes) until the *unit-weight-norm bound*
//!   `max_l (‖w̃_l − w_l‖₁ + |Δoffset_l|) / ‖w_l‖₁` is below the target (default
//!   [`DEFAULT_TABLE_TARGET`] = 1e-4), up to 1024 intervals. This bounds the change of an
//!   estimate, relative to `‖w‖₁ · max|Y|`, for any radiance. Both modes clamp `cos θ` to
//!   `[GRAZING_COS, 1]`.
//!
//! **Measured** (`tests/glossy.rs`, `tabulated_matches_on_the_fly`; Phong m = 10, 100, 1000,
//! 40+40 Sobol points, ℓ = 0.35, 100 random views × 3 SG-mixture environments × 2 levels): the
//! automatic grid chose 128 intervals for all three (probe bound 1.6e-6, 3.1e-5, 6.5e-5); the
//! worst relative difference of the tabulated estimate from the exact-route on-the-fly estimate
//! was **5.1e-6** (4.2e-6 on the earlier grid uniform in `θ`). The default on-the-fly path ([`Route::Fast`]) differs from the exact route
//! by at most 1.4e-8 relative (`tests/fast_route_estimates.rs`, ℓ up to 2.46 with cond Q ≈ 7e7,
//! m = 10…1000, views to grazing, both levels). The f32 render path ([`GlossyPlan::render_f32`], both modes) differs from
//! the f64 path by at most **1.0e-6** relative (`f32_path_matches_f64`).
//!
//! # Decorrelation ([`Decorrelation`])
//!
//! The canonical-frame alignment already rotates the sample set with the lobe azimuth (exact).
//! [`Decorrelation::Exact`] adds a seeded reflection `y → −y` of the set in the canonical frame,
//! which leaves `Q` and, since the lobe is symmetric about the `xz` plane, every `z_i` unchanged:
//! exact, but only one bit of variety. [`Decorrelation::AboutLobeAxis`] rotates the set about
//! `r` by a seeded angle and keeps the weights: only approximate, because the hemisphere clips
//! the rotated lobe and points; rotated points below the horizon are reflected back above it
//! (`z → |z|`). **Measured extra error** (`tests/glossy.rs`, `decorrelation_error`, 64 Sobol
//! points, ℓ = 0.35, 60 views × 3 SG-mixture environments, relative RMS error against the exact
//! integral): m = 10: 4.3e-3 without decorrelation, 3.8e-3 with the reflection, **1.4e-1**
//! rotated about `r`; m = 100: 1.4e-2, 1.3e-2, 3.9e-2. The rotation about `r` is therefore not
//! recommended for broad lobes; the reflection is exact. For diffuse (axially symmetric)
//! measures, rotate the frame about the normal instead ([`rotate_frame`] with
//! [`seeded_angle`]): exact, weights unchanged.

use std::sync::{Arc, OnceLock};

use glam::{DVec3, Vec3, Vec4};

use super::{BmcQuadrature, LevelWeights, ViewState};
use crate::error::{Error, Result};
use crate::estimate::{Estimate, Quadrature};
use crate::frame::Frame;
use crate::hemisphere::Route;
use crate::measure::{KernelEmbedding, SgMeasure};
use crate::prior::PriorMean;
use crate::refine::{AdaptiveEstimate, LevelInfo, RefinementCriterion};
use crate::sg::SphericalGaussian;

/// Views with `cos θ` below this are treated as `cos θ = GRAZING_COS` (θ ≈ 89.94°), the end of
/// the table's range.
pub const GRAZING_COS: f64 = 1e-3;

/// The default target of the automatic table resolution (unit-weight-norm bound, relative).
pub const DEFAULT_TABLE_TARGET: f64 = 1e-4;

const MAX_INTERVALS: usize = 1024;
const START_INTERVALS: usize = 8;
const PROBES: [f64; 12] = [
    0.01, 0.13, 0.27, 0.41, 0.55, 0.69, 0.8, 0.88, 0.94, 0.97, 0.99, 0.999,
];
/// Grid warp: the table coordinate is `x(s) = (1+α)s − αs²` with nodes uniform in `s`, so the
/// spacing near grazing is `(1−α)/(1+α)` = 1/19 of that at normal incidence in `x` (sharp lobes
/// change fastest near the horizon).
const WARP: f64 = 0.9;

/// The table coordinate of a view, `x = √((1 − cos θ)/(1 − GRAZING_COS)) ∈ [0, 1]`: `√2 sin(θ/2)`
/// up to the constant, so the weights are analytic in it (they are in `θ`, and `θ` is an odd
/// analytic function of `x`), and it costs one square root instead of an `acos`.
#[inline]
fn x_of_cos(cos_theta: f64) -> f64 {
    ((1.0 - clamp_cos(cos_theta)) * (1.0 / (1.0 - GRAZING_COS))).sqrt()
}
/// `cos θ` at the table coordinate `x` (inverse of [`x_of_cos`]).
fn cos_of_x(x: f64) -> f64 {
    1.0 - (1.0 - GRAZING_COS) * x * x
}
/// The table coordinate at the grid parameter `s`.
fn x_at(s: f64) -> f64 {
    (1.0 + WARP) * s - WARP * s * s
}
/// The grid parameter of the table coordinate `x` (inverse of [`x_at`]).
#[inline]
fn s_of(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    let b = 1.0 + WARP;
    // Stable root of α s² − b s + x = 0 in [0, 1].
    2.0 * x / (b + (b * b - 4.0 * WARP * x).max(0.0).sqrt())
}

/// A material's known factor `p = BRDF × cos` as a function of the view, in the canonical frame
/// of [`canonical_frame`] (view `wo = (−sin θ, 0, cos θ)`, mirror direction
/// `r = (sin θ, 0, cos θ)`).
///
/// Implementations must be isotropic (depend on the view only through `cos θ` in that frame).
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let phong = PhongLobe::new(100.0, 1.0)?;
/// let m = phong.measure(0.8)?;
/// assert!((m.terms()[0].lobe.axis() - glam::DVec3::new(0.6, 0.0, 0.8)).length() < 1e-15);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
pub trait ViewMeasure: std::fmt::Debug + Send + Sync {
    /// The measure for a view with `cos θ = cos_theta_view ∈ (0, 1]`.
    ///
    /// # Errors
    /// Implementation-defined (e.g. invalid parameters).
    fn measure(&self, cos_theta_view: f64) -> Result<SgMeasure>;

    /// A key identifying the material's parameters bit for bit (e.g. from
    /// [`KeyHasher`](super::KeyHasher) over the f64 bit patterns and a type tag), used by
    /// [`PlanCache`](crate::cache::PlanCache).
    fn key(&self) -> u64;
}

/// A normalised Phong lobe about the mirror direction, as an SG times the exact clamped cosine:
/// `p(ω) = G(ω; r, m, ρs (m+2)/(2π)) max(0, n·ω)` (THEORY §1.7; `cos^m α ≈ e^{m(cos α − 1)}`).
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let p = PhongLobe::new(10.0, 0.5)?;
/// assert_eq!(p.exponent(), 10.0);
/// assert!(PhongLobe::new(-1.0, 0.5).is_err());
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhongLobe {
    exponent: f64,
    specular: f64,
}

impl PhongLobe {
    /// A lobe with Phong exponent `m > 0` (the SG sharpness) and specular albedo `ρs ≥ 0`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a non-finite or non-positive exponent, or a negative or
    /// non-finite albedo.
    pub fn new(exponent: f64, specular: f64) -> Result<Self> {
        if !(exponent.is_finite() && exponent > 0.0) {
            return Err(Error::InvalidParameter {
                name: "exponent",
                value: exponent,
                reason: "must be finite and > 0",
            });
        }
        if !(specular.is_finite() && specular >= 0.0) {
            return Err(Error::InvalidParameter {
                name: "specular",
                value: specular,
                reason: "must be finite and >= 0",
            });
        }
        Ok(Self { exponent, specular })
    }

    /// The exponent `m`.
    #[must_use]
    pub fn exponent(&self) -> f64 {
        self.exponent
    }

    /// The specular albedo `ρs`.
    #[must_use]
    pub fn specular(&self) -> f64 {
        self.specular
    }
}

impl ViewMeasure for PhongLobe {
    fn measure(&self, cos_theta_view: f64) -> Result<SgMeasure> {
        let c = cos_theta_view.clamp(0.0, 1.0);
        let s = (1.0 - c * c).max(0.0).sqrt();
        let amplitude = self.specular * (self.exponent + 2.0) / std::f64::consts::TAU;
        Ok(SgMeasure::glossy(SphericalGaussian::from_normalized(
            DVec3::new(s, 0.0, c),
            self.exponent,
            amplitude,
        )))
    }

    fn key(&self) -> u64 {
        let mut h = super::KeyHasher::new(0x70_686f_6e67);
        h.write_f64(self.exponent);
        h.write_f64(self.specular);
        h.finish()
    }
}

/// The canonical shading frame of a view: normal `n`, tangent along the projection of the mirror
/// direction `r = 2(n·wo)n − wo` onto the tangent plane; returns it with `cos θ = n·wo`.
///
/// At normal incidence (no tangent direction) any tangent is used: the measure is then
/// axially symmetric. `view` is normalised.
///
/// # Errors
/// The errors of [`Frame::from_normal`] for `n`; [`Error::NonFiniteDirection`] (index 1) or
/// [`Error::InvalidParameter`] `view` for a non-finite or zero view; [`Error::BelowHorizon`]
/// if `n·wo ≤ 0`.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use glam::DVec3;
/// let wo = DVec3::new(0.0, -0.6, 0.8);
/// let (frame, cos) = canonical_frame(DVec3::Z, wo)?;
/// assert!((cos - 0.8).abs() < 1e-15);
/// // In the canonical frame the view is (−sin θ, 0, cos θ).
/// assert!((frame.to_local(wo) - DVec3::new(-0.6, 0.0, 0.8)).length() < 1e-15);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
pub fn canonical_frame(normal: DVec3, view: DVec3) -> Result<(Frame, f64)> {
    canonical_frame_inline(normal, view)
}

/// [`canonical_frame`], always inlined: the render paths call it once per shading point, and
/// inlined the frame is built in place (no call, no copy of the result).
#[inline(always)]
fn canonical_frame_inline(normal: DVec3, view: DVec3) -> Result<(Frame, f64)> {
    let n = crate::frame::validate_unit(normal, 0)?;
    if !view.is_finite() {
        return Err(Error::NonFiniteDirection {
            index: 1,
            value: view.to_array(),
        });
    }
    let len = view.length();
    if !(len > 0.0 && len.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "view",
            value: len,
            reason: "the view direction must be non-zero",
        });
    }
    let wo = view / len;
    let c = wo.dot(n);
    if c.is_nan() || c <= 0.0 {
        return Err(Error::BelowHorizon { index: 0, z: c });
    }
    // The tangent `c n − wo`, once more orthogonalised against the rounding of `c`; the basis is
    // built here directly (one normalisation, no second validation of `n`).
    let t = c * n - wo;
    let t = t - t.dot(n) * n;
    let len_t = t.length();
    let frame = if len_t > 1e-9 {
        let x = t / len_t;
        Frame::from_orthonormal_unchecked(x, n.cross(x), n)
    } else {
        let (x, y) = n.any_orthonormal_pair();
        Frame::from_orthonormal_unchecked(x, y, n)
    };
    Ok((frame, c.min(1.0)))
}

/// The frame rotated about its normal by `angle` (tangent `cos a · t + sin a · b`).
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use glam::DVec3;
/// let f = rotate_frame(&Frame::default(), std::f64::consts::FRAC_PI_2);
/// assert!((f.tangent() - DVec3::Y).length() < 1e-15);
/// assert_eq!(f.normal(), DVec3::Z);
/// ```
#[must_use]
pub fn rotate_frame(frame: &Frame, angle: f64) -> Frame {
    let (s, c) = angle.sin_cos();
    let t = c * frame.tangent() + s * frame.bitangent();
    Frame::from_normal_and_tangent(frame.normal(), t).unwrap_or(*frame)
}

/// A deterministic angle in `[0, 2π)` from a seed and a per-shading-point key (e.g. the pixel
/// index): the per-pixel rotation of a diffuse plan's sample set about the normal.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let a = seeded_angle(7, 1234);
/// assert!(a >= 0.0 && a < std::f64::consts::TAU);
/// assert_eq!(a, seeded_angle(7, 1234));
/// assert_ne!(a, seeded_angle(7, 1235));
/// ```
#[must_use]
pub fn seeded_angle(seed: u64, key: u64) -> f64 {
    let mut h = super::KeyHasher::new(seed);
    h.write_u64(key);
    (h.finish() >> 11) as f64 * (1.0 / (1u64 << 53) as f64) * std::f64::consts::TAU
}

/// How a [`GlossyPlan`] evaluates its weights at a shading point.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum GlossyMode {
    /// Interpolated from a lazily filled table over the view angle: `O(N)` per shading point.
    #[default]
    Tabulated,
    /// Closed-form embeddings and triangular solves per shading point: `O(N²)`.
    OnTheFly,
}

/// The interpolation of the tabulated weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Interpolation {
    /// Piecewise linear (2 nodes per query).
    Linear,
    /// Catmull–Rom cubic with quadratic end conditions (4 nodes per query; 3 at the ends).
    #[default]
    Cubic,
}

/// Per-shading-point decorrelation of a glossy plan's sample set (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Decorrelation {
    /// The canonical frame only (already varies with the lobe azimuth).
    #[default]
    None,
    /// Plus a seeded reflection `y → −y` in the canonical frame: exact.
    Exact {
        /// Seed, combined with the bits of the normal and view.
        seed: u64,
    },
    /// Plus a seeded rotation about the lobe axis `r`, weights kept: approximate; points rotated
    /// below the horizon are reflected back (`z → |z|`).
    AboutLobeAxis {
        /// Seed, combined with the bits of the normal and view.
        seed: u64,
    },
}

/// Counters of a glossy plan's table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TableStats {
    /// Grid intervals over the view coordinate `x ∈ [0, 1]` (module docs; nodes = intervals + 1).
    pub intervals: usize,
    /// Nodes (bins) computed so far.
    pub bins_filled: usize,
    /// The worst unit-weight-norm bound measured at the probe midpoints.
    pub measured_error: f64,
    /// Bytes held by the filled bins and interval spans.
    pub bytes: usize,
}

/// Exact per-level data at one view angle.
#[derive(Debug)]
struct NodeLevel {
    w: Vec<f64>,
    w32: Vec<f32>,
    offset: DVec3,
    offset32: Vec3,
    /// `Σ_{i < N_l} ẑ_i²`, so `V_l = V0 − zhat2`.
    zhat2: f64,
}

#[derive(Debug)]
struct Node {
    levels: Vec<NodeLevel>,
    measure: SgMeasure,
    v0: OnceLock<f64>,
}

impl Node {
    fn bytes(&self) -> usize {
        self.levels
            .iter()
            .map(|l| l.w.len() * 12 + std::mem::size_of::<NodeLevel>())
            .sum::<usize>()
            + std::mem::size_of::<Node>()
    }
}

#[derive(Debug)]
struct Table {
    intervals: usize,
    step: f64,
    nodes: Vec<OnceLock<Result<Node>>>,
    /// Per interval, the f32 data of its (up to) four nodes interleaved ([`Span`]), built on
    /// first use from the nodes (the f32 render path's tabulated mode).
    spans: Vec<OnceLock<Result<Span>>>,
    measured_error: f64,
}

/// The f32 weights and offsets of the (up to) four nodes an interval interpolates from, in the
/// order of [`Table::coefs_at`] (absent nodes zero): a shading point resolves one span instead of
/// four nodes, and interpolating its weights is one pass over contiguous memory.
#[derive(Debug)]
struct Span {
    levels: Vec<SpanLevel>,
}

#[derive(Debug)]
struct SpanLevel {
    /// Weights `4b..4b+4` of the four nodes: lane `i` of `w[b][k]` is node `k`'s weight `4b + i`
    /// (the last block padded with zeros). `Vec4` is one SSE/NEON register, so a block is four
    /// vector multiplies and three adds.
    w: Vec<[Vec4; 4]>,
    offsets: [Vec3; 4],
}

impl SpanLevel {
    /// `out[..4·blocks] = Σ_k c_k w_k` (the interpolated f32 weights, `out` at least
    /// `4 · w.len()` long) and returns `Σ_k c_k offset_k`: the same products and sums, in the
    /// same order, as interpolating from the nodes.
    #[inline]
    fn interp(&self, [c0, c1, c2, c3]: [f32; 4], out: &mut [f32]) -> Vec3 {
        let (out, _) = out.as_chunks_mut::<4>();
        for (o, &[a, b, d, e]) in out.iter_mut().zip(&self.w) {
            *o = (c0 * a + c1 * b + c2 * d + c3 * e).to_array();
        }
        let [o0, o1, o2, o3] = self.offsets;
        o0 * c0 + o1 * c1 + o2 * c2 + o3 * c3
    }
}

impl Span {
    fn bytes(&self) -> usize {
        self.levels
            .iter()
            .map(|l| l.w.len() * 64 + std::mem::size_of::<SpanLevel>())
            .sum::<usize>()
            + std::mem::size_of::<Span>()
    }
}

impl Table {
    fn new(intervals: usize) -> Self {
        Self {
            intervals,
            step: 1.0 / intervals as f64,
            nodes: (0..=intervals).map(|_| OnceLock::new()).collect(),
            spans: (0..intervals).map(|_| OnceLock::new()).collect(),
            measured_error: f64::NAN,
        }
    }

    /// The table with twice the intervals, keeping the computed nodes.
    fn refined(self) -> Self {
        let out = Table::new(self.intervals * 2);
        for (j, node) in self.nodes.into_iter().enumerate() {
            if let Some(n) = node.into_inner() {
                let _ = out.nodes[2 * j].set(n);
            }
        }
        out
    }

    /// The interval `j` and the position `u ∈ [0, 1]` in it of the table coordinate `x`.
    #[inline]
    fn locate(&self, x: f64) -> (usize, f64) {
        let r = self.intervals;
        let t = (s_of(x) / self.step).clamp(0.0, r as f64);
        // `t ≥ 0`, so the truncating cast is the floor (without a call to `floor`).
        let j = (t as usize).min(r - 1);
        (j, t - j as f64)
    }

    /// The nodes interval `j` interpolates from (`None`: an unused slot, coefficient 0).
    fn slots(&self, j: usize, interp: Interpolation) -> [Option<usize>; 4] {
        let r = self.intervals;
        match interp {
            Interpolation::Linear => [Some(j), Some(j + 1), None, None],
            Interpolation::Cubic if j == 0 => [Some(0), Some(1), Some(2), None],
            Interpolation::Cubic if j == r - 1 => [Some(r - 2), Some(r - 1), Some(r), None],
            Interpolation::Cubic => [Some(j - 1), Some(j), Some(j + 1), Some(j + 2)],
        }
    }

    /// The coefficients of the nodes of [`slots`](Self::slots) at position `u` in interval `j`.
    #[inline]
    fn coefs_at(&self, j: usize, u: f64, interp: Interpolation) -> [f64; 4] {
        let r = self.intervals;
        match interp {
            Interpolation::Linear => [1.0 - u, u, 0.0, 0.0],
            Interpolation::Cubic => {
                let (u2, u3) = (u * u, u * u * u);
                let cm = 0.5 * (-u + 2.0 * u2 - u3);
                let c0 = 0.5 * (2.0 - 5.0 * u2 + 3.0 * u3);
                let c1 = 0.5 * (u + 4.0 * u2 - 3.0 * u3);
                let c2 = 0.5 * (-u2 + u3);
                if j == 0 {
                    // Ghost p₋₁ = 3p₀ − 3p₁ + p₂.
                    [c0 + 3.0 * cm, c1 - 3.0 * cm, c2 + cm, 0.0]
                } else if j == r - 1 {
                    // Ghost p_{r+1} = 3p_r − 3p_{r−1} + p_{r−2}.
                    [cm + c2, c0 - 3.0 * c2, c1 + 3.0 * c2, 0.0]
                } else {
                    [cm, c0, c1, c2]
                }
            }
        }
    }

    /// Node indices and coefficients for the table coordinate `x` (unused slots have
    /// coefficient 0).
    #[inline]
    fn coefs(&self, x: f64, interp: Interpolation) -> [(usize, f64); 4] {
        let (j, u) = self.locate(x);
        let slots = self.slots(j, interp);
        let c = self.coefs_at(j, u, interp);
        std::array::from_fn(|k| (slots[k].unwrap_or(j), c[k]))
    }

    fn filled(&self) -> usize {
        self.nodes.iter().filter(|n| n.get().is_some()).count()
    }

    fn bytes(&self) -> usize {
        self.nodes
            .iter()
            .filter_map(|n| n.get().and_then(|r| r.as_ref().ok()))
            .map(Node::bytes)
            .sum::<usize>()
            + self
                .spans
                .iter()
                .filter_map(|n| n.get().and_then(|r| r.as_ref().ok()))
                .map(Span::bytes)
                .sum::<usize>()
            + self.nodes.len() * std::mem::size_of::<OnceLock<Result<Node>>>()
            + self.spans.len() * std::mem::size_of::<OnceLock<Result<Span>>>()
    }
}

/// Builds a [`GlossyPlan`].
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use std::sync::Arc;
/// let prior = GpPrior::new(SeKernel::new(0.4, 1.0)?, ConstantMean::grey(0.0));
/// let base = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
///     .levels(Sobol::new(HemisphereMap::Uniform).levels(&[16, 16])?)
///     .with_variance(false)
///     .build()?;
/// let plan = GlossyPlan::builder(Arc::new(base), Arc::new(PhongLobe::new(50.0, 1.0)?))
///     .mode(GlossyMode::OnTheFly)
///     .build()?;
/// assert_eq!(plan.mode(), GlossyMode::OnTheFly);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug)]
#[must_use]
pub struct GlossyPlanBuilder {
    quadrature: Arc<BmcQuadrature>,
    material: Arc<dyn ViewMeasure>,
    mode: GlossyMode,
    route: Route,
    interpolation: Interpolation,
    target: f64,
    intervals: Option<usize>,
    with_variance: bool,
    decorrelation: Decorrelation,
}

impl GlossyPlanBuilder {
    /// The apply mode (default [`GlossyMode::Tabulated`]).
    pub fn mode(mut self, mode: GlossyMode) -> Self {
        self.mode = mode;
        self
    }

    /// The route of the on-the-fly embeddings (default [`Route::Fast`]); tables always use
    /// [`Route::Exact`].
    pub fn route(mut self, route: Route) -> Self {
        self.route = route;
        self
    }

    /// The table interpolation (default [`Interpolation::Cubic`]).
    pub fn interpolation(mut self, interpolation: Interpolation) -> Self {
        self.interpolation = interpolation;
        self
    }

    /// The target of the automatic table resolution (default [`DEFAULT_TABLE_TARGET`]).
    pub fn table_target(mut self, target: f64) -> Self {
        self.target = target;
        self
    }

    /// A fixed number of table intervals (4..=1024) instead of the automatic choice.
    pub fn table_intervals(mut self, intervals: usize) -> Self {
        self.intervals = Some(intervals);
        self
    }

    /// Whether estimates carry the posterior variance (default `false`). Variances need the
    /// double integral `V0` per table node (computed lazily, ~10–100 ms each); in on-the-fly mode
    /// `V0` is interpolated from the table too (which then gets built). `V_l = V0 − |ẑ|²` cancels
    /// strongly once `V_l ≪ V0`; the fast route's 1e-12 embeddings keep it to ≈ 1e-12 · V0/V_l
    /// relative (measured 4e-10 at `V_l/V0 ≈ 1e-6`).
    pub fn with_variance(mut self, yes: bool) -> Self {
        self.with_variance = yes;
        self
    }

    /// The per-shading-point decorrelation (default [`Decorrelation::None`]).
    pub fn decorrelation(mut self, decorrelation: Decorrelation) -> Self {
        self.decorrelation = decorrelation;
        self
    }

    /// Validates the settings. Nothing is computed yet: the table (if any) is built on first use.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a target that is not finite and > 0, or intervals outside
    /// 4..=1024.
    pub fn build(self) -> Result<GlossyPlan> {
        if !(self.target.is_finite() && self.target > 0.0) {
            return Err(Error::InvalidParameter {
                name: "table_target",
                value: self.target,
                reason: "must be finite and > 0",
            });
        }
        if let Some(r) = self.intervals {
            if !(4..=MAX_INTERVALS).contains(&r) {
                return Err(Error::InvalidParameter {
                    name: "table_intervals",
                    value: r as f64,
                    reason: "must be in 4..=1024",
                });
            }
        }
        let directions32 = self
            .quadrature
            .directions()
            .iter()
            .map(|d| d.as_vec3())
            .collect();
        Ok(GlossyPlan {
            quadrature: self.quadrature,
            material: self.material,
            mode: self.mode,
            route: self.route,
            interpolation: self.interpolation,
            target: self.target,
            intervals: self.intervals,
            with_variance: self.with_variance,
            decorrelation: self.decorrelation,
            table: OnceLock::new(),
            directions32,
        })
    }
}

/// The result of an adaptive f32 estimate ([`GlossyPlan::render_f32`]).
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptiveEstimateF32 {
    /// The estimate at the last level drawn.
    pub estimate: Estimate<Vec3>,
    /// The last level drawn (1 = not refined).
    pub level: usize,
    /// The number of samples evaluated.
    pub evaluations: usize,
}

/// Per-thread scratch of [`GlossyPlan::render`]: reuse one per thread; after the first shading
/// point nothing is allocated (except the material's measure in on-the-fly mode).
#[derive(Clone, Debug, Default)]
pub struct GlossyScratch {
    values: Vec<DVec3>,
    values32: Vec<Vec3>,
    weights: Vec<f64>,
    weights32: Vec<f32>,
    rotated: Vec<Vec3>,
    state: ViewState,
}

impl GlossyScratch {
    /// Empty scratch.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }
}

/// A view-dependent BMC plan for one isotropic material: a shared sample set and Cholesky factor
/// ([`BmcQuadrature`], any build measure) plus a [`ViewMeasure`]; `Send + Sync`, share by `Arc`.
///
/// See the module docs of `src/quadrature/glossy.rs` for the canonical frame, the two modes,
/// the measured accuracy of the table and of the f32 path, and decorrelation.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use adaptive_bmc::refine::Always;
/// use glam::DVec3;
/// use std::sync::Arc;
/// let prior = GpPrior::new(SeKernel::new(0.4, 1.0)?, ConstantMean::grey(0.0));
/// let base = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
///     .levels(Sobol::new(HemisphereMap::Uniform).levels(&[32, 32])?)
///     .with_variance(false)
///     .build()?;
/// let phong = PhongLobe::new(30.0, 1.0)?;
/// let plan = GlossyPlan::builder(Arc::new(base), Arc::new(phong)).build()?;
/// let env = SgMixture::random(3, 6, (1.0, 10.0));
/// let (n, wo) = (DVec3::Z, DVec3::new(0.3, 0.4, 0.866).normalize());
/// let mut scratch = GlossyScratch::new();
/// let r = plan.render(n, wo, |w| env.value(w), &Always, &mut scratch)?;
/// // Exact: the environment moved into the canonical frame, against the view's measure.
/// let (frame, cos) = canonical_frame(n, wo)?;
/// let exact = env.transformed(|d| frame.to_local(d)).integral(&phong.measure(cos)?);
/// assert_eq!(r.level, 2);
/// assert!(((r.estimate.mean - exact) / exact).abs().max_element() < 2e-2);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Debug)]
pub struct GlossyPlan {
    quadrature: Arc<BmcQuadrature>,
    material: Arc<dyn ViewMeasure>,
    mode: GlossyMode,
    route: Route,
    interpolation: Interpolation,
    target: f64,
    intervals: Option<usize>,
    with_variance: bool,
    decorrelation: Decorrelation,
    table: OnceLock<Result<Table>>,
    /// The plan's directions in f32, for the f32 render path (no per-sample f64 round trip).
    directions32: Vec<Vec3>,
}

/// What a shading point resolved to before sampling.
struct Shade {
    frame: Frame,
    flip: bool,
    /// Rotation about the lobe axis: (axis, cos, sin).
    rot: Option<(DVec3, f64, f64)>,
    /// The table coordinate of the view ([`x_of_cos`]).
    x: f64,
}

impl Shade {
    #[inline]
    fn local(&self, d: DVec3) -> DVec3 {
        let mut d = if self.flip {
            DVec3::new(d.x, -d.y, d.z)
        } else {
            d
        };
        if let Some((r, c, s)) = self.rot {
            d = d * c + r.cross(d) * s + r * (r.dot(d) * (1.0 - c));
            d.z = d.z.abs();
        }
        d
    }

    /// The f32 frame `[tangent, bitangent, normal]` with the flip folded in.
    #[inline]
    fn frame32(&self) -> [Vec3; 3] {
        let t = self.frame.tangent().as_vec3();
        let b = self.frame.bitangent().as_vec3();
        [
            t,
            if self.flip { -b } else { b },
            self.frame.normal().as_vec3(),
        ]
    }
}

#[inline]
fn clamp_cos(cos_theta: f64) -> f64 {
    cos_theta.clamp(GRAZING_COS, 1.0)
}

impl GlossyPlan {
    /// Starts a builder from a shared factor (any [`BmcQuadrature`] with the wanted prior and
    /// levels; its build measure is not used) and a material.
    pub fn builder(
        quadrature: Arc<BmcQuadrature>,
        material: Arc<dyn ViewMeasure>,
    ) -> GlossyPlanBuilder {
        GlossyPlanBuilder {
            quadrature,
            material,
            mode: GlossyMode::Tabulated,
            route: Route::Fast,
            interpolation: Interpolation::Cubic,
            target: DEFAULT_TABLE_TARGET,
            intervals: None,
            with_variance: false,
            decorrelation: Decorrelation::None,
        }
    }

    /// The shared factor and sample set.
    #[must_use]
    pub fn quadrature(&self) -> &Arc<BmcQuadrature> {
        &self.quadrature
    }

    /// The material.
    #[must_use]
    pub fn material(&self) -> &Arc<dyn ViewMeasure> {
        &self.material
    }

    /// The apply mode.
    #[must_use]
    pub fn mode(&self) -> GlossyMode {
        self.mode
    }

    /// Counters of the table, `None` if it was never needed.
    #[must_use]
    pub fn table_stats(&self) -> Option<TableStats> {
        let t = self.table.get()?.as_ref().ok()?;
        Some(TableStats {
            intervals: t.intervals,
            bins_filled: t.filled(),
            measured_error: t.measured_error,
            bytes: t.bytes(),
        })
    }

    /// Bytes held by this plan's own data (the table; the shared factor is counted by its
    /// [`BmcQuadrature::bytes`]).
    #[must_use]
    pub fn bytes(&self) -> usize {
        std::mem::size_of::<Self>() + self.table_stats().map_or(0, |s| s.bytes)
    }

    /// Exact data at one view angle (exact route, f64).
    fn exact_node(&self, cos_theta: f64) -> Result<Node> {
        let q = &*self.quadrature;
        let measure = self.material.measure(cos_theta)?.with_route(Route::Exact);
        let kernel = q.prior().kernel();
        let z: Vec<f64> = q
            .directions()
            .iter()
            .map(|&x| kernel.kernel_mean(&measure, x))
            .collect();
        let mut zhat = z.clone();
        q.factor().forward_from(&mut zhat, 0);
        let lw = LevelWeights::compute(q.factor(), q.level_ends(), &z, None);
        let mi = q.prior().mean().integral(&measure);
        let levels = lw
            .into_iter()
            .zip(q.level_ends().iter())
            .map(|(w, &end)| {
                let offset = mi
                    - w.weights
                        .iter()
                        .zip(q.mean_at_points())
                        .map(|(&wi, &m)| wi * m)
                        .sum::<DVec3>();
                NodeLevel {
                    offset32: offset.as_vec3(),
                    offset,
                    zhat2: zhat[..end].iter().map(|x| x * x).sum(),
                    w32: w.weights_f32,
                    w: w.weights,
                }
            })
            .collect();
        Ok(Node {
            levels,
            measure,
            v0: OnceLock::new(),
        })
    }

    #[inline]
    fn node<'a>(&self, table: &'a Table, j: usize) -> Result<&'a Node> {
        table.nodes[j]
            .get_or_init(|| self.exact_node(cos_of_x(x_at(j as f64 * table.step))))
            .as_ref()
            .map_err(Clone::clone)
    }

    /// The span of interval `j` (built on first use from its nodes, which are computed if needed).
    #[inline]
    fn span<'a>(&self, table: &'a Table, j: usize) -> Result<&'a Span> {
        table.spans[j]
            .get_or_init(|| self.make_span(table, j))
            .as_ref()
            .map_err(Clone::clone)
    }

    fn make_span(&self, table: &Table, j: usize) -> Result<Span> {
        let mut nodes = [None; 4];
        for (n, slot) in nodes.iter_mut().zip(table.slots(j, self.interpolation)) {
            if let Some(i) = slot {
                *n = Some(self.node(table, i)?);
            }
        }
        let levels = (0..self.quadrature.num_levels())
            .map(|l| {
                let len = self.quadrature.level_end(l + 1);
                let mut w = vec![[[0.0f32; 4]; 4]; len.div_ceil(4)];
                let mut offsets = [Vec3::ZERO; 4];
                for (k, n) in nodes.iter().enumerate() {
                    if let Some(n) = n {
                        let nl = &n.levels[l];
                        offsets[k] = nl.offset32;
                        for (i, &x) in nl.w32.iter().enumerate() {
                            w[i / 4][k][i % 4] = x;
                        }
                    }
                }
                let w = w
                    .iter()
                    .map(|b: &[[f32; 4]; 4]| b.map(Vec4::from_array))
                    .collect();
                SpanLevel { w, offsets }
            })
            .collect();
        Ok(Span { levels })
    }

    /// The span and the f32 coefficients of its nodes for the table coordinate `x`.
    #[inline]
    fn resolve_span(&self, x: f64) -> Result<(&Span, [f32; 4])> {
        let table = self.table()?;
        let (j, u) = table.locate(x);
        let c = table.coefs_at(j, u, self.interpolation);
        Ok((self.span(table, j)?, c.map(|c| c as f32)))
    }

    /// The table, calibrated on first call (thread-safe; built once).
    #[inline]
    fn table(&self) -> Result<&Table> {
        self.table
            .get_or_init(|| self.make_table())
            .as_ref()
            .map_err(Clone::clone)
    }

    fn make_table(&self) -> Result<Table> {
        let mut table = Table::new(self.intervals.unwrap_or(START_INTERVALS));
        loop {
            table.measured_error = self.probe_error(&table)?;
            if self.intervals.is_some()
                || table.measured_error <= self.target
                || table.intervals >= MAX_INTERVALS
            {
                return Ok(table);
            }
            table = table.refined();
        }
    }

    /// The worst unit-weight-norm bound at the probe midpoints.
    fn probe_error(&self, table: &Table) -> Result<f64> {
        let r = table.intervals;
        let mut worst: f64 = 0.0;
        let mut w = Vec::new();
        for f in PROBES {
            let j = ((f * r as f64) as usize).min(r - 1);
            let x = x_at((j as f64 + 0.5) * table.step);
            let exact = self.exact_node(cos_of_x(x))?;
            let nodes = self.resolve(table, x)?;
            for (l, ex) in exact.levels.iter().enumerate() {
                interp_weights(&nodes, l, &mut w);
                let dw: f64 = w.iter().zip(&ex.w).map(|(a, b)| (a - b).abs()).sum();
                let off: DVec3 = nodes
                    .iter()
                    .filter_map(|(n, c)| n.map(|n| n.levels[l].offset * *c))
                    .sum();
                let norm: f64 = ex.w.iter().map(|x| x.abs()).sum();
                let e = (dw + (off - ex.offset).abs().max_element()) / norm.max(1e-300);
                worst = worst.max(e);
            }
        }
        Ok(worst)
    }

    #[inline]
    fn resolve<'a>(&self, table: &'a Table, x: f64) -> Result<[(Option<&'a Node>, f64); 4]> {
        let coefs = table.coefs(x, self.interpolation);
        let mut out = [(None, 0.0); 4];
        for (o, &(j, c)) in out.iter_mut().zip(&coefs) {
            if c != 0.0 {
                *o = (Some(self.node(table, j)?), c);
            }
        }
        Ok(out)
    }

    /// The interpolated `V_l` at the nodes (computes the nodes' `V0` on first use), not clamped:
    /// negative values (round-off) are clamped and flagged by the callers.
    fn interp_variance(
        &self,
        nodes: &[(Option<&Node>, f64); 4],
        l: usize,
        zhat2: Option<f64>,
    ) -> f64 {
        let kernel = self.quadrature.prior().kernel();
        let mut v = 0.0;
        for (n, c) in nodes {
            if let Some(n) = n {
                let v0 = *n.v0.get_or_init(|| kernel.kernel_variance(&n.measure));
                v += c * (v0 - zhat2.unwrap_or(n.levels[l].zhat2));
            }
        }
        v
    }

    /// Always inlined (into the render paths): the shade is built in place, not returned through
    /// a copy of its ≈ 200 bytes (issue 13 §2, ≈ 70 instructions per shading point).
    #[inline(always)]
    fn shade(&self, normal: DVec3, view: DVec3) -> Result<(Shade, f64)> {
        let (frame, cos) = canonical_frame_inline(normal, view)?;
        let cos = clamp_cos(cos);
        let x = x_of_cos(cos);
        let point_key = || {
            let mut h = super::KeyHasher::new(0x73_6861_6465);
            h.write_dvec3(normal);
            h.write_dvec3(view);
            h.finish()
        };
        let (flip, rot) = match self.decorrelation {
            Decorrelation::None => (false, None),
            Decorrelation::Exact { seed } => {
                (seeded_angle(seed, point_key()) < std::f64::consts::PI, None)
            }
            Decorrelation::AboutLobeAxis { seed } => {
                let (s, c) = seeded_angle(seed, point_key()).sin_cos();
                let r = DVec3::new((1.0 - cos * cos).max(0.0).sqrt(), 0.0, cos);
                (false, Some((r, c, s)))
            }
        };
        Ok((
            Shade {
                frame,
                flip,
                rot,
                x,
            },
            cos,
        ))
    }

    /// The level-`level` weights for a view with `cos θ` in the canonical frame, by the plan's
    /// mode (tabulated: interpolated; on the fly: exact solve with the plan's route).
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`]; the material's errors.
    pub fn weights(&self, cos_theta: f64, level: usize) -> Result<Vec<f64>> {
        self.weights_by(self.mode, cos_theta, level)
    }

    /// As [`weights`](Self::weights) with an explicit mode.
    ///
    /// # Errors
    /// As [`weights`](Self::weights).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use std::sync::Arc;
    /// let prior = GpPrior::new(SeKernel::new(0.4, 1.0)?, ConstantMean::grey(0.0));
    /// let base = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
    ///     .level(Sobol::new(HemisphereMap::Uniform).generate(24)?)
    ///     .build()?;
    /// let plan = GlossyPlan::builder(Arc::new(base), Arc::new(PhongLobe::new(20.0, 1.0)?))
    ///     .route(Route::Exact)
    ///     .build()?;
    /// let a = plan.weights_by(GlossyMode::Tabulated, 0.7, 1)?;
    /// let b = plan.weights_by(GlossyMode::OnTheFly, 0.7, 1)?;
    /// let norm: f64 = b.iter().map(|x| x.abs()).sum();
    /// let diff: f64 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum();
    /// assert!(diff / norm < 1e-3);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn weights_by(&self, mode: GlossyMode, cos_theta: f64, level: usize) -> Result<Vec<f64>> {
        let q = &*self.quadrature;
        q.level_ends().check(level)?;
        match mode {
            GlossyMode::Tabulated => {
                let nodes = self.resolve(self.table()?, x_of_cos(cos_theta))?;
                let mut w = Vec::new();
                interp_weights(&nodes, level - 1, &mut w);
                Ok(w)
            }
            GlossyMode::OnTheFly => {
                let m = self
                    .material
                    .measure(clamp_cos(cos_theta))?
                    .with_route(self.route);
                let mut state = ViewState::new(false);
                q.begin_view(&m, &mut state)?;
                for _ in 1..level {
                    q.refine_view(&mut state)?;
                }
                Ok(q.view_weights(&mut state)?.to_vec())
            }
        }
    }

    /// The estimate from samples `values` taken at the plan's first `level_end(l)` directions in
    /// the canonical frame of a view with `cos θ` (no decorrelation), by `mode`.
    ///
    /// # Errors
    /// [`Error::LengthMismatch`] if the length is not a level end; [`Error::NonFiniteSample`];
    /// the material's errors.
    pub fn estimate_local(
        &self,
        mode: GlossyMode,
        cos_theta: f64,
        values: &[DVec3],
    ) -> Result<Estimate<DVec3>> {
        let q = &*self.quadrature;
        let level = crate::estimate::level_for_len(q.level_ends(), values.len())?;
        let acc = match mode {
            GlossyMode::Tabulated => {
                // Linear in the node quantities: Σ_k c_k (offset_k + w_kᵀ Y), no allocation.
                let nodes = self.resolve(self.table()?, x_of_cos(cos_theta))?;
                let mut acc = DVec3::ZERO;
                for (n, c) in &nodes {
                    if let Some(n) = n {
                        let nl = &n.levels[level - 1];
                        let dot: DVec3 = nl.w.iter().zip(values).map(|(&w, &y)| w * y).sum();
                        acc += (nl.offset + dot) * *c;
                    }
                }
                acc
            }
            GlossyMode::OnTheFly => {
                let w = self.weights_by(mode, cos_theta, level)?;
                let mean_integral = q.prior().mean().integral(
                    &self
                        .material
                        .measure(clamp_cos(cos_theta))?
                        .with_route(self.route),
                );
                let mut acc = mean_integral;
                for ((&wi, &y), &m) in w.iter().zip(values).zip(q.mean_at_points()) {
                    acc += wi * (y - m);
                }
                acc
            }
        };
        if !acc.is_finite() {
            return Err(crate::estimate::find_non_finite(values.iter().copied()));
        }
        Ok(Estimate::new(acc, DVec3::ZERO))
    }

    /// Renders one shading point: canonical frame of (`normal`, `view`) (world space, `view`
    /// pointing away from the surface), decorrelation, then level 1, and further levels while
    /// `criterion` asks (the level-2 reuse in both modes). `radiance` is evaluated at world
    /// directions. [`PosteriorStd`](crate::refine::PosteriorStd) needs
    /// [`with_variance(true)`](GlossyPlanBuilder::with_variance) (otherwise the variance is 0
    /// and it never refines).
    ///
    /// # Errors
    /// The errors of [`canonical_frame`] (e.g. [`Error::BelowHorizon`] for a view below the
    /// surface); [`Error::NonFiniteSample`]; the material's errors.
    pub fn render(
        &self,
        normal: DVec3,
        view: DVec3,
        mut radiance: impl FnMut(DVec3) -> DVec3,
        criterion: &dyn RefinementCriterion,
        scratch: &mut GlossyScratch,
    ) -> Result<AdaptiveEstimate> {
        let q = &*self.quadrature;
        let (shade, cos) = self.shade(normal, view)?;
        let GlossyScratch {
            values,
            weights,
            state,
            ..
        } = scratch;
        values.clear();
        let on_the_fly = self.mode == GlossyMode::OnTheFly;
        let nodes = if on_the_fly {
            [(None, 0.0); 4]
        } else {
            self.resolve(self.table()?, shade.x)?
        };
        let dirs = q.directions();
        let levels = q.num_levels();
        let mut level = 1;
        loop {
            let end = q.level_end(level);
            let start = values.len();
            values.extend(
                dirs[start..end]
                    .iter()
                    .map(|&d| radiance(shade.frame.to_world(shade.local(d)))),
            );
            let estimate = if on_the_fly {
                if level == 1 {
                    let m = self.material.measure(cos)?.with_route(self.route);
                    q.begin_view_owned(m, state)?;
                } else {
                    q.refine_view(state)?;
                }
                let mut acc = state.mean_integral;
                let w = q.view_weights(state)?;
                for ((&wi, &y), &m) in w.iter().zip(values.iter()).zip(q.mean_at_points()) {
                    acc += wi * (y - m);
                }
                let variance = if self.with_variance {
                    let zhat2 = state.zhat[..end].iter().map(|x| x * x).sum();
                    let nodes = self.resolve(self.table()?, shade.x)?;
                    self.interp_variance(&nodes, level - 1, Some(zhat2))
                } else {
                    0.0
                };
                Estimate::new(acc, DVec3::splat(variance.max(0.0))).with_clamped(variance < 0.0)
            } else {
                interp_weights(&nodes, level - 1, weights);
                let mut acc: DVec3 = nodes
                    .iter()
                    .filter_map(|(n, c)| n.map(|n| n.levels[level - 1].offset * *c))
                    .sum();
                for (&wi, &y) in weights.iter().zip(values.iter()) {
                    acc += wi * y;
                }
                let variance = if self.with_variance {
                    self.interp_variance(&nodes, level - 1, None)
                } else {
                    0.0
                };
                Estimate::new(acc, DVec3::splat(variance.max(0.0))).with_clamped(variance < 0.0)
            };
            if !estimate.mean.is_finite() {
                return Err(crate::estimate::find_non_finite(values.iter().copied()));
            }
            if level == levels || !self.refine(criterion, level, values, estimate) {
                return Ok(AdaptiveEstimate {
                    estimate,
                    level,
                    evaluations: end,
                });
            }
            level += 1;
        }
    }

    /// Looks up the samples `range` of the f32 path (directions through the shade's frame) into
    /// `values32[range]` and returns `Σ wᵢ yᵢ` over them (f64 or f32 by the weights).
    fn sample_f32(
        &self,
        shade: &Shade,
        range: std::ops::Range<usize>,
        radiance: &mut impl FnMut(Vec3) -> Vec3,
        values32: &mut [Vec3],
        rotated: &mut Vec<Vec3>,
        weights: LevelWeights32<'_>,
    ) -> (DVec3, Vec3) {
        let dirs: &[Vec3] = if shade.rot.is_none() {
            &self.directions32[range.clone()]
        } else {
            // Rotated about the lobe axis in f64, then through the same f32 frame.
            rotated.clear();
            rotated.extend(
                self.quadrature.directions()[range.clone()]
                    .iter()
                    .map(|&d| shade.local(d).as_vec3()),
            );
            rotated
        };
        let weights = match weights {
            LevelWeights32::F64(w) => LevelWeights32::F64(&w[range.clone()]),
            LevelWeights32::F32(w) => LevelWeights32::F32(&w[range.clone()]),
        };
        sample_loop_f32(
            shade.frame32(),
            dirs,
            radiance,
            &mut values32[range],
            weights,
        )
    }

    fn refine(
        &self,
        criterion: &dyn RefinementCriterion,
        level: usize,
        values: &[DVec3],
        estimate: Estimate<DVec3>,
    ) -> bool {
        let scaled_std = if criterion.needs_scaled_std() && self.with_variance {
            self.quadrature.scaled_std_for(estimate.variance.x, values)
        } else {
            None
        };
        criterion.should_refine(&LevelInfo {
            level,
            values,
            estimate,
            scaled_std,
        })
    }

    /// The f32 render path: as [`render`](Self::render) with `Vec3` directions and radiance;
    /// tabulated mode interpolates the f32 weights and accumulates RGB in one pass (f32).
    /// Measured difference from the f64 path: ≤ 1.0e-6 relative (module docs).
    ///
    /// # Errors
    /// As [`render`](Self::render).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use adaptive_bmc::refine::Never;
    /// use glam::Vec3;
    /// use std::sync::Arc;
    /// let prior = GpPrior::new(SeKernel::new(0.4, 1.0)?, ConstantMean::grey(1.0));
    /// let base = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
    ///     .level(Sobol::new(HemisphereMap::Uniform).generate(32)?)
    ///     .build()?;
    /// let plan = GlossyPlan::builder(Arc::new(base), Arc::new(PhongLobe::new(30.0, 1.0)?)).build()?;
    /// let mut scratch = GlossyScratch::new();
    /// let r = plan.render_f32(Vec3::Z, Vec3::new(0.0, 0.6, 0.8), |_| Vec3::ONE, &Never, &mut scratch)?;
    /// // With the prior mean equal to a constant radiance, the estimate is the measure's mass.
    /// let mass = PhongLobe::new(30.0, 1.0)?.measure(0.8)?.mass() as f32;
    /// assert!((r.estimate.mean.x - mass).abs() < 1e-3 * mass);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn render_f32(
        &self,
        normal: Vec3,
        view: Vec3,
        mut radiance: impl FnMut(Vec3) -> Vec3,
        criterion: &dyn RefinementCriterion,
        scratch: &mut GlossyScratch,
    ) -> Result<AdaptiveEstimateF32> {
        let q = &*self.quadrature;
        let (shade, cos) = self.shade(normal.as_dvec3(), view.as_dvec3())?;
        let GlossyScratch {
            values,
            values32,
            weights32,
            rotated,
            state,
            ..
        } = scratch;
        // Sized once for all levels (no per-point fill); only `values32[..end]` is read.
        let total = q.directions().len();
        if values32.len() < total {
            values32.resize(total, Vec3::ZERO);
        }
        let on_the_fly = self.mode == GlossyMode::OnTheFly;
        let span = if on_the_fly {
            None
        } else {
            Some(self.resolve_span(shade.x)?)
        };
        let levels = q.num_levels();
        let mut level = 1;
        loop {
            let end = q.level_end(level);
            let start = q.level_end(level - 1);
            let l = level - 1;
            // The level's weights first (they do not depend on the samples): f64 on the fly, f32
            // interpolated from the table.
            let (w64, mut acc64, mut acc32): (&[f64], DVec3, Vec3) = if on_the_fly {
                if level == 1 {
                    let m = self.material.measure(cos)?.with_route(self.route);
                    q.begin_view_owned(m, state)?;
                } else {
                    q.refine_view(state)?;
                }
                let mean_integral = state.mean_integral;
                let w = q.view_weights(state)?;
                // Ī + Σ wᵢ (yᵢ − f̄ᵢ) = (Ī − Σ wᵢ f̄ᵢ) + Σ wᵢ yᵢ.
                let f: DVec3 = w
                    .iter()
                    .zip(q.mean_at_points())
                    .map(|(&wi, &m)| wi * m)
                    .sum();
                (w, mean_integral - f, Vec3::ZERO)
            } else {
                let offset = match span {
                    Some((span, c)) => {
                        let sl = &span.levels[l];
                        if weights32.len() < 4 * sl.w.len() {
                            weights32.resize(4 * sl.w.len(), 0.0);
                        }
                        sl.interp(c, weights32)
                    }
                    None => Vec3::ZERO,
                };
                (&[], DVec3::ZERO, offset)
            };
            // The samples of earlier levels (their weights change with the level) from the
            // buffer, then the new ones looked up and summed in one pass. `radiance` has this
            // one call site, so that it is inlined into the loop.
            if on_the_fly {
                for (&wi, &y) in w64.iter().zip(&values32[..start]) {
                    acc64 += wi * y.as_dvec3();
                }
            } else {
                for (&wi, &y) in weights32.iter().zip(&values32[..start]) {
                    acc32 += wi * y;
                }
            }
            let weights = if on_the_fly {
                LevelWeights32::F64(w64)
            } else {
                LevelWeights32::F32(weights32)
            };
            let (a64, a32) = self.sample_f32(
                &shade,
                start..end,
                &mut radiance,
                values32,
                rotated,
                weights,
            );
            acc64 += a64;
            acc32 += a32;
            let (mean, variance) = if on_the_fly {
                let variance = if self.with_variance {
                    let zhat2 = state.zhat[..end].iter().map(|x| x * x).sum();
                    let nodes = self.resolve(self.table()?, shade.x)?;
                    self.interp_variance(&nodes, l, Some(zhat2))
                } else {
                    0.0
                };
                (acc64.as_vec3(), variance as f32)
            } else {
                let variance = if self.with_variance {
                    let nodes = self.resolve(self.table()?, shade.x)?;
                    self.interp_variance(&nodes, l, None)
                } else {
                    0.0
                };
                (acc32, variance as f32)
            };
            let estimate =
                Estimate::new(mean, Vec3::splat(variance.max(0.0))).with_clamped(variance < 0.0);
            if !mean.is_finite() {
                return Err(crate::estimate::find_non_finite(
                    values32[..end].iter().map(|v| v.as_dvec3()),
                ));
            }
            let done = level == levels || {
                values.clear();
                values.extend(values32[..end].iter().map(|v| v.as_dvec3()));
                let e64 =
                    Estimate::new(mean.as_dvec3(), DVec3::splat(f64::from(variance.max(0.0))))
                        .with_clamped(variance < 0.0);
                !self.refine(criterion, level, values, e64)
            };
            if done {
                return Ok(AdaptiveEstimateF32 {
                    estimate,
                    level,
                    evaluations: end,
                });
            }
            level += 1;
        }
    }
}

/// `out = Σ_k c_k w_k` for level `l`.
fn interp_weights(nodes: &[(Option<&Node>, f64); 4], l: usize, out: &mut Vec<f64>) {
    out.clear();
    let mut first = true;
    for (n, c) in nodes {
        if let Some(n) = n {
            let w = &n.levels[l].w;
            if first {
                out.extend(w.iter().map(|&x| c * x));
                first = false;
            } else {
                for (o, &x) in out.iter_mut().zip(w) {
                    *o += c * x;
                }
            }
        }
    }
}

/// The sampling loop of the f32 render path: `out[i] = radiance(frame · dirs[i])` and
/// `Σ wᵢ out[i]` (f64 or f32 by the weights; `dirs`, `out` and the weights have one length).
///
/// A small function of its own, not generic over the weights, so that `radiance` has a single
/// call site and is inlined into the loop (the loop-invariant match on the weights is unswitched
/// by the compiler). `out` is its own `&mut` slice argument, so that the compiler knows the
/// stores into it leave everything `radiance` reads (e.g. a texture's size) unchanged and keeps
/// those loads out of the loop.
#[inline(never)]
fn sample_loop_f32(
    [t, b, nn]: [Vec3; 3],
    dirs: &[Vec3],
    radiance: &mut impl FnMut(Vec3) -> Vec3,
    out: &mut [Vec3],
    weights: LevelWeights32<'_>,
) -> (DVec3, Vec3) {
    let n = out.len();
    let dirs = &dirs[..n];
    let weights = match weights {
        LevelWeights32::F64(w) => LevelWeights32::F64(&w[..n]),
        LevelWeights32::F32(w) => LevelWeights32::F32(&w[..n]),
    };
    let (mut acc64, mut acc32) = (DVec3::ZERO, Vec3::ZERO);
    for i in 0..n {
        let d = dirs[i];
        let y = radiance(t * d.x + b * d.y + nn * d.z);
        out[i] = y;
        match weights {
            LevelWeights32::F64(w) => acc64 += w[i] * y.as_dvec3(),
            LevelWeights32::F32(w) => acc32 += w[i] * y,
        }
    }
    (acc64, acc32)
}

/// The weights of a level on the f32 render path.
#[derive(Clone, Copy)]
enum LevelWeights32<'a> {
    /// On the fly: f64 weights, summed in f64.
    F64(&'a [f64]),
    /// Tabulated: interpolated f32 weights, summed in f32.
    F32(&'a [f32]),
}

#[allow(dead_code)]
fn _assert_send_sync() {
    fn is<T: Send + Sync>() {}
    is::<GlossyPlan>();
    is::<GlossyScratch>();
    is::<GlossyPlanBuilder>();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prelude::*;

    /// The span path interpolates exactly what the node path did before spans existed: for each
    /// slot in order, `c_k` as f32 (0 for an absent node) times node `k`'s f32 weights, summed
    /// left to right, and the offsets likewise. Compared with `==` (bit equality up to the sign
    /// of zero) at the table ends, at nodes, and in between, for both interpolations, two levels
    /// whose sizes are not multiples of 4.
    #[test]
    fn span_interpolation_equals_node_interpolation() {
        let prior = GpPrior::new(SeKernel::new(0.35, 1.0).unwrap(), ConstantMean::grey(0.5));
        let base = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
            .levels(
                Sobol::new(HemisphereMap::Uniform)
                    .levels(&[13, 10])
                    .unwrap(),
            )
            .with_variance(false)
            .build()
            .unwrap();
        let base = Arc::new(base);
        for interp in [Interpolation::Cubic, Interpolation::Linear] {
            let plan =
                GlossyPlan::builder(base.clone(), Arc::new(PhongLobe::new(60.0, 1.0).unwrap()))
                    .interpolation(interp)
                    .table_intervals(8)
                    .build()
                    .unwrap();
            let table = plan.table().unwrap();
            let mut xs: Vec<f64> = (0..=8).map(|j| x_at(j as f64 / 8.0)).collect();
            xs.extend((0..40).map(|i| (i as f64 + 0.37) / 40.0));
            xs.extend([0.0, 1.0, 1e-9, 1.0 - 1e-12]);
            for x in xs {
                let nodes = plan.resolve(table, x).unwrap();
                let (span, c) = plan.resolve_span(x).unwrap();
                for l in 0..2 {
                    let len = base.level_end(l + 1);
                    let first = nodes.iter().find_map(|(n, _)| *n).unwrap();
                    let mut w = [&first.levels[l].w32[..]; 4];
                    let mut cr = [0.0f32; 4];
                    let mut offset = Vec3::ZERO;
                    for ((wk, ck), (n, cf)) in w.iter_mut().zip(&mut cr).zip(&nodes) {
                        if let Some(n) = n {
                            *wk = &n.levels[l].w32;
                            *ck = *cf as f32;
                            offset += n.levels[l].offset32 * *ck;
                        }
                    }
                    let mut out = vec![f32::NAN; 4 * span.levels[l].w.len()];
                    let got = span.levels[l].interp(c, &mut out);
                    assert_eq!(got, offset, "{interp:?} x = {x} level {l}");
                    for i in 0..len {
                        let want =
                            cr[0] * w[0][i] + cr[1] * w[1][i] + cr[2] * w[2][i] + cr[3] * w[3][i];
                        assert_eq!(out[i], want, "{interp:?} x = {x} level {l} weight {i}");
                    }
                    assert!(out[len..].iter().all(|&v| v == 0.0));
                }
            }
        }
    }
}

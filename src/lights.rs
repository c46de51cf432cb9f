//! Compact bright lights split out of an environment map (THEORY §11.3 in `docs/THEORY.md`).
//!
//! A sun, a lamp or a window holds most of a map's energy in a tiny solid angle. No stationary GP
//! (and no fixed point set) resolves it, and it rules every absolute error metric. This module
//! splits a lat-long map `L` at a luminance clamp level `t`:
//!
//! ```text
//! remainder   R = L · min(1, t / Y(L))      (Y = Rec. 709 luminance; colour kept)
//! light part  S = L − R                      (zero wherever Y(L) ≤ t)
//! ```
//!
//! so `L = R + S` texel by texel, and — because both reconstructions below are linear in the
//! texels — for every direction of the reconstructed map as well: `∫ L p = ∫ R p + ∫ S p` with no
//! approximation. The remainder is bounded (`Y(R) ≤ t`), which is what a stationary GP, a fixed
//! point set and the SG-mixture prior ([`crate::envprior`]) need; the light part is sparse and is
//! handled exactly: its integral against any weight is a texel sum ([`LightSplit::integrate`]),
//! and it has a sampler with a pdf per solid angle for next-event estimation
//! ([`LightSplit::sample`], [`LightSplit::pdf`]).
//!
//! # Texel geometry (the convention of the example renderer's `EnvMap`)
//!
//! * Row-major texels, row 0 at the zenith `+z`; texel (row `i`, column `j`) spans
//!   `θ ∈ [iπ/H, (i+1)π/H]`, `φ ∈ [2πj/W, 2π(j+1)/W]`; its centre is at `θ = (i+½)π/H`,
//!   `φ = (j+½)2π/W`.
//! * `ω = (sinθ cosφ, sinθ sinφ, cosθ)`: `φ = atan2(y, x)` wrapped to `[0, 2π)`, `φ = 0` is `+x`.
//!   Texture coordinates `u = φ/2π`, `v = θ/π` ([`direction_to_uv`], [`uv_to_direction`]).
//! * Exact texel solid angle `Ω_i = (2π/W)(cos θ_i − cos θ_{i+1})` ([`LatLongMap::texel_solid_angle`]).
//!
//! # Reconstructions
//!
//! [`Reconstruction::Bilinear`] (the default) is the lookup the example renderers use
//! (`EnvMap::lookup`): bilinear in `(u, v)` between texel centres, wrapping in `φ` and clamping
//! to the first/last row in `θ` (so above the first row's centres the value is the first row's
//! horizontal interpolation). [`Reconstruction::Nearest`] is the piecewise-constant map (the value
//! of the texel containing `ω`). The split stores one reconstruction and every integral, sample and
//! pdf is exact for it: with `B_k` the reconstruction's basis function of texel `k` (the
//! texel's indicator, or its bilinear "tent" with the polar clamp),
//!
//! * `S(ω) = Σ_k S_k B_k(ω)`, `∫ S dω = Σ_k S_k Ω^B_k` with `Ω^B_k = ∫ B_k dω` in closed form
//!   ([`LatLongMap::basis_solid_angle`]);
//! * the sampler picks a light by power, a texel of it by power `P_k = Y(S_k) Ω^B_k`, then a
//!   direction with density `B_k(ω)/Ω^B_k` per solid angle (nearest: uniform in solid angle
//!   inside the texel, `cos θ` and `φ` uniform; bilinear: a tent in `φ` and the tent × `sin θ` in
//!   `θ` by exact inversion). The total density is therefore
//!   `pdf(ω) = Y(S(ω)) / Σ_k P_k` per solid angle — the light part's own luminance, normalised;
//! * `∫ S p` for any `p` is a sum over the cells where `S ≠ 0` (texels, or the dual cells between
//!   texel centres for the bilinear map, where `S` is one bilinear patch) of an `m × m`
//!   Gauss–Legendre rule in `(θ, φ)` with the Jacobian `sin θ`
//!   ([`LightNode`]; `m` = [`SplitOptions::quadrature_order`], default 3), with cells that a
//!   support boundary of `p` (a horizon) crosses refined adaptively. Measured errors (≤ 5e-6
//!   relative at the default order for a κ = 1000 lobe, ≤ 5e-7 across a horizon) are in
//!   [`SplitOptions::quadrature_order`].
//!
//! # The clamp rule
//!
//! [`ClampRule`] chooses `t` from the map alone (no per-map tuning): `t` is the smallest level
//! whose texels above it cover at most [`ClampRule::sphere_share`] of the sphere (solid-angle
//! weighted; default and largest allowed [`MAX_SPHERE_SHARE`] = 1 %), raised to at least
//! [`ClampRule::min_contrast`] times the map's mean luminance; if the light part would then hold
//! less than [`ClampRule::min_energy_share`] of the map's luminance energy the split is empty
//! (overcast maps). Connected groups of the texels above `t` (8-neighbourhood, wrapping in `φ`;
//! the texels of the first or last row all touch at the pole) become [`Light`]s.
//! [`LightSplit::sphere_share`] and [`LightSplit::energy_share`] report what the rule did.
//!
//! # Bad input
//!
//! [`LatLongMap::new`] rejects a zero size ([`Error::InvalidParameter`]), a texel count other
//! than `width · height` ([`Error::LengthMismatch`]) and a NaN, infinite or negative channel
//! ([`Error::InvalidTexel`]); [`LatLongMap::sanitized`] instead replaces such channels by 0 (the
//! clamp the example renderer's loader applies) and reports how many texels it changed. An
//! all-zero map, a clamp level at or above the maximum and an overcast map give an empty split
//! (no lights, zero light integrals, `sample` returns `None`, `pdf` is 0); nothing here panics or
//! returns NaN for a valid map.
//!
//! # Example
//!
//! ```
//! use adaptive_bmc::lights::{LatLongMap, LightSplit, SplitOptions};
//! use glam::DVec3;
//! # fn main() -> adaptive_bmc::Result<()> {
//! // A dim sky with a small, very bright sun.
//! let sun = DVec3::new(0.3, 0.2, 0.9).normalize();
//! let map = LatLongMap::from_fn(128, 64, 2, |w| {
//!     if w.dot(sun) > 0.9995 { DVec3::splat(5e4) } else { DVec3::new(0.3, 0.5, 0.9) }
//! })?;
//! let split = LightSplit::new(&map, &SplitOptions::default())?;
//! assert_eq!(split.lights().len(), 1);
//! assert!(split.sphere_share() <= 0.01 && split.energy_share() > 0.9);
//! // L = R + S at any direction.
//! let w = sun;
//! let sum = split.remainder_radiance(w) + split.light_radiance(w);
//! assert!((sum - split.radiance(w)).length() <= 1e-9 * sum.length());
//! // Next-event estimation: a direction in the light part and its pdf per solid angle.
//! let s = split.sample(0.4, [0.3, 0.7]).expect("the split has a light");
//! assert!(s.pdf > 0.0 && (s.pdf - split.pdf(s.direction)).abs() <= 1e-12 * s.pdf);
//! # Ok(())
//! # }
//! ```

use std::f64::consts::{PI, TAU};
use std::ops::Range;

use glam::DVec3;

use crate::brdf::Brdf;
use crate::distribution::PiecewiseConstant1D;
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::measure::Measure;
use crate::refine::LUMINANCE;
use crate::special::gauss_legendre;

/// The largest share of the sphere a split may give to its lights (1 %): beyond it a split stops
/// being "compact lights" and becomes prefiltering.
pub const MAX_SPHERE_SHARE: f64 = 0.01;

/// The largest accepted [`SplitOptions::quadrature_order`].
pub const MAX_QUADRATURE_ORDER: usize = 16;

/// Marks a texel that holds no light in the slot map.
const NO_SLOT: u32 = u32::MAX;

const ONE_MINUS_EPSILON: f64 = 1.0 - f64::EPSILON / 2.0;

/// Rec. 709 luminance of linear RGB (the crate's weights, [`crate::refine::LUMINANCE`]).
#[inline]
fn lum(c: DVec3) -> f64 {
    c.dot(LUMINANCE)
}

/// Texture coordinates `(u, v) = (φ/2π, θ/π)` of a (not necessarily unit) direction, with
/// `u ∈ [0, 1)` and `v ∈ [0, 1]` (module docs: texel geometry).
///
/// # Example
/// ```
/// use adaptive_bmc::lights::{direction_to_uv, uv_to_direction};
/// let (u, v) = direction_to_uv(uv_to_direction(0.3, 0.6));
/// assert!((u - 0.3).abs() < 1e-15 && (v - 0.6).abs() < 1e-15);
/// ```
#[must_use]
#[inline]
pub fn direction_to_uv(w: DVec3) -> (f64, f64) {
    let theta = w.x.hypot(w.y).atan2(w.z);
    let mut phi = w.y.atan2(w.x);
    if phi < 0.0 {
        phi += TAU;
    }
    if phi >= TAU {
        phi = 0.0;
    }
    ((phi / TAU).min(ONE_MINUS_EPSILON), theta / PI)
}

/// The unit direction of texture coordinates `(u, v)`: `θ = vπ`, `φ = 2πu`.
#[must_use]
#[inline]
pub fn uv_to_direction(u: f64, v: f64) -> DVec3 {
    let (st, ct) = (v * PI).sin_cos();
    let (sp, cp) = (u * TAU).sin_cos();
    DVec3::new(st * cp, st * sp, ct)
}

/// How texels are reconstructed into a function on the sphere.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Reconstruction {
    /// Piecewise constant: the texel containing the direction.
    Nearest,
    /// Bilinear between texel centres, wrapping in `φ`, clamped to the first/last row in `θ`
    /// (the example renderer's `EnvMap::lookup`).
    #[default]
    Bilinear,
}

/// An equirectangular (lat-long) RGB radiance map; the layout is in the [module docs](self).
///
/// # Example
/// ```
/// use adaptive_bmc::lights::{LatLongMap, Reconstruction};
/// use adaptive_bmc::Error;
/// use glam::DVec3;
/// # fn main() -> adaptive_bmc::Result<()> {
/// let map = LatLongMap::new(2, 1, vec![[1.0, 1.0, 1.0], [3.0, 3.0, 3.0]])?;
/// // The map's luminance integral is exact for either reconstruction.
/// assert!((map.mean_radiance(Reconstruction::Nearest).x - 2.0).abs() < 1e-12);
/// assert!((map.lookup(DVec3::Z, Reconstruction::Bilinear).x - 2.0).abs() < 1e-12);
/// assert!(matches!(LatLongMap::new(2, 1, vec![[1.0; 3]]), Err(Error::LengthMismatch { .. })));
/// assert!(matches!(
///     LatLongMap::new(1, 1, vec![[f32::NAN, 0.0, 0.0]]),
///     Err(Error::InvalidTexel { index: 0, .. })
/// ));
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct LatLongMap {
    width: usize,
    height: usize,
    texels: Vec<[f32; 3]>,
}

fn check_size(width: usize, height: usize) -> Result<usize> {
    for (name, v) in [("width", width), ("height", height)] {
        if v == 0 {
            return Err(Error::InvalidParameter {
                name,
                value: 0.0,
                reason: "a lat-long map needs at least one row and one column",
            });
        }
    }
    // Slots are u32 and rows are indexed by i64 in the lookups.
    width
        .checked_mul(height)
        .filter(|&n| n < NO_SLOT as usize)
        .ok_or(Error::InvalidParameter {
            name: "width",
            value: width as f64,
            reason: "width × height must be below 2³² − 1",
        })
}

fn texel_ok(t: &[f32; 3]) -> bool {
    t.iter().all(|c| c.is_finite() && *c >= 0.0)
}

impl LatLongMap {
    /// A map from row-major texels (row 0 = zenith).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a zero width or height; [`Error::LengthMismatch`] unless
    /// `texels.len() == width · height`; [`Error::InvalidTexel`] for the first texel with a NaN,
    /// infinite or negative channel.
    pub fn new(width: usize, height: usize, texels: Vec<[f32; 3]>) -> Result<Self> {
        let n = check_size(width, height)?;
        if texels.len() != n {
            return Err(Error::LengthMismatch {
                what: "lat-long texels",
                expected: n,
                found: texels.len(),
            });
        }
        if let Some(index) = texels.iter().position(|t| !texel_ok(t)) {
            return Err(Error::InvalidTexel {
                index,
                value: texels[index].map(f64::from),
            });
        }
        Ok(Self {
            width,
            height,
            texels,
        })
    }

    /// Like [`new`](Self::new), but every NaN, infinite or negative channel is replaced by 0
    /// (the clamp the example renderer applies when it loads a file); also returns how many
    /// texels were changed.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] / [`Error::LengthMismatch`] as [`new`](Self::new).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::lights::LatLongMap;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let (map, changed) =
    ///     LatLongMap::sanitized(2, 1, vec![[f32::INFINITY, -1.0, 2.0], [1.0; 3]])?;
    /// assert_eq!(changed, 1);
    /// assert_eq!(map.texels()[0], [0.0, 0.0, 2.0]);
    /// # Ok(())
    /// # }
    /// ```
    pub fn sanitized(
        width: usize,
        height: usize,
        mut texels: Vec<[f32; 3]>,
    ) -> Result<(Self, usize)> {
        let mut changed = 0;
        for t in &mut texels {
            if !texel_ok(t) {
                changed += 1;
                *t = t.map(|c| if c.is_finite() && c >= 0.0 { c } else { 0.0 });
            }
        }
        Ok((Self::new(width, height, texels)?, changed))
    }

    /// A map of cell averages of the radiance `f` (world direction → linear RGB): `supersample²`
    /// stratified samples per texel, uniform in `cos θ` and `φ` (so the average is over solid
    /// angle). This is the "closure plus a resolution" input: the split then refers to this map.
    ///
    /// # Errors
    /// As [`new`](Self::new) for the size; [`Error::InvalidParameter`] for `supersample == 0`;
    /// [`Error::InvalidTexel`] if a cell average is NaN, infinite or negative.
    pub fn from_fn(
        width: usize,
        height: usize,
        supersample: usize,
        f: impl Fn(DVec3) -> DVec3,
    ) -> Result<Self> {
        let n = check_size(width, height)?;
        if supersample == 0 {
            return Err(Error::InvalidParameter {
                name: "supersample",
                value: 0.0,
                reason: "need at least one sample per texel",
            });
        }
        let s = supersample as f64;
        let mut texels = Vec::with_capacity(n);
        for i in 0..height {
            let z0 = (i as f64 * PI / height as f64).cos();
            let z1 = ((i + 1) as f64 * PI / height as f64).cos();
            for j in 0..width {
                let mut acc = DVec3::ZERO;
                for a in 0..supersample {
                    let z = z0 + (z1 - z0) * (a as f64 + 0.5) / s;
                    let r = (1.0 - z * z).max(0.0).sqrt();
                    for b in 0..supersample {
                        let phi = TAU * (j as f64 + (b as f64 + 0.5) / s) / width as f64;
                        acc += f(DVec3::new(r * phi.cos(), r * phi.sin(), z));
                    }
                }
                let v = acc / (s * s);
                texels.push([v.x as f32, v.y as f32, v.z as f32]);
            }
        }
        Self::new(width, height, texels)
    }

    /// Number of columns (azimuth).
    #[must_use]
    pub fn width(&self) -> usize {
        self.width
    }

    /// Number of rows (polar angle).
    #[must_use]
    pub fn height(&self) -> usize {
        self.height
    }

    /// The row-major texels.
    #[must_use]
    pub fn texels(&self) -> &[[f32; 3]] {
        &self.texels
    }

    /// Texel at row `i` (0 = zenith), column `j`.
    ///
    /// # Panics
    /// If `i ≥ height` or `j ≥ width`.
    #[must_use]
    #[inline]
    pub fn texel(&self, i: usize, j: usize) -> DVec3 {
        assert!(
            i < self.height && j < self.width,
            "texel index out of range"
        );
        let t = self.texels[i * self.width + j];
        DVec3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]))
    }

    /// Exact solid angle of one texel of row `i`: `(2π/W)(cos θ_i − cos θ_{i+1})`.
    #[must_use]
    pub fn texel_solid_angle(&self, i: usize) -> f64 {
        texel_solid_angle(self.width, self.height, i)
    }

    /// `Ω^B_i = ∫ B dω` of the basis function of a texel of row `i` (module docs): the texel's
    /// solid angle for [`Reconstruction::Nearest`]; for [`Reconstruction::Bilinear`] the integral
    /// of its tent (closed form). Either way the row weights sum to `4π` over a column.
    #[must_use]
    pub fn basis_solid_angle(&self, i: usize, reconstruction: Reconstruction) -> f64 {
        basis_solid_angle(self.width, self.height, i, reconstruction)
    }

    /// Direction of the centre of texel (row `i`, column `j`).
    #[must_use]
    pub fn texel_center(&self, i: usize, j: usize) -> DVec3 {
        uv_to_direction(
            (j as f64 + 0.5) / self.width as f64,
            (i as f64 + 0.5) / self.height as f64,
        )
    }

    /// (row, column) of the texel containing `w`.
    #[must_use]
    pub fn texel_of(&self, w: DVec3) -> (usize, usize) {
        let (u, v) = direction_to_uv(w);
        texel_of_uv(self.width, self.height, u, v)
    }

    /// The reconstructed radiance in direction `w` (world frame, any length).
    #[must_use]
    pub fn lookup(&self, w: DVec3, reconstruction: Reconstruction) -> DVec3 {
        let (u, v) = direction_to_uv(w);
        match reconstruction {
            Reconstruction::Nearest => {
                let (i, j) = texel_of_uv(self.width, self.height, u, v);
                self.texel(i, j)
            }
            Reconstruction::Bilinear => {
                let c = bilinear_corners(self.width, self.height, u, v);
                c.combine(|i, j| self.texel(i, j))
            }
        }
    }

    /// `(1/4π) ∫ L dω` of the reconstructed map (exact: `Σ_k L_k Ω^B_k / 4π`).
    #[must_use]
    pub fn mean_radiance(&self, reconstruction: Reconstruction) -> DVec3 {
        let mut sum = DVec3::ZERO;
        for i in 0..self.height {
            let row: DVec3 = (0..self.width).map(|j| self.texel(i, j)).sum();
            sum += row * self.basis_solid_angle(i, reconstruction);
        }
        sum / (4.0 * PI)
    }
}

fn texel_solid_angle(width: usize, height: usize, i: usize) -> f64 {
    let h = height as f64;
    let (t0, t1) = (i as f64 * PI / h, (i + 1) as f64 * PI / h);
    // cos t0 − cos t1 = 2 sin((t0 + t1)/2) sin((t1 − t0)/2), free of cancellation.
    TAU / width as f64 * 2.0 * (0.5 * (t0 + t1)).sin() * (0.5 * (t1 - t0)).sin()
}

fn basis_solid_angle(width: usize, height: usize, i: usize, r: Reconstruction) -> f64 {
    match r {
        Reconstruction::Nearest => texel_solid_angle(width, height, i),
        Reconstruction::Bilinear => {
            let pieces = row_pieces(height, i);
            let mass = pieces[0].mass() + pieces[1].mass();
            TAU / width as f64 * (PI / height as f64) * mass
        }
    }
}

fn texel_of_uv(width: usize, height: usize, u: f64, v: f64) -> (usize, usize) {
    let i = ((v * height as f64) as usize).min(height - 1);
    let j = ((u * width as f64) as usize).min(width - 1);
    (i, j)
}

/// The four texels and weights of a bilinear lookup (the example renderer's `lookup_uv`).
#[derive(Clone, Copy, Debug)]
struct Corners {
    i: [usize; 2],
    j: [usize; 2],
    fx: f64,
    fy: f64,
}

impl Corners {
    #[inline]
    fn combine<T>(&self, f: impl Fn(usize, usize) -> T) -> T
    where
        T: std::ops::Mul<f64, Output = T> + std::ops::Add<Output = T>,
    {
        let top = f(self.i[0], self.j[0]) * (1.0 - self.fx) + f(self.i[0], self.j[1]) * self.fx;
        let bottom = f(self.i[1], self.j[0]) * (1.0 - self.fx) + f(self.i[1], self.j[1]) * self.fx;
        top * (1.0 - self.fy) + bottom * self.fy
    }
}

/// The `cos θ` intervals of rows a lookup can touch a light texel from, for rows `rows` (with
/// repeats, any order) of a map of `height` rows: a bilinear lookup at `θ` reads rows
/// `⌊vH − ½⌋` and the one below (`v = θ/π`, clamped to the map), a nearest one row `⌊vH⌋`, so
/// row `r` is read only for `θ ∈ [(r − ½)π/H, (r + 1½)π/H)`; each band is that widened by half a
/// row on both sides (a margin far above the rounding of `θ`), as `[cos θ_hi, cos θ_lo]`, open
/// to ±∞ at the poles, and overlapping bands merged.
fn light_bands(height: usize, rows: impl Iterator<Item = usize>) -> Vec<(f64, f64)> {
    let mut rows: Vec<usize> = rows.collect();
    rows.sort_unstable();
    rows.dedup();
    let a = PI / height as f64;
    let mut bands: Vec<(usize, usize)> = Vec::new(); // row ranges [r − 1, r + 2]
    for r in rows {
        let (lo, hi) = (r.saturating_sub(1), r + 2);
        match bands.last_mut() {
            Some(last) if lo <= last.1 => last.1 = last.1.max(hi),
            _ => bands.push((lo, hi)),
        }
    }
    bands
        .into_iter()
        .map(|(lo, hi)| {
            let z_hi = if lo == 0 {
                f64::INFINITY
            } else {
                (lo as f64 * a).cos()
            };
            let z_lo = if hi >= height {
                f64::NEG_INFINITY
            } else {
                (hi as f64 * a).cos()
            };
            (z_lo, z_hi)
        })
        .collect()
}

#[inline]
fn bilinear_corners(width: usize, height: usize, u: f64, v: f64) -> Corners {
    let (w, h) = (width as i64, height as i64);
    let x = u * w as f64 - 0.5;
    let y = v * h as f64 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    Corners {
        i: [
            y0.clamp(0, h - 1) as usize,
            (y0 + 1).clamp(0, h - 1) as usize,
        ],
        j: [x0.rem_euclid(w) as usize, (x0 + 1).rem_euclid(w) as usize],
        fx,
        fy,
    }
}

/// One linear piece `b(y) = b0 + d (y − lo)` of a row's bilinear tent in the texel-centre
/// coordinate `y = vH − ½`, on `[lo, lo + len]`, times the Jacobian `sin θ(y)`,
/// `θ(y) = a (y + ½)`, `a = π/H`.
#[derive(Clone, Copy, Debug)]
struct Piece {
    lo: f64,
    len: f64,
    b0: f64,
    d: f64,
    a: f64,
}

impl Piece {
    /// `∫_0^τ (b0 + d s) sin(θ_lo + a s) ds`.
    fn cdf(&self, tau: f64) -> f64 {
        let theta0 = self.a * (self.lo + 0.5);
        let (s0, c0) = theta0.sin_cos();
        let [ic0, is0, ic1, is1] = trig_moments(self.a, tau);
        self.b0 * (s0 * ic0 + c0 * is0) + self.d * (s0 * ic1 + c0 * is1)
    }

    fn density(&self, tau: f64) -> f64 {
        (self.b0 + self.d * tau) * (self.a * (self.lo + tau + 0.5)).sin()
    }

    fn mass(&self) -> f64 {
        self.cdf(self.len)
    }

    /// The `τ ∈ [0, len]` with `cdf(τ) = target` (Newton, safeguarded by bisection).
    fn invert(&self, target: f64) -> f64 {
        let (mut lo, mut hi) = (0.0, self.len);
        let mut t = 0.5 * self.len;
        for _ in 0..60 {
            let f = self.cdf(t) - target;
            if f > 0.0 {
                hi = t;
            } else {
                lo = t;
            }
            let df = self.density(t);
            let mut next = if df > 0.0 { t - f / df } else { f64::NAN };
            if !(next > lo && next < hi) {
                next = 0.5 * (lo + hi);
            }
            if (next - t).abs() <= 1e-15 * self.len.max(1e-300) || hi - lo <= 1e-15 * self.len {
                return next;
            }
            t = next;
        }
        t
    }
}

/// `[∫_0^τ cos(as), ∫_0^τ sin(as), ∫_0^τ s cos(as), ∫_0^τ s sin(as)]` (ds), by a power series for
/// `aτ < ½` (free of the cancellation of the closed forms) and the closed forms otherwise.
fn trig_moments(a: f64, tau: f64) -> [f64; 4] {
    let x = a * tau;
    if x < 0.5 {
        // ∫_0^τ s^m (as)^k/k! ds = x^k τ^{m+1} / (k! (m+k+1)); cos: even k, sin: odd k.
        let mut out = [0.0; 4];
        let mut xk = 1.0; // x^k / k!
        for k in 0..24 {
            let sign = if (k / 2) % 2 == 0 { 1.0 } else { -1.0 };
            let kf = k as f64;
            let (m0, m1) = (xk * tau / (kf + 1.0), xk * tau * tau / (kf + 2.0));
            if k % 2 == 0 {
                out[0] += sign * m0;
                out[2] += sign * m1;
            } else {
                out[1] += sign * m0;
                out[3] += sign * m1;
            }
            xk *= x / (kf + 1.0);
        }
        out
    } else {
        let (s, c) = x.sin_cos();
        let half = (0.5 * x).sin();
        let one_minus_cos = 2.0 * half * half;
        [
            s / a,
            one_minus_cos / a,
            tau * s / a - one_minus_cos / (a * a),
            (s - x * c) / (a * a),
        ]
    }
}

/// The two pieces (above and below the centre) of row `i`'s bilinear tent in `y`.
fn row_pieces(height: usize, i: usize) -> [Piece; 2] {
    let a = PI / height as f64;
    let fi = i as f64;
    let upper = if i == 0 {
        // Clamped: row 0 has full weight between the pole and its centres.
        Piece {
            lo: -0.5,
            len: 0.5,
            b0: 1.0,
            d: 0.0,
            a,
        }
    } else {
        Piece {
            lo: fi - 1.0,
            len: 1.0,
            b0: 0.0,
            d: 1.0,
            a,
        }
    };
    let lower = if i + 1 == height {
        Piece {
            lo: fi,
            len: 0.5,
            b0: 1.0,
            d: 0.0,
            a,
        }
    } else {
        Piece {
            lo: fi,
            len: 1.0,
            b0: 1.0,
            d: -1.0,
            a,
        }
    };
    [upper, lower]
}

/// The documented rule that chooses the clamp level `t` from the map (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct ClampRule {
    /// The largest share of the sphere (solid-angle weighted) the texels above `t` may cover, in
    /// `(0, MAX_SPHERE_SHARE]`. Default [`MAX_SPHERE_SHARE`] (1 %): without visibility the light
    /// part is integrated exactly, so the largest share allowed leaves the flattest remainder
    /// (on the six shared maps the remainder's max/mean luminance fell from 17–103 at 0.2 % to
    /// 10–39, and `paper_fig1`'s `abmc_env` relMSE by up to 5.5×); with visibility each light
    /// sample is a ray, and the occlusion renderer measured the cost of the larger share
    /// (docs/occlusion.md, eleventh session).
    pub sphere_share: f64,
    /// `t ≥ min_contrast · Ȳ` with `Ȳ` the map's mean luminance, so that only sources much
    /// brighter than the map's average become lights. Default 8. Must be ≥ 1.
    pub min_contrast: f64,
    /// If the light part would hold less than this share of the map's luminance energy
    /// `∫ Y(L) dω`, the split is empty (nothing compact is worth a light sample). Default 0.005.
    /// In `[0, 1)`.
    pub min_energy_share: f64,
}

impl Default for ClampRule {
    fn default() -> Self {
        Self {
            sphere_share: MAX_SPHERE_SHARE,
            min_contrast: 8.0,
            min_energy_share: 0.005,
        }
    }
}

impl ClampRule {
    fn validate(&self) -> Result<()> {
        if !(self.sphere_share > 0.0 && self.sphere_share <= MAX_SPHERE_SHARE) {
            return Err(Error::InvalidParameter {
                name: "sphere_share",
                value: self.sphere_share,
                reason: "must be in (0, 0.01]",
            });
        }
        if !(self.min_contrast >= 1.0 && self.min_contrast.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "min_contrast",
                value: self.min_contrast,
                reason: "must be finite and >= 1",
            });
        }
        if !(self.min_energy_share >= 0.0 && self.min_energy_share < 1.0) {
            return Err(Error::InvalidParameter {
                name: "min_energy_share",
                value: self.min_energy_share,
                reason: "must be in [0, 1)",
            });
        }
        Ok(())
    }

    /// The clamp level `t` this rule picks for `map` (reconstruction-consistent energies). An
    /// empty split is signalled by `t` equal to the map's largest texel luminance.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a rule field out of range.
    pub fn clamp_level(&self, map: &LatLongMap, reconstruction: Reconstruction) -> Result<f64> {
        self.validate()?;
        let (w, h) = (map.width, map.height);
        let mut y: Vec<(f64, usize)> = Vec::with_capacity(w * h);
        let mut energy = 0.0;
        for i in 0..h {
            let ob = map.basis_solid_angle(i, reconstruction);
            for j in 0..w {
                let yl = lum(map.texel(i, j));
                energy += yl * ob;
                y.push((yl, i));
            }
        }
        let y_max = y.iter().map(|p| p.0).fold(0.0, f64::max);
        if !(energy > 0.0) {
            return Ok(y_max);
        }
        y.sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
        let budget = self.sphere_share * 4.0 * PI;
        let mut cum = 0.0;
        let mut t_share = 0.0;
        for &(yl, i) in &y {
            cum += map.texel_solid_angle(i);
            if cum > budget {
                t_share = yl;
                break;
            }
        }
        let t = t_share.max(self.min_contrast * energy / (4.0 * PI));
        let light_energy: f64 = y
            .iter()
            .take_while(|p| p.0 > t)
            .map(|&(yl, i)| (yl - t) * map.basis_solid_angle(i, reconstruction))
            .sum();
        if light_energy < self.min_energy_share * energy || t >= y_max {
            return Ok(y_max);
        }
        Ok(t)
    }
}

/// How the clamp level is chosen.
#[derive(Clone, Debug, PartialEq)]
pub enum Clamp {
    /// By the crate's rule (the default).
    Rule(ClampRule),
    /// A given level `t ≥ 0` (at or above the map's maximum: an empty split).
    Level(f64),
}

impl Default for Clamp {
    fn default() -> Self {
        Clamp::Rule(ClampRule::default())
    }
}

/// Options of [`LightSplit::new`].
#[derive(Clone, Debug, PartialEq)]
pub struct SplitOptions {
    /// The clamp level (default: [`ClampRule::default`]).
    pub clamp: Clamp,
    /// The reconstruction every integral, sample and pdf is exact for (default bilinear, as the
    /// example renderers look maps up).
    pub reconstruction: Reconstruction,
    /// Gauss–Legendre points per axis and cell of the light part's quadrature ([`LightNode`]),
    /// in `1..=16`. Default 3.
    ///
    /// Measured relative error of `∫ S p` against an independent adaptive 16 × 16-point rule per
    /// half-texel (`cargo test --release --test lights quadrature_order_error -- --nocapture`;
    /// a 256 × 128 map with a sun of radius 1.5°, a lamp and a polar light):
    ///
    /// | `p` | reconstruction | m = 1 | m = 2 | m = 3 | m = 4 | m = 6 |
    /// |---|---|---|---|---|---|---|
    /// | vMF lobe κ = 1000 on the sun (width ≈ 2.5 texels) | nearest | 3.4e-2 | 2.4e-4 | 1.1e-6 | 3.8e-9 | 2e-14 |
    /// | same | bilinear | 3.5e-2 | 6.9e-4 | 5.2e-6 | 2.4e-8 | 2e-13 |
    /// | clamped cosine whose horizon crosses the lamp and the polar light | nearest | 1.4e-2 | 4.0e-7 | 4.5e-7 | 6.0e-8 | 4.5e-8 |
    /// | same | bilinear | 6.1e-2 | 1.5e-6 | 1.6e-7 | 1.1e-8 | 5.4e-9 |
    ///
    /// Smooth weights converge spectrally. A cell on which `p` is zero at some of its nodes or
    /// corners and not at others (a horizon, the edge of a Phong lobe) is halved up to
    /// [`MAX_REFINEMENT_DEPTH`] times at integration time, which removes the first-order error
    /// of the kink (without the refinement: 5.8e-4 nearest, 5.8e-3 bilinear at m = 3). With
    /// `m = 1` no cell can be seen to straddle a boundary.
    pub quadrature_order: usize,
}

impl Default for SplitOptions {
    fn default() -> Self {
        Self {
            clamp: Clamp::default(),
            reconstruction: Reconstruction::Bilinear,
            quadrature_order: 3,
        }
    }
}

/// One texel of the light part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightTexel {
    /// Row (0 = zenith).
    pub row: usize,
    /// Column.
    pub col: usize,
    /// Its light-part radiance `S_k = L_k − R_k` (linear RGB).
    pub radiance: DVec3,
    /// Its power `P_k = Y(S_k) Ω^B_k` (luminance × basis solid angle).
    pub power: f64,
    /// The index of the light it belongs to.
    pub light: usize,
}

/// A quadrature node of the light part: `∫ S(ω) g(ω) dω ≈ Σ weight · g(direction)` for any
/// smooth `g` (module docs). The weight is RGB: the light-part radiance times the node's solid
/// angle weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightNode {
    /// World direction (unit).
    pub direction: DVec3,
    /// `S(direction) · w_solid_angle` (linear RGB).
    pub weight: DVec3,
}

/// One compact light: a connected group of texels above the clamp level.
#[derive(Clone, Debug, PartialEq)]
pub struct Light {
    texels: Range<usize>,
    nodes: Range<usize>,
    cells: Range<usize>,
    texel_cdf: PiecewiseConstant1D,
    /// Its power `Σ_k P_k` (luminance integral `∫ Y(S) dω` over the light).
    pub power: f64,
    /// `∫ S dω` over the light (linear RGB, exact).
    pub radiance_integral: DVec3,
    /// The solid angle of its texels' footprints.
    pub solid_angle: f64,
    /// Its power-weighted mean direction (unit; for a light spread around the sphere it may
    /// point away from every texel).
    pub direction: DVec3,
    /// The largest luminance of its texels (before the clamp).
    pub peak_luminance: f64,
}

/// A direction drawn from the light part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightSample {
    /// World direction (unit).
    pub direction: DVec3,
    /// The density of the draw per solid angle at `direction` (the light part's, or for
    /// [`LightSplit::sample_light`] the light's).
    pub pdf: f64,
    /// The light-part radiance `S(direction)` (for `sample_light`: that light's share of it).
    pub radiance: DVec3,
    /// The light the texel was drawn from.
    pub light: usize,
}

/// An environment map split into a bounded remainder and compact lights (module docs).
#[derive(Clone, Debug)]
pub struct LightSplit {
    reconstruction: Reconstruction,
    clamp: f64,
    remainder: LatLongMap,
    texels: Vec<LightTexel>,
    /// W·H entries: index into `texels`, or `NO_SLOT`.
    slot: Vec<u32>,
    /// Disjoint intervals `[lo, hi]` of `cos θ` (sorted) outside of which no lookup touches a
    /// light texel ([`light_bands`]).
    bands: Vec<(f64, f64)>,
    lights: Vec<Light>,
    light_cdf: Option<PiecewiseConstant1D>,
    nodes: Vec<LightNode>,
    cells: Vec<Cell>,
    rule: Vec<(f64, f64)>,
    power: f64,
    map_energy: f64,
    sphere_share: f64,
}

impl LightSplit {
    /// Splits `map` as `options` say.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a rule field out of range, a negative or NaN
    /// [`Clamp::Level`], or `quadrature_order` outside `1..=16`.
    pub fn new(map: &LatLongMap, options: &SplitOptions) -> Result<Self> {
        let order = options.quadrature_order;
        if !(1..=MAX_QUADRATURE_ORDER).contains(&order) {
            return Err(Error::InvalidParameter {
                name: "quadrature_order",
                value: order as f64,
                reason: "must be in 1..=16",
            });
        }
        let recon = options.reconstruction;
        let t = match &options.clamp {
            Clamp::Rule(rule) => rule.clamp_level(map, recon)?,
            Clamp::Level(t) => {
                if !(*t >= 0.0) {
                    return Err(Error::InvalidParameter {
                        name: "clamp level",
                        value: *t,
                        reason: "must be >= 0 (infinity gives an empty split)",
                    });
                }
                *t
            }
        };
        Ok(Self::at_level(map, t, recon, order))
    }

    fn at_level(map: &LatLongMap, t: f64, recon: Reconstruction, order: usize) -> Self {
        let (w, h) = (map.width, map.height);
        let mut remainder = map.clone();
        let mut slot = vec![NO_SLOT; w * h];
        let mut raw: Vec<(usize, DVec3)> = Vec::new(); // (texel index, S)
        let mut map_energy = 0.0;
        let row_basis: Vec<f64> = (0..h).map(|i| map.basis_solid_angle(i, recon)).collect();
        for (i, &basis) in row_basis.iter().enumerate() {
            for j in 0..w {
                let k = i * w + j;
                let l = map.texel(i, j);
                let yl = lum(l);
                map_energy += yl * basis;
                if yl > t {
                    let scale = t / yl;
                    let r = (l * scale).as_vec3().to_array();
                    remainder.texels[k] = r;
                    let s = l - DVec3::new(f64::from(r[0]), f64::from(r[1]), f64::from(r[2]));
                    slot[k] = raw.len() as u32;
                    raw.push((k, s));
                }
            }
        }
        // Connected components (8-neighbourhood, wrap in φ, pole rows joined).
        let mut parent: Vec<usize> = (0..raw.len()).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        let union = |p: &mut Vec<usize>, a: usize, b: usize| {
            let (ra, rb) = (find(p, a), find(p, b));
            if ra != rb {
                p[ra.max(rb)] = ra.min(rb);
            }
        };
        let mut first_in_row = [None::<usize>; 2];
        for (n, &(k, _)) in raw.iter().enumerate() {
            let (i, j) = (k / w, k % w);
            for di in -1i64..=1 {
                let ii = i as i64 + di;
                if ii < 0 || ii >= h as i64 {
                    continue;
                }
                for dj in -1i64..=1 {
                    let jj = (j as i64 + dj).rem_euclid(w as i64) as usize;
                    let m = slot[ii as usize * w + jj];
                    if m != NO_SLOT {
                        union(&mut parent, n, m as usize);
                    }
                }
            }
            for (pole, row) in [(0, 0), (1, h - 1)] {
                if i == row {
                    match first_in_row[pole] {
                        Some(f) => union(&mut parent, n, f),
                        None => first_in_row[pole] = Some(n),
                    }
                }
            }
        }
        // Group texels by component.
        let mut comp_of: Vec<usize> = (0..raw.len()).map(|n| find(&mut parent, n)).collect();
        let mut roots: Vec<usize> = comp_of.clone();
        roots.sort_unstable();
        roots.dedup();
        for c in &mut comp_of {
            *c = roots.binary_search(c).expect("root is listed");
        }
        let ncomp = roots.len();
        let mut groups: Vec<Vec<usize>> = vec![Vec::new(); ncomp];
        for (n, &c) in comp_of.iter().enumerate() {
            groups[c].push(n);
        }
        let texel_power = |n: usize| -> f64 { lum(raw[n].1).max(0.0) * row_basis[raw[n].0 / w] };
        let mut group_power: Vec<(f64, usize)> = groups
            .iter()
            .enumerate()
            .map(|(c, g)| (g.iter().map(|&n| texel_power(n)).sum(), c))
            .collect();
        // Brightest light first; ties by position for determinism.
        group_power.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut texels = Vec::with_capacity(raw.len());
        let mut lights = Vec::with_capacity(ncomp);
        let mut sphere = 0.0;
        for (li, &(_, c)) in group_power.iter().enumerate() {
            let start = texels.len();
            let mut texel_weights = Vec::with_capacity(groups[c].len());
            let mut power = 0.0;
            let mut integral = DVec3::ZERO;
            let mut solid = 0.0;
            let mut centroid = DVec3::ZERO;
            let mut peak = 0.0f64;
            for &n in &groups[c] {
                let (k, s) = raw[n];
                let (i, j) = (k / w, k % w);
                let p = texel_power(n);
                power += p;
                texel_weights.push(p);
                integral += s * row_basis[i];
                solid += map.texel_solid_angle(i);
                centroid += map.texel_center(i, j) * p;
                peak = peak.max(lum(map.texel(i, j)));
                slot[k] = texels.len() as u32;
                texels.push(LightTexel {
                    row: i,
                    col: j,
                    radiance: s,
                    power: p,
                    light: li,
                });
            }
            // Texel powers are ≥ 0 (`max(0.0)` of a non-negative basis mass) and a light has
            // at least one texel.
            let texel_cdf = PiecewiseConstant1D::from_weights(texel_weights)
                .expect("a light has texels of power >= 0");
            sphere += solid;
            let direction = centroid.try_normalize().unwrap_or_else(|| {
                let t = &texels[start];
                map.texel_center(t.row, t.col)
            });
            lights.push(Light {
                texels: start..texels.len(),
                nodes: 0..0,
                cells: 0..0,
                texel_cdf,
                power,
                radiance_integral: integral,
                solid_angle: solid,
                direction,
                peak_luminance: peak,
            });
        }
        let power = lights.iter().fold(0.0, |acc, l| acc + l.power);
        // Light powers are sums of texel powers (≥ 0).
        let light_cdf = (!lights.is_empty()).then(|| {
            PiecewiseConstant1D::from_weights(lights.iter().map(|l| l.power))
                .expect("light powers are >= 0")
        });
        let bands = light_bands(h, texels.iter().map(|t| t.row));
        let mut split = Self {
            reconstruction: recon,
            clamp: t,
            remainder,
            texels,
            slot,
            bands,
            lights,
            light_cdf,
            nodes: Vec::new(),
            cells: Vec::new(),
            rule: Vec::new(),
            power,
            map_energy,
            sphere_share: sphere / (4.0 * PI),
        };
        split.build_nodes(w, h, order);
        split
    }

    fn build_nodes(&mut self, w: usize, h: usize, order: usize) {
        let rule = unit_rule(order);
        let mut per_light: Vec<Vec<Cell>> = vec![Vec::new(); self.lights.len()];
        match self.reconstruction {
            Reconstruction::Nearest => {
                for t in &self.texels {
                    per_light[t.light].push(Cell {
                        a: t.row as i64,
                        b: t.col,
                        rect: [0.0, 1.0, 0.0, 1.0],
                        nodes: 0..0,
                        corners: [DVec3::ZERO; 4],
                    });
                }
            }
            Reconstruction::Bilinear => {
                // Dual cells (a, b): y ∈ [a, a+1] ∩ [−½, H−½], x ∈ [b, b+1] in texel-centre
                // coordinates; S is one bilinear patch of its four corner texels there.
                let mut cells: Vec<(i64, usize)> = Vec::new();
                for t in &self.texels {
                    for a in [t.row as i64 - 1, t.row as i64] {
                        cells.push((a, t.col));
                        if w > 1 {
                            cells.push((a, (t.col + w - 1) % w));
                        }
                    }
                }
                cells.sort_unstable();
                cells.dedup();
                for (a, b) in cells {
                    let corners = self.cell_corners(a, b);
                    let light = corners
                        .iter()
                        .map(|&(ii, jj)| self.slot[ii * w + jj])
                        .find(|&m| m != NO_SLOT)
                        .map(|m| self.texels[m as usize].light)
                        .expect("a dual cell next to a light texel has a light corner");
                    let ylo = (a as f64).max(-0.5) - a as f64;
                    let yhi = ((a + 1) as f64).min(h as f64 - 0.5) - a as f64;
                    per_light[light].push(Cell {
                        a,
                        b,
                        rect: [ylo, yhi, 0.0, 1.0],
                        nodes: 0..0,
                        corners: [DVec3::ZERO; 4],
                    });
                }
            }
        }
        let mut nodes = Vec::new();
        let mut all_cells = Vec::new();
        let mut ranges = Vec::with_capacity(per_light.len());
        let g = self.geometry();
        for cells in per_light {
            let (n_start, c_start) = (nodes.len(), all_cells.len());
            for mut cell in cells {
                let n0 = nodes.len();
                cell_nodes(&g, &cell, cell.rect, &rule, &mut |direction, weight| {
                    nodes.push(LightNode { direction, weight });
                });
                cell.nodes = n0..nodes.len();
                cell.corners = corner_dirs(&g, &cell, cell.rect);
                all_cells.push(cell);
            }
            ranges.push((n_start..nodes.len(), c_start..all_cells.len()));
        }
        self.nodes = nodes;
        self.cells = all_cells;
        for (l, (n, c)) in self.lights.iter_mut().zip(ranges) {
            l.nodes = n;
            l.cells = c;
        }
        self.rule = rule;
    }

    /// The texels at the four corners of dual cell `(a, b)` (bilinear), clamped at the poles.
    fn cell_corners(&self, a: i64, b: usize) -> [(usize, usize); 4] {
        let (w, h) = (self.width(), self.height());
        let hi = h as i64 - 1;
        let i = [a.clamp(0, hi) as usize, (a + 1).clamp(0, hi) as usize];
        let j = [b, (b + 1) % w];
        [(i[0], j[0]), (i[0], j[1]), (i[1], j[0]), (i[1], j[1])]
    }

    fn geometry(&self) -> Geometry<'_> {
        Geometry { split: self }
    }

    /// `∫ S p` over a list of cells, refining (up to [`MAX_REFINEMENT_DEPTH`] times, 2 × 2 per
    /// level) every cell on which `p` vanishes at some nodes but not at others — a support
    /// boundary such as a horizon crosses it, where the plain rule is only first order.
    fn integrate_cells(&self, cells: &[Cell], p: &dyn Fn(DVec3) -> f64) -> DVec3 {
        let mut acc = DVec3::ZERO;
        let g = self.geometry();
        for cell in cells {
            let nodes = &self.nodes[cell.nodes.clone()];
            let mut sum = DVec3::ZERO;
            let (mut zero, mut nonzero) = (false, false);
            for n in nodes {
                let v = p(n.direction);
                if v == 0.0 {
                    zero = true;
                } else {
                    nonzero = true;
                    sum += n.weight * v;
                }
            }
            acc += if straddles(p, &cell.corners, zero, nonzero) {
                refine_cell(&g, cell, cell.rect, &self.rule, p, MAX_REFINEMENT_DEPTH)
            } else {
                sum
            };
        }
        acc
    }

    /// The reconstruction the split is exact for.
    #[must_use]
    pub fn reconstruction(&self) -> Reconstruction {
        self.reconstruction
    }

    /// The clamp level `t` (for an empty split by the rule: the map's largest luminance).
    #[must_use]
    pub fn clamp_level(&self) -> f64 {
        self.clamp
    }

    /// Whether the split has no light (then the remainder is the map).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }

    /// The remainder `R = L · min(1, t/Y)` as a map (same size and layout as the input; texels
    /// stored in `f32` like the input, `S` holds the exact difference in `f64`).
    #[must_use]
    pub fn remainder(&self) -> &LatLongMap {
        &self.remainder
    }

    /// The lights, brightest (by power) first.
    #[must_use]
    pub fn lights(&self) -> &[Light] {
        &self.lights
    }

    /// All light texels, grouped by light.
    #[must_use]
    pub fn texels(&self) -> &[LightTexel] {
        &self.texels
    }

    /// The texels of light `k`.
    ///
    /// # Panics
    /// If `k ≥ lights().len()`.
    #[must_use]
    pub fn light_texels(&self, k: usize) -> &[LightTexel] {
        &self.texels[self.lights[k].texels.clone()]
    }

    /// The quadrature nodes of the whole light part ([`LightNode`]).
    #[must_use]
    pub fn nodes(&self) -> &[LightNode] {
        &self.nodes
    }

    /// The quadrature nodes of light `k`.
    ///
    /// # Panics
    /// If `k ≥ lights().len()`.
    #[must_use]
    pub fn light_nodes(&self, k: usize) -> &[LightNode] {
        &self.nodes[self.lights[k].nodes.clone()]
    }

    /// The share of the sphere covered by the light texels' footprints (solid-angle weighted).
    #[must_use]
    pub fn sphere_share(&self) -> f64 {
        self.sphere_share
    }

    /// The share of the map's luminance energy `∫ Y(L) dω` held by the light part (0 for an
    /// all-zero map).
    #[must_use]
    pub fn energy_share(&self) -> f64 {
        if self.map_energy > 0.0 && self.power > 0.0 {
            (self.power / self.map_energy).min(1.0)
        } else {
            0.0
        }
    }

    /// The light part's power `∫ Y(S) dω`, the normaliser of [`pdf`](Self::pdf).
    #[must_use]
    pub fn power(&self) -> f64 {
        self.power
    }

    /// `∫ S dω` of the whole light part (linear RGB, exact).
    #[must_use]
    pub fn radiance_integral(&self) -> DVec3 {
        self.lights
            .iter()
            .fold(DVec3::ZERO, |acc, l| acc + l.radiance_integral)
    }

    fn width(&self) -> usize {
        self.remainder.width
    }

    fn height(&self) -> usize {
        self.remainder.height
    }

    /// Light-part radiance at a texel, restricted to light `only` if given.
    #[inline]
    fn texel_s(&self, i: usize, j: usize, only: Option<usize>) -> &LightTexel {
        static ZERO: LightTexel = LightTexel {
            row: 0,
            col: 0,
            radiance: DVec3::ZERO,
            power: 0.0,
            light: usize::MAX,
        };
        let m = self.slot[i * self.width() + j];
        if m == NO_SLOT {
            return &ZERO;
        }
        let t = &self.texels[m as usize];
        match only {
            Some(k) if t.light != k => &ZERO,
            _ => t,
        }
    }

    fn light_value(&self, w: DVec3, only: Option<usize>) -> DVec3 {
        if self.lights.is_empty() || self.clear_of_lights(w) {
            return DVec3::ZERO;
        }
        self.light_lookup(w, only)
    }

    /// Whether direction `w` (any length) is certainly outside every band of rows a lookup
    /// there could touch a light texel in ([`light_bands`]): then [`light_lookup`]
    /// (Self::light_lookup) combines only zero texels and is exactly zero, so this skips its
    /// `atan2` and texel reads (most directions: the lights cover a few rows of the map).
    #[inline]
    fn clear_of_lights(&self, w: DVec3) -> bool {
        let n = w.length();
        if !(n > 0.0 && n.is_finite()) {
            return false;
        }
        // cos θ = z / n, compared as z against the bands scaled by n. The bands are disjoint
        // and in decreasing order ([`light_bands`]: each band's top is below the previous
        // one's bottom), and rounding `· n` keeps that order, so taken from the lowest up, once
        // `z` is below a band's bottom it is below every band left: the same answer as testing
        // them all (one comparison for a direction below every band, the common case).
        let z = w.z;
        for &(lo, hi) in self.bands.iter().rev() {
            if z < lo * n {
                return true;
            }
            if z <= hi * n {
                return false;
            }
        }
        true
    }

    /// [`light_value`](Self::light_value) by the texel lookup itself.
    fn light_lookup(&self, w: DVec3, only: Option<usize>) -> DVec3 {
        self.light_lookup_uv(direction_to_uv(w), only)
    }

    /// [`light_lookup`](Self::light_lookup) at the texture coordinates of the direction.
    fn light_lookup_uv(&self, (u, v): (f64, f64), only: Option<usize>) -> DVec3 {
        match self.reconstruction {
            Reconstruction::Nearest => {
                let (i, j) = texel_of_uv(self.width(), self.height(), u, v);
                self.texel_s(i, j, only).radiance
            }
            Reconstruction::Bilinear => bilinear_corners(self.width(), self.height(), u, v)
                .combine(|i, j| self.texel_s(i, j, only).radiance),
        }
    }

    /// The light-part radiance `S(ω)` (world direction).
    #[must_use]
    pub fn light_radiance(&self, w: DVec3) -> DVec3 {
        self.light_value(w, None)
    }

    /// [`light_radiance`](Self::light_radiance) for a caller that has the direction's texture
    /// coordinates already (e.g. from a lookup in the remainder at the same direction): `uv`
    /// must be [`direction_to_uv`]`(w)`, and the value is then the same bit for bit, without
    /// computing them again.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::lights::{direction_to_uv, LatLongMap, LightSplit, SplitOptions};
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let sun = DVec3::new(0.3, 0.2, 0.9).normalize();
    /// let map = LatLongMap::from_fn(128, 64, 1, |w| {
    ///     DVec3::splat(if w.dot(sun) > 0.999 { 1e4 } else { 0.5 })
    /// })?;
    /// let split = LightSplit::new(&map, &SplitOptions::default())?;
    /// for w in [sun, DVec3::new(0.3, 0.21, 0.9).normalize(), DVec3::X, -DVec3::Z] {
    ///     let s = split.light_radiance_uv(w, direction_to_uv(w));
    ///     assert_eq!(s, split.light_radiance(w));
    /// }
    /// assert!(split.light_radiance_uv(sun, direction_to_uv(sun)).x > 0.0);
    /// # Ok(())
    /// # }
    /// ```
    #[must_use]
    pub fn light_radiance_uv(&self, w: DVec3, uv: (f64, f64)) -> DVec3 {
        if self.lights.is_empty() || self.clear_of_lights(w) {
            return DVec3::ZERO;
        }
        self.light_lookup_uv(uv, None)
    }

    /// The remainder `R(ω)` (world direction).
    #[must_use]
    pub fn remainder_radiance(&self, w: DVec3) -> DVec3 {
        self.remainder.lookup(w, self.reconstruction)
    }

    /// The map `L(ω) = R(ω) + S(ω)`.
    #[must_use]
    pub fn radiance(&self, w: DVec3) -> DVec3 {
        self.remainder_radiance(w) + self.light_radiance(w)
    }

    /// `∫ S(ω) p(ω) dω` over the light part for a weight `p` of world directions (e.g. a BRDF ×
    /// cosine already carried to world space), by the texel quadrature ([`LightNode`]).
    pub fn integrate(&self, p: impl Fn(DVec3) -> f64) -> DVec3 {
        self.integrate_cells(&self.cells, &p)
    }

    /// `∫ S p` over light `k` only.
    ///
    /// # Panics
    /// If `k ≥ lights().len()`.
    pub fn integrate_light(&self, k: usize, p: impl Fn(DVec3) -> f64) -> DVec3 {
        self.integrate_cells(&self.cells[self.lights[k].cells.clone()], &p)
    }

    /// `∫_H S(ω) p(ω) dω` for a crate measure (e.g. [`SgMeasure`](crate::measure::SgMeasure))
    /// in the local frame of `frame` (0 below its horizon).
    pub fn integrate_measure<M: Measure + ?Sized>(&self, frame: &Frame, measure: &M) -> DVec3 {
        self.integrate(|w| measure.density(frame.to_local(w)))
    }

    /// `∫_H S(ω) f(wo, ω) cos θ dω` for a BRDF at a shading point, with `wo` the view direction in
    /// the local frame of `frame`.
    ///
    /// # Errors
    /// The errors of [`Brdf::validate`]; [`Error::NonFiniteDirection`],
    /// [`Error::NonUnitDirection`] (tolerance 1e-6) or [`Error::BelowHorizon`] for `wo`.
    pub fn integrate_brdf(&self, frame: &Frame, brdf: &Brdf, wo: DVec3) -> Result<DVec3> {
        let wo = validate_brdf_view(brdf, wo)?;
        Ok(self.integrate(|w| brdf.eval_cos(wo, frame.to_local(w))))
    }

    /// A reduced rule for render time ([`LightClusters`]): the quadrature nodes of each light
    /// merged into clusters of chordal radius at most `max_radius` about their luminance-weighted
    /// mean direction, each carried by one node with the summed RGB weight, so that `∫ S p` costs
    /// one evaluation of `p` per cluster. The first-order error term vanishes (for the
    /// luminance); the second is about `r²/4` times `p`'s relative curvature (`≈ κ` for a lobe of
    /// sharpness κ): `max_radius ≈ 0.06/√(κ + 1)` gives ≈ 1e-3 (measured in `tests/lights.rs`,
    /// `clusters_error`; per map in `examples/light_split.rs`). Clusters within their radius of
    /// a shading point's horizon are split into their sub-clusters, down to single nodes. A `max_radius` of 0 keeps
    /// every node; clusters never span two lights.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a negative or NaN `max_radius`.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::frame::Frame;
    /// use adaptive_bmc::lights::{LatLongMap, LightSplit, SplitOptions};
    /// use adaptive_bmc::measure::SgMeasure;
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let sun = DVec3::new(0.3, 0.2, 0.9).normalize();
    /// let map = LatLongMap::from_fn(256, 128, 1, |w| {
    ///     DVec3::splat(if w.dot(sun) > 0.999 { 1e4 } else { 0.5 })
    /// })?;
    /// let split = LightSplit::new(&map, &SplitOptions::default())?;
    /// let clusters = split.clusters(0.04)?; // a diffuse lobe: κ ≈ 1
    /// assert!(clusters.len() < split.nodes().len());
    /// let frame = Frame::from_normal(DVec3::new(0.0, 0.6, 0.8))?;
    /// let p = SgMeasure::diffuse(1.0)?;
    /// let exact = split.integrate_measure(&frame, &p);
    /// let fast = clusters.integrate_measure(&frame, &p);
    /// assert!(((fast - exact) / exact).abs().max_element() < 1e-3);
    /// # Ok(())
    /// # }
    /// ```
    pub fn clusters(&self, max_radius: f64) -> Result<LightClusters> {
        if !(max_radius >= 0.0) {
            return Err(Error::InvalidParameter {
                name: "max_radius",
                value: max_radius,
                reason: "must be >= 0",
            });
        }
        let mut tree = Vec::new();
        let mut roots = Vec::with_capacity(self.lights.len());
        for l in &self.lights {
            let mut nodes = self.nodes[l.nodes.clone()].to_vec();
            if !nodes.is_empty() {
                roots.push(build_tree(&mut nodes, &mut tree));
            }
        }
        for t in &mut tree {
            t.above_cut = t.has_halves() && t.radius > max_radius;
        }
        // The render-time cut: the highest tree nodes whose radius is within `max_radius`, in
        // the tree's order (the lights in order, each tree second half first).
        let mut cut = Vec::new();
        let mut k = 0;
        while k < tree.len() {
            if tree[k].above_cut {
                k += 1;
            } else {
                cut.push(k);
                k = tree[k].skip;
            }
        }
        Ok(LightClusters {
            nodes: cut.iter().map(|&k| tree[k].node()).collect(),
            cut,
            roots,
            max_radius,
            tree,
        })
    }

    /// The first-order "centroid" rule: `Σ_lights p(direction) · ∫ S` over each light. One
    /// evaluation of `p` per light; its error grows with a light's extent against `p`'s scale
    /// (measured in `tests/lights.rs`, `centroid_rule_error`).
    pub fn integrate_centroid(&self, p: impl Fn(DVec3) -> f64) -> DVec3 {
        self.lights
            .iter()
            .map(|l| l.radiance_integral * p(l.direction))
            .sum()
    }

    /// The density per solid angle of [`sample`](Self::sample) at world direction `w`:
    /// `Y(S(w)) / power()` (0 outside the light part and for an empty split).
    #[must_use]
    pub fn pdf(&self, w: DVec3) -> f64 {
        if !(self.power > 0.0) {
            return 0.0;
        }
        (lum(self.light_value(w, None)).max(0.0)) / self.power
    }

    /// The density per solid angle of [`sample_light`](Self::sample_light)`(k, ..)` at `w`.
    ///
    /// # Panics
    /// If `k ≥ lights().len()`.
    #[must_use]
    pub fn light_pdf(&self, k: usize, w: DVec3) -> f64 {
        let p = self.lights[k].power;
        if !(p > 0.0) {
            return 0.0;
        }
        lum(self.light_value(w, Some(k))).max(0.0) / p
    }

    /// Draws a direction from the light part: `u_select` picks a light by power and then one of
    /// its texels by power (reusing the remainder of `u_select`), `u` places the direction inside
    /// the texel's basis function (module docs). A deterministic map of `[0,1)³`, so it takes
    /// low-discrepancy sample streams. `None` for an empty split.
    #[must_use]
    pub fn sample(&self, u_select: f64, u: [f64; 2]) -> Option<LightSample> {
        if self.lights.is_empty() {
            return None;
        }
        let (k, rest) = self.light_cdf.as_ref()?.sample(u_select);
        let direction = self.sample_in_light(k, rest, u);
        Some(LightSample {
            direction,
            pdf: self.pdf(direction),
            radiance: self.light_radiance(direction),
            light: k,
        })
    }

    /// Draws a direction from light `k` alone (`u_select` picks its texel by power).
    ///
    /// # Panics
    /// If `k ≥ lights().len()`.
    #[must_use]
    pub fn sample_light(&self, k: usize, u_select: f64, u: [f64; 2]) -> LightSample {
        let direction = self.sample_in_light(k, u_select, u);
        LightSample {
            direction,
            pdf: self.light_pdf(k, direction),
            radiance: self.light_value(direction, Some(k)),
            light: k,
        }
    }

    fn sample_in_light(&self, k: usize, u_select: f64, u: [f64; 2]) -> DVec3 {
        let l = &self.lights[k];
        let (n, _) = l.texel_cdf.sample(u_select);
        let t = &self.texels[l.texels.start + n];
        let (w, h) = (self.width(), self.height());
        let u0 = u[0].clamp(1e-12, 1.0 - 1e-12);
        let u1 = u[1].clamp(1e-12, 1.0 - 1e-12);
        match self.reconstruction {
            Reconstruction::Nearest => {
                let z0 = (t.row as f64 * PI / h as f64).cos();
                let z1 = ((t.row + 1) as f64 * PI / h as f64).cos();
                let z = z0 + (z1 - z0) * u1;
                let r = (1.0 - z * z).max(0.0).sqrt();
                let phi = TAU * (t.col as f64 + u0) / w as f64;
                DVec3::new(r * phi.cos(), r * phi.sin(), z)
            }
            Reconstruction::Bilinear => {
                // φ: a tent of half-width one texel around the centre (wrapping).
                let dx = if u0 < 0.5 {
                    -1.0 + (2.0 * u0).sqrt()
                } else {
                    1.0 - (2.0 * (1.0 - u0)).sqrt()
                };
                let uu = ((t.col as f64 + dx + 0.5) / w as f64).rem_euclid(1.0);
                // θ: the tent × sin θ, by inverting its closed-form CDF.
                let pieces = row_pieces(h, t.row);
                let (m0, m1) = (pieces[0].mass(), pieces[1].mass());
                let target = u1 * (m0 + m1);
                let y = if target <= m0 {
                    pieces[0].lo + pieces[0].invert(target)
                } else {
                    pieces[1].lo + pieces[1].invert(target - m0)
                };
                uv_to_direction(uu, ((y + 0.5) / h as f64).clamp(0.0, 1.0))
            }
        }
    }
}

/// A node of the cluster tree, flat as the walks read it: the merged node of its members
/// (direction, weight), their chordal radius about it, and its two halves. The tree is stored in
/// the order the walks visit it (depth first, the second half first): a node's second half is
/// the next node, its first half at `first` (0 for a single member, which has none; no half is
/// at 0), and `skip` is the index after its subtree. `above_cut`: it has halves and its radius
/// is above the cut's (set by [`LightSplit::clusters`]).
#[derive(Clone, Debug, PartialEq)]
struct TreeNode {
    direction: DVec3,
    radius: f64,
    weight: DVec3,
    first: usize,
    skip: usize,
    above_cut: bool,
}

impl TreeNode {
    fn node(&self) -> LightNode {
        LightNode {
            direction: self.direction,
            weight: self.weight,
        }
    }

    /// Whether the walks may split it (it has halves).
    fn has_halves(&self) -> bool {
        self.first != 0
    }
}

/// Builds the cluster tree of `nodes` by recursive median splits along the coordinate of largest
/// extent; returns the root's index in `tree`. The second half is built right after the node,
/// then the first (the walks' order, [`TreeNode`]).
fn build_tree(nodes: &mut [LightNode], tree: &mut Vec<TreeNode>) -> usize {
    let weight: DVec3 = nodes.iter().fold(DVec3::ZERO, |a, n| a + n.weight);
    let mean: DVec3 = nodes
        .iter()
        .fold(DVec3::ZERO, |a, n| a + n.direction * lum(n.weight).max(0.0));
    let direction = mean.try_normalize().unwrap_or(nodes[0].direction);
    let radius = nodes
        .iter()
        .map(|n| (n.direction - direction).length_squared())
        .fold(0.0, f64::max)
        .sqrt();
    let me = tree.len();
    tree.push(TreeNode {
        direction,
        radius,
        weight,
        first: 0,
        skip: me + 1,
        above_cut: false,
    });
    if nodes.len() > 1 {
        let (lo, hi) = nodes.iter().fold(
            (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(lo, hi), n| (lo.min(n.direction), hi.max(n.direction)),
        );
        let extent = hi - lo;
        let axis = if extent.x >= extent.y && extent.x >= extent.z {
            0
        } else if extent.y >= extent.z {
            1
        } else {
            2
        };
        let mid = nodes.len() / 2;
        nodes.select_nth_unstable_by(mid, |a, b| a.direction[axis].total_cmp(&b.direction[axis]));
        let (left, right) = nodes.split_at_mut(mid);
        let b = build_tree(right, tree);
        debug_assert_eq!(b, me + 1);
        let a = build_tree(left, tree);
        tree[me].first = a;
        tree[me].skip = tree.len();
    }
    me
}

/// The light part's quadrature nodes merged into clusters ([`LightSplit::clusters`]): one node
/// per cluster for render-time integrals, kept in a binary cluster tree so that a cluster a
/// shading point's horizon crosses is integrated by its sub-clusters, recursively, down to the
/// single nodes next to the horizon.
#[derive(Clone, Debug, PartialEq)]
pub struct LightClusters {
    nodes: Vec<LightNode>,
    cut: Vec<usize>,
    /// The tree's roots (one per light) and the radius that defines the cut.
    roots: Vec<usize>,
    max_radius: f64,
    tree: Vec<TreeNode>,
}

impl LightClusters {
    /// One node per cluster (direction = luminance-weighted mean, weight = summed RGB weight).
    #[must_use]
    pub fn nodes(&self) -> &[LightNode] {
        &self.nodes
    }

    /// The number of clusters.
    #[must_use]
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// Whether there are no clusters (an empty split).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// `∫ S p` for a weight `p` of world directions that vanishes below the horizon of the world
    /// normal `normal` (and is smooth above it): one evaluation per cluster, member nodes for the
    /// clusters within their radius of that horizon.
    pub fn integrate(&self, normal: DVec3, p: impl Fn(DVec3) -> f64) -> DVec3 {
        self.walk(&self.cut, normal, None, p)
    }

    /// [`integrate`](Self::integrate) for a weight `p` that is also negligible outside the cone
    /// `{ω : axis·ω ≥ cos_cone}` (a glossy lobe about `axis`): the cluster tree is walked from
    /// its roots and every subtree whose bounding ball misses the cone is skipped, so the cost
    /// follows the clusters under the lobe instead of all clusters. Inside the cone the result
    /// is the same cluster rule as [`integrate`](Self::integrate) (same nodes, same horizon
    /// splits); the only added error is the part of `∫ S p` outside the cone. For a vMF lobe of
    /// concentration κ, `cos_cone = 1 + ln(δ)/κ` drops only directions where the lobe is below
    /// `δ` times its peak (see [`vmf_cone`]). A `cos_cone ≤ −1` keeps everything.
    pub fn integrate_in_cone(
        &self,
        normal: DVec3,
        axis: DVec3,
        cos_cone: f64,
        p: impl Fn(DVec3) -> f64,
    ) -> DVec3 {
        self.walk(&self.roots, normal, Some((axis, cos_cone)), p)
    }

    /// [`integrate`](Self::integrate) (or, with a `cone` `(axis, cos_cone)`,
    /// [`integrate_in_cone`](Self::integrate_in_cone)) with a horizon rule that stops splitting
    /// the clusters the horizon of `normal` crosses once the error they may add fits a budget:
    /// the added error (luminance) is at most `horizon_tolerance` times the luminance of the
    /// clusters clear of the horizon, i.e. about `horizon_tolerance` relative to the result.
    ///
    /// `sup(c, r)` must bound `p` from above on the ball `{ω : |ω − c| ≤ r}` of unit directions
    /// (every member node of a cluster with direction `c` and radius `r` lies in it). For
    /// `p(ω) = g(ω) max(0, n·ω)` with a vMF lobe `g(ω) = s e^{κ(ω·a − 1)}`, for example,
    /// `sup(c, r) = s e^{κ(min(1, a·c + r) − 1)} max(0, n·c + r)`, since `|u·ω − u·c| ≤ r` for
    /// every unit `u`.
    ///
    /// **Rule.** The cut's clusters clear of the horizon (`|n·c| > r`) and its single nodes are
    /// summed first (`A`, the same terms as [`integrate`](Self::integrate)). A cut cluster the
    /// horizon crosses is not split while the sum of the bounds `Y(W) · sup(c, r)` of the ones
    /// kept so far stays within `horizon_tolerance · |Y(A)|`; a kept cluster adds `W · p(c)`,
    /// whose error against its members' sum is at most `Y(W) · sup(c, r)` for non-negative
    /// weights (the light part is non-negative; the crate's cell rules have positive weights).
    /// Every other one is split as [`integrate`](Self::integrate) does, its halves taking the same
    /// test. A `horizon_tolerance` of 0 gives [`integrate`](Self::integrate)'s (or
    /// [`integrate_in_cone`](Self::integrate_in_cone)'s) result up to the order of the sum.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a negative or non-finite `horizon_tolerance`.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::lights::{LatLongMap, LightSplit, SplitOptions};
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let lamp = DVec3::new(0.9, 0.0, 0.1).normalize(); // near the horizon of +z
    /// let map = LatLongMap::from_fn(256, 128, 1, |w| {
    ///     DVec3::splat(if w.dot(lamp) > 0.995 { 1e4 } else { 0.5 })
    /// })?;
    /// let split = LightSplit::new(&map, &SplitOptions::default())?;
    /// let clusters = split.clusters(0.2)?;
    /// let n = DVec3::Z;
    /// let p = |w: DVec3| w.dot(n).max(0.0) / std::f64::consts::PI;
    /// let sup = |c: DVec3, r: f64| (c.dot(n) + r).max(0.0) / std::f64::consts::PI;
    /// let full = clusters.integrate(n, p).x;
    /// let budgeted = clusters.integrate_budgeted(n, None, 1e-3, p, sup)?.x;
    /// assert!((budgeted - full).abs() <= 1e-3 * full);
    /// # Ok(())
    /// # }
    /// ```
    pub fn integrate_budgeted(
        &self,
        normal: DVec3,
        cone: Option<(DVec3, f64)>,
        horizon_tolerance: f64,
        p: impl Fn(DVec3) -> f64,
        sup: impl Fn(DVec3, f64) -> f64,
    ) -> Result<DVec3> {
        if !(horizon_tolerance >= 0.0 && horizon_tolerance.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "horizon_tolerance",
                value: horizon_tolerance,
                reason: "must be finite and >= 0",
            });
        }
        // The horizon list, reused between calls on this thread (taken, so a nested call from
        // `p` or `sup` would get a fresh one).
        thread_local! {
            static HORIZON: std::cell::Cell<Vec<usize>> = const { std::cell::Cell::new(Vec::new()) };
        }
        let mut horizon = HORIZON.with(std::cell::Cell::take);
        horizon.clear();
        let acc = match cone {
            Some((axis, cos_cone)) => self.budgeted::<true>(
                &self.roots,
                normal,
                (axis, cos_cone),
                horizon_tolerance,
                (&p, &sup),
                &mut horizon,
            ),
            None => self.budgeted::<false>(
                &self.cut,
                normal,
                (DVec3::ZERO, 0.0),
                horizon_tolerance,
                (&p, &sup),
                &mut horizon,
            ),
        };
        HORIZON.with(|l| l.set(horizon));
        Ok(acc)
    }

    /// The walk of [`integrate_budgeted`](Self::integrate_budgeted) below the nodes `start`,
    /// with the cone test (`CONE`) or without: the nodes in the order a work list would take
    /// them (depth first, second halves first) and the same sums, without the list above the
    /// horizon (the tree is stored in that order: a node's subtree is `k..skip`, its second
    /// half `k + 1`).
    #[inline(always)]
    fn budgeted<const CONE: bool>(
        &self,
        start: &[usize],
        normal: DVec3,
        (axis, cos_cone): (DVec3, f64),
        horizon_tolerance: f64,
        (p, sup): (&impl Fn(DVec3) -> f64, &impl Fn(DVec3, f64) -> f64),
        horizon: &mut Vec<usize>,
    ) -> DVec3 {
        let tree = &self.tree[..];
        // Every member m has |a·m − a·c| ≤ |m − c| ≤ radius for a unit a.
        let outside = |t: &TreeNode| CONE && t.direction.dot(axis) + t.radius < cos_cone;
        let mut acc = DVec3::ZERO;
        // The cut above the horizon, as `walk`; the cut clusters the horizon crosses wait.
        for &root in start {
            // `skip ≤ tree.len()` by construction; the `min` lets the index below go unchecked.
            let (mut k, end) = (root, tree[root].skip.min(tree.len()));
            while k < end {
                let t = &tree[k];
                if outside(t) {
                    k = t.skip;
                } else if t.above_cut {
                    k += 1;
                } else {
                    if t.has_halves() && t.direction.dot(normal).abs() <= t.radius {
                        horizon.push(k);
                    } else {
                        let v = p(t.direction);
                        if v != 0.0 {
                            acc += t.weight * v;
                        }
                    }
                    k = t.skip;
                }
            }
        }
        let mut budget = horizon_tolerance * lum(acc).abs();
        while let Some(k) = horizon.pop() {
            let t = &tree[k];
            if outside(t) {
                continue;
            }
            let keep = if t.above_cut {
                false
            } else if t.has_halves() && t.direction.dot(normal).abs() <= t.radius {
                let bound = lum(t.weight).abs() * sup(t.direction, t.radius);
                bound <= budget && {
                    budget -= bound;
                    true
                }
            } else {
                true
            };
            if keep {
                let v = p(t.direction);
                if v != 0.0 {
                    acc += t.weight * v;
                }
            } else if t.has_halves() {
                horizon.push(t.first);
                horizon.push(k + 1);
            }
        }
        acc
    }

    /// Sums `weight · p(direction)` over the cut below each start node: a node is split while it
    /// is above the cut (radius > `max_radius`) or within its radius of the horizon of
    /// `normal`; with a `cone`, subtrees whose bounding ball misses it are skipped.
    fn walk(
        &self,
        start: &[usize],
        normal: DVec3,
        cone: Option<(DVec3, f64)>,
        p: impl Fn(DVec3) -> f64,
    ) -> DVec3 {
        let mut acc = DVec3::ZERO;
        let mut stack = Vec::new();
        for &root in start {
            stack.push(root);
            while let Some(k) = stack.pop() {
                let t = &self.tree[k];
                // Every member m has |a·m − a·c| ≤ |m − c| ≤ radius for a unit a.
                if let Some((axis, cos_cone)) = cone {
                    if t.direction.dot(axis) + t.radius < cos_cone {
                        continue;
                    }
                }
                if t.above_cut || (t.has_halves() && t.direction.dot(normal).abs() <= t.radius) {
                    stack.push(t.first);
                    stack.push(k + 1);
                } else {
                    let v = p(t.direction);
                    if v != 0.0 {
                        acc += t.weight * v;
                    }
                }
            }
        }
        acc
    }

    /// [`integrate`](Self::integrate) for a crate measure in the local frame of `frame`.
    pub fn integrate_measure<M: Measure + ?Sized>(&self, frame: &Frame, measure: &M) -> DVec3 {
        self.integrate(frame.normal(), |w| measure.density(frame.to_local(w)))
    }

    /// [`integrate`](Self::integrate) for a BRDF with the view `wo` in the local frame of
    /// `frame`.
    ///
    /// # Errors
    /// As [`LightSplit::integrate_brdf`].
    pub fn integrate_brdf(&self, frame: &Frame, brdf: &Brdf, wo: DVec3) -> Result<DVec3> {
        let wo = validate_brdf_view(brdf, wo)?;
        Ok(self.integrate(frame.normal(), |w| brdf.eval_cos(wo, frame.to_local(w))))
    }
}

fn validate_brdf_view(brdf: &Brdf, wo: DVec3) -> Result<DVec3> {
    brdf.validate()?;
    if !wo.is_finite() {
        return Err(Error::NonFiniteDirection {
            index: 0,
            value: wo.to_array(),
        });
    }
    let length = wo.length();
    if !((length - 1.0).abs() <= 1e-6) {
        return Err(Error::NonUnitDirection {
            index: 0,
            length,
            tolerance: 1e-6,
        });
    }
    if !(wo.z > 0.0) {
        return Err(Error::BelowHorizon { index: 0, z: wo.z });
    }
    Ok(wo / length)
}

/// The cluster radius for [`LightSplit::clusters`] at which the clustered integral of a lobe of
/// sharpness `sharpness` (vMF / SG concentration κ; 0 for a Lambertian lobe) is expected to be
/// within a relative error `tolerance` of the exact one: the second-order error of a cluster of
/// chordal radius `r` is about `r²/4` times the lobe's relative curvature `≈ κ + 1`, so
/// `r = √(4 · tolerance / (κ + 1))` (`tolerance = 1e-3` gives the `0.06/√(κ + 1)` of
/// [`LightSplit::clusters`]). Measured against the exact rule in `tests/lights.rs`
/// (`cluster_radius_rule`).
///
/// # Errors
/// [`Error::InvalidParameter`] for a negative or non-finite `sharpness`, or a `tolerance` that is
/// not positive and finite.
///
/// # Example
/// ```
/// let r = adaptive_bmc::lights::cluster_radius(0.0, 1e-3)?;
/// assert!((r - 0.0632).abs() < 1e-4);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
pub fn cluster_radius(sharpness: f64, tolerance: f64) -> Result<f64> {
    if !(sharpness >= 0.0 && sharpness.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "sharpness",
            value: sharpness,
            reason: "must be finite and >= 0",
        });
    }
    if !(tolerance > 0.0 && tolerance.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "tolerance",
            value: tolerance,
            reason: "must be finite and > 0",
        });
    }
    Ok((4.0 * tolerance / (sharpness + 1.0)).sqrt())
}

/// The cone outside which a vMF lobe of concentration `sharpness` is below `delta` times its
/// peak: `cos_cone = 1 + ln(δ)/κ` (for [`LightClusters::integrate_in_cone`]; ≤ −1 means the
/// whole sphere).
///
/// # Errors
/// [`Error::InvalidParameter`] for a `sharpness` that is not positive and finite, or a `delta`
/// outside `(0, 1)`.
pub fn vmf_cone(sharpness: f64, delta: f64) -> Result<f64> {
    if !(sharpness > 0.0 && sharpness.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "sharpness",
            value: sharpness,
            reason: "must be finite and > 0",
        });
    }
    if !(delta > 0.0 && delta < 1.0) {
        return Err(Error::InvalidParameter {
            name: "delta",
            value: delta,
            reason: "must be in (0, 1)",
        });
    }
    Ok(1.0 + delta.ln() / sharpness)
}

/// The most times [`LightSplit::integrate`] halves a cell that a support boundary of `p` crosses.
pub const MAX_REFINEMENT_DEPTH: usize = 4;

/// One cell of the light part on which `S` is smooth: a texel (nearest; `a` = row, `b` = column)
/// or a dual cell between texel centres (bilinear; rows `a, a+1`, columns `b, b+1`). `rect` is
/// `[y0, y1, x0, x1]` in the cell's unit coordinates (`y` = the fraction of the row's θ range for nearest, a
/// texel-centre offset for bilinear; `x` = azimuth fraction of the column / dual column).
#[derive(Clone, Debug, PartialEq)]
struct Cell {
    a: i64,
    b: usize,
    rect: [f64; 4],
    nodes: Range<usize>,
    corners: [DVec3; 4],
}

/// Gauss–Legendre nodes on `[0, 1]` with weights summing to 1.
fn unit_rule(order: usize) -> Vec<(f64, f64)> {
    let gl = gauss_legendre(order);
    gl.nodes
        .iter()
        .zip(&gl.weights)
        .map(|(x, wt)| (0.5 * (x + 1.0), 0.5 * wt))
        .collect()
}

/// What a cell rule needs from the split (so the rule can also run on sub-cells at integration
/// time).
struct Geometry<'a> {
    split: &'a LightSplit,
}

impl Geometry<'_> {
    fn s(&self, i: usize, j: usize) -> DVec3 {
        self.split.texel_s(i, j, None).radiance
    }
}

/// Emits the `m × m` nodes of `rule` on the sub-rectangle `rect` of `cell`.
fn cell_nodes(
    g: &Geometry<'_>,
    cell: &Cell,
    rect: [f64; 4],
    rule: &[(f64, f64)],
    emit: &mut dyn FnMut(DVec3, DVec3),
) {
    let split = g.split;
    let (w, h) = (split.width(), split.height());
    let [y0, y1, x0, x1] = rect;
    match split.reconstruction {
        Reconstruction::Nearest => {
            // In (θ, φ) with the Jacobian sin θ: smooth up to the poles (in cos θ, directions
            // carry a √(1 − z²) singularity there).
            let i = cell.a as usize;
            let s = g.s(i, cell.b);
            let dtheta = PI / h as f64;
            let scale = dtheta * (y1 - y0) * TAU / w as f64 * (x1 - x0);
            for &(a, wa) in rule {
                let theta = dtheta * (i as f64 + y0 + (y1 - y0) * a);
                let (st, ct) = theta.sin_cos();
                for &(b, wb) in rule {
                    let phi = TAU * (cell.b as f64 + x0 + (x1 - x0) * b) / w as f64;
                    emit(
                        DVec3::new(st * phi.cos(), st * phi.sin(), ct),
                        s * (wa * wb * scale * st),
                    );
                }
            }
        }
        Reconstruction::Bilinear => {
            let c = split.cell_corners(cell.a, cell.b);
            let corners = [
                g.s(c[0].0, c[0].1),
                g.s(c[1].0, c[1].1),
                g.s(c[2].0, c[2].1),
                g.s(c[3].0, c[3].1),
            ];
            let jac = TAU / w as f64 * (PI / h as f64) * (y1 - y0) * (x1 - x0);
            for &(ya, wy) in rule {
                let fy = y0 + (y1 - y0) * ya;
                let theta = PI * (cell.a as f64 + fy + 0.5) / h as f64;
                let (st, ct) = theta.sin_cos();
                for &(xb, wx) in rule {
                    let fx = x0 + (x1 - x0) * xb;
                    let top = corners[0] * (1.0 - fx) + corners[1] * fx;
                    let bottom = corners[2] * (1.0 - fx) + corners[3] * fx;
                    let value = top * (1.0 - fy) + bottom * fy;
                    let phi = TAU * (cell.b as f64 + fx + 0.5) / w as f64;
                    emit(
                        DVec3::new(st * phi.cos(), st * phi.sin(), ct),
                        value * (wx * wy * jac * st),
                    );
                }
            }
        }
    }
}

/// The directions of the four corners of `rect` of `cell`.
fn corner_dirs(g: &Geometry<'_>, cell: &Cell, rect: [f64; 4]) -> [DVec3; 4] {
    let (w, h) = (g.split.width() as f64, g.split.height() as f64);
    let [y0, y1, x0, x1] = rect;
    let (dy, dx) = match g.split.reconstruction {
        Reconstruction::Nearest => (0.0, 0.0),
        Reconstruction::Bilinear => (0.5, 0.5),
    };
    let d = |y: f64, x: f64| {
        let theta = PI * (cell.a as f64 + y + dy) / h;
        let phi = TAU * (cell.b as f64 + x + dx) / w;
        let (st, ct) = theta.sin_cos();
        DVec3::new(st * phi.cos(), st * phi.sin(), ct)
    };
    [d(y0, x0), d(y0, x1), d(y1, x0), d(y1, x1)]
}

/// Whether `p` vanishes at some but not all of the corners (given the nodes' verdict so far).
fn straddles(
    p: &dyn Fn(DVec3) -> f64,
    corners: &[DVec3; 4],
    mut zero: bool,
    mut nonzero: bool,
) -> bool {
    for &c in corners {
        if zero && nonzero {
            break;
        }
        if p(c) == 0.0 {
            zero = true;
        } else {
            nonzero = true;
        }
    }
    zero && nonzero
}

/// `∫ S p` over `rect` of `cell` by 2 × 2 sub-cells, recursing into the sub-cells on which `p`
/// is zero at some nodes and not at others.
fn refine_cell(
    g: &Geometry<'_>,
    cell: &Cell,
    rect: [f64; 4],
    rule: &[(f64, f64)],
    p: &dyn Fn(DVec3) -> f64,
    depth: usize,
) -> DVec3 {
    let [y0, y1, x0, x1] = rect;
    let (ym, xm) = (0.5 * (y0 + y1), 0.5 * (x0 + x1));
    let mut acc = DVec3::ZERO;
    for sub in [
        [y0, ym, x0, xm],
        [y0, ym, xm, x1],
        [ym, y1, x0, xm],
        [ym, y1, xm, x1],
    ] {
        let mut sum = DVec3::ZERO;
        let (mut zero, mut nonzero) = (false, false);
        cell_nodes(g, cell, sub, rule, &mut |d, wt| {
            let v = p(d);
            if v == 0.0 {
                zero = true;
            } else {
                nonzero = true;
                sum += wt * v;
            }
        });
        acc += if depth > 1 && straddles(p, &corner_dirs(g, cell, sub), zero, nonzero) {
            refine_cell(g, cell, sub, rule, p, depth - 1)
        } else {
            sum
        };
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trig_moments_series_matches_closed_form_at_the_switch() {
        for &(a, tau) in &[(0.49, 1.0), (0.51, 1.0), (0.1, 4.9), (0.25, 2.0)] {
            let x: f64 = a * tau;
            let (s, c) = x.sin_cos();
            let closed = [
                s / a,
                (1.0 - c) / a,
                tau * s / a - (1.0 - c) / (a * a),
                (s - x * c) / (a * a),
            ];
            let m = trig_moments(a, tau);
            for q in 0..4 {
                assert!(
                    (m[q] - closed[q]).abs() < 1e-12 * closed[q].abs().max(1e-3),
                    "{q}"
                );
            }
        }
    }

    #[test]
    fn row_basis_sums_to_the_sphere() {
        for h in [1, 2, 3, 7, 64] {
            for r in [Reconstruction::Nearest, Reconstruction::Bilinear] {
                let total: f64 = (0..h).map(|i| basis_solid_angle(1, h, i, r)).sum();
                assert!((total - 4.0 * PI).abs() < 1e-12, "{h} {r:?} {total}");
            }
        }
    }

    #[test]
    fn piece_inversion_round_trips() {
        for p in row_pieces(16, 0).iter().chain(&row_pieces(16, 7)) {
            for q in [0.0, 0.1, 0.5, 0.9, 1.0] {
                let target = q * p.mass();
                let tau = p.invert(target);
                assert!((p.cdf(tau) - target).abs() < 1e-14 * p.mass().max(1e-300));
            }
        }
    }

    /// [`LightSplit::clear_of_lights`] skips only directions where the texel lookup is exactly
    /// zero: on maps with lights at the poles, mid-sphere and near the seam, both
    /// reconstructions, the radiance with the skip equals the lookup's bit for bit at every
    /// direction of a grid 4× finer than the texels (and at non-unit lengths).
    #[test]
    fn light_radiance_skip_equals_the_lookup() {
        let lamps = [
            DVec3::Z,
            -DVec3::Z,
            DVec3::new(0.9, 0.0, 0.1).normalize(),
            DVec3::new(-0.3, 0.5, -0.6).normalize(),
            DVec3::new(0.2, -0.01, 0.7).normalize(),
        ];
        let map = LatLongMap::from_fn(64, 32, 1, |w| {
            DVec3::splat(if lamps.iter().any(|l| w.dot(*l) > 0.995) {
                1e4
            } else {
                0.5
            })
        })
        .expect("map");
        for reconstruction in [Reconstruction::Bilinear, Reconstruction::Nearest] {
            let split = LightSplit::new(
                &map,
                &SplitOptions {
                    reconstruction,
                    clamp: Clamp::Level(10.0),
                    ..SplitOptions::default()
                },
            )
            .expect("split");
            assert!(
                !split.lights.is_empty() && split.bands.len() >= 2,
                "{} lights, bands {:?}",
                split.lights.len(),
                split.bands
            );
            let (mut skipped, mut nonzero) = (0, 0);
            for i in 0..=4 * 32 {
                for j in 0..4 * 64 {
                    let w = uv_to_direction(j as f64 / 256.0, i as f64 / 128.0);
                    for len in [1.0, 0.5, 3.0] {
                        let w = w * len;
                        let (fast, slow) = (split.light_radiance(w), split.light_lookup(w, None));
                        assert_eq!(
                            fast.to_array().map(f64::to_bits),
                            slow.to_array().map(f64::to_bits),
                            "{w}"
                        );
                        let given = split.light_radiance_uv(w, direction_to_uv(w));
                        assert_eq!(
                            given.to_array().map(f64::to_bits),
                            slow.to_array().map(f64::to_bits),
                            "{w}"
                        );
                        // The early exit over the ordered bands is the test of every band.
                        let (n, z) = (w.length(), w.z);
                        let every = !split
                            .bands
                            .iter()
                            .any(|&(lo, hi)| z >= lo * n && z <= hi * n);
                        assert_eq!(split.clear_of_lights(w), every, "{w}");
                        skipped += usize::from(split.clear_of_lights(w));
                        nonzero += usize::from(slow != DVec3::ZERO);
                    }
                }
            }
            assert!(skipped > 0 && nonzero > 0, "{skipped} {nonzero}");
        }
    }

    /// [`LightClusters::integrate_budgeted`]'s walk (the tree in visiting order, no work list
    /// above the horizon) equals, bit for bit, the walk it replaced (a work list per phase, the
    /// cone test after a pop, transcribed below), with and without a cone, at horizon
    /// tolerances 0, 1e-3 and 0.3, for many normals and lobes on a map with lights at the
    /// poles, mid-sphere and near the seam, at several cut radii.
    #[test]
    fn budgeted_walk_equals_the_work_list_walk() {
        fn reference(
            c: &LightClusters,
            normal: DVec3,
            cone: Option<(DVec3, f64)>,
            tol: f64,
            p: impl Fn(DVec3) -> f64,
            sup: impl Fn(DVec3, f64) -> f64,
        ) -> DVec3 {
            let children = |t: &TreeNode, k: usize| t.has_halves().then_some((t.first, k + 1));
            let start = if cone.is_some() { &c.roots } else { &c.cut };
            let (mut stack, mut horizon) = (Vec::new(), Vec::new());
            let mut acc = DVec3::ZERO;
            for &root in start {
                stack.push(root);
                while let Some(k) = stack.pop() {
                    let t = &c.tree[k];
                    if let Some((axis, cos_cone)) = cone {
                        if t.direction.dot(axis) + t.radius < cos_cone {
                            continue;
                        }
                    }
                    match children(t, k) {
                        Some((a, b)) if t.radius > c.max_radius => {
                            stack.push(a);
                            stack.push(b);
                        }
                        Some(_) if t.direction.dot(normal).abs() <= t.radius => horizon.push(k),
                        _ => {
                            let v = p(t.direction);
                            if v != 0.0 {
                                acc += t.weight * v;
                            }
                        }
                    }
                }
            }
            let mut budget = tol * lum(acc).abs();
            while let Some(k) = horizon.pop() {
                let t = &c.tree[k];
                if let Some((axis, cos_cone)) = cone {
                    if t.direction.dot(axis) + t.radius < cos_cone {
                        continue;
                    }
                }
                let keep = match children(t, k) {
                    Some(_) if t.radius > c.max_radius => false,
                    Some(_) if t.direction.dot(normal).abs() <= t.radius => {
                        let bound = lum(t.weight).abs() * sup(t.direction, t.radius);
                        bound <= budget && {
                            budget -= bound;
                            true
                        }
                    }
                    _ => true,
                };
                if keep {
                    let v = p(t.direction);
                    if v != 0.0 {
                        acc += t.weight * v;
                    }
                } else if let Some((a, b)) = children(t, k) {
                    horizon.push(a);
                    horizon.push(b);
                }
            }
            acc
        }
        let lamps = [
            (DVec3::Z, 0.99),
            (-DVec3::Z, 0.995),
            (DVec3::new(0.9, 0.0, 0.1).normalize(), 0.97),
            (DVec3::new(-0.3, 0.5, -0.6).normalize(), 0.995),
            (DVec3::new(0.2, -0.01, 0.7).normalize(), 0.98),
        ];
        let map = LatLongMap::from_fn(128, 64, 1, |w| {
            let mut c = DVec3::new(0.4, 0.5, 0.6);
            for (k, &(l, cos)) in lamps.iter().enumerate() {
                if w.dot(l) > cos {
                    c += DVec3::new(1e3, 2e3 * (k as f64 + 1.0), 5e2) * (1.0 + w.x * w.x);
                }
            }
            c
        })
        .expect("map");
        let split = LightSplit::new(
            &map,
            &SplitOptions {
                clamp: Clamp::Level(10.0),
                ..SplitOptions::default()
            },
        )
        .expect("split");
        assert!(split.lights.len() >= 4, "{} lights", split.lights.len());
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut dir = move || {
            let z = 2.0 * uniform() - 1.0;
            let phi = 2.0 * PI * uniform();
            let r = (1.0 - z * z).max(0.0).sqrt();
            DVec3::new(r * phi.cos(), r * phi.sin(), z)
        };
        let (mut calls, mut nonzero, mut kept_whole) = (0, 0, 0);
        for max_radius in [0.0, 0.02, 0.08, 0.3, 3.0] {
            let c = split.clusters(max_radius).expect("clusters");
            // The cut in the order the work list gave it.
            let mut cut = Vec::new();
            let mut stack = c.roots.clone();
            while let Some(k) = stack.pop() {
                let t = &c.tree[k];
                if t.has_halves() && t.radius > max_radius {
                    stack.push(k + 1);
                    stack.push(t.first);
                } else {
                    cut.push(k);
                }
            }
            cut.reverse();
            assert_eq!(cut, c.cut, "radius {max_radius}");
            for _ in 0..300 {
                let n = dir();
                let r = dir();
                for kappa in [0.0, 20.0, 150.0, 1000.0] {
                    let cone = (kappa > 0.0).then(|| (r, 1.0 + (1e-9f64).ln() / kappa));
                    let p = |w: DVec3| {
                        let cos = n.dot(w);
                        if cos <= 0.0 {
                            0.0
                        } else {
                            (kappa * (w.dot(r) - 1.0)).exp() * cos
                        }
                    };
                    let sup = |w: DVec3, rad: f64| {
                        let cos = n.dot(w) + rad;
                        if cos <= 0.0 {
                            0.0
                        } else {
                            (kappa * ((w.dot(r) + rad).min(1.0) - 1.0)).exp() * cos.min(1.0)
                        }
                    };
                    for tol in [0.0, 1e-3, 0.3] {
                        let fast = c.integrate_budgeted(n, cone, tol, p, sup).expect("walk");
                        let slow = reference(&c, n, cone, tol, p, sup);
                        assert_eq!(
                            fast.to_array().map(f64::to_bits),
                            slow.to_array().map(f64::to_bits),
                            "radius {max_radius} n {n} κ {kappa} tol {tol}"
                        );
                        calls += 1;
                        nonzero += usize::from(fast != DVec3::ZERO);
                        if tol > 0.0 {
                            let full = reference(&c, n, cone, 0.0, p, sup);
                            kept_whole += usize::from(full != slow);
                        }
                    }
                }
            }
        }
        assert!(
            nonzero > calls / 4 && kept_whole > 0,
            "{calls} calls, {nonzero} nonzero, {kept_whole} with a cluster kept whole"
        );
    }
}

//! Bayesian quadrature over the **visibility**, with the known radiance in the measure
//! (THEORY §11.7).
//!
//! When the environment is known and only occlusion is not (direct lighting with occluders), the
//! unknown of `I_c = ∫_H L_c V ρ` is the colourless visibility `V(ω) ∈ {0, 1}`; the known factor
//! is `μ_c = L_c ρ` per channel. With a GP `V ~ GP(1, k)` (prior mean 1 = unoccluded):
//!
//! ```text
//! Î_c = ∫_H μ_c + z_cᵀ Q⁻¹ (V(X) − 1),   z_{c,i} = ∫_H k(x_i, ω) μ_c(ω) dω,   Q = K + σn² I
//! ```
//!
//! One set of visibility samples serves all three channels; only `z_c` differs. The known
//! radiance is a [`KnownRadiance`]: an SG mixture (e.g. [`envprior`](crate::envprior)'s fit of a
//! map) plus point lights (compact sources split off the map, each given by its power `∫ S dω`
//! over a small cell and its centroid). With ρ an [`SgMeasure`], every mixture term of `z` is a
//! closed-form SG integral (`O(n·J)` hemisphere integrals for `J` lobes), and each point light
//! adds `k(x_i, ω_p) Φ_p ρ(ω_p)` (first order in the cell size). For a broad kernel the point
//! lights enter `z` through coarser cells, each a von Mises–Fisher distribution with the cell's
//! share of the per-pixel measure and its mean direction (a closed-form kernel mean, derived in
//! `src/visibility/cells.rs`; grid by [`CELL_WIDTH_PER_LENGTH`]); `∫ μ` stays the exact point
//! sum. Where nothing is occluded (`V(X) = 1`) the estimate is `∫ μ` exactly, whatever the
//! sample positions.
//!
//! The part of the true radiance the mixture misses, and a noisy indirect term, are not the
//! GP's business: a renderer estimates them by Monte Carlo on the same samples (the occlusion
//! example adds the MIS estimate of `∫ (f ρ − μ V)`, which keeps the sum consistent whatever the
//! mixture's quality).
//!
//! The length scale and the noise ratio are fixed or chosen per call by maximum marginal
//! likelihood over a grid (profiling out `σf²`), which costs one Cholesky factorisation per grid
//! value and needs no kernel integral; `z` is computed once, for the chosen values
//! ([`VisibilityQuadrature::recommended`]). Integrals use
//! [`Route::Exact`](crate::hemisphere::Route::Exact) unless the measure says otherwise.
//!
//! # Example
//! ```
//! use adaptive_bmc::prelude::*;
//! use adaptive_bmc::visibility::{KnownRadiance, LengthScale, VisibilityQuadrature};
//! use glam::DVec3;
//! # fn main() -> adaptive_bmc::Result<()> {
//! let sky = adaptive_bmc::envprior::constant_mixture(DVec3::ONE)?; // uniform sky, L = 1
//! let known = KnownRadiance::new(Some(sky), Vec::new())?;
//! let bq = VisibilityQuadrature::new(LengthScale::Fixed(0.4), 1e-6)?;
//! let measure = SgMeasure::diffuse(0.8)?;
//! let dirs = Fibonacci.generate(32)?.directions().to_vec();
//! // Nothing occluded: the estimate is the unoccluded integral ρ·L = 0.8 exactly.
//! let e = bq.integrate(&Frame::default(), &measure, &known, &dirs, &vec![1.0; 32])?;
//! assert!((e.mean - DVec3::splat(0.8)).abs().max_element() < 1e-12);
//! // Everything occluded: close to 0.
//! let e = bq.integrate(&Frame::default(), &measure, &known, &dirs, &vec![0.0; 32])?;
//! assert!(e.mean.max_element() < 0.02);
//! # Ok(())
//! # }
//! ```

use glam::DVec3;

use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::kernel::SeKernel;
use crate::linalg::{cholesky_panels, JitterPolicy, LowerFactor};
use crate::measure::SgMeasure;
use crate::prior::SgMixture;
use crate::sg::SphericalGaussian;

mod cells;

use cells::{cells_correction, Cell, Grid, Points};
pub use cells::{CELL_WIDTH_PER_LENGTH, COARSE_COLUMNS};

/// A compact light in the known radiance: its power `Φ = ∫_cell S dω` (RGB) at a unit centroid
/// direction (world frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointLight {
    /// Unit direction (world frame).
    pub direction: DVec3,
    /// `∫ S dω` over the light's cell, RGB, non-negative.
    pub power: DVec3,
}

/// The radiance a renderer knows: an SG mixture plus point lights (world frame).
#[derive(Clone, Debug)]
pub struct KnownRadiance {
    mixture: Option<SgMixture>,
    points: Vec<PointLight>,
    /// The points in structure-of-arrays form.
    fine: Points,
    /// The cell grids of the kernel means, finest first: every point its own cell, then each
    /// grid of [`COARSE_COLUMNS`] with fewer occupied cells than points (for broad kernels).
    grids: Vec<Grid>,
}

const UNIT_TOLERANCE: f64 = 1e-6;

fn check_direction(index: usize, d: DVec3) -> Result<()> {
    if !d.is_finite() {
        return Err(Error::NonFiniteDirection {
            index,
            value: d.to_array(),
        });
    }
    let l = d.length();
    if (l - 1.0).abs() > UNIT_TOLERANCE {
        return Err(Error::NonUnitDirection {
            index,
            length: l,
            tolerance: UNIT_TOLERANCE,
        });
    }
    Ok(())
}

impl KnownRadiance {
    /// The known radiance `mixture + Σ_p Φ_p δ(ω − ω_p)` (`mixture = None`: points only, e.g.
    /// a whole map as cells of texels).
    ///
    /// # Errors
    /// [`Error::NonFiniteDirection`] / [`Error::NonUnitDirection`] for a light direction;
    /// [`Error::InvalidParameter`] `power` for a negative or non-finite power.
    pub fn new(mixture: Option<SgMixture>, points: Vec<PointLight>) -> Result<Self> {
        for (i, p) in points.iter().enumerate() {
            check_direction(i, p.direction)?;
            if !(p.power.is_finite() && p.power.min_element() >= 0.0) {
                return Err(Error::InvalidParameter {
                    name: "power",
                    value: p.power.min_element(),
                    reason: "point-light power must be finite and >= 0",
                });
            }
        }
        let mut grids: Vec<Grid> = COARSE_COLUMNS
            .iter()
            .map(|&cols| Grid::lat_long(&points, cols))
            .filter(|g| g.occupied() < points.len())
            .collect();
        grids.insert(0, Grid::points(&points));
        Ok(Self {
            mixture,
            fine: Points::new(&points),
            points,
            grids,
        })
    }

    /// The mixture part.
    #[must_use]
    pub fn mixture(&self) -> Option<&SgMixture> {
        self.mixture.as_ref()
    }

    /// The point lights.
    #[must_use]
    pub fn points(&self) -> &[PointLight] {
        &self.points
    }

    /// `∫_H μ_c = ∫_H L_c ρ` in the shading frame `frame` (`ρ = measure`, local frame): the
    /// mixture in closed form plus `Σ_p Φ_p ρ(ω_p)`.
    #[must_use]
    pub fn integral(&self, frame: &Frame, measure: &SgMeasure) -> DVec3 {
        self.mixture_integral(frame, measure) + self.fine.integral(frame, measure)
    }

    fn mixture_integral(&self, frame: &Frame, measure: &SgMeasure) -> DVec3 {
        self.mixture
            .as_ref()
            .map_or(DVec3::ZERO, |m| m.integral_in(frame, measure))
    }

    /// The point lights above the horizon of `frame` with a non-zero density: (local direction,
    /// `Φ_p ρ(ω_p)`).
    fn local_points(&self, frame: &Frame, measure: &SgMeasure) -> Vec<(DVec3, DVec3)> {
        self.fine.local(frame, measure)
    }

    /// `∫ μ` (the exact point sum) and the cells of the per-pixel measure for the kernel means
    /// of length scale `l`: the coarsest grid fine enough for it ([`CELL_WIDTH_PER_LENGTH`]),
    /// else every point its own cell.
    fn integral_and_kernel_cells(
        &self,
        l: f64,
        frame: &Frame,
        measure: &SgMeasure,
    ) -> (DVec3, Vec<Cell>) {
        let fits = |g: &Grid| {
            g.cols == 0 || std::f64::consts::TAU / g.cols as f64 <= CELL_WIDTH_PER_LENGTH * l
        };
        let grid = self
            .grids
            .iter()
            .rev()
            .find(|g| fits(g))
            .expect("the point grid always fits");
        let (points, cells) = grid.local_cells(frame, measure);
        (self.mixture_integral(frame, measure) + points, cells)
    }
}

/// `e^x` for `x ≤ 0` to ~1e-9 relative (Cody–Waite reduction and a degree-8 polynomial; `0` below
/// `−700`). The visibility quadrature evaluates one exponential per (sample, light) pair; libm's
/// `exp` was a third of its time.
#[inline]
#[must_use]
pub fn exp_neg(x: f64) -> f64 {
    if x < -700.0 {
        return 0.0;
    }
    if x >= 0.0 {
        return x.exp();
    }
    let (t, p) = exp_reduce(x);
    let k = t - MAGIC;
    // 2^k for k in [−1010, 0]: split to stay in the normal range.
    let k = k as i64;
    let (k1, k2) = (k / 2, k - k / 2);
    let two = |e: i64| f64::from_bits(((e + 1023) as u64) << 52);
    p * two(k1) * two(k2)
}

/// The 1.5·2^52 rounding constant (`f64::round` is a libm call).
const MAGIC: f64 = 6_755_399_441_055_744.0;

/// `(t, e^r)` with `t = x log2(e) + MAGIC` (its low bits hold `k = round(x log2 e)`) and
/// `r = x − k ln 2` (Cody–Waite), `e^r` by Taylor to degree 8 (`|r| ≤ ln2/2`: remainder < 3e-10
/// relative).
#[inline(always)]
fn exp_reduce(x: f64) -> (f64, f64) {
    const LN2_HI: f64 = 0.693_147_180_369_123_8;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    let t = x * std::f64::consts::LOG2_E + MAGIC;
    let k = t - MAGIC;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0
                            + r * (1.0 / 720.0 + r * (1.0 / 5040.0 + r * (1.0 / 40320.0))))))));
    (t, p)
}

/// How the kernel length scale is set.
#[derive(Clone, Debug, PartialEq)]
pub enum LengthScale {
    /// A fixed `ℓ` (radians of chordal distance).
    Fixed(f64),
    /// Per call, the grid value with the largest profiled marginal likelihood of `V − 1`
    /// (falls back to the first value when every sample is unoccluded, where the estimate does
    /// not depend on `ℓ`).
    MaxLikelihood(Vec<f64>),
}

impl LengthScale {
    /// The default grid: `ℓ ∈ {0.1, 0.15, 0.22, 0.33, 0.5}`.
    #[must_use]
    pub fn default_grid() -> Self {
        LengthScale::MaxLikelihood(vec![0.1, 0.15, 0.22, 0.33, 0.5])
    }
}

/// BQ over the visibility ([module docs](self)).
#[derive(Clone, Debug)]
pub struct VisibilityQuadrature {
    length_scale: LengthScale,
    noise_ratios: Vec<f64>,
    search: Search,
    jitter: JitterPolicy,
}

/// How `(ℓ, η)` are searched when both grids have several values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Search {
    /// Every pair of the two grids (`|ℓ| · |η|` factorisations).
    Joint,
    /// `ℓ` by maximum likelihood at the middle `η` of its grid, then `η` at that `ℓ`
    /// (`|ℓ| + |η| − 1` factorisations).
    Coordinate,
}

/// The result of [`VisibilityQuadrature::integrate`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisibilityEstimate {
    /// `Î_c = ∫ μ_c + z_cᵀ Q⁻¹ (V − 1)`, projected onto `[0, ∫ μ_c]` (where the true value lies,
    /// since `0 ≤ V ≤ 1` and `μ ≥ 0`; the projection never increases the error).
    pub mean: DVec3,
    /// `∫ μ_c` (the unoccluded integral).
    pub unoccluded: DVec3,
    /// The length scale used.
    pub length_scale: f64,
    /// The noise ratio used.
    pub noise_ratio: f64,
    /// The calibrated posterior standard deviation of `mean` per channel
    /// ([`VisibilityQuadrature::integrate_with_std`]; `None` from
    /// [`integrate`](VisibilityQuadrature::integrate)).
    pub std: Option<DVec3>,
}

impl VisibilityQuadrature {
    /// A quadrature with the given length-scale rule and noise ratio `η = σn²/σf²`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `length_scale` for a non-positive or non-finite `ℓ` (or an
    /// empty grid), `noise_ratio` for a negative or non-finite `η`.
    pub fn new(length_scale: LengthScale, noise_ratio: f64) -> Result<Self> {
        Self::with_noise_grid(length_scale, vec![noise_ratio])
    }

    /// The crate's rule for visibility (measured in `docs/occlusion.md`): `ℓ` and `η` by
    /// profiled maximum likelihood over `ℓ ∈ {0.15, 0.22, 0.33, 0.5}` and `η ∈ {0.01, 0.03,
    /// 0.1, 0.3}`, searched by [`Search::Coordinate`] (`ℓ` at `η = 0.1`, then `η`: 7
    /// factorisations per call instead of 16). Visibility is noise-free, but it is a step function that an SE kernel cannot
    /// follow: the nugget absorbs the misfit (with `η = 1e-6` near-duplicate samples across a
    /// shadow edge gave unstable weights and 2–5× larger errors).
    #[must_use]
    pub fn recommended() -> Self {
        Self {
            length_scale: LengthScale::MaxLikelihood(vec![0.15, 0.22, 0.33, 0.5]),
            noise_ratios: vec![0.01, 0.03, 0.1, 0.3],
            search: Search::Coordinate,
            jitter: JitterPolicy::default(),
        }
    }

    /// A quadrature choosing `η` from `noise_ratios` (jointly with `ℓ`, by the profiled marginal
    /// likelihood, when either has more than one value).
    ///
    /// # Errors
    /// As [`new`](Self::new); [`Error::Empty`] for no noise ratio.
    pub fn with_noise_grid(length_scale: LengthScale, noise_ratios: Vec<f64>) -> Result<Self> {
        if noise_ratios.is_empty() {
            return Err(Error::Empty {
                what: "noise ratios",
            });
        }
        let grid: &[f64] = match &length_scale {
            LengthScale::Fixed(l) => std::slice::from_ref(l),
            LengthScale::MaxLikelihood(g) => g,
        };
        if grid.is_empty() {
            return Err(Error::InvalidParameter {
                name: "length_scale",
                value: 0.0,
                reason: "the grid must not be empty",
            });
        }
        for &l in grid {
            SeKernel::new(l, 1.0)?;
        }
        for &noise_ratio in &noise_ratios {
            if !(noise_ratio.is_finite() && noise_ratio >= 0.0) {
                return Err(Error::InvalidParameter {
                    name: "noise_ratio",
                    value: noise_ratio,
                    reason: "must be finite and >= 0",
                });
            }
        }
        Ok(Self {
            length_scale,
            noise_ratios,
            search: Search::Joint,
            jitter: JitterPolicy::default(),
        })
    }

    /// The same rule with another `(ℓ, η)` search.
    #[must_use]
    pub fn with_search(mut self, search: Search) -> Self {
        self.search = search;
        self
    }

    /// The `(ℓ, η)` search.
    #[must_use]
    pub fn search(&self) -> Search {
        self.search
    }

    /// The rule with `(ℓ, η)` fixed, once for many shading points, to the grid pair with the
    /// largest **pooled** profiled log marginal likelihood `Σ_s log p(V_s − 1 | ℓ, η)` over the
    /// `pilots` (each a shading point's local sample directions and visibilities; `σf²` is
    /// profiled per pilot), searched as [`search`](Self::search) says. Pilots whose samples
    /// show no contrast (all unoccluded or all occluded) carry no information about `(ℓ, η)`
    /// and are skipped; with none left, the first grid values are used.
    ///
    /// This is the per-image rule of the occlusion renderer (`docs/occlusion.md`): a pilot
    /// subset of the image's pixels fixes `(ℓ, η)` per material, so each pixel factors one
    /// kernel matrix instead of one per grid candidate.
    ///
    /// # Errors
    /// As [`integrate`](Self::integrate), for any pilot.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use adaptive_bmc::visibility::VisibilityQuadrature;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let dirs = Fibonacci.generate(24)?.directions().to_vec();
    /// // Occluded below 40° elevation at two shading points.
    /// let vis: Vec<f64> = dirs.iter().map(|d| if d.z < 0.64 { 0.0 } else { 1.0 }).collect();
    /// let rule = VisibilityQuadrature::recommended()
    ///     .pooled(&[(&dirs[..], &vis[..]), (&dirs[..], &vis[..])])?;
    /// assert!(rule.fixed_hyperparameters().is_some());
    /// # Ok(())
    /// # }
    /// ```
    pub fn pooled(&self, pilots: &[(&[DVec3], &[f64])]) -> Result<Self> {
        for (d, v) in pilots {
            check_samples(d, v)?;
        }
        let grid: Vec<f64> = match &self.length_scale {
            LengthScale::Fixed(l) => vec![*l],
            LengthScale::MaxLikelihood(g) => g.clone(),
        };
        let informative: Vec<(&[DVec3], Vec<f64>)> = pilots
            .iter()
            .filter(|(_, v)| {
                let occluded: f64 = v.iter().map(|x| 1.0 - x).sum();
                occluded != 0.0 && occluded != v.len() as f64
            })
            .map(|(d, v)| (*d, v.iter().map(|x| x - 1.0).collect()))
            .collect();
        let fixed = |l: f64, eta: f64| Self {
            length_scale: LengthScale::Fixed(l),
            noise_ratios: vec![eta],
            search: self.search,
            jitter: self.jitter,
        };
        if informative.is_empty() {
            return Ok(fixed(grid[0], self.noise_ratios[0]));
        }
        // The grams of every pilot for one ℓ, then the pooled score of each η asked for.
        let pooled = |l: f64, etas: &[f64]| -> Result<Vec<f64>> {
            let kernel = SeKernel::new(l, 1.0)?;
            let mut total = vec![0.0; etas.len()];
            for (d, r) in &informative {
                let gram = unit_gram(&kernel, d);
                for (t, &eta) in total.iter_mut().zip(etas) {
                    let (factor, _) = LowerFactor::factor_with(
                        &gram,
                        d.len(),
                        eta,
                        1.0,
                        &self.jitter,
                        cholesky_panels,
                    )?;
                    *t += profiled_score(&factor, r);
                }
            }
            Ok(total)
        };
        // The first of equal maxima, as the per-call search.
        let argmax = |v: &[f64]| (0..v.len()).fold(0, |b, i| if v[i] > v[b] { i } else { b });
        let (l, eta) = match self.search {
            Search::Joint => {
                let mut best = (f64::NEG_INFINITY, grid[0], self.noise_ratios[0]);
                for &l in &grid {
                    let scores = pooled(l, &self.noise_ratios)?;
                    let i = argmax(&scores);
                    if scores[i] > best.0 {
                        best = (scores[i], l, self.noise_ratios[i]);
                    }
                }
                (best.1, best.2)
            }
            Search::Coordinate => {
                let mid = self.noise_ratios[self.noise_ratios.len() / 2];
                let mut by_l = Vec::with_capacity(grid.len());
                for &l in &grid {
                    by_l.push(pooled(l, &[mid])?[0]);
                }
                let l = grid[argmax(&by_l)];
                let others: Vec<f64> = self
                    .noise_ratios
                    .iter()
                    .copied()
                    .filter(|&e| e != mid)
                    .collect();
                let scores = pooled(l, &others)?;
                let i = argmax(&scores);
                // The mid value keeps ties (it was scored first in the per-call search).
                if others.is_empty() || by_l[argmax(&by_l)] >= scores[i] {
                    (l, mid)
                } else {
                    (l, others[i])
                }
            }
        };
        Ok(fixed(l, eta))
    }

    /// `(ℓ, η)` when both are fixed (one value each, e.g. after [`pooled`](Self::pooled)).
    #[must_use]
    pub fn fixed_hyperparameters(&self) -> Option<(f64, f64)> {
        match (&self.length_scale, self.noise_ratios.as_slice()) {
            (LengthScale::Fixed(l), [eta]) => Some((*l, *eta)),
            (LengthScale::MaxLikelihood(g), [eta]) if g.len() == 1 => Some((g[0], *eta)),
            _ => None,
        }
    }

    /// The embedding `z_c(x) = ∫_H k(x, ω) μ_c(ω) dω` of one local direction, all channels.
    #[must_use]
    pub fn embedding(
        kernel: &SeKernel,
        frame: &Frame,
        measure: &SgMeasure,
        known: &KnownRadiance,
        x: DVec3,
    ) -> DVec3 {
        let points = known.local_points(frame, measure);
        let lobes = local_lobes(known, frame);
        embedding_at(kernel, measure, &lobes, &points, x)
    }

    /// The estimate from visibility samples `visibility[i] = V(directions[i])` (local frame,
    /// unit; values in `[0, 1]`, fractional values allowed).
    ///
    /// # Errors
    /// [`Error::Empty`] for no samples; [`Error::LengthMismatch`]; [`Error::NonFiniteDirection`]
    /// / [`Error::NonUnitDirection`]; [`Error::NonFiniteSample`] for a non-finite visibility;
    /// [`Error::NotPositiveDefinite`] if `Q` cannot be factored within the jitter policy.
    pub fn integrate(
        &self,
        frame: &Frame,
        measure: &SgMeasure,
        known: &KnownRadiance,
        directions: &[DVec3],
        visibility: &[f64],
    ) -> Result<VisibilityEstimate> {
        self.integrate_many_with_std(frame, measure, &[(known, false)], directions, visibility)
            .map(|mut v| v.remove(0))
    }

    /// [`integrate`](Self::integrate) for several known radiances on the same samples: one
    /// choice of `(ℓ, η)` and one factorisation of `Q` (by the visibility alone, as always), then
    /// `z_cᵀ Q⁻¹ (V − 1)` per known radiance. One estimate per entry of `knowns`, in order. A
    /// renderer uses it for a second measure on the same visibility, e.g. a uniform sky (the
    /// occluded share of `∫ ρ`) beside the map.
    ///
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use adaptive_bmc::visibility::{KnownRadiance, LengthScale, PointLight, VisibilityQuadrature};
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let sky = KnownRadiance::new(Some(adaptive_bmc::envprior::constant_mixture(DVec3::ONE)?), Vec::new())?;
    /// let lamp = KnownRadiance::new(None, vec![PointLight { direction: DVec3::new(0.6, 0.0, 0.8), power: DVec3::splat(2.0) }])?;
    /// let bq = VisibilityQuadrature::new(LengthScale::Fixed(0.4), 1e-2)?;
    /// let measure = SgMeasure::diffuse(0.8)?;
    /// let dirs = Fibonacci.generate(32)?.directions().to_vec();
    /// let vis: Vec<f64> = dirs.iter().map(|d| if d.x > 0.3 { 0.0 } else { 1.0 }).collect();
    /// let both = bq.integrate_many(&Frame::default(), &measure, &[&sky, &lamp], &dirs, &vis)?;
    /// for (e, known) in both.iter().zip([&sky, &lamp]) {
    ///     let one = bq.integrate(&Frame::default(), &measure, known, &dirs, &vis)?;
    ///     assert!((e.mean - one.mean).abs().max_element() < 1e-12);
    /// }
    /// # Ok(())
    /// # }
    /// ```
    ///
    /// # Errors
    /// As [`integrate`](Self::integrate); [`Error::Empty`] for no known radiance.
    pub fn integrate_many(
        &self,
        frame: &Frame,
        measure: &SgMeasure,
        knowns: &[&KnownRadiance],
        directions: &[DVec3],
        visibility: &[f64],
    ) -> Result<Vec<VisibilityEstimate>> {
        let knowns: Vec<_> = knowns.iter().map(|&k| (k, false)).collect();
        self.integrate_many_with_std(frame, measure, &knowns, directions, visibility)
    }

    /// [`integrate`](Self::integrate) with a calibrated posterior standard deviation
    /// ([`VisibilityEstimate::std`]). The unknown is bounded, `0 ≤ V ≤ 1`, and the rule uses it:
    ///
    /// * the GP's `σ_GP² = σ̂f² (V0 − zᵀQ⁻¹z)` (`σ̂f²` the profiled signal variance of `V − 1`,
    ///   `V0 = Σ_p Σ_q μ_p μ_q k(ω_p, ω_q)` over the cells of the kernel means (each as a point
    ///   at its axis; every point light for the finest `ℓ`), `z` on the same points),
    /// * is capped at `∫μ / 2`, the largest standard deviation of any value in `[0, ∫μ]`, and
    /// * where every sample has the same visibility (`k = 0` or `k = n` occluded; then
    ///   `σ̂f²` says nothing, e.g. it is 0 when all are unoccluded, yet the truth may be occluded
    ///   where no sample looked), floored at the binomial error of the occluded share,
    ///   `∫μ √(s (1 − s) / (n + 1))` with `s = (k + ½)/(n + 1)` (Jeffreys).
    ///
    /// The GP part covers the point lights; a mixture's share gets the cap and floor only. Costs
    /// `O(P²)` kernel evaluations for `P` cells above the horizon (the error-bar pass of a
    /// renderer, not its estimate). Coverage is measured in `docs/occlusion.md`.
    ///
    /// # Errors
    /// As [`integrate`](Self::integrate).
    pub fn integrate_with_std(
        &self,
        frame: &Frame,
        measure: &SgMeasure,
        known: &KnownRadiance,
        directions: &[DVec3],
        visibility: &[f64],
    ) -> Result<VisibilityEstimate> {
        self.integrate_many_with_std(frame, measure, &[(known, true)], directions, visibility)
            .map(|mut v| v.remove(0))
    }

    /// [`integrate_many`](Self::integrate_many) with the calibrated standard deviation of
    /// [`integrate_with_std`](Self::integrate_with_std) for the entries whose flag is `true`
    /// (`std` is `None` for the others): one choice of `(ℓ, η)` and one factorisation for all,
    /// the σ's `O(P²)` pass only where asked. A renderer uses it to weigh one part of its known
    /// radiance (compact lights) by its σ without paying for the σ of the rest.
    ///
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use adaptive_bmc::visibility::{KnownRadiance, LengthScale, PointLight, VisibilityQuadrature};
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let sky = KnownRadiance::new(Some(adaptive_bmc::envprior::constant_mixture(DVec3::ONE)?), Vec::new())?;
    /// let lamp = KnownRadiance::new(None, vec![PointLight { direction: DVec3::new(0.6, 0.0, 0.8), power: DVec3::splat(2.0) }])?;
    /// let bq = VisibilityQuadrature::new(LengthScale::Fixed(0.4), 1e-2)?;
    /// let (frame, measure) = (Frame::default(), SgMeasure::diffuse(0.8)?);
    /// let dirs = Fibonacci.generate(32)?.directions().to_vec();
    /// let vis: Vec<f64> = dirs.iter().map(|d| if d.x > 0.3 { 0.0 } else { 1.0 }).collect();
    /// let both = bq.integrate_many_with_std(&frame, &measure, &[(&sky, false), (&lamp, true)], &dirs, &vis)?;
    /// let alone = bq.integrate_with_std(&frame, &measure, &lamp, &dirs, &vis)?;
    /// assert!(both[0].std.is_none());
    /// assert!((both[1].std.unwrap() - alone.std.unwrap()).abs().max_element() < 1e-12);
    /// # Ok(())
    /// # }
    /// ```
    ///
    /// # Errors
    /// As [`integrate`](Self::integrate); [`Error::Empty`] for no known radiance.
    pub fn integrate_many_with_std(
        &self,
        frame: &Frame,
        measure: &SgMeasure,
        knowns: &[(&KnownRadiance, bool)],
        directions: &[DVec3],
        visibility: &[f64],
    ) -> Result<Vec<VisibilityEstimate>> {
        if knowns.is_empty() {
            return Err(Error::Empty {
                what: "known radiances",
            });
        }
        check_samples(directions, visibility)?;
        let n = directions.len();
        let residual: Vec<f64> = visibility.iter().map(|v| v - 1.0).collect();
        let grid: &[f64] = match &self.length_scale {
            LengthScale::Fixed(l) => std::slice::from_ref(l),
            LengthScale::MaxLikelihood(g) => g,
        };
        let occluded: f64 = residual.iter().map(|r| -r).sum();
        // The floor applies where the samples show no contrast (all unoccluded or all occluded):
        // there the GP has nothing to learn its scale from.
        let uniform = occluded == 0.0 || occluded == n as f64;
        let bounds = |unoccluded: DVec3, sigma_gp: DVec3| {
            let share = (occluded + 0.5) / (n as f64 + 1.0);
            let floor = if uniform {
                unoccluded * (share * (1.0 - share) / (n as f64 + 1.0)).sqrt()
            } else {
                DVec3::ZERO
            };
            sigma_gp.max(floor).min(unoccluded * 0.5)
        };
        if residual.iter().all(|&r| r == 0.0) {
            return Ok(knowns
                .iter()
                .map(|&(known, want_std)| {
                    let unoccluded = known.integral(frame, measure);
                    VisibilityEstimate {
                        mean: unoccluded,
                        unoccluded,
                        length_scale: grid[0],
                        noise_ratio: self.noise_ratios[0],
                        std: want_std.then(|| bounds(unoccluded, DVec3::ZERO)),
                    }
                })
                .collect());
        }
        let single = grid.len() == 1 && self.noise_ratios.len() == 1;
        let score = |factor: &LowerFactor| {
            if single {
                0.0
            } else {
                profiled_score(factor, &residual)
            }
        };
        // Choose (ℓ, η) by the profiled likelihood, keeping the factor of the winner: over the
        // whole grid (joint) or ℓ at the middle η, then η at that ℓ (coordinate).
        type Best = Option<(f64, f64, f64, LowerFactor)>;
        let mut best: Best = None;
        let consider = |best: &mut Best, l: f64, eta: f64, gram: &[f64]| -> Result<()> {
            let (factor, _) =
                LowerFactor::factor_with(gram, n, eta, 1.0, &self.jitter, cholesky_panels)?;
            let sc = score(&factor);
            if best.as_ref().is_none_or(|b| sc > b.0) {
                *best = Some((sc, l, eta, factor));
            }
            Ok(())
        };
        match self.search {
            Search::Joint => {
                for &l in grid {
                    let gram = unit_gram(&SeKernel::new(l, 1.0)?, directions);
                    for &eta in &self.noise_ratios {
                        consider(&mut best, l, eta, &gram)?;
                    }
                }
            }
            Search::Coordinate => {
                let mid = self.noise_ratios[self.noise_ratios.len() / 2];
                let mut grams = Vec::with_capacity(grid.len());
                for &l in grid {
                    let gram = unit_gram(&SeKernel::new(l, 1.0)?, directions);
                    consider(&mut best, l, mid, &gram)?;
                    grams.push(gram);
                }
                let l = best.as_ref().map_or(grid[0], |b| b.1);
                let gi = grid.iter().position(|&g| g == l).unwrap_or(0);
                for &eta in &self.noise_ratios {
                    if eta != mid {
                        consider(&mut best, l, eta, &grams[gi])?;
                    }
                }
            }
        }
        let (_, l, eta, factor) = best.expect("the grids are not empty");
        let kernel = SeKernel::new(l, 1.0)?;
        // w = Q⁻¹ (V − 1), then Î_c = ∫ μ_c + Σ_i z_{c,i} w_i.
        let mut w = residual.clone();
        factor.forward_from(&mut w, 0);
        factor.backward(&mut w);
        let one = |known: &KnownRadiance, want_std: bool| {
            let (unoccluded, cells) = known.integral_and_kernel_cells(l, frame, measure);
            let lobes = local_lobes(known, frame);
            // Σ_i w_i z_i: the mixture lobes per sample, the point lights by their cells.
            let mut correction = cells_correction(&kernel, directions, &w, &cells);
            if !lobes.is_empty() {
                for (x, wi) in directions.iter().zip(&w) {
                    if *wi != 0.0 {
                        correction += embedding_at(&kernel, measure, &lobes, &[], *x) * *wi;
                    }
                }
            }
            // 0 ≤ V ≤ 1 puts the true value in [0, ∫μ] per channel (μ ≥ 0): projecting onto that
            // box never increases the error.
            let mean = (unoccluded + correction).clamp(DVec3::ZERO, unoccluded.max(DVec3::ZERO));
            let std = want_std.then(|| {
                let quad: f64 = residual.iter().zip(&w).map(|(r, wi)| r * wi).sum();
                let s2 = (quad / n as f64).max(0.0);
                bounds(unoccluded, gp_std(&kernel, &factor, directions, &cells, s2))
            });
            VisibilityEstimate {
                mean,
                unoccluded,
                length_scale: l,
                noise_ratio: eta,
                std,
            }
        };
        Ok(knowns
            .iter()
            .map(|&(k, want_std)| one(k, want_std))
            .collect())
    }
}

/// Checks a sample set: non-empty, matching lengths, unit directions, finite values.
fn check_samples(directions: &[DVec3], visibility: &[f64]) -> Result<()> {
    let n = directions.len();
    if n == 0 {
        return Err(Error::Empty {
            what: "visibility samples",
        });
    }
    if visibility.len() != n {
        return Err(Error::LengthMismatch {
            what: "visibility values",
            expected: n,
            found: visibility.len(),
        });
    }
    for (i, &d) in directions.iter().enumerate() {
        check_direction(i, d)?;
    }
    if let Some((i, &v)) = visibility.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(Error::NonFiniteSample { index: i, value: v });
    }
    Ok(())
}

/// The log marginal likelihood of `residual = V − 1` under `Q = L Lᵀ` with `σf²` profiled out
/// (up to a constant): `−n/2 ln(rᵀQ⁻¹r / n) − ½ ln det Q`.
fn profiled_score(factor: &LowerFactor, residual: &[f64]) -> f64 {
    let n = residual.len();
    let mut y = residual.to_vec();
    factor.forward_from(&mut y, 0);
    let quad: f64 = y.iter().map(|v| v * v).sum();
    let s2 = (quad / n as f64).max(1e-300);
    -0.5 * n as f64 * s2.ln() - 0.5 * factor.log_det(n)
}

/// The mixture lobes in the local frame, with their colours.
fn local_lobes(known: &KnownRadiance, frame: &Frame) -> Vec<(SphericalGaussian, DVec3)> {
    known.mixture.as_ref().map_or_else(Vec::new, |m| {
        m.lobes()
            .iter()
            .map(|l| {
                (
                    SphericalGaussian::from_normalized(
                        frame.to_local(l.shape.axis()).normalize(),
                        l.shape.sharpness(),
                        l.shape.amplitude(),
                    ),
                    l.color,
                )
            })
            .collect()
    })
}

/// `e^x` for `x ∈ [−30, 0]` (clamped), branch-free so that loops over it vectorise: the
/// reduction of [`exp_neg`] with `2^k` assembled in the exponent bits.
#[inline(always)]
fn exp_small(x: f64) -> f64 {
    let (t, p) = exp_reduce(x.clamp(-30.0, 0.0));
    // The low bits of t hold k (two's complement): 2^k = (k + 1023) << 52.
    let two_k = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
    p * two_k
}

/// `e^x` in `f32` for `x ∈ [−30, 0]` (clamped), branch-free so that lanes of it vectorise
/// (four to an SSE register): Cody–Waite reduction, Taylor to degree 6 (`|r| ≤ ln2/2`:
/// remainder < 2e-7 relative, the precision of `f32`).
#[inline(always)]
fn exp_small_f32(x: f32) -> f32 {
    const MAGIC32: f32 = 12_582_912.0; // 1.5·2^23
    let x = x.clamp(-30.0, 0.0);
    let t = x * std::f32::consts::LOG2_E + MAGIC32;
    let k = t - MAGIC32;
    let r = x - k * std::f32::consts::LN_2;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    // The low bits of t hold k (two's complement): 2^k = (k + 127) << 23.
    p * f32::from_bits(t.to_bits().wrapping_add(127) << 23)
}

/// [`exp_small`] with 0 below `−30` (a select, so lanes of it still vectorise).
#[inline(always)]
fn exp_masked(x: f64) -> f64 {
    let e = exp_small(x);
    if x < -30.0 {
        0.0
    } else {
        e
    }
}

/// The kernel matrix of a unit-variance SE kernel, `exp(λ (x_i·x_j − 1))` (row-major, **upper
/// triangle and diagonal only**, zeros below: all [`cholesky_panels`] reads), in lanes
/// of the branch-free exponential (1e-9 relative, 0 below `e^−30`; the crate's generic
/// `gram_matrix` calls libm, which was a tenth of a BQ-over-the-visibility pixel).
///
/// Compiled twice, for the baseline target and for AVX2 (four `f64` lanes to a register),
/// dispatched on the CPU (detected once); the same operations in the same order, so both give
/// the same bits.
fn unit_gram(kernel: &SeKernel, directions: &[DVec3]) -> Vec<f64> {
    #[cfg(target_arch = "x86_64")]
    if crate::hemisphere::has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { unit_gram_avx2(kernel, directions) };
    }
    unit_gram_impl(kernel, directions)
}

/// [`unit_gram_impl`] compiled for AVX2 (callable only where the CPU has it).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn unit_gram_avx2(kernel: &SeKernel, directions: &[DVec3]) -> Vec<f64> {
    unit_gram_impl(kernel, directions)
}

/// The body of [`unit_gram`].
#[inline(always)]
fn unit_gram_impl(kernel: &SeKernel, directions: &[DVec3]) -> Vec<f64> {
    let n = directions.len();
    let lam = kernel.sharpness();
    let lane = |f: fn(&DVec3) -> f64| -> Vec<f64> { directions.iter().map(f).collect() };
    let (xs, ys, zs) = (lane(|d| d.x), lane(|d| d.y), lane(|d| d.z));
    let mut gram = vec![0.0; n * n];
    for (i, row) in gram.chunks_exact_mut(n).enumerate() {
        let xi = directions[i];
        // Row i right of the diagonal, one vectorised loop of `exp(λ (x_i·x_j − 1))`.
        let (x, y, z) = (&xs[i + 1..], &ys[i + 1..], &zs[i + 1..]);
        for (((g, x), y), z) in row[i + 1..].iter_mut().zip(x).zip(y).zip(z) {
            *g = exp_masked(lam * (xi.x * x + xi.y * y + xi.z * z - 1.0));
        }
        row[i] = 1.0;
    }
    gram
}

/// `σ_GP` per channel: `√(s2 (V0 − zᵀQ⁻¹z))` over the cells (clamped at 0).
///
/// The cells enter as points at their axes (the error bar's double sum, first order in the cell
/// size). The kernel values of each cell against the samples, and of each cell against the cells
/// after it, are one branch-free loop each ([`exp_masked`], the kernel matrix's exponential),
/// summed per channel afterwards; compiled twice, for the baseline target and for AVX2,
/// dispatched on the CPU (detected once; the same operations in the same order, so both give the
/// same bits).
fn gp_std(
    kernel: &SeKernel,
    factor: &LowerFactor,
    directions: &[DVec3],
    cells: &[Cell],
    s2: f64,
) -> DVec3 {
    #[cfg(target_arch = "x86_64")]
    if crate::hemisphere::has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { gp_std_avx2(kernel, factor, directions, cells, s2) };
    }
    gp_std_impl(kernel, factor, directions, cells, s2)
}

/// [`gp_std_impl`] compiled for AVX2 (callable only where the CPU has it).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gp_std_avx2(
    kernel: &SeKernel,
    factor: &LowerFactor,
    directions: &[DVec3],
    cells: &[Cell],
    s2: f64,
) -> DVec3 {
    gp_std_impl(kernel, factor, directions, cells, s2)
}

/// The body of [`gp_std`].
#[inline(always)]
fn gp_std_impl(
    kernel: &SeKernel,
    factor: &LowerFactor,
    directions: &[DVec3],
    cells: &[Cell],
    s2: f64,
) -> DVec3 {
    let lam = kernel.sharpness();
    let (cx, cy, cz): (Vec<f64>, Vec<f64>, Vec<f64>) = (
        cells.iter().map(|c| c.axis.x).collect(),
        cells.iter().map(|c| c.axis.y).collect(),
        cells.iter().map(|c| c.axis.z).collect(),
    );
    let mass = |c: usize| -> [f64; 3] { cells[c].weight.to_array() };
    // V0 = Σ_a Σ_b μ_a μ_b k(a, b): the diagonal, then twice each pair b > a.
    let mut kv = vec![0.0; cells.len()];
    let mut v0 = [0.0f64; 3];
    for a in 0..cells.len() {
        let (x, y, z) = (cx[a], cy[a], cz[a]);
        let tail = a + 1..cells.len();
        for (((k, bx), by), bz) in kv[tail.clone()]
            .iter_mut()
            .zip(&cx[tail.clone()])
            .zip(&cy[tail.clone()])
            .zip(&cz[tail.clone()])
        {
            *k = exp_masked(lam * (x * bx + y * by + z * bz - 1.0));
        }
        let ma = mass(a);
        for ch in 0..3 {
            let row: f64 = kv[tail.clone()]
                .iter()
                .zip(&cells[tail.clone()])
                .map(|(k, c)| k * c.weight[ch])
                .sum();
            v0[ch] += ma[ch] * (ma[ch] + 2.0 * row);
        }
    }
    // z of all three channels from one kernel value per (sample, cell) pair.
    let n = directions.len();
    let mut z = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    let mut kx = vec![0.0; n];
    for c in 0..cells.len() {
        let (x, y, zc) = (cx[c], cy[c], cz[c]);
        for (k, d) in kx.iter_mut().zip(directions) {
            *k = exp_masked(lam * (d.x * x + d.y * y + d.z * zc - 1.0));
        }
        let m = mass(c);
        for ch in 0..3 {
            for (zi, k) in z[ch].iter_mut().zip(&kx) {
                *zi += m[ch] * k;
            }
        }
    }
    let mut var = DVec3::from_array(v0);
    for (ch, zc) in z.iter_mut().enumerate() {
        factor.forward_from(zc, 0);
        var[ch] -= zc.iter().map(|v| v * v).sum::<f64>();
    }
    (var.max(DVec3::ZERO) * s2 * kernel.signal_variance()).sqrt()
}

/// `z(x)` from local lobes and local weighted points.
fn embedding_at(
    kernel: &SeKernel,
    measure: &SgMeasure,
    lobes: &[(SphericalGaussian, DVec3)],
    points: &[(DVec3, DVec3)],
    x: DVec3,
) -> DVec3 {
    let section = kernel.section(x);
    let mut z = DVec3::ZERO;
    for (lobe, color) in lobes {
        z += *color * measure.sg_integral(&section.product(lobe));
    }
    // k(x, w) = σf² exp((x·w − 1)/ℓ²), expanded here to keep the loop tight.
    let (s2, lam) = (kernel.signal_variance(), kernel.sharpness());
    for (w, weight) in points {
        let e = lam * (x.dot(*w) - 1.0);
        if e > -30.0 {
            z += *weight * (s2 * exp_neg(e));
        }
    }
    z
}

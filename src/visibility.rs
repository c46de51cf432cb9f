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
//! adds `k(x_i, ω_p) Φ_p ρ(ω_p)` (first order in the cell size). Where nothing is occluded
//! (`V(X) = 1`) the estimate is `∫ μ` exactly, whatever the sample positions.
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
use crate::linalg::{gram_matrix, JitterPolicy, LowerFactor};
use crate::measure::{Measure, SgMeasure};
use crate::prior::SgMixture;
use crate::sg::SphericalGaussian;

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
        Ok(Self { mixture, points })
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
        let mixture = self
            .mixture
            .as_ref()
            .map_or(DVec3::ZERO, |m| m.integral_in(frame, measure));
        mixture
            + self
                .local_points(frame, measure)
                .iter()
                .map(|p| p.1)
                .sum::<DVec3>()
    }

    /// The point lights above the horizon of `frame` with a non-zero density: (local direction,
    /// `Φ_p ρ(ω_p)`).
    fn local_points(&self, frame: &Frame, measure: &SgMeasure) -> Vec<(DVec3, DVec3)> {
        self.points
            .iter()
            .filter_map(|p| {
                let w = frame.to_local(p.direction);
                let rho = if w.z > 0.0 { measure.density(w) } else { 0.0 };
                (rho > 0.0).then_some((w, p.power * rho))
            })
            .collect()
    }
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
    jitter: JitterPolicy,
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

    /// The crate's rule for visibility (measured in `docs/occlusion.md`): `ℓ` and `η` jointly
    /// by profiled maximum likelihood over `ℓ ∈ {0.15, 0.22, 0.33, 0.5}` × `η ∈ {0.01, 0.03,
    /// 0.1, 0.3}`. Visibility is noise-free, but it is a step function that an SE kernel cannot
    /// follow: the nugget absorbs the misfit (with `η = 1e-6` near-duplicate samples across a
    /// shadow edge gave unstable weights and 2–5× larger errors).
    #[must_use]
    pub fn recommended() -> Self {
        Self {
            length_scale: LengthScale::MaxLikelihood(vec![0.15, 0.22, 0.33, 0.5]),
            noise_ratios: vec![0.01, 0.03, 0.1, 0.3],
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
            jitter: JitterPolicy::default(),
        })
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
        let unoccluded = known.integral(frame, measure);
        let residual: Vec<f64> = visibility.iter().map(|v| v - 1.0).collect();
        let grid: &[f64] = match &self.length_scale {
            LengthScale::Fixed(l) => std::slice::from_ref(l),
            LengthScale::MaxLikelihood(g) => g,
        };
        if residual.iter().all(|&r| r == 0.0) {
            return Ok(VisibilityEstimate {
                mean: unoccluded,
                unoccluded,
                length_scale: grid[0],
                noise_ratio: self.noise_ratios[0],
            });
        }
        // Choose (ℓ, η) by the profiled likelihood, keeping the factor of the winner.
        let single = grid.len() == 1 && self.noise_ratios.len() == 1;
        let mut best: Option<(f64, f64, f64, LowerFactor)> = None;
        for &l in grid {
            let kernel = SeKernel::new(l, 1.0)?;
            let gram = gram_matrix(&kernel, directions);
            for &eta in &self.noise_ratios {
                let (factor, _) = LowerFactor::factor(&gram, n, eta, 1.0, &self.jitter)?;
                let score = if single {
                    0.0
                } else {
                    let mut y = residual.clone();
                    factor.forward_from(&mut y, 0);
                    let quad: f64 = y.iter().map(|v| v * v).sum();
                    let s2 = (quad / n as f64).max(1e-300);
                    -0.5 * n as f64 * s2.ln() - 0.5 * factor.log_det(n)
                };
                if best.as_ref().is_none_or(|b| score > b.0) {
                    best = Some((score, l, eta, factor));
                }
            }
        }
        let (_, l, eta, factor) = best.expect("the grids are not empty");
        let kernel = SeKernel::new(l, 1.0)?;
        // w = Q⁻¹ (V − 1), then Î_c = ∫ μ_c + Σ_i z_{c,i} w_i.
        let mut w = residual;
        factor.forward_from(&mut w, 0);
        factor.backward(&mut w);
        let points = known.local_points(frame, measure);
        let lobes = local_lobes(known, frame);
        let mut correction = DVec3::ZERO;
        for (x, wi) in directions.iter().zip(&w) {
            if *wi != 0.0 {
                correction += embedding_at(&kernel, measure, &lobes, &points, *x) * *wi;
            }
        }
        // 0 ≤ V ≤ 1 puts the true value in [0, ∫μ] per channel (μ ≥ 0): projecting onto that
        // box never increases the error.
        let mean = (unoccluded + correction).clamp(DVec3::ZERO, unoccluded.max(DVec3::ZERO));
        Ok(VisibilityEstimate {
            mean,
            unoccluded,
            length_scale: l,
            noise_ratio: eta,
        })
    }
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
        if e > -40.0 {
            z += *weight * (s2 * e.exp());
        }
    }
    z
}

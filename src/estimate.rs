//! The value type every quadrature returns, and the interface BMC and QMC share.

use glam::DVec3;

use crate::calibration::ScaleStatistics;
use crate::error::{Error, Result};
use crate::frame::Frame;

/// An integral estimate with its uncertainty.
///
/// The posterior of the integral is summarised as a location `mean`, a squared scale `variance`
/// and degrees of freedom `dof`:
///
/// * `dof == None` (what every plan returns): Gaussian, `I ~ N(mean, variance)`. For BMC,
///   `variance` is the posterior variance of the integral with the plan's fixed hyperparameters
///   (the same for every channel and every shading point, THEORY §5.3); for QMC it is the
///   sample-variance estimate `s²/N` of plain Monte Carlo on the same samples (indicative only).
/// * `dof == Some(ν)` (returned by [`Calibrator`](crate::calibration::Calibrator)): Student-t,
///   `(I − mean) / √variance ~ t_ν`, with the signal variance σf² re-estimated from this shading
///   point's own samples and marginalised (THEORY §11.5). `variance` is then the squared *scale*
///   `s²` of the t; its variance is `s² ν / (ν − 2)` for `ν > 2`.
///
/// `variance_clamped` reports that the computed posterior variance `V0 − zᵀQ⁻¹z` came out
/// negative (round-off when `V ≪ V0`, or an approximate embedding route) and was clamped to 0:
/// such a variance (and any σ built on it) carries no information.
///
/// # Example
/// ```
/// use adaptive_bmc::estimate::Estimate;
/// let e = Estimate::new(1.0, 0.04); // Gaussian, σ = 0.2
/// let (lo, hi) = e.credible_interval(0.95)?;
/// assert!((hi - 1.0 - 1.959964 * 0.2).abs() < 1e-5 && (1.0 - lo - (hi - 1.0)).abs() < 1e-12);
/// let t = Estimate { dof: Some(5.0), ..e }; // a Student-t with 5 degrees of freedom: wider
/// assert!(t.credible_interval(0.95)?.1 > hi);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Estimate<T> {
    /// The estimate of the integral (the posterior mean / location).
    pub mean: T,
    /// Its variance (Gaussian) or squared scale (Student-t), per channel for RGB values; see the
    /// type docs.
    pub variance: T,
    /// Degrees of freedom of a Student-t posterior; `None` for a Gaussian one.
    #[cfg_attr(feature = "serde", serde(default))]
    pub dof: Option<f64>,
    /// `true` if the posterior variance was negative before it was clamped to 0.
    #[cfg_attr(feature = "serde", serde(default))]
    pub variance_clamped: bool,
}

impl<T> Estimate<T> {
    /// A Gaussian estimate (`dof = None`, not clamped).
    pub const fn new(mean: T, variance: T) -> Self {
        Self {
            mean,
            variance,
            dof: None,
            variance_clamped: false,
        }
    }

    /// The same estimate with [`variance_clamped`](Self::variance_clamped) set to `clamped`.
    pub const fn with_clamped(mut self, clamped: bool) -> Self {
        self.variance_clamped = clamped;
        self
    }

    /// The two-sided quantile factor of the posterior: `q` with `P(|I − mean| ≤ q·σ) = level`,
    /// `σ = √variance` (the normal quantile, or Student-t's for `dof = Some(ν)`).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if `level` is not in `(0, 1)` or `dof` is not positive.
    pub fn quantile_factor(&self, level: f64) -> Result<f64> {
        if !(level > 0.0 && level < 1.0) {
            return Err(Error::InvalidParameter {
                name: "level",
                value: level,
                reason: "a credible level must be in (0, 1)",
            });
        }
        let p = 0.5 + 0.5 * level;
        match self.dof {
            None => Ok(crate::calibration::normal_quantile(p)),
            Some(nu) if nu > 0.0 && !nu.is_nan() => {
                Ok(crate::calibration::student_t_quantile(p, nu))
            }
            Some(nu) => Err(Error::InvalidParameter {
                name: "dof",
                value: nu,
                reason: "degrees of freedom must be > 0",
            }),
        }
    }
}

impl Estimate<f64> {
    /// `σ = √variance`: the standard deviation of a Gaussian posterior, the scale `s` of a
    /// Student-t one (`(I − mean)/σ ~ t_ν`; see the type docs).
    #[must_use]
    pub fn std_dev(&self) -> f64 {
        self.variance.max(0.0).sqrt()
    }

    /// The central credible interval `mean ± q·σ` of posterior probability `level` (Gaussian, or
    /// Student-t with `dof` degrees of freedom). It assumes what the variance assumes: for a
    /// plan's Gaussian variance, the GP prior with its fixed hyperparameters; for a calibrated
    /// estimate, the GP shape (ℓ, η) with σf² unknown (see
    /// [`Calibrator`](crate::calibration::Calibrator)).
    ///
    /// # Errors
    /// As [`quantile_factor`](Self::quantile_factor).
    pub fn credible_interval(&self, level: f64) -> Result<(f64, f64)> {
        let h = self.quantile_factor(level)? * self.std_dev();
        Ok((self.mean - h, self.mean + h))
    }
}

impl Estimate<DVec3> {
    /// `σ = √variance` per channel (see [`Estimate::<f64>::std_dev`]).
    #[must_use]
    pub fn std_dev(&self) -> DVec3 {
        self.variance.max(DVec3::ZERO).map(f64::sqrt)
    }

    /// The per-channel central credible interval `mean ± q·σ` of probability `level` (see
    /// [`Estimate::<f64>::credible_interval`]).
    ///
    /// # Errors
    /// As [`quantile_factor`](Self::quantile_factor).
    pub fn credible_interval(&self, level: f64) -> Result<(DVec3, DVec3)> {
        let h = self.quantile_factor(level)? * self.std_dev();
        Ok((self.mean - h, self.mean + h))
    }

    /// Channel `c` (0 = R, 1 = G, 2 = B) as a scalar estimate.
    ///
    /// # Panics
    /// If `c > 2`.
    pub fn channel(&self, c: usize) -> Estimate<f64> {
        Estimate {
            mean: self.mean[c],
            variance: self.variance[c],
            dof: self.dof,
            variance_clamped: self.variance_clamped,
        }
    }
}

/// What BMC and QMC plans share, so a renderer (and the adaptive driver) can swap one for the other.
///
/// A plan has one or more *levels*; level `l` owns directions `level_end(l−1)..level_end(l)` of
/// [`directions`](Quadrature::directions) (local frame, z = normal). Estimating from the first
/// `level_end(l)` values gives the level-`l` estimate, which uses every sample of levels `1..=l`.
pub trait Quadrature: Send + Sync {
    /// The sample directions of all levels, in level order, in the local frame.
    fn directions(&self) -> &[DVec3];

    /// The number of levels (≥ 1).
    fn num_levels(&self) -> usize;

    /// `N_l`, the number of samples in levels `1..=level` (`level_end(0) = 0`).
    ///
    /// # Panics
    /// If `level > num_levels()`.
    fn level_end(&self, level: usize) -> usize;

    /// The level-`l` estimate from `values.len() == level_end(l)` RGB samples taken at the first
    /// `level_end(l)` directions.
    ///
    /// # Errors
    /// [`Error::LengthMismatch`] if the length is not a level end; [`Error::NonFiniteSample`] for
    /// NaN or infinite values.
    fn estimate_rgb(&self, values: &[DVec3]) -> Result<Estimate<DVec3>>;

    /// The scalar form of [`estimate_rgb`](Quadrature::estimate_rgb) (the red channel of the prior
    /// mean is used for BMC).
    ///
    /// # Errors
    /// As [`estimate_rgb`](Quadrature::estimate_rgb).
    fn estimate(&self, values: &[f64]) -> Result<Estimate<f64>>;

    /// A data-dependent standard deviation of the level estimate, if the method has one: for BMC the
    /// posterior standard deviation with σf² rescaled per channel by its maximum-likelihood value
    /// from `values` (THEORY §5.3); `None` for QMC.
    fn scaled_std_dev(&self, _values: &[DVec3]) -> Option<DVec3> {
        None
    }

    /// What a calibrated standard deviation needs from the level that `values` completes
    /// (THEORY §11.5): the number of samples, the quadratic form `‖L⁻¹ r_c‖² = r_cᵀ Q⁻¹ r_c` of
    /// the residuals `r = Y − F̄` per channel (one forward substitution with the plan's factor),
    /// and the posterior variance with the plan's σf². See
    /// [`Calibrator`](crate::calibration::Calibrator).
    ///
    /// # Errors
    /// [`Error::Missing`] if the method has no GP posterior (QMC) or the plan was built without
    /// variances; [`Error::LengthMismatch`] if the length is not a level end;
    /// [`Error::NonFiniteSample`] for NaN or infinite values.
    fn scale_statistics(&self, _values: &[DVec3]) -> Result<ScaleStatistics> {
        Err(Error::Missing {
            what: "a GP posterior (this quadrature has none, e.g. QMC)",
        })
    }

    /// Samples `f` at every direction of levels `1..=level` (given in world space through `frame`)
    /// and returns the level estimate. The closure drives evaluation, so lengths cannot mismatch.
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`] for a bad level; [`Error::NonFiniteSample`] if `f` returns NaN or
    /// infinity.
    fn integrate_level(
        &self,
        frame: &Frame,
        level: usize,
        mut f: impl FnMut(DVec3) -> DVec3,
    ) -> Result<Estimate<DVec3>>
    where
        Self: Sized,
    {
        if level == 0 || level > self.num_levels() {
            return Err(Error::LevelOutOfRange {
                level,
                levels: self.num_levels(),
            });
        }
        let values: Vec<DVec3> = self.directions()[..self.level_end(level)]
            .iter()
            .map(|&d| f(frame.to_world(d)))
            .collect();
        self.estimate_rgb(&values)
    }

    /// [`integrate_level`](Quadrature::integrate_level) over all levels.
    ///
    /// # Errors
    /// As [`integrate_level`](Quadrature::integrate_level).
    fn integrate(&self, frame: &Frame, f: impl FnMut(DVec3) -> DVec3) -> Result<Estimate<DVec3>>
    where
        Self: Sized,
    {
        self.integrate_level(frame, self.num_levels(), f)
    }
}

/// The level whose end is `len`, or a length error.
pub(crate) fn level_for_len(level_ends: &[usize], len: usize) -> Result<usize> {
    match level_ends.iter().position(|&e| e == len) {
        Some(i) => Ok(i + 1),
        None => Err(Error::LengthMismatch {
            what: "sample values (must match the end of a level)",
            expected: *level_ends.last().unwrap_or(&0),
            found: len,
        }),
    }
}

/// The first non-finite value, as an error (cold path after a non-finite sum).
#[cold]
pub(crate) fn find_non_finite(values: impl Iterator<Item = DVec3>) -> Error {
    for (index, v) in values.enumerate() {
        for c in 0..3 {
            if !v[c].is_finite() {
                return Error::NonFiniteSample { index, value: v[c] };
            }
        }
    }
    Error::InvalidParameter {
        name: "values",
        value: f64::INFINITY,
        reason: "the sample magnitudes overflow the estimate (all samples are finite)",
    }
}

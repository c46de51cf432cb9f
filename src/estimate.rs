//! The value type every quadrature returns, and the interface BMC and QMC share.

use glam::DVec3;

use crate::error::{Error, Result};
use crate::frame::Frame;

/// An integral estimate with its variance.
///
/// For BMC, `variance` is the posterior variance of the integral (the same for every channel with
/// fixed hyperparameters, THEORY §5.3); for QMC it is the sample-variance estimate `s²/N` of the
/// plain Monte Carlo estimator on the same samples (indicative only: QMC errors are usually smaller).
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Estimate<T> {
    /// The estimate of the integral.
    pub mean: T,
    /// Its variance (per channel for RGB values; see the type docs).
    pub variance: T,
}

impl Estimate<f64> {
    /// `√variance`.
    #[must_use]
    pub fn std_dev(&self) -> f64 {
        self.variance.max(0.0).sqrt()
    }
}

impl Estimate<DVec3> {
    /// `√variance` per channel.
    #[must_use]
    pub fn std_dev(&self) -> DVec3 {
        self.variance.max(DVec3::ZERO).map(f64::sqrt)
    }

    /// Channel `c` (0 = R, 1 = G, 2 = B) as a scalar estimate.
    ///
    /// # Panics
    /// If `c > 2`.
    pub fn channel(&self, c: usize) -> Estimate<f64> {
        Estimate {
            mean: self.mean[c],
            variance: self.variance[c],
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

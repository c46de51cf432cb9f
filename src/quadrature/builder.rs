//! The builder of [`BmcQuadrature`]: validates the inputs and precomputes everything that depends
//! only on positions, the prior and the measure.

use glam::DVec3;

use super::BmcQuadrature;
use crate::error::{Error, Result};
use crate::kernel::SeKernel;
use crate::levels::LevelEnds;
use crate::linalg::{gram_matrix, JitterPolicy, LowerFactor};
use crate::measure::{KernelEmbedding, Measure, SgMeasure};
use crate::points::PointSet;
use crate::prior::{ConstantMean, GpPrior, PriorMean};

/// Builds a [`BmcQuadrature`] from a prior, a measure and one point set per level.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
/// let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
///     .levels(Sobol::new(HemisphereMap::Uniform).levels(&[16, 16])?)
///     .build()?;
/// assert_eq!(plan.num_levels(), 2);
/// assert!(plan.variance(2)? <= plan.variance(1)?);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug)]
#[must_use]
pub struct BmcQuadratureBuilder<K = SeKernel, M = SgMeasure, F = ConstantMean> {
    prior: GpPrior<K, F>,
    measure: M,
    levels: Vec<PointSet>,
    jitter: JitterPolicy,
    with_variance: bool,
}

impl<K, M, F> BmcQuadratureBuilder<K, M, F>
where
    K: KernelEmbedding<M> + Clone,
    M: Measure + Clone,
    F: PriorMean<M> + Clone,
{
    pub(crate) fn new(prior: GpPrior<K, F>, measure: M) -> Self {
        Self {
            prior,
            measure,
            levels: Vec::new(),
            jitter: JitterPolicy::default(),
            with_variance: true,
        }
    }

    /// Appends one level (the first call gives level 1).
    pub fn level(mut self, points: PointSet) -> Self {
        self.levels.push(points);
        self
    }

    /// Appends several levels, in order.
    pub fn levels(mut self, levels: impl IntoIterator<Item = PointSet>) -> Self {
        self.levels.extend(levels);
        self
    }

    /// Sets the jitter policy (default [`JitterPolicy::default`]).
    pub fn jitter(mut self, policy: JitterPolicy) -> Self {
        self.jitter = policy;
        self
    }

    /// Whether to compute the initial variance `V0` and the posterior variances (default `true`).
    /// Without it the build skips the double integral, [`BmcQuadrature::variance`] returns
    /// [`Error::Missing`], and estimates report a variance of 0.
    pub fn with_variance(mut self, yes: bool) -> Self {
        self.with_variance = yes;
        self
    }

    /// Factors `Q = K + σn² I` of all levels jointly by Cholesky (jitter policy applied if needed),
    /// and precomputes per level the weights `w_l = Q_{≤l}⁻¹ z_{≤l}`, the posterior variance
    /// `V_l`, and the prior mean's integral and values at the points.
    ///
    /// # Errors
    /// * [`Error::Missing`] if no level was given; [`Error::Empty`] never (point sets are
    ///   non-empty by construction);
    /// * [`Error::DuplicateDirection`] if two directions of the union coincide (e.g. a level-2
    ///   point on a level-1 point);
    /// * [`Error::InvalidParameter`] for a bad jitter policy or a prior mean that is not finite;
    /// * [`Error::NotPositiveDefinite`] if `Q` does not factor even at the maximum jitter.
    pub fn build(self) -> Result<BmcQuadrature<K, M, F>> {
        if self.levels.is_empty() {
            return Err(Error::Missing {
                what: "at least one level of points",
            });
        }
        self.jitter.validate()?;
        let (union, level_ends) = PointSet::union_of_levels(&self.levels)?;
        let directions: Vec<DVec3> = union.directions().to_vec();
        let n = directions.len();
        let kernel = self.prior.kernel();
        let gram = gram_matrix(kernel, &directions);
        let scale = kernel.variance();
        let (factor, extra) =
            LowerFactor::factor(&gram, n, self.prior.noise_variance(), scale, &self.jitter)?;
        let z: Vec<f64> = directions
            .iter()
            .map(|&x| kernel.kernel_mean(&self.measure, x))
            .collect();
        let prior_variance = if self.with_variance {
            Some(kernel.kernel_variance(&self.measure))
        } else {
            None
        };
        let mean_at_points: Vec<DVec3> = directions
            .iter()
            .map(|&x| self.prior.mean().value(x))
            .collect();
        let mean_integral = self.prior.mean().integral(&self.measure);
        if let Some(m) = mean_at_points
            .iter()
            .chain(std::iter::once(&mean_integral))
            .find(|m| !m.is_finite())
        {
            return Err(Error::InvalidParameter {
                name: "prior mean",
                value: m.x + m.y + m.z,
                reason: "the prior mean must be finite at every sample direction and in integral",
            });
        }
        let weights = super::LevelWeights::compute(&factor, &level_ends, &z, prior_variance);
        let offsets = weights
            .iter()
            .map(|w| {
                mean_integral
                    - w.weights
                        .iter()
                        .zip(&mean_at_points)
                        .map(|(&wi, &m)| wi * m)
                        .sum::<DVec3>()
            })
            .collect();
        let diagonal = self.prior.noise_variance() + extra;
        let mut plan = BmcQuadrature {
            prior: self.prior,
            measure: self.measure,
            directions32: directions.iter().map(|d| d.as_vec3()).collect(),
            directions,
            level_ends: LevelEnds::new(level_ends),
            factor,
            jitter: extra / scale,
            diagonal,
            z,
            mean_at_points,
            mean_integral,
            prior_variance,
            weights,
            offsets,
            checksum: 0,
        };
        plan.checksum = plan.compute_checksum();
        Ok(plan)
    }
}

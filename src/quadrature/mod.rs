//! One- and multi-level Bayesian Monte Carlo quadrature ([`BmcQuadrature`]).
//!
//! # The estimator (THEORY §3–4)
//!
//! With levels `X_1, …, X_L` fixed in advance, the builder factors the joint noisy kernel matrix
//! `Q = K + σn² I = L Lᵀ` once. The leading `N_l × N_l` block of `L` is the factor of the matrix of
//! levels `1..=l`, so level `l` is one-level BMC on the union `X_1 ∪ … ∪ X_l` and also the paper's
//! level-`l` update with the previous posterior as prior:
//!
//! ```text
//! Î_l = Î_{l−1} + z_lᵀ Q_l⁻¹ (Y_l − F̄_l),   z_l = SGI(X_l) − K_{l,<l} Q_{<l}⁻¹ z_{<l}
//! V_l = V_{l−1} − z_lᵀ Q_l⁻¹ z_l,           Q_l = Schur complement of Q_{<l} = L_ll L_llᵀ
//! ```
//!
//! In whitened form `ẑ = L⁻¹ z` (block forward substitution), the paper's `z_l` is
//! `z_l = L_ll ẑ_l = SGI(X_l) − L_{l,<l} ẑ_{<l}` and `L_{l,<l} ẑ_{<l} = K_{l,<l} w_{<l}` is the
//! reuse of the level-1 weights. For a measure that is the same at every shading point (e.g.
//! diffuse) the plan stores the final weights `w_l = L_{≤l}⁻ᵀ ẑ_{≤l}` of every level, so a
//! level-`l` estimate is one dot product of length `N_l` (plus a constant offset that absorbs the
//! prior mean). For view-dependent measures see [`ViewState`], which applies the reuse at run time.

mod builder;
mod glossy;
mod keys;
#[cfg(feature = "serde")]
mod serial;
mod view;

pub use builder::BmcQuadratureBuilder;
pub use glossy::{
    canonical_frame, rotate_frame, seeded_angle, AdaptiveEstimateF32, Decorrelation, GlossyMode,
    GlossyPlan, GlossyPlanBuilder, GlossyScratch, Interpolation, PhongLobe, TableStats,
    ViewMeasure, DEFAULT_TABLE_TARGET, GRAZING_COS,
};
pub use keys::{measure_key, point_set_key, prior_key, KeyHasher};
#[cfg(feature = "serde")]
pub use serial::SerializedPlan;
pub use view::ViewState;

use glam::DVec3;

use crate::calibration::ScaleStatistics;
use crate::error::{Error, Result};
use crate::estimate::{find_non_finite, level_for_len, Estimate, Quadrature};
use crate::kernel::{Kernel, SeKernel};
use crate::levels::LevelEnds;
use crate::linalg::{condition_number, gram_matrix, LowerFactor};
use crate::measure::{KernelEmbedding, Measure, SgMeasure};
use crate::prior::{ConstantMean, GpPrior, PriorMean};

/// Precomputed per-level weights and variance.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub(crate) struct LevelWeights {
    /// `w_l = Q_{≤l}⁻¹ z_{≤l}`, length `N_l`.
    pub(crate) weights: Vec<f64>,
    /// `w_l` in f32 for the render-time path.
    pub(crate) weights_f32: Vec<f32>,
    /// `V_l`, if variances were requested (clamped at 0).
    pub(crate) variance: Option<f64>,
    /// Whether `V_l` was negative before the clamp (reported on every estimate of the level).
    #[cfg_attr(feature = "serde", serde(default))]
    pub(crate) clamped: bool,
}

impl LevelWeights {
    /// Weights and variances of every level from the joint factor and the raw embeddings `z`.
    pub(crate) fn compute(
        factor: &LowerFactor,
        level_ends: &[usize],
        z: &[f64],
        prior_variance: Option<f64>,
    ) -> Vec<LevelWeights> {
        let mut zhat = z.to_vec();
        factor.forward_from(&mut zhat, 0);
        let mut out = Vec::with_capacity(level_ends.len());
        let mut v = prior_variance;
        let mut start = 0;
        for &end in level_ends {
            let mut w = zhat[..end].to_vec();
            factor.backward(&mut w);
            let dv: f64 = zhat[start..end].iter().map(|x| x * x).sum();
            let raw = v.map(|v| v - dv);
            let clamped = raw.is_some_and(|v| v < 0.0);
            v = raw.map(|v| v.max(0.0));
            out.push(LevelWeights {
                weights_f32: w.iter().map(|&x| x as f32).collect(),
                weights: w,
                variance: v,
                clamped,
            });
            start = end;
        }
        out
    }
}

/// A precomputed BMC quadrature plan: sample directions of one or more levels, the Cholesky factor
/// of their kernel matrix, and the weights for the measure it was built with.
///
/// Built by [`BmcQuadrature::builder`]; immutable, `Send + Sync`, share it with `Arc`.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let env = SgMixture::random(1, 6, (1.0, 10.0)); // a smooth environment with exact integrals
/// let measure = SgMeasure::diffuse(1.0)?;
/// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
/// let plan = BmcQuadrature::builder(prior, measure.clone())
///     .level(Sobol::new(HemisphereMap::Uniform).generate(64)?)
///     .build()?;
/// let est = plan.integrate(&Frame::default(), |w| env.value(w))?;
/// let exact = env.integral(&measure);
/// assert!(((est.mean - exact) / exact).abs().max_element() < 1e-2);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct BmcQuadrature<K = SeKernel, M = SgMeasure, F = ConstantMean> {
    prior: GpPrior<K, F>,
    measure: M,
    directions: Vec<DVec3>,
    /// The directions in f32, for the fused render-time path.
    directions32: Vec<glam::Vec3>,
    level_ends: LevelEnds,
    factor: LowerFactor,
    jitter: f64,
    /// The absolute diagonal `σn² + extra` that was factored (bit-exact, for reloading).
    diagonal: f64,
    z: Vec<f64>,
    mean_at_points: Vec<DVec3>,
    mean_integral: DVec3,
    prior_variance: Option<f64>,
    weights: Vec<LevelWeights>,
    /// Per level: `Ī − w_l · F̄`, so an estimate is `offset + w_l · Y`.
    offsets: Vec<DVec3>,
    /// Checksum over all numeric content, computed at build ([`BmcQuadrature::checksum`]).
    checksum: u64,
}

impl<K, M, F> BmcQuadrature<K, M, F>
where
    K: KernelEmbedding<M> + Clone,
    M: Measure + Clone,
    F: PriorMean<M> + Clone,
{
    /// Starts a builder for the given prior and measure; add levels with
    /// [`level`](BmcQuadratureBuilder::level) or [`levels`](BmcQuadratureBuilder::levels).
    pub fn builder(prior: GpPrior<K, F>, measure: M) -> BmcQuadratureBuilder<K, M, F> {
        BmcQuadratureBuilder::new(prior, measure)
    }
}

impl<K, M, F> BmcQuadrature<K, M, F> {
    /// The prior the plan was built with.
    pub fn prior(&self) -> &GpPrior<K, F> {
        &self.prior
    }

    /// The measure the precomputed weights are for.
    pub fn measure(&self) -> &M {
        &self.measure
    }

    /// The extra diagonal jitter (relative to σf²) the jitter policy added to `Q`; 0 if none.
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// The quadrature weights `w_l = Q_{≤l}⁻¹ z_{≤l}` of level `l` (length `N_l`).
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`].
    pub fn weights(&self, level: usize) -> Result<&[f64]> {
        Ok(&self.weights[self.level_ends.check(level)?].weights)
    }

    /// The f32 copy of [`weights`](Self::weights) for the render-time path.
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`].
    pub fn weights_f32(&self, level: usize) -> Result<&[f32]> {
        Ok(&self.weights[self.level_ends.check(level)?].weights_f32)
    }

    /// The kernel embeddings `z_i = ∫ k(x_i, ω) p(ω) dω` of all directions (raw, not whitened).
    pub fn embeddings(&self) -> &[f64] {
        &self.z
    }

    /// The prior mean's integral `Ī = ∫ f̄ p`.
    pub fn mean_integral(&self) -> DVec3 {
        self.mean_integral
    }

    /// The initial (prior) variance of the integral, `V0 = ∫∫ k p p`.
    ///
    /// # Errors
    /// [`Error::Missing`] if the plan was built `with_variance(false)`.
    pub fn prior_variance(&self) -> Result<f64> {
        self.prior_variance.ok_or(Error::Missing {
            what: "variances (the plan was built with_variance(false))",
        })
    }

    /// The posterior variance of the integral after level `l`, `V_l = V0 − z_{≤l}ᵀ Q_{≤l}⁻¹ z_{≤l}`
    /// (clamped at 0). It does not depend on the sample values.
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`]; [`Error::Missing`] if built `with_variance(false)`.
    pub fn variance(&self, level: usize) -> Result<f64> {
        self.weights[self.level_ends.check(level)?]
            .variance
            .ok_or(Error::Missing {
                what: "variances (the plan was built with_variance(false))",
            })
    }

    /// The 2-norm condition number of `Q` restricted to levels `1..=level` (computed on demand by
    /// an eigen-decomposition, O(N³)).
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`].
    pub fn condition_number(&self, level: usize) -> Result<f64>
    where
        K: Kernel,
    {
        let n = self.level_ends[self.level_ends.check(level)?];
        let kernel = self.prior.kernel();
        let diag = self.prior.noise_variance() + self.jitter * kernel.variance();
        let mut gram = gram_matrix(kernel, &self.directions[..n]);
        for i in 0..n {
            gram[i * n + i] += diag;
        }
        Ok(condition_number(&gram, n))
    }

    /// Bytes of numeric data held by the plan (factor, weights, embeddings, directions).
    pub fn bytes(&self) -> usize {
        let w: usize = self
            .weights
            .iter()
            .map(|w| w.weights.len() * 12 + std::mem::size_of::<LevelWeights>())
            .sum();
        self.factor.bytes()
            + w
            + self.z.len() * 8
            + (self.directions.len() + self.mean_at_points.len()) * 24
            + self.directions32.len() * 12
    }

    /// The level-`l` estimate from f32 RGB samples with the f32 weights: the render-time path
    /// (one pass over the samples, one multiply-add per sample and channel).
    ///
    /// # Errors
    /// As [`Quadrature::estimate_rgb`].
    pub fn estimate_rgb_f32(&self, values: &[glam::Vec3]) -> Result<Estimate<glam::Vec3>> {
        let l = level_for_len(&self.level_ends, values.len())? - 1;
        let w = &self.weights[l];
        let mut acc = glam::Vec3::ZERO;
        for (&wi, &y) in w.weights_f32.iter().zip(values) {
            acc += wi * y;
        }
        let mean = self.offsets[l].as_vec3() + acc;
        if !mean.is_finite() {
            return Err(find_non_finite(values.iter().map(|v| v.as_dvec3())));
        }
        let v = w.variance.unwrap_or(0.0) as f32;
        Ok(Estimate::new(mean, glam::Vec3::splat(v)).with_clamped(w.clamped))
    }

    /// The level-`level` estimate with the radiance lookups fused into the weighted sum (one
    /// pass, no value buffer): the render-time constant-weight path. Sample `i` is looked up at
    /// the world direction `t·d.x + b·d.y + n·d.z` (f32), `d` the plan's `i`-th local direction
    /// and `[t, b, n]` = `frame` (tangent, bitangent, normal, e.g. from
    /// [`Frame`](crate::frame::Frame) as f32); the result equals
    /// [`estimate_rgb_f32`](Self::estimate_rgb_f32) on the same values.
    ///
    /// `radiance` is called once per direction; only if the estimate comes out non-finite is it
    /// called again, direction by direction, to name the first non-finite sample.
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`]; [`Error::NonFiniteSample`] (the first non-finite radiance of
    /// the second pass); [`Error::InvalidParameter`] `values` if every sample is finite but the
    /// f32 sum overflows.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use glam::Vec3;
    /// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
    /// let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
    ///     .level(Sobol::new(HemisphereMap::Cosine).generate(16)?)
    ///     .build()?;
    /// let frame = [Vec3::X, Vec3::Y, Vec3::Z];
    /// let fused = plan.integrate_rgb_f32(1, frame, |w| Vec3::splat(1.0 + w.z))?;
    /// let values: Vec<Vec3> = plan.directions().iter().map(|d| Vec3::splat(1.0 + d.z as f32)).collect();
    /// assert_eq!(fused.mean, plan.estimate_rgb_f32(&values)?.mean);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn integrate_rgb_f32(
        &self,
        level: usize,
        frame: [glam::Vec3; 3],
        mut radiance: impl FnMut(glam::Vec3) -> glam::Vec3,
    ) -> Result<Estimate<glam::Vec3>> {
        let l = self.level_ends.check(level)?;
        let w = &self.weights[l];
        let [t, b, n] = frame;
        // One unchecked pass: a non-finite sample makes the sum non-finite (±inf times a weight is
        // ±inf or NaN, and NaN or ±inf plus anything stays non-finite). Only then a second,
        // checking pass names the first bad sample. Both passes are the same loop, so the radiance
        // closure has a single call site and stays inlined into it.
        let mut checking = false;
        loop {
            let mut acc = glam::Vec3::ZERO;
            for (i, (&wi, &d)) in w.weights_f32.iter().zip(&self.directions32).enumerate() {
                let y = radiance(t * d.x + b * d.y + n * d.z);
                if checking && !y.is_finite() {
                    return Err(non_finite_f32(i, y));
                }
                acc += wi * y;
            }
            let mean = self.offsets[l].as_vec3() + acc;
            if mean.is_finite() {
                let v = w.variance.unwrap_or(0.0) as f32;
                return Ok(Estimate::new(mean, glam::Vec3::splat(v)).with_clamped(w.clamped));
            }
            if checking {
                return Err(find_non_finite(std::iter::empty()));
            }
            checking = true;
        }
    }

    /// A 64-bit checksum over every number the plan holds (directions, level ends, the factor —
    /// through a fixed probe solve —, embeddings, weights in f64 and f32, variances, offsets),
    /// computed at build. A serialised plan is rejected on load if it does not match.
    #[must_use]
    pub fn checksum(&self) -> u64 {
        self.checksum
    }

    /// Recomputes the checksum from the content.
    pub(crate) fn compute_checksum(&self) -> u64 {
        let mut h = KeyHasher::new(0x706c_616e);
        for d in &self.directions {
            h.write_dvec3(*d);
        }
        for &e in self.level_ends.iter() {
            h.write_u64(e as u64);
        }
        // The factor's entries are private to `linalg`: hash a fixed forward + backward probe
        // solve, which depends on every entry of L.
        let n = self.directions.len();
        let mut probe: Vec<f64> = (0..n)
            .map(|i| 1.0 + ((i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 40) as f64 * 1e-7)
            .collect();
        self.factor.forward_from(&mut probe, 0);
        probe.iter().for_each(|&v| h.write_f64(v));
        self.factor.backward(&mut probe);
        probe.iter().for_each(|&v| h.write_f64(v));
        h.write_f64(self.factor.log_det(n));
        h.write_f64(self.jitter);
        h.write_f64(self.diagonal);
        self.z.iter().for_each(|&v| h.write_f64(v));
        self.mean_at_points.iter().for_each(|&v| h.write_dvec3(v));
        h.write_dvec3(self.mean_integral);
        h.write_f64(self.prior_variance.unwrap_or(f64::NAN));
        h.write_u64(u64::from(self.prior_variance.is_some()));
        for w in &self.weights {
            w.weights.iter().for_each(|&v| h.write_f64(v));
            w.weights_f32
                .iter()
                .for_each(|&v| h.write_u64(u64::from(v.to_bits())));
            h.write_f64(w.variance.unwrap_or(f64::NAN));
            h.write_u64(u64::from(w.variance.is_some()));
        }
        self.offsets.iter().for_each(|&v| h.write_dvec3(v));
        h.finish()
    }

    pub(crate) fn factor(&self) -> &LowerFactor {
        &self.factor
    }

    pub(crate) fn mean_at_points(&self) -> &[DVec3] {
        &self.mean_at_points
    }

    pub(crate) fn level_ends(&self) -> &LevelEnds {
        &self.level_ends
    }

    /// `‖L⁻¹ r_c‖² = r_cᵀ Q⁻¹ r_c` per channel for the residuals `r = Y − F̄` of the first
    /// `values.len()` directions (one 3-channel mat-vec with the plan's inverse factor; the
    /// calibration hook, THEORY §11.5).
    pub(crate) fn residual_quad_form(&self, values: &[DVec3]) -> DVec3 {
        let mean = &self.mean_at_points;
        DVec3::from_array(
            self.factor
                .inverse_norm2(values.len(), |j| (values[j] - mean[j]).to_array()),
        )
    }

    /// [`Quadrature::scale_statistics`] for a given posterior variance `v` (at the plan's σf²) of
    /// the level that `values` completes: the hook for view-dependent measures, whose `V_l` is not
    /// stored in the plan — pass the `variance` (and `variance_clamped`) of the estimate that
    /// [`estimate_view`](Self::estimate_view) or [`GlossyPlan::render`] returned (built with
    /// variances). The residuals are taken against the plan's prior mean at its directions.
    ///
    /// # Errors
    /// [`Error::LengthMismatch`] if the length is not a level end; [`Error::NonFiniteSample`].
    pub fn scale_statistics_for(
        &self,
        v: f64,
        clamped: bool,
        values: &[DVec3],
    ) -> Result<ScaleStatistics> {
        level_for_len(&self.level_ends, values.len())?;
        if !values.iter().all(|v| v.is_finite()) {
            return Err(find_non_finite(values.iter().copied()));
        }
        Ok(ScaleStatistics {
            samples: values.len(),
            quad_form: self.residual_quad_form(values),
            variance: v,
            variance_clamped: clamped,
        })
    }

    /// Maximum-likelihood rescaling of the posterior standard deviation from the samples:
    /// `σ̂f²_c = σf² |L⁻¹ r_c|² / N` (THEORY §5.2), `std_c = √(V_l σ̂f²_c / σf²)`.
    pub(crate) fn scaled_std_for(&self, v: f64, values: &[DVec3]) -> Option<DVec3> {
        let s = self.scale_statistics_for(v, false, values).ok()?;
        let out = (s.quad_form * (v / s.samples as f64))
            .max(DVec3::ZERO)
            .map(f64::sqrt);
        out.is_finite().then_some(out)
    }
}

impl<K, M, F> Quadrature for BmcQuadrature<K, M, F>
where
    K: Send + Sync,
    M: Send + Sync,
    F: Send + Sync,
{
    fn directions(&self) -> &[DVec3] {
        &self.directions
    }

    fn num_levels(&self) -> usize {
        self.level_ends.len()
    }

    fn level_end(&self, level: usize) -> usize {
        self.level_ends.end(level)
    }

    fn estimate_rgb(&self, values: &[DVec3]) -> Result<Estimate<DVec3>> {
        let l = level_for_len(&self.level_ends, values.len())? - 1;
        let w = &self.weights[l];
        let mut acc = DVec3::ZERO;
        for (&wi, &y) in w.weights.iter().zip(values) {
            acc += wi * y;
        }
        let mean = self.offsets[l] + acc;
        if !mean.is_finite() {
            return Err(find_non_finite(values.iter().copied()));
        }
        Ok(Estimate::new(mean, DVec3::splat(w.variance.unwrap_or(0.0))).with_clamped(w.clamped))
    }

    fn estimate(&self, values: &[f64]) -> Result<Estimate<f64>> {
        let l = level_for_len(&self.level_ends, values.len())? - 1;
        let w = &self.weights[l];
        let acc: f64 = w.weights.iter().zip(values).map(|(a, b)| a * b).sum();
        let mean = self.offsets[l].x + acc;
        if !mean.is_finite() {
            return Err(find_non_finite(values.iter().map(|&v| DVec3::splat(v))));
        }
        Ok(Estimate::new(mean, w.variance.unwrap_or(0.0)).with_clamped(w.clamped))
    }

    fn scaled_std_dev(&self, values: &[DVec3]) -> Option<DVec3> {
        let l = level_for_len(&self.level_ends, values.len()).ok()? - 1;
        self.scaled_std_for(self.weights[l].variance?, values)
    }

    fn scale_statistics(&self, values: &[DVec3]) -> Result<ScaleStatistics> {
        let w = &self.weights[level_for_len(&self.level_ends, values.len())? - 1];
        let v = w.variance.ok_or(Error::Missing {
            what: "variances (the plan was built with_variance(false))",
        })?;
        self.scale_statistics_for(v, w.clamped, values)
    }
}

/// The error for sample `index` with the non-finite f32 value `y` (cold: only on bad input).
#[cold]
#[inline(never)]
fn non_finite_f32(index: usize, y: glam::Vec3) -> Error {
    let value = y
        .to_array()
        .into_iter()
        .find(|c| !c.is_finite())
        .unwrap_or(f32::NAN);
    Error::NonFiniteSample {
        index,
        value: f64::from(value),
    }
}

// Keep the trait bounds used by the view path in one place.
#[allow(dead_code)]
fn _assert_send_sync() {
    fn is<T: Send + Sync>() {}
    is::<BmcQuadrature<SeKernel, SgMeasure, ConstantMean>>();
}

//! The run-time path for view-dependent measures: per shading point, the embeddings of each level
//! are computed as they are needed and whitened against the precomputed joint factor, which is the
//! paper's level-2 reuse `z2 = SGI − K21 (Q1⁻¹ z1)` in triangular form.

use glam::DVec3;

use super::BmcQuadrature;
use crate::error::{Error, Result};
use crate::estimate::{find_non_finite, level_for_len, Estimate, Quadrature};
use crate::measure::{KernelEmbedding, Measure};
use crate::prior::PriorMean;

/// Per-shading-point state of a view-dependent BMC estimate (e.g. a glossy lobe whose axis
/// follows the view).
///
/// It holds the raw and whitened embeddings of the levels computed so far (`N_l` values each), the
/// prior mean's integral for this measure, and scratch for the weights: the state carried between
/// levels is `ẑ_{≤l}` (THEORY §4.4) — no positions, no matrix. Reuse one `ViewState` per thread
/// across shading points: after the first use nothing is allocated.
///
/// Cost per shading point: level 1, `n1` SG integrals + `n1²/2` (forward) + `n1²/2` (weights);
/// level `l`, `n_l` SG integrals + `n_l·N_{l−1} + n_l²/2` (the reuse: only the new rows of the
/// forward substitution) + `N_l²/2` for the final weights; then one dot product per channel.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use glam::DVec3;
/// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.1));
/// let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
///     .levels(Sobol::new(HemisphereMap::Uniform).levels(&[16, 16])?)
///     .build()?;
/// // A glossy lobe for this shading point (axis = mirror direction of the view).
/// let lobe = SphericalGaussian::new(DVec3::new(0.6, 0.0, 0.8), 30.0, 1.0)?;
/// let mut state = ViewState::new(false);
/// plan.begin_view(&SgMeasure::glossy(lobe), &mut state)?;
/// let y1 = vec![DVec3::ONE; plan.level_end(1)];
/// let e1 = plan.estimate_view(&mut state, &y1)?;
/// plan.refine_view(&mut state)?; // level 2 reuses level 1's whitened embeddings
/// let y2 = vec![DVec3::ONE; plan.level_end(2)];
/// let e2 = plan.estimate_view(&mut state, &y2)?;
/// let mass = SgMeasure::glossy(lobe).mass(); // the exact integral of radiance 1
/// assert!((e2.mean.x - mass).abs() < (e1.mean.x - mass).abs().max(1e-9 * mass));
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Debug)]
pub struct ViewState<M = crate::measure::SgMeasure> {
    measure: Option<M>,
    z: Vec<f64>,
    pub(super) zhat: Vec<f64>,
    w: Vec<f64>,
    level: usize,
    pub(super) mean_integral: DVec3,
    with_variance: bool,
    prior_variance: Option<f64>,
    /// Checksum of the plan that began this state: a state is only valid with that plan.
    plan: u64,
}

impl<M: Clone> Clone for ViewState<M> {
    fn clone(&self) -> Self {
        let mut out = Self::new(self.with_variance);
        out.clone_from(self);
        out
    }

    /// Reuses this state's buffers (and its measure's, e.g. [`SgMeasure`]'s terms): copying a
    /// level-1 state to refine it allocates nothing once the buffers have grown.
    ///
    /// [`SgMeasure`]: crate::measure::SgMeasure
    fn clone_from(&mut self, source: &Self) {
        self.measure.clone_from(&source.measure);
        self.z.clone_from(&source.z);
        self.zhat.clone_from(&source.zhat);
        self.w.clone_from(&source.w);
        self.level = source.level;
        self.mean_integral = source.mean_integral;
        self.with_variance = source.with_variance;
        self.prior_variance = source.prior_variance;
        self.plan = source.plan;
    }
}

impl<M> Default for ViewState<M> {
    /// As [`ViewState::new`]`(false)`.
    fn default() -> Self {
        Self::new(false)
    }
}

impl<M> ViewState<M> {
    /// An empty state; `with_variance` makes estimates carry the posterior variance, which costs
    /// one double integral `V0` per shading point (skip it unless the variance is used).
    ///
    /// The variance `V_l = V0 − |ẑ|²` is a difference of nearly equal numbers: its relative
    /// error is ≈ ε · V0/V_l for embeddings accurate to ε (1e-12 with either
    /// [`Route`](crate::hemisphere::Route)).
    #[must_use]
    pub fn new(with_variance: bool) -> Self {
        Self {
            measure: None,
            z: Vec::new(),
            zhat: Vec::new(),
            w: Vec::new(),
            level: 0,
            mean_integral: DVec3::ZERO,
            with_variance,
            prior_variance: None,
            plan: 0,
        }
    }

    /// The number of levels whose embeddings are computed.
    #[must_use]
    pub fn level(&self) -> usize {
        self.level
    }

    /// The raw embeddings `z_i` computed so far.
    #[must_use]
    pub fn embeddings(&self) -> &[f64] {
        &self.z
    }
}

impl<K, M, F> BmcQuadrature<K, M, F>
where
    K: KernelEmbedding<M> + Clone,
    M: Measure + Clone,
    F: PriorMean<M> + Clone,
{
    /// Starts a shading point with its own measure: computes level 1's embeddings for `measure`
    /// and whitens them. The plan's precomputed factor is reused; its build measure is ignored.
    ///
    /// # Errors
    /// None today; the `Result` leaves room for validating the measure.
    pub fn begin_view(&self, measure: &M, state: &mut ViewState<M>) -> Result<()> {
        self.begin_view_owned(measure.clone(), state)
    }

    /// As [`begin_view`](Self::begin_view), taking the measure by value (no clone: the render
    /// paths build a fresh measure per shading point and move it in).
    ///
    /// # Errors
    /// As [`begin_view`](Self::begin_view).
    pub fn begin_view_owned(&self, measure: M, state: &mut ViewState<M>) -> Result<()> {
        state.z.clear();
        state.zhat.clear();
        state.level = 0;
        state.mean_integral = self.prior().mean().integral(&measure);
        state.prior_variance = if state.with_variance {
            Some(self.prior().kernel().kernel_variance(&measure))
        } else {
            None
        };
        state.measure = Some(measure);
        state.plan = self.checksum();
        self.refine_view(state)
    }

    /// The state's measure, if the state was begun by this plan.
    fn view_measure<'s>(&self, state: &'s ViewState<M>) -> Result<&'s M> {
        let m = state.measure.as_ref().ok_or(Error::Missing {
            what: "a view measure (call begin_view first)",
        })?;
        if state.plan != self.checksum() {
            return Err(Error::PlanMismatch {
                reason: "the view state was begun by another plan".to_owned(),
            });
        }
        Ok(m)
    }

    /// `w = L_{≤l}⁻ᵀ ẑ_{≤l}` into the state's scratch.
    fn solve_view_weights(&self, state: &mut ViewState<M>) -> usize {
        let n = self.level_end(state.level);
        self.factor().unwhiten(&state.zhat[..n], &mut state.w);
        n
    }

    /// Extends the state by the next level: `n_l` new embeddings, and only the new rows of the
    /// forward substitution, `ẑ_l = L_ll⁻¹ (z_l − L_{l,<l} ẑ_{<l})`.
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`] if every level is already computed; [`Error::Missing`] if
    /// [`begin_view`](Self::begin_view) was not called; [`Error::PlanMismatch`] if another plan
    /// began the state.
    pub fn refine_view(&self, state: &mut ViewState<M>) -> Result<()> {
        self.view_measure(state)?;
        let levels = self.level_ends().len();
        if state.level >= levels {
            return Err(Error::LevelOutOfRange {
                level: state.level + 1,
                levels,
            });
        }
        let start = self.level_end(state.level);
        let end = self.level_end(state.level + 1);
        let kernel = self.prior().kernel();
        let ViewState {
            measure, z, zhat, ..
        } = state;
        let measure = measure.as_ref().expect("checked by view_measure");
        kernel.kernel_means(measure, &self.directions()[start..end], z);
        zhat.resize(end, 0.0);
        self.factor().whiten_from(z, zhat, start);
        state.level += 1;
        Ok(())
    }

    /// The quadrature weights `w = Q_{≤l}⁻¹ z_{≤l}` of the state's current level `l` for its view
    /// measure (one backward substitution of the whitened embeddings), written into the state's
    /// scratch and returned. An estimate is `Ī + Σ_i w_i (Y_i − f̄(x_i))`.
    ///
    /// # Errors
    /// [`Error::Missing`] without [`begin_view`](Self::begin_view); [`Error::PlanMismatch`] if
    /// another plan began the state.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
    /// let m = SgMeasure::diffuse(1.0)?;
    /// let plan = BmcQuadrature::builder(prior, m.clone())
    ///     .level(Sobol::new(HemisphereMap::Uniform).generate(16)?)
    ///     .build()?;
    /// let mut state = ViewState::new(false);
    /// plan.begin_view(&m, &mut state)?;
    /// let w = plan.view_weights(&mut state)?.to_vec();
    /// assert!((w[0] - plan.weights(1)?[0]).abs() < 1e-12);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn view_weights<'s>(&self, state: &'s mut ViewState<M>) -> Result<&'s [f64]> {
        self.view_measure(state)?;
        self.solve_view_weights(state);
        Ok(&state.w)
    }

    /// The estimate at the state's current level from `values.len() == level_end(level)` samples.
    ///
    /// # Errors
    /// [`Error::LengthMismatch`] if the values do not match the state's level;
    /// [`Error::NonFiniteSample`] for NaN/inf values; [`Error::Missing`] without `begin_view`;
    /// [`Error::PlanMismatch`] if another plan began the state.
    pub fn estimate_view(
        &self,
        state: &mut ViewState<M>,
        values: &[DVec3],
    ) -> Result<Estimate<DVec3>> {
        self.view_measure(state)?;
        let n = self.level_end(state.level);
        if values.len() != n {
            return Err(Error::LengthMismatch {
                what: "sample values for the view state's level",
                expected: n,
                found: values.len(),
            });
        }
        debug_assert_eq!(level_for_len(self.level_ends(), n).ok(), Some(state.level));
        self.solve_view_weights(state);
        let mut acc = state.mean_integral;
        for ((&wi, &y), &m) in state.w.iter().zip(values).zip(self.mean_at_points()) {
            acc += wi * (y - m);
        }
        if !acc.is_finite() {
            return Err(find_non_finite(values.iter().copied()));
        }
        let raw = state.prior_variance.map_or(0.0, |v0| {
            v0 - state.zhat[..n].iter().map(|x| x * x).sum::<f64>()
        });
        Ok(Estimate::new(acc, DVec3::splat(raw.max(0.0))).with_clamped(raw < 0.0))
    }
}

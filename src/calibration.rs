//! Calibrated error bars from a shading point's own samples (THEORY §11.5).
//!
//! With fixed hyperparameters the BMC posterior variance `V = V0 − zᵀQ⁻¹z` does not look at the
//! sample values. Write the kernel as `σf² k̃` (the noise as `σf² η`), so that `Q = σf² Q̃` and
//! `V = σf² Ṽ`; the estimate `Î` does not depend on σf². This module re-estimates σf² per
//! shading point from the residuals `r = Y − F̄` through the quadratic form
//! `q = rᵀQ⁻¹r = ‖L⁻¹ r‖²` (one forward substitution with the plan's factor `L`, `n²/2`
//! multiply-adds per channel), in units of the plan's σf²:
//!
//! * **ML** scale: `σ̂f² / σf² = q / n`, Gaussian `I ~ N(Î, V q / n)` (what
//!   [`Quadrature::scaled_std_dev`] returns);
//! * **marginalised** under a conjugate inverse-gamma prior `τ = σf²_true / σf² ~ IG(α, β)`
//!   ([`ScalePrior`]): `τ | Y ~ IG(α + n/2, β + q/2)` and the integral's marginal posterior is a
//!   **Student-t** `I | Y ~ t_ν(Î, s²)`, `ν = 2α + n`, `s² = V (2β + q) / (2α + n)`. The
//!   non-informative limit `α, β → 0` (the default [`Calibrator`]) gives `ν = n`,
//!   `s² = V q / n`: the ML scale with Student-t tails. Under the GP model the pivot `(I − Î)/s`
//!   is exactly `t_ν` whatever the true σf², so its intervals are calibrated for GP draws;
//! * **REML** with a GLS constant mean ([`Calibrator::calibrate_gls`]): the constant is
//!   estimated per shading point, `ν = 2α + n − 1`, and `q` is the GLS-projected quadratic
//!   form (THEORY §2 item 3, §11.5).
//!
//! What it assumes: the GP's *shape* (ℓ, η, the prior mean) is right and only its amplitude is
//! unknown. On real environment maps the model is misspecified (a hemisphere whose samples miss
//! a sun has small residuals but a large error), so coverage must be measured:
//! `cargo run --release --example calibration` and `docs/calibration.md`.
//! [`ScalePrior::fit`] learns the inverse-gamma prior across shading points (empirical Bayes), and
//! [`Calibrator::fit_held_out`] additionally fits an inflation factor on held-out references, so
//! that the σ of one shading point borrows strength from the others.
//!
//! # Example
//! ```
//! use adaptive_bmc::prelude::*;
//! use adaptive_bmc::calibration::Calibrator;
//! let env = SgMixture::random(3, 6, (1.0, 10.0));
//! let measure = SgMeasure::diffuse(1.0)?;
//! let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
//! let plan = BmcQuadrature::builder(prior, measure.clone())
//!     .level(Sobol::new(HemisphereMap::Uniform).generate(40)?)
//!     .build()?;
//! let frame = Frame::default();
//! let values: Vec<_> = plan.directions().iter().map(|&d| env.value(frame.to_world(d))).collect();
//! let est = Calibrator::default().calibrate(&plan, &values)?;
//! assert_eq!(est.dof, Some(40.0)); // Student-t with n degrees of freedom
//! let (lo, hi) = est.credible_interval(0.95)?;
//! assert!(lo.x < est.mean.x && est.mean.x < hi.x);
//! # Ok::<(), adaptive_bmc::Error>(())
//! ```

use glam::DVec3;

use crate::envprior::MixtureControlVariate;
use crate::error::{Error, Result};
use crate::estimate::{find_non_finite, Estimate, Quadrature};
use crate::hyper::{fibonacci_sphere, TrainingSet};
use crate::measure::{Measure, SgMeasure};
use crate::points::{PointSet, SampleDensity};
use crate::quadrature::BmcQuadrature;
use crate::refine::LUMINANCE;

/// What a calibrated σ needs from one shading point's samples (see
/// [`Quadrature::scale_statistics`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ScaleStatistics {
    /// The number of samples `n` of the level.
    pub samples: usize,
    /// `q_c = r_cᵀ Q⁻¹ r_c = ‖L⁻¹ r_c‖²` per channel, with `Q` at the plan's σf²
    /// (`q_c / n` is the ML estimate of σf² relative to the plan's).
    pub quad_form: DVec3,
    /// The posterior variance `V_l` of the integral at the plan's σf² (clamped at 0).
    pub variance: f64,
    /// Whether `V_l` was negative before the clamp (then the σ carries no information).
    pub variance_clamped: bool,
}

/// A conjugate inverse-gamma prior `IG(α, β)` on the ratio `τ = σf²_true / σf²` of the signal
/// variance to the plan's (`α = β = 0` is the non-informative limit).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ScalePrior {
    alpha: f64,
    beta: f64,
}

impl ScalePrior {
    /// The non-informative limit `α = β = 0` (`ν = n`, `s² = V q / n`).
    pub const NON_INFORMATIVE: Self = Self {
        alpha: 0.0,
        beta: 0.0,
    };

    /// `IG(alpha, beta)`: prior mean `β/(α−1)` of τ for `α > 1`; `2α` pseudo-samples of prior
    /// residual scale `β/α`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if either is negative or not finite, or exactly one is 0.
    pub fn new(alpha: f64, beta: f64) -> Result<Self> {
        for (name, v) in [("alpha", alpha), ("beta", beta)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidParameter {
                    name,
                    value: v,
                    reason: "must be finite and >= 0",
                });
            }
        }
        if (alpha == 0.0) != (beta == 0.0) {
            return Err(Error::InvalidParameter {
                name: if alpha == 0.0 { "alpha" } else { "beta" },
                value: 0.0,
                reason: "alpha and beta are both 0 (non-informative) or both > 0",
            });
        }
        Ok(Self { alpha, beta })
    }

    /// The shape α.
    #[must_use]
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The scale β (in units of the plan's σf²).
    #[must_use]
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Empirical Bayes across shading points: the `(α, β)` that maximise the marginal likelihood
    /// of the quadratic forms `q_i` (each `q_i | τ_i ~ τ_i χ²_n`, `τ_i ~ IG(α, β)`, so `q_i` is a
    /// scaled beta-prime variable):
    /// `Σ_i [α ln β − ln Γ(α) + ln Γ(α + n/2) − (α + n/2) ln(β + q_i/2)]`, maximised over
    /// `ln α ∈ [−6, 10]` (golden section) with β solved exactly for each α. Pass the `q` of many
    /// shading points (one per channel and point) from a plan with `n` samples.
    ///
    /// # Errors
    /// [`Error::Empty`] for no forms; [`Error::InvalidParameter`] for `n == 0` or a negative or
    /// non-finite form, or if every form is 0.
    pub fn fit(quad_forms: &[f64], samples: usize) -> Result<Self> {
        if quad_forms.is_empty() {
            return Err(Error::Empty {
                what: "quadratic forms",
            });
        }
        if samples == 0 {
            return Err(Error::InvalidParameter {
                name: "samples",
                value: 0.0,
                reason: "need at least one sample per shading point",
            });
        }
        if let Some(&q) = quad_forms.iter().find(|q| !(q.is_finite() && **q >= 0.0)) {
            return Err(Error::InvalidParameter {
                name: "quad_forms",
                value: q,
                reason: "quadratic forms are finite and >= 0",
            });
        }
        let half_q: Vec<f64> = quad_forms.iter().map(|q| 0.5 * q).collect();
        let mean_half_q = half_q.iter().sum::<f64>() / half_q.len() as f64;
        if mean_half_q <= 0.0 {
            return Err(Error::InvalidParameter {
                name: "quad_forms",
                value: 0.0,
                reason: "every quadratic form is 0 (no residual to learn a scale from)",
            });
        }
        let h = 0.5 * samples as f64;
        let m = half_q.len() as f64;
        // For fixed α the optimal β solves m α / β = (α + h) Σ 1/(β + q_i/2) (one root).
        let beta_for = |alpha: f64| -> f64 {
            let g = |b: f64| {
                m * alpha / b - (alpha + h) * half_q.iter().map(|x| 1.0 / (b + x)).sum::<f64>()
            };
            let (mut lo, mut hi) = (mean_half_q * 1e-12, mean_half_q * 1e-12);
            while g(hi) > 0.0 && hi < mean_half_q * 1e15 {
                lo = hi;
                hi *= 4.0;
            }
            for _ in 0..200 {
                let mid = (lo * hi).sqrt();
                if g(mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
                if hi / lo < 1.0 + 1e-12 {
                    break;
                }
            }
            (lo * hi).sqrt()
        };
        let profile = |log_alpha: f64| -> f64 {
            let a = log_alpha.exp();
            let b = beta_for(a);
            m * (a * b.ln() - libm::lgamma(a) + libm::lgamma(a + h))
                - (a + h) * half_q.iter().map(|x| (b + x).ln()).sum::<f64>()
        };
        let log_alpha = golden_max(profile, -6.0, 10.0, 1e-6);
        let alpha = log_alpha.exp();
        Self::new(alpha, beta_for(alpha))
    }
}

/// Golden-section maximisation of a unimodal `f` on `[a, b]`.
fn golden_max(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64, tol: f64) -> f64 {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut c, mut d) = (b - g * (b - a), a + g * (b - a));
    let (mut fc, mut fd) = (f(c), f(d));
    while b - a > tol {
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    0.5 * (a + b)
}

/// Turns a plan's estimate and the residuals' quadratic form into a calibrated Student-t
/// estimate (module docs): `ν = 2α + n` (`− 1` with a GLS mean), per channel
/// `s_c² = c² · V (2β + q_c) / ν`, with `c` an inflation factor (1 unless fitted by
/// [`fit_held_out`](Self::fit_held_out)); with a pooling exponent `γ ≠ 1` the scale is
/// `c · s_c · (s_c / s̄_c)^(γ − 1)` instead ([`with_pooling`](Self::with_pooling)).
///
/// The default is the non-informative prior without inflation or pooling: exact for draws from
/// the GP.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Calibrator {
    prior: ScalePrior,
    inflation: f64,
    /// The pooling exponent γ (1: the point's own scale).
    pooling: f64,
    /// The typical scale `s̄_c` per channel the point's scale is pooled towards.
    pool_scale: DVec3,
}

impl Default for Calibrator {
    fn default() -> Self {
        Self::new(ScalePrior::NON_INFORMATIVE)
    }
}

/// One held-out shading point for [`Calibrator::fit_held_out`]: the plan's estimate there, its
/// scale statistics and an accurate reference value of the integral.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeldOut {
    /// The plan's estimate (only `mean` is used).
    pub estimate: Estimate<DVec3>,
    /// Its scale statistics.
    pub stats: ScaleStatistics,
    /// The reference value of the integral.
    pub reference: DVec3,
}

/// The minimum number of samples a calibrated σ needs: with the non-informative prior the scale
/// rests on `n` (ML) or `n − 1` (REML) residual degrees of freedom, and at least 2 are required.
pub const MIN_DOF: f64 = 2.0;

impl Calibrator {
    /// A calibrator with an inverse-gamma prior on σf² (no inflation).
    #[must_use]
    pub fn new(prior: ScalePrior) -> Self {
        Self {
            prior,
            inflation: 1.0,
            pooling: 1.0,
            pool_scale: DVec3::ZERO,
        }
    }

    /// The same calibrator with partial pooling of the per-point scale towards a typical scale:
    /// `s_c ↦ s_c · (s_c / s̄_c)^(γ − 1)` before the inflation (`γ = 1`: the point's own scale,
    /// `γ = 0`: the same scale `s̄_c` at every point; the luminance path pools towards
    /// `w · s̄`). [`fit_held_out`](Self::fit_held_out) fits γ with `s̄` the geometric mean of the
    /// held-out scales.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] unless `exponent ∈ [0, 2]` and every `scale` entry is finite
    /// and > 0.
    pub fn with_pooling(mut self, exponent: f64, scale: DVec3) -> Result<Self> {
        if !(exponent.is_finite() && (0.0..=2.0).contains(&exponent)) {
            return Err(Error::InvalidParameter {
                name: "pooling exponent",
                value: exponent,
                reason: "must be in [0, 2]",
            });
        }
        if let Some(&v) = scale
            .to_array()
            .iter()
            .find(|v| !(v.is_finite() && **v > 0.0))
        {
            return Err(Error::InvalidParameter {
                name: "pooling scale",
                value: v,
                reason: "must be finite and > 0",
            });
        }
        self.pooling = exponent;
        self.pool_scale = scale;
        Ok(self)
    }

    /// The pooling exponent γ (1 without pooling).
    #[must_use]
    pub fn pooling(&self) -> f64 {
        self.pooling
    }

    /// The same calibrator with every σ multiplied by `factor`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] unless `factor` is finite and > 0.
    pub fn with_inflation(mut self, factor: f64) -> Result<Self> {
        if !(factor.is_finite() && factor > 0.0) {
            return Err(Error::InvalidParameter {
                name: "inflation",
                value: factor,
                reason: "must be finite and > 0",
            });
        }
        self.inflation = factor;
        Ok(self)
    }

    /// The scale prior.
    #[must_use]
    pub fn prior(&self) -> ScalePrior {
        self.prior
    }

    /// The inflation factor `c`.
    #[must_use]
    pub fn inflation(&self) -> f64 {
        self.inflation
    }

    /// The degrees of freedom `2α + n − mean_dof` and the per-channel squared scale, pooled
    /// towards `pool_scale` (per entry).
    fn student_t(
        &self,
        samples: usize,
        mean_dof: usize,
        quad_form: DVec3,
        variance: f64,
        pool_scale: DVec3,
    ) -> Result<(f64, DVec3)> {
        let resid = samples.saturating_sub(mean_dof);
        if (resid as f64) < MIN_DOF {
            return Err(Error::TooFewSamples {
                what: "a calibrated standard deviation (residual degrees of freedom)",
                needed: MIN_DOF as usize + mean_dof,
                found: samples,
            });
        }
        let nu = 2.0 * self.prior.alpha + resid as f64;
        let mut s2 =
            ((quad_form + DVec3::splat(2.0 * self.prior.beta)) * (variance / nu)).max(DVec3::ZERO);
        if self.pooling != 1.0 {
            for c in 0..3 {
                let bar2 = pool_scale[c] * pool_scale[c];
                if s2[c] > 0.0 && bar2 > 0.0 {
                    s2[c] *= (s2[c] / bar2).powf(self.pooling - 1.0);
                }
            }
        }
        Ok((nu, s2 * (self.inflation * self.inflation)))
    }

    /// The calibrated estimate from a plan's estimate and the statistics of the same samples:
    /// the mean is kept, `variance` becomes the squared Student-t scale and `dof` is set.
    ///
    /// # Errors
    /// [`Error::TooFewSamples`] if `stats.samples < 2`.
    pub fn apply(
        &self,
        estimate: Estimate<DVec3>,
        stats: &ScaleStatistics,
    ) -> Result<Estimate<DVec3>> {
        let (nu, s2) = self.student_t(
            stats.samples,
            0,
            stats.quad_form,
            stats.variance,
            self.pool_scale,
        )?;
        Ok(Estimate {
            mean: estimate.mean,
            variance: s2,
            dof: Some(nu),
            variance_clamped: estimate.variance_clamped || stats.variance_clamped,
        })
    }

    /// The level estimate of `quadrature` from `values` with a calibrated Student-t σ: one
    /// [`Quadrature::estimate_rgb`] plus one [`Quadrature::scale_statistics`].
    ///
    /// # Errors
    /// As [`Quadrature::estimate_rgb`]; [`Error::Missing`] for a quadrature without a GP posterior
    /// (QMC) or a plan built `with_variance(false)`; [`Error::TooFewSamples`] for fewer than 2
    /// samples.
    pub fn calibrate<Q: Quadrature + ?Sized>(
        &self,
        quadrature: &Q,
        values: &[DVec3],
    ) -> Result<Estimate<DVec3>> {
        let estimate = quadrature.estimate_rgb(values)?;
        let stats = quadrature.scale_statistics(values)?;
        self.apply(estimate, &stats)
    }

    /// The calibrated σ from a refinement criterion's view: the plan's estimate (whose `variance`
    /// is `V_l`) and the ML-rescaled std `√(V_l q / n)` of [`Quadrature::scaled_std_dev`].
    pub(crate) fn apply_ml_std(
        &self,
        estimate: &Estimate<DVec3>,
        ml_std: DVec3,
        samples: usize,
    ) -> Result<Estimate<DVec3>> {
        let v = estimate.variance.x;
        let q = if v > 0.0 {
            ml_std * ml_std * (samples as f64 / v)
        } else {
            DVec3::ZERO
        };
        let stats = ScaleStatistics {
            samples,
            quad_form: q,
            variance: v,
            variance_clamped: estimate.variance_clamped,
        };
        self.apply(*estimate, &stats)
    }

    /// GLS estimate with a REML σ: the plan's prior mean plus a constant estimated per shading
    /// point by generalised least squares (flat prior), so that the weights integrate constants
    /// exactly: `f̂ = 1ᵀQ⁻¹r / 1ᵀQ⁻¹1`, `Î = Î_plan + f̂ (P − Σ w)`,
    /// `V_GLS = V + (P − Σ w)² / 1ᵀQ⁻¹1`, and the scale from the projected quadratic form
    /// `rᵀQ⁻¹r − (1ᵀQ⁻¹r)² / 1ᵀQ⁻¹1` with `ν = 2α + n − 1` (REML). Costs one more forward
    /// substitution (of the ones vector) than [`calibrate`](Self::calibrate).
    ///
    /// # Errors
    /// As [`calibrate`](Self::calibrate) (at least 3 samples).
    pub fn calibrate_gls<K, M, F>(
        &self,
        plan: &BmcQuadrature<K, M, F>,
        values: &[DVec3],
    ) -> Result<Estimate<DVec3>>
    where
        K: Send + Sync,
        M: Measure + Send + Sync,
        F: Send + Sync,
    {
        let estimate = plan.estimate_rgb(values)?;
        let stats = plan.scale_statistics(values)?;
        let n = values.len();
        let factor = plan.factor();
        let mut u = vec![1.0; n];
        factor.forward_from(&mut u, 0);
        let uu: f64 = u.iter().map(|x| x * x).sum();
        let mut cross = DVec3::ZERO;
        let mut r = vec![0.0; n];
        for c in 0..3 {
            for (i, ri) in r.iter_mut().enumerate() {
                *ri = values[i][c] - plan.mean_at_points()[i][c];
            }
            factor.forward_from(&mut r, 0);
            cross[c] = r.iter().zip(&u).map(|(a, b)| a * b).sum();
        }
        let level = crate::estimate::level_for_len(plan.level_ends(), n)?;
        let gap = plan.measure().mass() - plan.weights(level)?.iter().sum::<f64>();
        let f_hat = cross / uu;
        let mean = estimate.mean + f_hat * gap;
        if !mean.is_finite() {
            return Err(find_non_finite(values.iter().copied()));
        }
        let q = (stats.quad_form - cross * cross / uu).max(DVec3::ZERO);
        let v = stats.variance + gap * gap / uu;
        let (nu, s2) = self.student_t(n, 1, q, v, self.pool_scale)?;
        Ok(Estimate {
            mean,
            variance: s2,
            dof: Some(nu),
            variance_clamped: estimate.variance_clamped,
        })
    }

    /// The calibrated estimate of the **luminance** integral `I_Y = Σ_c w_c I_c` only
    /// (`w` = [`LUMINANCE`], Rec. 709): what a refinement decision or an error map needs, at a
    /// third of the triangular solves of [`calibrate`](Self::calibrate). The residuals are
    /// combined first, `r_Y = w · (Y − F̄)`, and `q_Y = ‖L⁻¹ r_Y‖²` is one dense mat-vec with the
    /// plan's inverse factor (`n²/2` independent multiply-adds that vectorise; `L⁻¹` is computed
    /// on the first call and kept with the plan's factor, `n³/6` multiply-adds once).
    ///
    /// What it assumes: the luminance `w · f` of the radiance is a GP with the plan's kernel
    /// shape and an unknown amplitude. That holds whenever the three channels are GPs with the
    /// plan's kernel, whatever their amplitudes and cross-correlation (a linear combination of
    /// such GPs is one), so under the model `(I_Y − Î_Y)/s_Y` is exactly `t_ν`, `ν = 2α + n`,
    /// `s_Y² = c² · V (2β + q_Y) / ν`. The scale prior's `β` and the inflation `c` are used as
    /// fitted on the channels (in units of the plan's σf²): exact for the non-informative
    /// default; a fitted calibrator treats the luminance as one more channel.
    ///
    /// # Errors
    /// As [`Quadrature::estimate_rgb`]; [`Error::Missing`] for a plan built
    /// `with_variance(false)`; [`Error::TooFewSamples`] for fewer than 2 samples.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use adaptive_bmc::calibration::Calibrator;
    /// use adaptive_bmc::refine::LUMINANCE;
    /// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
    /// let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
    ///     .level(Sobol::new(HemisphereMap::Cosine).generate(40)?)
    ///     .build()?;
    /// let values: Vec<_> = plan.directions().iter().map(|d| glam::DVec3::splat(1.0 + d.z)).collect();
    /// let y = Calibrator::default().calibrate_luminance(&plan, &values)?;
    /// let rgb = Calibrator::default().calibrate(&plan, &values)?;
    /// // Grey radiance: the luminance σ is each channel's σ.
    /// assert!((y.std_dev() - rgb.std_dev().x).abs() <= 1e-12 * rgb.std_dev().x);
    /// assert!((y.mean - rgb.mean.dot(LUMINANCE)).abs() < 1e-12);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn calibrate_luminance<K, M, F>(
        &self,
        plan: &BmcQuadrature<K, M, F>,
        values: &[DVec3],
    ) -> Result<Estimate<f64>>
    where
        K: Send + Sync,
        M: Send + Sync,
        F: Send + Sync,
    {
        let estimate = plan.estimate_rgb(values)?;
        let level = crate::estimate::level_for_len(plan.level_ends(), values.len())?;
        let variance = plan.variance(level)?;
        let mean = plan.mean_at_points();
        let q = plan
            .factor()
            .inverse_norm2(values.len(), |j| [(values[j] - mean[j]).dot(LUMINANCE)])[0];
        let (nu, s2) = self.student_t(
            values.len(),
            0,
            DVec3::splat(q),
            variance,
            DVec3::splat(self.pool_scale.dot(LUMINANCE)),
        )?;
        Ok(Estimate {
            mean: estimate.mean.dot(LUMINANCE),
            variance: s2.x,
            dof: Some(nu),
            variance_clamped: estimate.variance_clamped,
        })
    }

    /// Fits the calibrator on held-out shading points with accurate references (an automatic
    /// rule, run once per scene and plan like the hyperparameter rule):
    ///
    /// 1. the inverse-gamma prior by empirical Bayes over every point's and channel's `q`
    ///    ([`ScalePrior::fit`]);
    /// 2. the inflation `c` whose intervals `Î ± c·s` and `Î ± 2c·s` cover the held-out
    ///    references as closely as the model says they should (`P(|t_ν| ≤ 1)` and
    ///    `P(|t_ν| ≤ 2)`, ≈ 0.683 and 0.954), in least squares over the two coverages; channels
    ///    with a zero reference are skipped;
    /// 3. jointly with `c`, the pooling exponent `γ ∈ {0, 0.05, …, 1.5}` of
    ///    [`with_pooling`](Self::with_pooling), towards the geometric mean `s̄_c` of the held-out
    ///    scales: one factor `c` only rescales the |z| distribution, but when the per-point
    ///    scales rank the errors too strongly (light tails: 2σ over-covers) or too weakly (heavy
    ///    tails) no `c` matches both coverages; γ changes the distribution's shape. A move of γ
    ///    by 0.5 from 1 must buy a loss reduction of at least the coverages' binomial variance,
    ///    so γ stays 1 where the model's own shape fits (GP draws).
    ///
    /// Step 2 is what makes the σ honest when the GP is misspecified (sun and lamp maps: samples
    /// that miss a light give a small `q` but a large error); it needs references accurate to a
    /// small fraction of the errors being calibrated.
    ///
    /// # Errors
    /// [`Error::Empty`] for no points; [`Error::LengthMismatch`] if the points have different
    /// sample counts; as [`ScalePrior::fit`]; [`Error::TooFewSamples`]; [`Error::InvalidParameter`]
    /// if no held-out error is positive and finite.
    pub fn fit_held_out(points: &[HeldOut]) -> Result<Self> {
        let first = points.first().ok_or(Error::Empty {
            what: "held-out points",
        })?;
        let n = first.stats.samples;
        if let Some(p) = points.iter().find(|p| p.stats.samples != n) {
            return Err(Error::LengthMismatch {
                what: "held-out points (all from one plan level)",
                expected: n,
                found: p.stats.samples,
            });
        }
        let qs: Vec<f64> = points
            .iter()
            .flat_map(|p| p.stats.quad_form.to_array())
            .collect();
        let base = Self::new(ScalePrior::fit(&qs, n)?);
        // (|error|, base scale, channel) of every usable channel.
        let mut pairs: Vec<(f64, f64, usize)> = Vec::with_capacity(3 * points.len());
        for p in points {
            let e = base.apply(p.estimate, &p.stats)?;
            let s = e.std_dev();
            for c in 0..3 {
                let err = (p.estimate.mean[c] - p.reference[c]).abs();
                if p.reference[c] != 0.0 && s[c] > 0.0 && err.is_finite() {
                    pairs.push((err, s[c], c));
                }
            }
        }
        if pairs.is_empty() {
            return Err(Error::InvalidParameter {
                name: "held-out points",
                value: 0.0,
                reason: "no channel has a positive scale and a non-zero reference",
            });
        }
        // The typical scale per channel: the geometric mean of the held-out scales (a channel
        // without any takes the others' mean).
        let mut log_sum = [0.0f64; 3];
        let mut count = [0usize; 3];
        for &(_, s, c) in &pairs {
            log_sum[c] += s.ln();
            count[c] += 1;
        }
        let all = (log_sum.iter().sum::<f64>() / pairs.len() as f64).exp();
        let scale = DVec3::from_array(std::array::from_fn(|c| {
            if count[c] > 0 {
                (log_sum[c] / count[c] as f64).exp()
            } else {
                all
            }
        }));
        let nu = 2.0 * base.prior.alpha + n as f64;
        // The model's own coverage of ±1 and ±2 scales (t_ν: ≈ 0.683 / 0.954 for large ν).
        let p1 = 2.0 * student_t_cdf(1.0, nu) - 1.0;
        let p2 = 2.0 * student_t_cdf(2.0, nu) - 1.0;
        let m = pairs.len() as f64;
        // A move of γ by 0.5 away from the model's γ = 1 must buy a loss reduction of at least
        // the binomial variance of the two held-out coverages (so noise alone does not move it).
        let noise = (p1 * (1.0 - p1) + p2 * (1.0 - p2)) / m;
        let mut best = (f64::INFINITY, 1.0, 1.0);
        for k in 0..=30 {
            let gamma = 0.05 * k as f64;
            let mut ratios: Vec<f64> = pairs
                .iter()
                .map(|&(err, s, c)| err / (s * (s / scale[c]).powf(gamma - 1.0)))
                .collect();
            let (c, loss) = best_inflation(&mut ratios, p1, p2);
            let total = loss + noise * ((gamma - 1.0) / 0.5).powi(2);
            if c.is_finite() && c > 0.0 && total < best.0 {
                best = (total, gamma, c);
            }
        }
        let (_, gamma, c) = best;
        if !(c.is_finite() && c > 0.0 && best.0.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "held-out points",
                value: c,
                reason: "the held-out errors are not finite",
            });
        }
        let fitted = base.with_inflation(c)?;
        if gamma == 1.0 {
            Ok(fitted)
        } else {
            fitted.with_pooling(gamma, scale)
        }
    }
}

/// The inflation `c` whose shares of `ratios ≤ c` and `≤ 2c` are closest to `p1` and `p2` in
/// least squares, and that loss. The loss is piecewise constant in `c`: a fine log grid is
/// scanned and the midpoint (in log c) of the best run of grid points taken. `ratios` is sorted.
fn best_inflation(ratios: &mut [f64], p1: f64, p2: f64) -> (f64, f64) {
    ratios.sort_by(f64::total_cmp);
    let m = ratios.len() as f64;
    let share = |x: f64| ratios.partition_point(|&r| r <= x) as f64 / m;
    if ratios.is_empty() || share(f64::MAX) == 0.0 {
        return (f64::NAN, f64::INFINITY);
    }
    let loss = |c: f64| (share(c) - p1).powi(2) + (share(2.0 * c) - p2).powi(2);
    let grid: Vec<f64> = (0..=4000)
        .map(|i| 10f64.powf(-4.0 + 8.0 * i as f64 / 4000.0))
        .collect();
    let losses: Vec<f64> = grid.iter().map(|&c| loss(c)).collect();
    let best = losses.iter().copied().fold(f64::INFINITY, f64::min);
    let first = losses.iter().position(|&l| l == best).unwrap_or(0);
    let last = first + losses[first..].iter().take_while(|&&l| l == best).count() - 1;
    ((grid[first] * grid[last]).sqrt(), best)
}

/// Options of [`fit_environment`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeldOutOptions {
    /// Fibonacci training normals (twist 0.5, as [`EnvironmentPrior`](crate::envprior::EnvironmentPrior)).
    pub normals: usize,
    /// Dense-QMC samples per normal for the references ([`TrainingSet::with_references`], the
    /// mixture as control variate).
    pub reference_samples: usize,
}

impl Default for HeldOutOptions {
    /// 256 normals (the hyperparameter rule's), 16384 reference samples: the references must be
    /// accurate to a small fraction of the errors being calibrated (4096, the hyperparameter
    /// rule's count, left the n = 80 fits inflated by the references' own error on lamp maps).
    fn default() -> Self {
        Self {
            normals: 256,
            reference_samples: 16384,
        }
    }
}

/// The crate's calibration rule for an environment, run once per scene, plan level and measure
/// like the hyperparameter rule: [`Calibrator::fit_held_out`] on the training normals of
/// [`HeldOutOptions`], with `f` (world direction → radiance) sampled at the plan's directions of
/// levels `1..=level` and dense-QMC references of `∫ f p` for `measure` (the plan's). `plan` is
/// the SG-mixture-mean plan of [`EnvironmentPrior::plan`](crate::envprior::EnvironmentPrior::plan).
///
/// # Errors
/// As [`fit_environment_levels`].
pub fn fit_environment<Q: Quadrature>(
    plan: &MixtureControlVariate<Q>,
    level: usize,
    measure: &SgMeasure,
    f: impl Fn(DVec3) -> DVec3,
    options: &HeldOutOptions,
) -> Result<Calibrator> {
    let mut fitted = fit_environment_levels(plan, &[level], measure, f, options)?;
    Ok(fitted.remove(0))
}

/// [`fit_environment`] for several levels of one plan at once (one calibrator per entry of
/// `levels`): the training normals, their samples (of the deepest level) and the dense-QMC
/// references are computed once and shared, which is most of the cost.
///
/// # Errors
/// [`Error::Empty`] for no levels; [`Error::LevelOutOfRange`]; [`Error::InvalidParameter`] for
/// `normals == 0`; as [`TrainingSet::from_fn`], [`TrainingSet::with_references`] and
/// [`Calibrator::fit_held_out`].
pub fn fit_environment_levels<Q: Quadrature>(
    plan: &MixtureControlVariate<Q>,
    levels: &[usize],
    measure: &SgMeasure,
    f: impl Fn(DVec3) -> DVec3,
    options: &HeldOutOptions,
) -> Result<Vec<Calibrator>> {
    let base = plan.base();
    let deepest = *levels.iter().max().ok_or(Error::Empty { what: "levels" })?;
    if let Some(&level) = levels.iter().find(|&&l| l == 0 || l > base.num_levels()) {
        return Err(Error::LevelOutOfRange {
            level,
            levels: base.num_levels(),
        });
    }
    if options.normals == 0 {
        return Err(Error::InvalidParameter {
            name: "normals",
            value: 0.0,
            reason: "need at least one training normal",
        });
    }
    let points = PointSet::from_directions(
        base.directions()[..base.level_end(deepest)].to_vec(),
        SampleDensity::Unknown,
    )?;
    let normals = fibonacci_sphere(options.normals, 0.5);
    let training = TrainingSet::from_fn(&points, &normals, &f)?.with_references(
        measure,
        options.reference_samples,
        Some(plan.mixture()),
        &f,
    )?;
    let references = training.references().ok_or(Error::Missing {
        what: "training references",
    })?;
    levels
        .iter()
        .map(|&level| {
            // The training values cover levels 1..=deepest; level `level` uses the first `n`.
            let n = base.level_end(level);
            let mut held = Vec::with_capacity(training.len());
            for (h, &reference) in references.iter().enumerate() {
                let at = plan.at(training.frame(h));
                let values = &training.values(h)[..n];
                held.push(HeldOut {
                    estimate: at.estimate_rgb(values)?,
                    stats: at.scale_statistics(values)?,
                    reference,
                });
            }
            Calibrator::fit_held_out(&held)
        })
        .collect()
}

/// Exact draws from a plan's GP prior: the values at the directions of levels `1..=level`
/// (noise included) and the **exact** integral of the drawn function against the plan's measure,
/// per channel (three independent channels), with the signal variance multiplied by a `scale`
/// per draw. The joint covariance of `(Y, I)` is `scale · [[K + σn² I, z], [zᵀ, V0]]` (factored
/// once here); this is the ground truth for checking that a calibrated σ is calibrated where the
/// model holds.
#[derive(Clone, Debug)]
pub struct GpSampler {
    factor: nalgebra::DMatrix<f64>,
    mean: Vec<DVec3>,
    mean_integral: DVec3,
}

impl GpSampler {
    /// Factors the joint covariance for `plan`'s level `level`.
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`]; [`Error::NotPositiveDefinite`] if the joint covariance does
    /// not factor.
    pub fn new<K, M, F>(plan: &BmcQuadrature<K, M, F>, level: usize) -> Result<Self>
    where
        K: crate::kernel::Kernel + crate::measure::KernelEmbedding<M> + Send + Sync,
        M: Measure + Send + Sync,
        F: Send + Sync,
    {
        if level == 0 || level > plan.num_levels() {
            return Err(Error::LevelOutOfRange {
                level,
                levels: plan.num_levels(),
            });
        }
        let n = plan.level_end(level);
        let dirs = &plan.directions()[..n];
        let kernel = plan.prior().kernel();
        let noise = plan.prior().noise_variance();
        let measure = plan.measure();
        let z: Vec<f64> = dirs
            .iter()
            .map(|&x| kernel.kernel_mean(measure, x))
            .collect();
        // The joint matrix is PSD; a relative jitter of 1e-10 on the integral's entry keeps it PD.
        let v0 = kernel.kernel_variance(measure) * (1.0 + 1e-10);
        let m = nalgebra::DMatrix::from_fn(n + 1, n + 1, |i, j| match (i < n, j < n) {
            (true, true) => kernel.eval(dirs[i], dirs[j]) + if i == j { noise } else { 0.0 },
            (true, false) => z[i],
            (false, true) => z[j],
            (false, false) => v0,
        });
        let factor = m
            .cholesky()
            .ok_or(Error::NotPositiveDefinite { jitter: 1e-10 })?
            .l();
        Ok(Self {
            factor,
            mean: plan.mean_at_points()[..n].to_vec(),
            mean_integral: plan.mean_integral(),
        })
    }

    /// One draw with the signal variance times `scale` around the plan's prior mean: `(values,
    /// exact integral)`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] unless `scale` is finite and > 0.
    pub fn draw<R: rand::Rng + ?Sized>(
        &self,
        scale: f64,
        rng: &mut R,
    ) -> Result<(Vec<DVec3>, DVec3)> {
        use rand_distr::{Distribution, StandardNormal};
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::InvalidParameter {
                name: "scale",
                value: scale,
                reason: "must be finite and > 0",
            });
        }
        let n = self.mean.len();
        let sd = scale.sqrt();
        let mut values = self.mean.clone();
        let mut integral = self.mean_integral;
        for c in 0..3 {
            let e = nalgebra::DVector::from_fn(n + 1, |_, _| StandardNormal.sample(rng));
            let x = &self.factor * e;
            for i in 0..n {
                values[i][c] += sd * x[i];
            }
            integral[c] += sd * x[n];
        }
        Ok((values, integral))
    }
}

/// `P(|Z| ≤ 1)` for a standard normal `Z`.
pub const ONE_SIGMA: f64 = 0.682_689_492_137_085_9;
/// `P(|Z| ≤ 2)` for a standard normal `Z`.
pub const TWO_SIGMA: f64 = 0.954_499_736_103_641_6;

/// The standard normal CDF `Φ(x)`.
#[must_use]
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

/// `Φ⁻¹(p)` for `p ∈ (0, 1)` (bisection on [`normal_cdf`] to ~1e-15; NaN outside).
#[must_use]
pub fn normal_quantile(p: f64) -> f64 {
    invert_symmetric(p, normal_cdf)
}

/// The Student-t CDF with `nu > 0` degrees of freedom, from the regularised incomplete beta
/// function: `F(t) = 1 − ½ I_{ν/(ν+t²)}(ν/2, ½)` for `t ≥ 0`.
#[must_use]
pub fn student_t_cdf(t: f64, nu: f64) -> f64 {
    if t.is_nan() || !(nu > 0.0) {
        return f64::NAN;
    }
    if nu.is_infinite() {
        return normal_cdf(t);
    }
    let tail = 0.5 * incomplete_beta(nu / (nu + t * t), 0.5 * nu, 0.5);
    if t >= 0.0 {
        1.0 - tail
    } else {
        tail
    }
}

/// The Student-t quantile `t_ν⁻¹(p)` for `p ∈ (0, 1)`, `nu > 0` (bisection; NaN outside).
#[must_use]
pub fn student_t_quantile(p: f64, nu: f64) -> f64 {
    if !(nu > 0.0) {
        return f64::NAN;
    }
    invert_symmetric(p, |t| student_t_cdf(t, nu))
}

/// Inverts a CDF symmetric about 0 by bracketing and bisection.
fn invert_symmetric(p: f64, cdf: impl Fn(f64) -> f64) -> f64 {
    if !(p > 0.0 && p < 1.0) {
        return f64::NAN;
    }
    if p < 0.5 {
        return -invert_symmetric(1.0 - p, cdf);
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    while cdf(hi) < p {
        lo = hi;
        hi *= 2.0;
        if hi > 1e300 {
            return f64::INFINITY;
        }
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if cdf(mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-15 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// The regularised incomplete beta function `I_x(a, b)` (continued fraction, modified Lentz).
fn incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front =
        a * x.ln() + b * (1.0 - x).ln() + libm::lgamma(a + b) - libm::lgamma(a) - libm::lgamma(b);
    if x > (a + 1.0) / (a + b + 2.0) {
        return 1.0 - incomplete_beta(1.0 - x, b, a);
    }
    let tiny = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    if d.abs() < tiny {
        d = tiny;
    }
    d = 1.0 / d;
    let mut f = d;
    for m in 1..500 {
        let m = m as f64;
        // Even step d_{2m} = m (b − m) x / ((a + 2m − 1)(a + 2m)).
        let num = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        d = 1.0 + num * d;
        d = if d.abs() < tiny { 1.0 / tiny } else { 1.0 / d };
        c = 1.0 + num / c;
        if c.abs() < tiny {
            c = tiny;
        }
        f *= c * d;
        // Odd step d_{2m+1} = −(a + m)(a + b + m) x / ((a + 2m)(a + 2m + 1)).
        let num = -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
        d = 1.0 + num * d;
        d = if d.abs() < tiny { 1.0 / tiny } else { 1.0 / d };
        c = 1.0 + num / c;
        if c.abs() < tiny {
            c = tiny;
        }
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    ln_front.exp() * f / a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_distribution_matches_closed_forms() {
        // ν = 1 is Cauchy: F(t) = ½ + atan(t)/π; ν = 2: F(t) = ½ + t / (2 √(2 + t²)).
        for &t in &[-3.0, -0.5, 0.0, 0.7, 2.0, 10.0] {
            let cauchy = 0.5 + f64::atan(t) / std::f64::consts::PI;
            assert!((student_t_cdf(t, 1.0) - cauchy).abs() < 1e-13, "{t}");
            let two = 0.5 + t / (2.0 * (2.0 + t * t).sqrt());
            assert!((student_t_cdf(t, 2.0) - two).abs() < 1e-13, "{t}");
        }
        // Tabulated quantiles: t_{0.975, 10} = 2.228138852, t_{0.975, 40} = 2.021075390.
        assert!((student_t_quantile(0.975, 10.0) - 2.228_138_851_986).abs() < 1e-9);
        assert!((student_t_quantile(0.975, 40.0) - 2.021_075_390_306).abs() < 1e-9);
        assert!((normal_quantile(0.975) - 1.959_963_984_540).abs() < 1e-11);
        assert!((normal_cdf(1.0) - normal_cdf(-1.0) - ONE_SIGMA).abs() < 1e-15);
        assert!(student_t_quantile(0.0, 3.0).is_nan() && student_t_quantile(0.5, -1.0).is_nan());
    }

    #[test]
    fn scale_prior_fit_recovers_inverse_gamma() {
        // τ_i ~ IG(α, β) and q_i = τ_i χ²_n: the fit recovers (α, β) within sampling error.
        use rand::{Rng, SeedableRng};
        use rand_distr::{ChiSquared, Distribution, Gamma};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let (alpha, beta, n) = (4.0, 6.0, 20);
        let gamma = Gamma::new(alpha, 1.0 / beta).unwrap();
        let chi = ChiSquared::new(n as f64).unwrap();
        let qs: Vec<f64> = (0..20_000)
            .map(|_| {
                let tau = 1.0 / gamma.sample(&mut rng);
                tau * chi.sample(&mut rng) + 0.0 * rng.random::<f64>()
            })
            .collect();
        let fit = ScalePrior::fit(&qs, n).unwrap();
        assert!((fit.alpha() / alpha - 1.0).abs() < 0.15, "{fit:?}");
        assert!((fit.beta() / beta - 1.0).abs() < 0.15, "{fit:?}");
    }

    #[test]
    fn negative_variance_is_clamped_and_flagged() {
        // Q = I, z = (1, 1), V0 = 1.5: V1 = 1.5 − 1 = 0.5, V2 = 0.5 − 1 < 0.
        let (factor, _) = crate::linalg::LowerFactor::factor(
            &[1.0, 0.0, 0.0, 1.0],
            2,
            0.0,
            1.0,
            &crate::linalg::JitterPolicy::none(),
        )
        .unwrap();
        let w = crate::quadrature::LevelWeights::compute(&factor, &[1, 2], &[1.0, 1.0], Some(1.5));
        assert_eq!((w[0].variance, w[0].clamped), (Some(0.5), false));
        assert_eq!((w[1].variance, w[1].clamped), (Some(0.0), true));
    }

    #[test]
    fn pooling_follows_the_shape_of_the_errors() {
        // Errors of unit sd at every point while the reported scales are pure noise
        // (log-normal, uncorrelated with the errors): the best σ is the same at every point, so
        // the fit pools (γ well below 1; two coverages cannot tell γ = 0 from a mild remaining
        // spread) and then covers like a Gaussian.
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let n = 40;
        let points: Vec<HeldOut> = (0..2000)
            .map(|_| {
                let q = DVec3::from_array(std::array::from_fn(|_| {
                    let g: f64 = StandardNormal.sample(&mut rng);
                    n as f64 * (1.0 * g).exp()
                }));
                let err =
                    DVec3::from_array(std::array::from_fn(|_| StandardNormal.sample(&mut rng)));
                HeldOut {
                    estimate: Estimate::new(DVec3::splat(10.0) + err, DVec3::ONE),
                    stats: ScaleStatistics {
                        samples: n,
                        quad_form: q,
                        variance: 1.0,
                        variance_clamped: false,
                    },
                    reference: DVec3::splat(10.0),
                }
            })
            .collect();
        let fit = Calibrator::fit_held_out(&points).unwrap();
        assert!(fit.pooling() <= 0.6, "{fit:?}");
        let mut z: Vec<f64> = points
            .iter()
            .flat_map(|p| {
                let e = fit.apply(p.estimate, &p.stats).unwrap();
                let s = e.std_dev();
                (0..3).map(move |c| (e.mean[c] - p.reference[c]).abs() / s[c])
            })
            .collect();
        z.sort_by(f64::total_cmp);
        let share = |x: f64| z.partition_point(|&v| v <= x) as f64 / z.len() as f64;
        assert!((share(1.0) - ONE_SIGMA).abs() < 0.02, "{}", share(1.0));
        assert!((share(2.0) - TWO_SIGMA).abs() < 0.015, "{}", share(2.0));
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        assert!(ScalePrior::new(-1.0, 1.0).is_err());
        assert!(ScalePrior::new(1.0, 0.0).is_err());
        assert!(ScalePrior::new(f64::NAN, 1.0).is_err());
        assert!(ScalePrior::fit(&[], 3).is_err());
        assert!(ScalePrior::fit(&[1.0], 0).is_err());
        assert!(ScalePrior::fit(&[0.0, 0.0], 3).is_err());
        assert!(ScalePrior::fit(&[1.0, f64::NAN], 3).is_err());
        assert!(Calibrator::default().with_inflation(0.0).is_err());
        assert!(Calibrator::default().with_inflation(f64::NAN).is_err());
        assert!(Calibrator::default()
            .with_pooling(-0.1, DVec3::ONE)
            .is_err());
        assert!(Calibrator::default()
            .with_pooling(0.5, DVec3::ZERO)
            .is_err());
        assert!(Calibrator::default()
            .with_pooling(f64::NAN, DVec3::ONE)
            .is_err());
        assert!(Calibrator::fit_held_out(&[]).is_err());
        let stats = ScaleStatistics {
            samples: 1,
            quad_form: DVec3::ONE,
            variance: 1.0,
            variance_clamped: false,
        };
        let e = Estimate::new(DVec3::ONE, DVec3::ONE);
        assert!(matches!(
            Calibrator::default().apply(e, &stats),
            Err(Error::TooFewSamples { .. })
        ));
    }
}

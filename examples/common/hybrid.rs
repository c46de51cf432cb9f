//! The BMC + MIS-residual hybrid of THEORY §11.4 (the `abmc_env_hybrid` row): the level-1 BMC
//! posterior mean `m(ω)` is a control variate, and the level-2 budget is spent on MIS samples of
//! the residual `f − m`:
//!
//! ```text
//! Î = ∫ m p + Σ_j c_j (f(x_j) − m(x_j))
//! m(ω) = f̄(ω) + k(ω, X₁) α,   α = Q₁⁻¹ (Y₁ − F̄₁),   Q₁ = K₁₁ + d I
//! ∫ m p = ∫ f̄ p + Σ_i α_i ∫ k(x_i, ω) p(ω) dω          (closed form: k(x_i, ·) is an SG)
//! ```
//!
//! with `f̄` the prior mean (the SG mixture), `c_j` the MIS weights of [`super::mis::plan`]
//! (`Σ c_j g(x_j)` estimates `∫ g p` without bias for every integrable `g`), and `d` = noise
//! variance + the plan's jitter.
//!
//! **Unbiasedness.** Condition on level 1 (its fixed directions `X₁` and values `Y₁`): then `m`
//! is a fixed function, `∫ m p` a fixed number, and the MIS positions come from a stream that
//! does not depend on level 1 (an Owen-scrambled Sobol stream of its own seed: each sample is
//! uniformly distributed in `[0, 1)²` before its strategy's warp, and the two strategies together
//! cover every direction where `p > 0`, the material lobe alone does). So
//! `E[Σ c_j (f − m)(x_j) | level 1] = ∫ f p − ∫ m p` and `E[Î | level 1] = ∫ f p`, whatever `m`
//! is: the GP's quality (ℓ, η, the prior mean, the sampler of the light strategy) only changes
//! the variance. What the argument needs, and what [`PosteriorMean`] guarantees, is that the
//! number added (`∫ m p`) is the integral of the very function subtracted at the MIS samples
//! (`m`): [`PosteriorMean::integral`] integrates `k(x_i, ·)` in closed form against the pixel's
//! own measure, not against a view bin's edge measures (the interpolated plan estimates of
//! `abmc_env`'s glossy rows are ∫ m p̃ for a neighbouring measure `p̃`, which would leave a
//! bias of `∫ kα (p̃ − p)`). `Q₁` only has to be some fixed matrix; it is the plan's level-1
//! block, so for the diffuse measure `∫ m p` is the plan's own level-1 estimate (tested).
//! `tests/mis_metrics.rs` checks the claim: the mean of the hybrid over independent streams
//! matches the closed-form integral within its standard error, with a level-1 posterior mean
//! whose own error is many standard errors.
//!
//! A pixel that is not refined keeps the level-1 BMC estimate of `abmc_env` (no correction, the
//! GP's usual bias). Cost per refined pixel: one `n₁ × n₁` mat-vec, `n₁` SG integrals, and `n₁`
//! kernel values per MIS sample.

use adaptive_bmc::prelude::*;
use glam::DVec3;
use nalgebra::DMatrix;

use super::mis::MisSample;

/// `Q₁⁻¹` of one plan's level 1 and the kernel, to evaluate the posterior mean's GP part.
pub struct PosteriorMean {
    kernel: SeKernel,
    /// Row-major `n₁ × n₁` inverse of `Q₁`.
    inverse: Vec<f64>,
    n1: usize,
}

impl PosteriorMean {
    /// The level-1 posterior mean of `plan` (its first `n1` directions, its kernel, noise and
    /// jitter).
    ///
    /// # Errors
    /// [`adaptive_bmc::Error::NotPositiveDefinite`] if `Q₁` does not factor (it does whenever
    /// the plan was built, since it is a leading block of the plan's factored matrix);
    /// [`adaptive_bmc::Error::LengthMismatch`] for `n1` of 0 or larger than the plan.
    pub fn new(plan: &BmcQuadrature, n1: usize) -> adaptive_bmc::Result<Self> {
        let dirs = plan.directions();
        if n1 == 0 || n1 > dirs.len() {
            return Err(adaptive_bmc::Error::LengthMismatch {
                what: "level-1 size of the posterior mean (1 to the plan's directions)",
                expected: dirs.len(),
                found: n1,
            });
        }
        let kernel = *plan.prior().kernel();
        let diagonal = plan.prior().noise_variance() + plan.jitter() * kernel.variance();
        let q = DMatrix::from_fn(n1, n1, |i, j| {
            kernel.eval(dirs[i], dirs[j]) + if i == j { diagonal } else { 0.0 }
        });
        let chol = q
            .cholesky()
            .ok_or(adaptive_bmc::Error::NotPositiveDefinite {
                jitter: plan.jitter(),
            })?;
        let inv = chol.inverse();
        let inverse = (0..n1)
            .flat_map(|i| (0..n1).map(move |j| (i, j)))
            .map(|(i, j)| inv[(i, j)])
            .collect();
        Ok(Self {
            kernel,
            inverse,
            n1,
        })
    }

    /// The level-1 size.
    pub fn len(&self) -> usize {
        self.n1
    }

    /// Whether the level-1 size is 0 (never: [`PosteriorMean::new`] refuses it).
    pub fn is_empty(&self) -> bool {
        self.n1 == 0
    }

    /// `α = Q₁⁻¹ r` for the level-1 residuals `r` (against the prior mean), into `alpha`.
    pub fn coefficients(&self, residual: &[DVec3], alpha: &mut Vec<DVec3>) {
        alpha.clear();
        alpha.extend(self.inverse.chunks_exact(self.n1).map(|row| {
            row.iter()
                .zip(residual)
                .map(|(&q, r)| *r * q)
                .sum::<DVec3>()
        }));
    }

    /// The GP part `k(x, X₁) α` of the posterior mean at direction `x`, with the level-1
    /// directions `points` in the same frame (the kernel depends on `x · x_i` only).
    pub fn gp_part(&self, points: &[DVec3], alpha: &[DVec3], x: DVec3) -> DVec3 {
        points
            .iter()
            .zip(alpha)
            .map(|(&p, a)| *a * self.kernel.eval(p, x))
            .sum()
    }

    /// `∫ k(·, X₁) α p` in closed form (`k(x_i, ·)` is the SG [`SeKernel::section`]) for the
    /// measure `measure`, with the level-1 directions `points` in the measure's (local) frame.
    pub fn integral(&self, points: &[DVec3], alpha: &[DVec3], measure: &SgMeasure) -> DVec3 {
        points
            .iter()
            .zip(alpha)
            .map(|(&p, a)| *a * measure.sg_integral(&self.kernel.section(p)))
            .sum()
    }
}

/// One pixel's hybrid estimate (module docs): `mean_integral` = `∫ f̄ p` of the prior mean
/// `prior_mean`; `local` and `world` the level-1 directions in the measure's frame and in the
/// frame of the MIS samples, `residual` their values minus the prior mean; `samples` the MIS
/// plan of the residual, `f` the integrand. `alpha` is scratch.
#[allow(clippy::too_many_arguments)]
pub fn estimate(
    posterior: &PosteriorMean,
    measure: &SgMeasure,
    mean_integral: DVec3,
    local: &[DVec3],
    world: &[DVec3],
    residual: &[DVec3],
    samples: &[MisSample],
    f: impl Fn(DVec3) -> DVec3,
    prior_mean: impl Fn(DVec3) -> DVec3,
    alpha: &mut Vec<DVec3>,
) -> DVec3 {
    posterior.coefficients(&residual[..posterior.len()], alpha);
    let level1 = mean_integral + posterior.integral(&local[..posterior.len()], alpha, measure);
    let world = &world[..posterior.len()];
    let correction: DVec3 = samples
        .iter()
        .filter(|s| s.weight > 0.0)
        .map(|s| {
            let m = prior_mean(s.dir) + posterior.gp_part(world, alpha, s.dir);
            (f(s.dir) - m) * s.weight
        })
        .sum();
    level1 + correction
}

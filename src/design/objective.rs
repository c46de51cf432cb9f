//! The design objective: the BMC posterior variance `V(X) = V0 − zᵀQ⁻¹z` of a point set and its
//! analytic gradient with respect to the directions (THEORY §3, §6.5).

use glam::DVec3;

use crate::error::{Error, Result};
use crate::hemisphere::{
    hemisphere_cosine_integral, hemisphere_cosine_integral_dc, hemisphere_integral,
    hemisphere_integral_dc, Route,
};
use crate::kernel::{Kernel, SeKernel};
use crate::linalg::{gram_matrix, JitterPolicy, LowerFactor};
use crate::measure::{KernelEmbedding, SgMeasure};
use crate::prior::GpPrior;

/// The posterior variance of the integral as a function of (some of) the sample directions, for
/// a fixed SE kernel, noise variance and [`SgMeasure`].
///
/// The set is `fixed ∪ free`: `fixed` directions (e.g. level 1 when designing level 2) are held
/// constant and only the `free` ones are differentiated. Everything is evaluated with the exact
/// SG integrals ([`Route::Exact`]) whatever the measure's route, so values and gradients are
/// consistent; `Q = K + σn² I` is factored with the crate's default [`JitterPolicy`] (the same as
/// [`BmcQuadrature`](crate::quadrature::BmcQuadrature)).
///
/// **Gradient** (THEORY §6.5), with `w = Q⁻¹z` and `i` a free point:
/// `∇_{x_i}V = −2 w_i ∇z_i + 2 w_i Σ_{j≠i} w_j λk k(x_i,x_j) x_j`, then projected onto the tangent
/// plane at `x_i` (`(I − x_i x_iᵀ)g`). `∇z_i` is the chain rule through the SG product of the
/// kernel section `(x_i, λk, σf²)` with each measure lobe `(a, λp, μp)`: with `s = λk x_i + λp a`,
/// `λm = |s|`, `am = s/λm`, `μm = σf² μp e^{λm − λk − λp}` and `z = μm H(λm, am·n)`,
///
/// ```text
/// ∇z = λk μm [ (H + ∂H/∂λ) am + (∂H/∂c) (n − (am·n) am) / λm ]
/// ```
///
/// (`H` → `Hcos` for cosine terms). `∂H/∂c` is the closed form behind
/// [`SphericalGaussian::hemisphere_integral_axis_gradient`](crate::sg::SphericalGaussian::hemisphere_integral_axis_gradient).
/// For lobes with `λp = 0` (diffuse, uniform) `am = x_i` and the first term is radial, so it
/// vanishes after projection and the gradient is fully closed-form. For `λp > 0` the sharpness
/// derivative `∂H/∂λ` is a Richardson-extrapolated central difference of the exact route
/// (step `10⁻³ λm`, fourth-order, relative accuracy ≈ 1e-11).
#[derive(Clone, Debug)]
pub struct DesignObjective {
    kernel: SeKernel,
    noise_variance: f64,
    measure: SgMeasure,
    v0: f64,
    fixed: Vec<DVec3>,
    fixed_z: Vec<f64>,
}

/// Value, whitened embeddings and weights of one evaluation.
pub(crate) struct Evaluation {
    pub(crate) variance: f64,
    pub(crate) weights: Vec<f64>,
    pub(crate) gram: Vec<f64>,
    pub(crate) points: Vec<DVec3>,
}

impl DesignObjective {
    /// The objective for a prior (its kernel and noise variance; the mean is irrelevant) and a
    /// measure, with no fixed points.
    pub fn new<F>(prior: &GpPrior<SeKernel, F>, measure: &SgMeasure) -> Self {
        Self::from_parts(*prior.kernel(), prior.noise_variance(), measure)
    }

    /// The objective from a kernel, a noise variance `σn²` and a measure.
    pub fn from_parts(kernel: SeKernel, noise_variance: f64, measure: &SgMeasure) -> Self {
        let measure = measure.clone().with_route(Route::Exact);
        let v0 = kernel.kernel_variance(&measure);
        Self {
            kernel,
            noise_variance,
            measure,
            v0,
            fixed: Vec::new(),
            fixed_z: Vec::new(),
        }
    }

    /// The same objective with `fixed` directions held constant (they come first in `Q`).
    #[must_use]
    pub fn with_fixed(mut self, fixed: &[DVec3]) -> Self {
        self.fixed_z = fixed.iter().map(|&x| self.embedding(x)).collect();
        self.fixed = fixed.to_vec();
        self
    }

    /// The fixed directions.
    #[must_use]
    pub fn fixed(&self) -> &[DVec3] {
        &self.fixed
    }

    /// The kernel.
    #[must_use]
    pub fn kernel(&self) -> &SeKernel {
        &self.kernel
    }

    /// The noise variance `σn²`.
    #[must_use]
    pub fn noise_variance(&self) -> f64 {
        self.noise_variance
    }

    /// The measure (with [`Route::Exact`]).
    #[must_use]
    pub fn measure(&self) -> &SgMeasure {
        &self.measure
    }

    /// The prior variance `V0 = ∫∫ k p p`.
    #[must_use]
    pub fn prior_variance(&self) -> f64 {
        self.v0
    }

    /// The kernel embedding `z(x) = ∫_H k(x, ω) p(ω) dω` (exact route).
    #[must_use]
    pub fn embedding(&self, x: DVec3) -> f64 {
        self.kernel.kernel_mean(&self.measure, x)
    }

    /// The ambient gradient `∇_x z(x)` of the embedding (not projected; see the type docs).
    #[must_use]
    pub fn embedding_gradient(&self, x: DVec3) -> DVec3 {
        let lk = self.kernel.sharpness();
        let mut g = DVec3::ZERO;
        for t in self.measure.terms() {
            let lp = t.lobe.sharpness();
            let m = self.kernel.section(x).product(&t.lobe);
            let lm = m.sharpness();
            if !(lm > 0.0) {
                continue;
            }
            let am = m.axis();
            let c = am.z;
            let mu = m.amplitude();
            let (h, dc) = if t.cosine {
                (
                    hemisphere_cosine_integral(lm, c, Route::Exact),
                    hemisphere_cosine_integral_dc(lm, c),
                )
            } else {
                (
                    hemisphere_integral(lm, c, Route::Exact),
                    hemisphere_integral_dc(lm, c),
                )
            };
            // Axis part: ∂c/∂x = λk (n − c am)/λm.
            g += (mu * dc * lk / lm) * (DVec3::Z - c * am);
            if lp > 0.0 {
                // Sharpness part: ∂λm/∂x = λk am, and μm ∝ e^{λm}.
                let f = |l: f64| {
                    if t.cosine {
                        hemisphere_cosine_integral(l, c, Route::Exact)
                    } else {
                        hemisphere_integral(l, c, Route::Exact)
                    }
                };
                let step = 1e-3 * lm;
                let d1 = (f(lm + step) - f(lm - step)) / (2.0 * step);
                let d2 = (f(lm + 0.5 * step) - f(lm - 0.5 * step)) / step;
                let dl = (4.0 * d2 - d1) / 3.0;
                g += (mu * (h + dl) * lk) * am;
            }
        }
        g
    }

    fn factor(&self, points: &[DVec3]) -> Result<(LowerFactor, Vec<f64>)> {
        let n = points.len();
        let gram = gram_matrix(&self.kernel, points);
        let (factor, _) = LowerFactor::factor(
            &gram,
            n,
            self.noise_variance,
            self.kernel.variance(),
            &JitterPolicy::default(),
        )?;
        Ok((factor, gram))
    }

    pub(crate) fn evaluate(&self, free: &[DVec3]) -> Result<Evaluation> {
        if self.fixed.is_empty() && free.is_empty() {
            return Err(Error::Empty { what: "point set" });
        }
        let mut points = self.fixed.clone();
        points.extend_from_slice(free);
        let mut z = self.fixed_z.clone();
        z.extend(free.iter().map(|&x| self.embedding(x)));
        let (factor, gram) = self.factor(&points)?;
        factor.forward_from(&mut z, 0);
        let explained: f64 = z.iter().map(|v| v * v).sum();
        factor.backward(&mut z);
        Ok(Evaluation {
            variance: self.v0 - explained,
            weights: z,
            gram,
            points,
        })
    }

    /// `V(fixed ∪ free) = V0 − zᵀQ⁻¹z` (not clamped at 0, so that it stays differentiable).
    ///
    /// # Errors
    /// [`Error::Empty`] if there are no points at all; [`Error::NotPositiveDefinite`] if `Q`
    /// does not factor.
    pub fn variance(&self, free: &[DVec3]) -> Result<f64> {
        Ok(self.evaluate(free)?.variance)
    }

    /// `V(fixed ∪ free)` and its gradient with respect to each free direction, projected onto
    /// the tangent plane of the sphere at that direction.
    ///
    /// # Errors
    /// As [`variance`](Self::variance).
    pub fn variance_and_gradient(&self, free: &[DVec3]) -> Result<(f64, Vec<DVec3>)> {
        let ev = self.evaluate(free)?;
        let nf = self.fixed.len();
        let n = ev.points.len();
        let lk = self.kernel.sharpness();
        let w = &ev.weights;
        let grads = (0..free.len())
            .map(|i| {
                let gi = nf + i;
                let x = ev.points[gi];
                let mut s = DVec3::ZERO;
                for (j, (&wj, &xj)) in w.iter().zip(&ev.points).enumerate() {
                    if j != gi {
                        s += (wj * ev.gram[gi * n + j]) * xj;
                    }
                }
                let g = 2.0 * w[gi] * (lk * s - self.embedding_gradient(x));
                g - g.dot(x) * x
            })
            .collect();
        Ok((ev.variance, grads))
    }
}

/// The posterior variance `V(X) = V0 − zᵀQ⁻¹z` of the integral for the point set `points`, a
/// prior (kernel and noise variance) and a measure (exact SG integrals, not clamped at 0).
///
/// Agrees with [`BmcQuadrature::variance`](crate::quadrature::BmcQuadrature::variance) for the
/// same inputs (up to round-off and its clamp at 0).
///
/// # Errors
/// [`Error::Empty`] for no points; [`Error::NotPositiveDefinite`].
pub fn posterior_variance<F>(
    points: &[DVec3],
    prior: &GpPrior<SeKernel, F>,
    measure: &SgMeasure,
) -> Result<f64> {
    DesignObjective::new(prior, measure).variance(points)
}

/// [`posterior_variance`] and its gradient with respect to every direction, projected onto the
/// tangent plane at that direction (see [`DesignObjective`] for the formula).
///
/// # Errors
/// As [`posterior_variance`].
pub fn posterior_variance_gradient<F>(
    points: &[DVec3],
    prior: &GpPrior<SeKernel, F>,
    measure: &SgMeasure,
) -> Result<(f64, Vec<DVec3>)> {
    DesignObjective::new(prior, measure).variance_and_gradient(points)
}

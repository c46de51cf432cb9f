//! The GP prior over the incident radiance: a kernel, a prior mean with a known integral, and the
//! noise variance.
//!
//! Radiance is RGB ([`DVec3`], linear). Scalar integrands use the red channel of the prior mean
//! (the constructors for scalar means, e.g. [`ConstantMean::grey`], set all channels equal).

use glam::DVec3;
use rand::{Rng, SeedableRng};

use crate::error::{Error, Result};
use crate::kernel::Kernel;
use crate::measure::{Measure, SgMeasure};
use crate::sg::SphericalGaussian;

/// A prior mean function `f̄(ω)` whose integral against a measure is known in closed form.
pub trait PriorMean<M: Measure + ?Sized = SgMeasure>: std::fmt::Debug + Send + Sync {
    /// `f̄(ω)` (RGB) at a unit direction in the local frame.
    fn value(&self, w: DVec3) -> DVec3;
    /// `Ī = ∫_H f̄(ω) p(ω) dω` (RGB).
    fn integral(&self, measure: &M) -> DVec3;
}

/// A constant prior mean (zero, grey or RGB).
///
/// # Example
/// ```
/// use adaptive_bmc::prior::{ConstantMean, PriorMean};
/// use adaptive_bmc::measure::SgMeasure;
/// let m = ConstantMean::grey(0.5);
/// let i = m.integral(&SgMeasure::diffuse(1.0)?);
/// assert!((i.x - 0.5).abs() < 1e-12);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct ConstantMean(pub DVec3);

impl ConstantMean {
    /// The zero mean.
    pub const ZERO: ConstantMean = ConstantMean(DVec3::ZERO);

    /// The same value in every channel.
    #[must_use]
    pub fn grey(value: f64) -> Self {
        Self(DVec3::splat(value))
    }
}

impl<M: Measure + ?Sized> PriorMean<M> for ConstantMean {
    fn value(&self, _w: DVec3) -> DVec3 {
        self.0
    }
    fn integral(&self, measure: &M) -> DVec3 {
        self.0 * measure.mass()
    }
}

/// One RGB lobe of an [`SgMixture`]: a unit-amplitude SG shape and its RGB colour.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RgbLobe {
    /// Axis and sharpness; the SG's own amplitude multiplies `color`.
    pub shape: SphericalGaussian,
    /// RGB amplitude at the lobe's peak.
    pub color: DVec3,
}

/// A mixture of spherical Gaussians with RGB amplitudes, `f̄(ω) = Σ_j c_j G_j(ω)`.
///
/// It serves both as an environment-aware prior mean (fitted to a map) and as a synthetic
/// environment whose integral against any [`SgMeasure`] is exact ([`SgMixture::random`]).
///
/// # Example
/// ```
/// use adaptive_bmc::prior::{PriorMean, SgMixture};
/// use adaptive_bmc::measure::SgMeasure;
/// let env = SgMixture::random(7, 8, (2.0, 20.0));
/// let exact = env.integral(&SgMeasure::diffuse(1.0)?);
/// assert!(exact.x > 0.0);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SgMixture {
    lobes: Vec<RgbLobe>,
}

impl SgMixture {
    /// A mixture from lobes (may be empty: the zero function).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if a colour is not finite.
    pub fn new(lobes: Vec<RgbLobe>) -> Result<Self> {
        if let Some(l) = lobes.iter().find(|l| !l.color.is_finite()) {
            return Err(Error::InvalidParameter {
                name: "color",
                value: l.color.x + l.color.y + l.color.z,
                reason: "lobe colours must be finite",
            });
        }
        Ok(Self { lobes })
    }

    /// A seeded random smooth environment over the whole sphere: a constant term plus `lobes`
    /// SGs with uniformly random axes, sharpness log-uniform in `sharpness` (min, max), and
    /// positive random colours. Its integrals are exact, so it is the crate's test environment.
    #[must_use]
    pub fn random(seed: u64, lobes: usize, sharpness: (f64, f64)) -> Self {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let (lo, hi) = (sharpness.0.max(1e-6).ln(), sharpness.1.max(1e-6).ln());
        let mut out = Vec::with_capacity(lobes + 1);
        out.push(RgbLobe {
            shape: SphericalGaussian::from_normalized(DVec3::Z, 0.0, 1.0),
            color: DVec3::new(
                rng.random_range(0.05..0.3),
                rng.random_range(0.05..0.3),
                rng.random_range(0.05..0.3),
            ),
        });
        for _ in 0..lobes {
            let z: f64 = rng.random_range(-1.0..1.0);
            let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let r = (1.0 - z * z).max(0.0).sqrt();
            let axis = DVec3::new(r * phi.cos(), r * phi.sin(), z);
            let lam = if hi > lo {
                rng.random_range(lo..hi).exp()
            } else {
                lo.exp()
            };
            out.push(RgbLobe {
                shape: SphericalGaussian::from_normalized(axis, lam, 1.0),
                color: DVec3::new(
                    rng.random_range(0.1..1.5),
                    rng.random_range(0.1..1.5),
                    rng.random_range(0.1..1.5),
                ),
            });
        }
        Self { lobes: out }
    }

    /// The lobes.
    #[must_use]
    pub fn lobes(&self) -> &[RgbLobe] {
        &self.lobes
    }

    /// The same mixture in another frame: every axis mapped by `f` (e.g. `|d| frame.to_local(d)`).
    #[must_use]
    pub fn transformed(&self, f: impl Fn(DVec3) -> DVec3) -> Self {
        Self {
            lobes: self
                .lobes
                .iter()
                .map(|l| RgbLobe {
                    shape: SphericalGaussian::from_normalized(
                        f(l.shape.axis()).normalize(),
                        l.shape.sharpness(),
                        l.shape.amplitude(),
                    ),
                    color: l.color,
                })
                .collect(),
        }
    }
}

impl SgMixture {
    /// `∫_H f̄ p` with the mixture given in world space and `measure` in the local frame of
    /// `frame`: the same as `self.transformed(|d| frame.to_local(d)).integral(measure)`, without
    /// building the transformed mixture (one SG integral per lobe, by the measure's route — use
    /// [`Route::Fast`](crate::hemisphere::Route::Fast) at render time).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use glam::DVec3;
    /// let env = SgMixture::random(3, 5, (1.0, 20.0));
    /// let frame = Frame::from_normal(DVec3::new(0.0, 0.6, 0.8))?;
    /// let m = SgMeasure::diffuse(1.0)?;
    /// let a = env.integral_in(&frame, &m);
    /// let b = env.transformed(|d| frame.to_local(d)).integral(&m);
    /// assert!((a - b).abs().max_element() < 1e-14);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    #[must_use]
    pub fn integral_in(&self, frame: &crate::frame::Frame, measure: &SgMeasure) -> DVec3 {
        self.lobes
            .iter()
            .map(|l| {
                let shape = SphericalGaussian::from_normalized(
                    frame.to_local(l.shape.axis()).normalize(),
                    l.shape.sharpness(),
                    l.shape.amplitude(),
                );
                l.color * measure.sg_integral(&shape)
            })
            .sum()
    }
}

impl PriorMean<SgMeasure> for SgMixture {
    fn value(&self, w: DVec3) -> DVec3 {
        self.lobes.iter().map(|l| l.color * l.shape.eval(w)).sum()
    }
    fn integral(&self, measure: &SgMeasure) -> DVec3 {
        self.lobes
            .iter()
            .map(|l| l.color * measure.sg_integral(&l.shape))
            .sum()
    }
}

/// The default noise-to-signal ratio `η = σn²/σf²` = 1e-6 (σn = 1e-3 σf): enough for every
/// kernel matrix on the crate's point sets to factor, far below any radiance signal.
pub const DEFAULT_NOISE_RATIO: f64 = 1e-6;

/// A GP prior `f ~ GP(f̄, k)` with i.i.d. Gaussian observation noise of variance `σn²`.
///
/// # Example
/// ```
/// use adaptive_bmc::prior::{ConstantMean, GpPrior};
/// use adaptive_bmc::kernel::SeKernel;
/// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.2))
///     .with_noise_variance(1e-4)?;
/// assert_eq!(prior.noise_variance(), 1e-4);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct GpPrior<K, F> {
    kernel: K,
    mean: F,
    noise_variance: f64,
}

impl<K: Kernel, F> GpPrior<K, F> {
    /// A prior with the default noise variance `σn² = DEFAULT_NOISE_RATIO · σf²`.
    #[must_use]
    pub fn new(kernel: K, mean: F) -> Self {
        let noise_variance = DEFAULT_NOISE_RATIO * kernel.variance();
        Self {
            kernel,
            mean,
            noise_variance,
        }
    }

    /// Sets the noise variance `σn²` (0 allowed: the jitter policy then regularises if needed).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if it is negative or not finite.
    pub fn with_noise_variance(mut self, noise_variance: f64) -> Result<Self> {
        if !(noise_variance.is_finite() && noise_variance >= 0.0) {
            return Err(Error::InvalidParameter {
                name: "noise_variance",
                value: noise_variance,
                reason: "must be finite and >= 0",
            });
        }
        self.noise_variance = noise_variance;
        Ok(self)
    }

    /// The kernel.
    pub fn kernel(&self) -> &K {
        &self.kernel
    }
    /// The prior mean.
    pub fn mean(&self) -> &F {
        &self.mean
    }
    /// The noise variance `σn²`.
    pub fn noise_variance(&self) -> f64 {
        self.noise_variance
    }
    /// Replaces the prior mean.
    #[must_use]
    pub fn with_mean<G>(self, mean: G) -> GpPrior<K, G> {
        GpPrior {
            kernel: self.kernel,
            mean,
            noise_variance: self.noise_variance,
        }
    }
}

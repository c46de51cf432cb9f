//! GP covariance functions on the sphere.
//!
//! The crate's kernel is the squared-exponential (SE) kernel on the chordal distance,
//! `k(x, x') = σf² exp(−|x − x'|²/(2ℓ²)) = σf² exp((x·x' − 1)/ℓ²)`, which is positive definite on
//! the sphere (it is the restriction of the Euclidean Gaussian kernel of R³) and, as a function of
//! either argument, a spherical Gaussian with axis `x'`, sharpness `1/ℓ²` and amplitude `σf²`
//! (THEORY §2). That last fact is what makes every kernel integral a closed-form SG integral.

use glam::DVec3;

use crate::error::{Error, Result};
use crate::sg::SphericalGaussian;

/// A covariance function `k(x, x')` on unit directions.
///
/// Implementors must be symmetric and positive definite on the sphere. The quadrature also needs
/// the kernel's integrals against a measure: see [`KernelEmbedding`](crate::measure::KernelEmbedding).
pub trait Kernel: std::fmt::Debug + Send + Sync {
    /// `k(a, b)` for unit directions `a`, `b`.
    fn eval(&self, a: DVec3, b: DVec3) -> f64;
    /// The prior variance at a point, `k(x, x)` (the signal variance σf² for stationary kernels).
    fn variance(&self) -> f64;
}

/// The squared-exponential kernel on the sphere, `k(x, x') = σf² exp((x·x' − 1)/ℓ²)`.
///
/// # Example
/// ```
/// use adaptive_bmc::kernel::{Kernel, SeKernel};
/// use glam::DVec3;
/// let k = SeKernel::new(0.5, 2.0)?;
/// assert_eq!(k.eval(DVec3::Z, DVec3::Z), 2.0);
/// assert!((k.eval(DVec3::Z, DVec3::X) - 2.0 * (-4.0f64).exp()).abs() < 1e-15);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SeKernel {
    length_scale: f64,
    signal_variance: f64,
}

impl SeKernel {
    /// A kernel with length scale `ℓ` (radians of chordal distance, roughly the angular correlation
    /// length) and signal variance `σf²`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if either value is not finite and strictly positive, or if
    /// `ℓ < 1e-3` (sharpness above 1e6, outside the range the SG integrals are validated for).
    pub fn new(length_scale: f64, signal_variance: f64) -> Result<Self> {
        if !(length_scale.is_finite() && length_scale >= 1e-3) {
            return Err(Error::InvalidParameter {
                name: "length_scale",
                value: length_scale,
                reason: "must be finite and at least 1e-3",
            });
        }
        if !(signal_variance.is_finite() && signal_variance > 0.0) {
            return Err(Error::InvalidParameter {
                name: "signal_variance",
                value: signal_variance,
                reason: "must be finite and > 0",
            });
        }
        Ok(Self {
            length_scale,
            signal_variance,
        })
    }

    /// The length scale `ℓ`.
    #[must_use]
    pub fn length_scale(&self) -> f64 {
        self.length_scale
    }

    /// The signal variance `σf²`.
    #[must_use]
    pub fn signal_variance(&self) -> f64 {
        self.signal_variance
    }

    /// The kernel's SG sharpness `1/ℓ²`.
    #[must_use]
    pub fn sharpness(&self) -> f64 {
        1.0 / (self.length_scale * self.length_scale)
    }

    /// The same kernel with another signal variance (the weights do not change, THEORY §5.2).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if `signal_variance` is not finite and > 0.
    pub fn with_signal_variance(self, signal_variance: f64) -> Result<Self> {
        Self::new(self.length_scale, signal_variance)
    }

    /// `k(x, ·)` as a spherical Gaussian: axis `x`, sharpness `1/ℓ²`, amplitude `σf²`.
    ///
    /// `x` must be a unit vector (checked only in debug builds).
    #[must_use]
    pub fn section(&self, x: DVec3) -> SphericalGaussian {
        SphericalGaussian::from_normalized(x, self.sharpness(), self.signal_variance)
    }
}

impl Kernel for SeKernel {
    #[inline]
    fn eval(&self, a: DVec3, b: DVec3) -> f64 {
        // −½|a−b|²/ℓ² equals (a·b − 1)/ℓ² for unit vectors, without cancellation near a = b.
        self.signal_variance * (-0.5 * (a - b).length_squared() * self.sharpness()).exp()
    }

    #[inline]
    fn variance(&self) -> f64 {
        self.signal_variance
    }
}

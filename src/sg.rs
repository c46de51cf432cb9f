//! Spherical Gaussians (THEORY §1.1–1.4).
//!
//! A spherical Gaussian (SG) is `G(v) = μ exp(λ(v·ξ − 1))` with unit axis `ξ`, sharpness `λ ≥ 0`
//! and amplitude `μ`. Products of SGs are SGs, and their integrals over the sphere and over a
//! hemisphere have closed forms or cheap exact 1D reductions ([`crate::hemisphere`]).
//!
//! # Example
//!
//! ```
//! use adaptive_bmc::hemisphere::Route;
//! use adaptive_bmc::sg::SphericalGaussian;
//! use glam::DVec3;
//!
//! # fn main() -> adaptive_bmc::Result<()> {
//! let light = SphericalGaussian::new(DVec3::new(0.0, 0.6, 0.8), 40.0, 2.0)?;
//! let lobe = SphericalGaussian::new(DVec3::Z, 10.0, 1.0)?;
//! let prod = light.product(&lobe);
//! let v = DVec3::new(0.0, 0.28, 0.96);
//! assert!((prod.eval(v) - light.eval(v) * lobe.eval(v)).abs() < 1e-14);
//! // Inner product over the sphere = sphere integral of the product.
//! assert!((light.inner_product(&lobe) - prod.sphere_integral()).abs() < 1e-15);
//! // Integral over the upper hemisphere around +z (a lobe well above the horizon keeps
//! // nearly all of its mass).
//! let h = light.hemisphere_integral(DVec3::Z, Route::Exact);
//! assert!(h < light.sphere_integral() && h > 0.999 * light.sphere_integral());
//! # Ok(())
//! # }
//! ```

use crate::frame::Frame;
use glam::DVec3;

use crate::hemisphere::{self, Route};
use crate::{Error, Result};

/// A spherical Gaussian `G(v) = μ exp(λ(v·ξ − 1))`: unit axis `ξ`, sharpness `λ ≥ 0`, amplitude
/// `μ` (any finite real; negative amplitudes are allowed for signed sums).
///
/// The peak value `μ` is reached at `v = ξ`; the angular standard deviation is ≈ `1/√λ`. With
/// `λ = 0` the SG is the constant `μ` (its axis is then irrelevant).
///
/// # Example
///
/// ```
/// use adaptive_bmc::sg::SphericalGaussian;
/// use glam::DVec3;
/// # fn main() -> adaptive_bmc::Result<()> {
/// let g = SphericalGaussian::new(DVec3::X, 100.0, 3.0)?;
/// assert_eq!(g.eval(DVec3::X), 3.0);
/// assert!((g.eval(DVec3::Y) - 3.0 * (-100.0f64).exp()).abs() < 1e-50);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SphericalGaussian {
    axis: DVec3,
    sharpness: f64,
    amplitude: f64,
}

impl SphericalGaussian {
    /// Accepted deviation of the axis length from 1 in [`SphericalGaussian::new`].
    pub const UNIT_TOLERANCE: f64 = 1e-6;

    /// Creates an SG, validating its parameters; the axis is renormalised.
    ///
    /// # Errors
    ///
    /// * [`Error::NonFiniteDirection`] (index 0) if an axis component is NaN or infinite;
    /// * [`Error::NonUnitDirection`] (index 0) if `| |axis| − 1 | > 1e-6`;
    /// * [`Error::InvalidParameter`] if `sharpness` is negative or not finite (name
    ///   `"sharpness"`), or `amplitude` is not finite (name `"amplitude"`).
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let g = SphericalGaussian::new(DVec3::new(0.0, 0.0, 1.0 + 1e-9), 5.0, 1.0)?;
    /// assert_eq!(g.axis(), DVec3::Z);
    /// assert!(SphericalGaussian::new(DVec3::new(0.0, 0.0, 2.0), 5.0, 1.0).is_err());
    /// assert!(SphericalGaussian::new(DVec3::Z, -1.0, 1.0).is_err());
    /// # Ok(())
    /// # }
    /// ```
    pub fn new(axis: DVec3, sharpness: f64, amplitude: f64) -> Result<Self> {
        if !axis.is_finite() {
            return Err(Error::NonFiniteDirection {
                index: 0,
                value: axis.to_array(),
            });
        }
        let length = axis.length();
        if (length - 1.0).abs() > Self::UNIT_TOLERANCE {
            return Err(Error::NonUnitDirection {
                index: 0,
                length,
                tolerance: Self::UNIT_TOLERANCE,
            });
        }
        if !(sharpness.is_finite() && sharpness >= 0.0) {
            return Err(Error::InvalidParameter {
                name: "sharpness",
                value: sharpness,
                reason: "must be finite and >= 0",
            });
        }
        if !amplitude.is_finite() {
            return Err(Error::InvalidParameter {
                name: "amplitude",
                value: amplitude,
                reason: "must be finite",
            });
        }
        Ok(Self {
            axis: axis / length,
            sharpness,
            amplitude,
        })
    }

    /// Creates an SG without validation, for hot paths.
    ///
    /// The caller guarantees a unit `axis`, a finite `sharpness ≥ 0` and a finite `amplitude`.
    ///
    /// # Panics
    ///
    /// In debug builds only, if these preconditions are violated (axis length off by more than
    /// 1e-6).
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// let g = SphericalGaussian::from_normalized(DVec3::Y, 2.0, 0.5);
    /// assert_eq!(g.sharpness(), 2.0);
    /// ```
    #[inline]
    #[must_use]
    pub fn from_normalized(axis: DVec3, sharpness: f64, amplitude: f64) -> Self {
        debug_assert!(
            axis.is_finite() && (axis.length() - 1.0).abs() <= Self::UNIT_TOLERANCE,
            "axis must be a finite unit vector, got {axis:?}"
        );
        debug_assert!(
            sharpness.is_finite() && sharpness >= 0.0,
            "sharpness must be finite and >= 0, got {sharpness}"
        );
        debug_assert!(
            amplitude.is_finite(),
            "amplitude must be finite, got {amplitude}"
        );
        Self {
            axis,
            sharpness,
            amplitude,
        }
    }

    /// The unit axis `ξ` (direction of the peak).
    #[inline]
    #[must_use]
    pub fn axis(&self) -> DVec3 {
        self.axis
    }

    /// The sharpness `λ ≥ 0`.
    #[inline]
    #[must_use]
    pub fn sharpness(&self) -> f64 {
        self.sharpness
    }

    /// The amplitude `μ` (the peak value).
    #[inline]
    #[must_use]
    pub fn amplitude(&self) -> f64 {
        self.amplitude
    }

    /// The same lobe with another amplitude.
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// let g = SphericalGaussian::from_normalized(DVec3::Z, 2.0, 1.0).with_amplitude(4.0);
    /// assert_eq!(g.eval(DVec3::Z), 4.0);
    /// ```
    #[inline]
    #[must_use]
    pub fn with_amplitude(self, amplitude: f64) -> Self {
        Self { amplitude, ..self }
    }

    /// `G(v) = μ exp(−½ λ |v − ξ|²)`, which equals `μ exp(λ(v·ξ − 1))` for unit `v` but has no
    /// cancellation near the peak (THEORY §1.1). Never overflows for `|v| ≤ 1`-ish inputs.
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// let g = SphericalGaussian::from_normalized(DVec3::Z, 3.0, 2.0);
    /// let v = DVec3::new(0.6, 0.0, 0.8);
    /// assert!((g.eval(v) - 2.0 * (3.0 * (0.8 - 1.0f64)).exp()).abs() < 1e-15);
    /// ```
    #[inline]
    #[must_use]
    pub fn eval(&self, v: DVec3) -> f64 {
        self.amplitude * (-0.5 * self.sharpness * (v - self.axis).length_squared()).exp()
    }

    /// The product `G1 · G2`, itself an SG (THEORY §1.2):
    /// `λm = |λ1 ξ1 + λ2 ξ2|`, `ξm = (λ1 ξ1 + λ2 ξ2)/λm`,
    /// `μm = μ1 μ2 exp(−λ1 λ2 |ξ1 − ξ2|² / (λm + λ1 + λ2))`.
    ///
    /// `λm` is computed as `hypot(λ1 − λ2, √(λ1 λ2) |ξ1 + ξ2|)` and the exponent from `|ξ1 − ξ2|²`,
    /// so neither cancels. In the degenerate case `λm = 0` (equal sharpness, opposite axes, or
    /// both constant) the product is the constant `μ1 μ2 e^{−2λ1}`, returned with sharpness 0 and
    /// `other`'s axis.
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// let a = SphericalGaussian::from_normalized(DVec3::Z, 2.0, 1.0);
    /// let b = SphericalGaussian::from_normalized(-DVec3::Z, 2.0, 3.0);
    /// let p = a.product(&b);
    /// assert_eq!(p.sharpness(), 0.0);
    /// assert!((p.amplitude() - 3.0 * (-4.0f64).exp()).abs() < 1e-15);
    /// ```
    #[must_use]
    pub fn product(&self, other: &Self) -> Self {
        let (l1, l2) = (self.sharpness, other.sharpness);
        let (a1, a2) = (self.axis, other.axis);
        let mu = self.amplitude * other.amplitude;
        let g = l1.sqrt() * l2.sqrt();
        let lm = (l1 - l2).hypot(g * (a1 + a2).length());
        let denom = lm + l1 + l2;
        if denom == 0.0 {
            // Both constant.
            return Self::from_normalized(a2, 0.0, mu);
        }
        let q = g * (a1 - a2).length();
        let amplitude = mu * (-(q * q) / denom).exp();
        let s = l1 * a1 + l2 * a2;
        let len = s.length();
        if lm == 0.0 || len.is_nan() || len <= 0.0 {
            return Self::from_normalized(a2, 0.0, amplitude);
        }
        Self::from_normalized(s / len, lm, amplitude)
    }

    /// `∫_{S²} G = μ S(λ) = 2π μ (1 − e^{−2λ})/λ` (`4π μ` at `λ = 0`).
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// use std::f64::consts::PI;
    /// let g = SphericalGaussian::from_normalized(DVec3::Z, 0.0, 2.0);
    /// assert_eq!(g.sphere_integral(), 8.0 * PI);
    /// ```
    #[inline]
    #[must_use]
    pub fn sphere_integral(&self) -> f64 {
        self.amplitude * hemisphere::sphere_integral(self.sharpness)
    }

    /// The inner product `∫_{S²} G1 G2 = μm S(λm)` of two SGs (THEORY §1.3).
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// use std::f64::consts::PI;
    /// let a = SphericalGaussian::from_normalized(DVec3::Z, 1e4, 1.0);
    /// // Large-λ limit: 2π e^{λ1λ2/(λ1+λ2)(ξ1·ξ2 − 1)} / (λ1 + λ2) for equal axes = 2π/(2λ).
    /// assert!((a.inner_product(&a) - 2.0 * PI / 2e4).abs() < 1e-12 * 2.0 * PI / 2e4);
    /// ```
    #[inline]
    #[must_use]
    pub fn inner_product(&self, other: &Self) -> f64 {
        self.product(other).sphere_integral()
    }

    /// `∫_{ω·n ≥ 0} G = μ H(λ, ξ·n)` over the hemisphere around the unit `normal` (`ξ·n` is
    /// clamped to `[−1, 1]`). See [`Route`] for the accuracy and cost of the two routes.
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::hemisphere::Route;
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// let g = SphericalGaussian::from_normalized(DVec3::X, 8.0, 1.5);
    /// // Axis on the horizon: half the sphere integral.
    /// let h = g.hemisphere_integral(DVec3::Z, Route::Exact);
    /// assert!((h - 0.5 * g.sphere_integral()).abs() < 1e-14);
    /// ```
    #[inline]
    #[must_use]
    pub fn hemisphere_integral(&self, normal: DVec3, route: Route) -> f64 {
        self.amplitude
            * hemisphere::hemisphere_integral(self.sharpness, self.axis.dot(normal), route)
    }

    /// `∫_{ω·n ≥ 0} G (n·ω) = μ Hcos(λ, ξ·n)` over the hemisphere around the unit `normal`
    /// (`ξ·n` is clamped to `[−1, 1]`). See [`Route`] for the accuracy and cost of the two
    /// routes.
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::hemisphere::Route;
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// use std::f64::consts::PI;
    /// let g = SphericalGaussian::from_normalized(DVec3::Z, 0.0, 1.0);
    /// // Constant lobe: ∫_H cos = π.
    /// assert!((g.hemisphere_cosine_integral(DVec3::Z, Route::Fast) - PI).abs() < 1e-15);
    /// ```
    #[inline]
    #[must_use]
    pub fn hemisphere_cosine_integral(&self, normal: DVec3, route: Route) -> f64 {
        self.amplitude
            * hemisphere::hemisphere_cosine_integral(self.sharpness, self.axis.dot(normal), route)
    }

    /// Derivative of `μ H(λ, ξ·n)` with respect to the axis `ξ`, treating `H` as a function of
    /// `c = ξ·n`: `μ ∂H/∂c · n`, with the closed form
    /// `∂H/∂c = 2π λ e^{−λ(1 − s)} I1e(λ s)/(λ s)`, `s = √(1 − c²)` (exact route).
    ///
    /// Since `ξ` is a unit vector, an optimiser should project this onto the tangent plane at
    /// `ξ` (`g − (g·ξ) ξ`). Closed form, ≈ 70 ns; agrees with Richardson-extrapolated central
    /// differences of the exact route to 1e-9 (the differences' own accuracy).
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::hemisphere::Route;
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// let g = SphericalGaussian::from_normalized(DVec3::new(0.6, 0.0, 0.8), 5.0, 1.0);
    /// let grad = g.hemisphere_integral_axis_gradient(DVec3::Z);
    /// // Central difference in c = ξ·n.
    /// let f = |c: f64| adaptive_bmc::hemisphere::hemisphere_integral(5.0, c, Route::Exact);
    /// let h = 1e-6;
    /// let fd = (f(0.8 + h) - f(0.8 - h)) / (2.0 * h);
    /// assert!((grad.z - fd).abs() < 1e-7 * fd.abs());
    /// assert_eq!(grad.x, 0.0);
    /// ```
    #[must_use]
    pub fn hemisphere_integral_axis_gradient(&self, normal: DVec3) -> DVec3 {
        let c = self.axis.dot(normal);
        normal * (self.amplitude * hemisphere::hemisphere_integral_dc(self.sharpness, c))
    }

    /// Derivative of `μ Hcos(λ, ξ·n)` with respect to the axis `ξ`, treating `Hcos` as a function
    /// of `c = ξ·n`: `μ ∂Hcos/∂c · n`, with
    /// `∂Hcos/∂c = 2π λ ∫_0^{π/2} exp(−2λ sin²((e−β)/2)) (I1e(x)/x) cos³e de`,
    /// `x = λ cosβ cos e`, `β = asin c` (exact route; positive integrand, no cancellation).
    ///
    /// Project onto the tangent plane at `ξ` for constrained optimisation. Same quadrature as the
    /// exact route (≈ 13 µs); agrees with Richardson-extrapolated central differences to 1e-8
    /// (the differences' own accuracy).
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::hemisphere::{hemisphere_cosine_integral, Route};
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// let g = SphericalGaussian::from_normalized(DVec3::new(0.8, 0.0, -0.6), 20.0, 2.0);
    /// let grad = g.hemisphere_cosine_integral_axis_gradient(DVec3::Z);
    /// let f = |c: f64| 2.0 * hemisphere_cosine_integral(20.0, c, Route::Exact);
    /// let h = 1e-6;
    /// let fd = (f(-0.6 + h) - f(-0.6 - h)) / (2.0 * h);
    /// assert!((grad.z - fd).abs() < 1e-7 * fd.abs());
    /// ```
    #[must_use]
    pub fn hemisphere_cosine_integral_axis_gradient(&self, normal: DVec3) -> DVec3 {
        let c = self.axis.dot(normal);
        normal * (self.amplitude * hemisphere::hemisphere_cosine_integral_dc(self.sharpness, c))
    }
}

/// The lobes of an RGB mixture `Σ_j colour_j · exp(λ_j (ω·a_j − 1))` (unit amplitudes, the
/// colours carrying the weights) in flat per-component arrays, for evaluating it at many
/// directions ([`value`](Self::value)): a prior mean's value at a pixel's sample directions, for
/// example. Build it once per shading point from the lobes that matter there
/// ([`clear`](Self::clear) keeps the allocations).
///
/// # Example
/// ```
/// use adaptive_bmc::sg::{MixtureLanes, SphericalGaussian};
/// use glam::DVec3;
/// let axes = [DVec3::Z, DVec3::X, DVec3::Y, -DVec3::Z, DVec3::new(0.6, 0.0, 0.8)];
/// let sharpness = [2.0, 10.0, 0.0, 300.0, 50.0];
/// let colors = [DVec3::ONE, DVec3::X, DVec3::Y, DVec3::Z, DVec3::splat(0.5)];
/// let mut lanes = MixtureLanes::default();
/// for j in 0..5 {
///     lanes.push(axes[j], sharpness[j], colors[j]);
/// }
/// let w = DVec3::new(0.0, 0.6, 0.8);
/// let mut direct = DVec3::ZERO;
/// for j in 0..5 {
///     direct += colors[j] * SphericalGaussian::new(axes[j], sharpness[j], 1.0)?.eval(w);
/// }
/// let v = lanes.value(w, f64::INFINITY);
/// assert!((v - direct).abs().max_element() <= 1e-14 * direct.max_element());
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MixtureLanes {
    /// Axis x, y, z, sharpness, colour r, g, b.
    lanes: [Vec<f64>; 7],
}

impl MixtureLanes {
    /// Removes every lobe (the allocations stay).
    pub fn clear(&mut self) {
        for l in &mut self.lanes {
            l.clear();
        }
    }

    /// Adds the lobe `colour · exp(λ (ω·axis − 1))` (unit `axis`, `sharpness` λ ≥ 0).
    pub fn push(&mut self, axis: DVec3, sharpness: f64, color: DVec3) {
        let v = [axis.x, axis.y, axis.z, sharpness, color.x, color.y, color.z];
        for (l, x) in self.lanes.iter_mut().zip(v) {
            l.push(x);
        }
    }

    /// Replaces the lobes by the lobes `indices` of `source`, in that order (the allocations
    /// stay): a shading point's lobes from a mixture's, one pass per component array.
    ///
    /// # Panics
    ///
    /// If an index is not below `source.len()`.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::sg::MixtureLanes;
    /// use glam::DVec3;
    /// let mut all = MixtureLanes::default();
    /// all.push(DVec3::Z, 2.0, DVec3::ONE);
    /// all.push(DVec3::X, 10.0, DVec3::X);
    /// all.push(DVec3::Y, 5.0, DVec3::Y);
    /// let mut some = MixtureLanes::default();
    /// some.gather(&all, &[2, 0]);
    /// let mut direct = MixtureLanes::default();
    /// direct.push(DVec3::Y, 5.0, DVec3::Y);
    /// direct.push(DVec3::Z, 2.0, DVec3::ONE);
    /// assert_eq!(some, direct);
    /// ```
    pub fn gather(&mut self, source: &Self, indices: &[usize]) {
        let n = source.len();
        assert!(indices.iter().all(|&j| j < n), "gather: index out of range");
        for l in &mut self.lanes {
            l.clear();
        }
        #[cfg(target_arch = "x86_64")]
        if hemisphere::has_avx2_fma() {
            for l in &mut self.lanes {
                l.reserve(indices.len());
            }
            // SAFETY: the CPU has AVX2; every index is in range (checked above); every array
            // is empty with capacity for `indices.len()` values.
            #[allow(unsafe_code)]
            unsafe {
                self.gather_avx2(source, indices);
            }
            return;
        }
        for (l, s) in self.lanes.iter_mut().zip(&source.lanes) {
            l.extend(indices.iter().map(|&j| s[j]));
        }
    }

    /// [`gather`](Self::gather) four lobes at a time (AVX2 gathers), written into the arrays'
    /// reserved capacity (no zero fill first). Safety: every index below `source.len()`; every
    /// array empty with capacity for at least `indices.len()` values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(unsafe_code)]
    unsafe fn gather_avx2(&mut self, source: &Self, indices: &[usize]) {
        use std::arch::x86_64::{
            __m256i, _mm256_i64gather_pd, _mm256_loadu_si256, _mm256_storeu_pd,
        };
        let len = indices.len();
        let full = len / 4 * 4;
        let dst: [*mut f64; 7] = std::array::from_fn(|i| {
            debug_assert!(self.lanes[i].is_empty() && self.lanes[i].capacity() >= len);
            self.lanes[i].as_mut_ptr()
        });
        let src: [*const f64; 7] = std::array::from_fn(|i| source.lanes[i].as_ptr());
        for (q, chunk) in indices[..full].chunks_exact(4).enumerate() {
            // SAFETY: `chunk` is 4 readable usize = 4 i64 on x86_64 (unaligned load); the
            // indices are in range (the caller's contract); each destination has capacity
            // for 4 f64 from `4 q` (`4 q + 4 ≤ len`).
            unsafe {
                let vi = _mm256_loadu_si256(chunk.as_ptr().cast::<__m256i>());
                for (&d, &s) in dst.iter().zip(&src) {
                    let v = _mm256_i64gather_pd::<8>(s, vi);
                    _mm256_storeu_pd(d.add(4 * q), v);
                }
            }
        }
        for (i, &j) in indices.iter().enumerate().skip(full) {
            for (&d, &s) in dst.iter().zip(&src) {
                // SAFETY: `j` is in range; `i < len` is within the capacity.
                unsafe { d.add(i).write(*s.add(j)) };
            }
        }
        for l in &mut self.lanes {
            // SAFETY: the first `len` values of every array were written above.
            unsafe { l.set_len(len) };
        }
    }

    /// The number of lobes.
    #[must_use]
    pub fn len(&self) -> usize {
        self.lanes[0].len()
    }

    /// Whether there are no lobes.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.lanes[0].is_empty()
    }

    /// The mixture's value at the unit direction `w`, leaving out the lobes whose exponent
    /// `λ_j (w·a_j − 1)` is at most `−cutoff` (each adds at most `e^{−cutoff}` of its colour;
    /// `f64::INFINITY` keeps every lobe). Where the CPU has AVX2 and FMA, four lobes at a time in
    /// 4-lane registers (the last 1–3 as one more group of four; `exp` within 2 ulp of libm's,
    /// four partial sums added at the end; an exponent below −708 counts as −708, i.e.
    /// ≤ 3e-308 of its colour), otherwise one at a time by `f64::exp`; either way equal to the
    /// direct sum to rounding.
    #[must_use]
    pub fn value(&self, w: DVec3, cutoff: f64) -> DVec3 {
        let mut v = [DVec3::ZERO];
        let [a, b, c, d, e, f, g] = &self.lanes;
        hemisphere::sg_rgb_sums([a, b, c, d, e, f, g], &[w], cutoff, &mut v);
        v[0]
    }

    /// [`value`](Self::value) at each unit direction of `ws`, into the same place of `out`
    /// (the same values bit for bit; the CPU dispatch and the arrays' setup once for all the
    /// directions).
    ///
    /// # Errors
    ///
    /// [`Error::LengthMismatch`] if `out.len() != ws.len()` (nothing is written).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::sg::MixtureLanes;
    /// use glam::DVec3;
    /// let mut lanes = MixtureLanes::default();
    /// lanes.push(DVec3::Z, 2.0, DVec3::ONE);
    /// lanes.push(DVec3::X, 10.0, DVec3::X);
    /// let ws = [DVec3::Z, DVec3::new(0.6, 0.0, 0.8)];
    /// let mut out = [DVec3::ZERO; 2];
    /// lanes.values(&ws, 40.0, &mut out)?;
    /// assert_eq!(out, [lanes.value(ws[0], 40.0), lanes.value(ws[1], 40.0)]);
    /// assert!(lanes.values(&ws, 40.0, &mut out[..1]).is_err());
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn values(&self, ws: &[DVec3], cutoff: f64, out: &mut [DVec3]) -> Result<()> {
        if out.len() != ws.len() {
            return Err(Error::LengthMismatch {
                what: "MixtureLanes::values outputs (one per direction)",
                expected: ws.len(),
                found: out.len(),
            });
        }
        let [a, b, c, d, e, f, g] = &self.lanes;
        hemisphere::sg_rgb_sums([a, b, c, d, e, f, g], ws, cutoff, out);
        Ok(())
    }
}

/// A shading point's lobes of a [`MixtureLanes`] that reach a product with its measure, in the
/// point's local frame (by [`MixtureLanes::cull_to_frame`]): indices into the mixture, local
/// axes and sharpness, in the mixture's order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameLobes {
    /// The lobes' indices in the mixture.
    pub indices: Vec<usize>,
    /// Their axes in the local frame.
    pub axes: Vec<DVec3>,
    /// Their sharpness.
    pub sharpness: Vec<f64>,
}

impl MixtureLanes {
    /// The lobes that matter at a shading point with local frame `frame` (normal
    /// `frame.normal()`), four lobes at a time where the CPU has AVX2 (the same operations in
    /// the same order as the scalar route, so the same lobes either way):
    ///
    /// * into `above` (indices, in order), every lobe whose exponent can exceed `−cutoff` on
    ///   the upper hemisphere: a lobe with `c = a·n < 0` is at most `exp(λ (√(1 − c²) − 1))`
    ///   there and is left out when that exponent is at most `−cutoff`;
    /// * into `out`, those of them whose SG product with at least one of the lobes `terms`
    ///   (local unit axis, sharpness; sharpness 0 is a constant, which every lobe reaches) has
    ///   an amplitude exponent above `−cutoff` (the stable form of
    ///   [`SphericalGaussian::product`]: `−λ_j λ_t |a_j − b_t|² / (|λ_j a_j + λ_t b_t| + λ_j +
    ///   λ_t)`), with their axes rotated into the local frame.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::frame::Frame;
    /// use adaptive_bmc::sg::{FrameLobes, MixtureLanes};
    /// use glam::DVec3;
    /// let mut lanes = MixtureLanes::default();
    /// lanes.push(DVec3::Z, 10.0, DVec3::ONE); // at the normal
    /// lanes.push(-DVec3::Z, 100.0, DVec3::ONE); // far below the horizon
    /// lanes.push(DVec3::X, 100.0, DVec3::ONE); // on the horizon, far from the term's lobe
    /// let (mut above, mut out) = (Vec::new(), FrameLobes::default());
    /// let frame = Frame::from_normal(DVec3::Z)?;
    /// lanes.cull_to_frame(&frame, &[(DVec3::Z, 100.0)], 40.0, &mut above, &mut out);
    /// assert_eq!(above, [0, 2]);
    /// assert_eq!(out.indices, [0]);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn cull_to_frame(
        &self,
        frame: &Frame,
        terms: &[(DVec3, f64)],
        cutoff: f64,
        above: &mut Vec<usize>,
        out: &mut FrameLobes,
    ) {
        above.clear();
        out.indices.clear();
        out.axes.clear();
        out.sharpness.clear();
        #[cfg(target_arch = "x86_64")]
        if crate::hemisphere::has_avx2_fma() {
            // SAFETY: the CPU has AVX2.
            #[allow(unsafe_code)]
            unsafe {
                self.cull_to_frame_avx2(frame, terms, cutoff, above, out);
            }
            return;
        }
        self.cull_to_frame_scalar(frame, terms, cutoff, above, out);
    }

    /// [`cull_to_frame`](Self::cull_to_frame) one lobe at a time (the portable route), into the
    /// outputs sized here.
    fn cull_to_frame_scalar(
        &self,
        frame: &Frame,
        terms: &[(DVec3, f64)],
        cutoff: f64,
        above: &mut Vec<usize>,
        out: &mut FrameLobes,
    ) {
        let n = self.len();
        above.resize(n, 0);
        out.indices.resize(n, 0);
        out.axes.resize(n, DVec3::ZERO);
        out.sharpness.resize(n, 0.0);
        let [ax, ay, az, lam, ..] = &self.lanes;
        let nrm = frame.normal();
        let (mut na, mut nr) = (0, 0);
        for j in 0..ax.len() {
            let (aw, lj) = (DVec3::new(ax[j], ay[j], az[j]), lam[j]);
            let c = aw.dot(nrm);
            if c < 0.0 && lj * ((1.0 - c * c).max(0.0).sqrt() - 1.0) <= -cutoff {
                continue;
            }
            above[na] = j;
            na += 1;
            let a = frame.to_local(aw);
            let reaches = terms.iter().any(|&(b, lt)| {
                lt == 0.0 || {
                    let s = a * lj + b * lt;
                    let d = a - b;
                    -(lj * lt * d.dot(d)) / (s.length() + lj + lt) > -cutoff
                }
            });
            if reaches {
                out.indices[nr] = j;
                out.axes[nr] = a;
                out.sharpness[nr] = lj;
                nr += 1;
            }
        }
        above.truncate(na);
        out.indices.truncate(nr);
        out.axes.truncate(nr);
        out.sharpness.truncate(nr);
    }

    /// [`cull_to_frame_scalar`](Self::cull_to_frame_scalar) four lobes at a time (AVX2, no
    /// FMA: the scalar route's products and sums), written into the (cleared) outputs' spare
    /// capacity.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(unsafe_code)]
    unsafe fn cull_to_frame_avx2(
        &self,
        frame: &Frame,
        terms: &[(DVec3, f64)],
        cutoff: f64,
        above: &mut Vec<usize>,
        out: &mut FrameLobes,
    ) {
        use std::arch::x86_64::{
            __m256d, _mm256_add_pd, _mm256_cmp_pd, _mm256_cmpgt_epi64, _mm256_div_pd,
            _mm256_loadu_pd, _mm256_maskload_pd, _mm256_max_pd, _mm256_movemask_pd, _mm256_mul_pd,
            _mm256_or_pd, _mm256_set1_epi64x, _mm256_set1_pd, _mm256_setr_epi64x,
            _mm256_setzero_pd, _mm256_sqrt_pd, _mm256_storeu_pd, _mm256_sub_pd, _mm256_xor_pd,
            _CMP_GT_OQ, _CMP_NLE_UQ, _CMP_NLT_UQ,
        };
        let [ax, ay, az, lam, ..] = &self.lanes;
        let n = ax.len();
        above.reserve(n);
        out.indices.reserve(n);
        out.axes.reserve(n);
        out.sharpness.reserve(n);
        let (p_above, p_idx) = (above.as_mut_ptr(), out.indices.as_mut_ptr());
        let (p_axes, p_sharp) = (out.axes.as_mut_ptr(), out.sharpness.as_mut_ptr());
        let k = _mm256_set1_pd;
        let (fx, fy, fz) = (frame.tangent(), frame.bitangent(), frame.normal());
        let dot = |x: __m256d, y: __m256d, z: __m256d, v: DVec3| {
            _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(x, k(v.x)), _mm256_mul_pd(y, k(v.y))),
                _mm256_mul_pd(z, k(v.z)),
            )
        };
        let sq = |x: __m256d, y: __m256d, z: __m256d| {
            _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y)),
                _mm256_mul_pd(z, z),
            )
        };
        let (zero, one, neg_cut, sign) = (_mm256_setzero_pd(), k(1.0), k(-cutoff), k(-0.0));
        // The tail group's lanes `< n % 4` (sign bits set).
        let tail_mask = _mm256_cmpgt_epi64(
            _mm256_set1_epi64x((n % 4) as i64),
            _mm256_setr_epi64x(0, 1, 2, 3),
        );
        // A constant term (sharpness 0) is reached by every lobe; the other terms' broadcasts
        // and the products `b·t` (the same products as in the loop, so the same sums) once per
        // call for up to `PRE` terms, in registers or on the stack instead of per group.
        let any_constant = terms.iter().any(|&(_, lt)| lt == 0.0);
        const PRE: usize = 4;
        // (Uninitialised, not zeroed: a zeroed array cost one `memset` call per call.)
        let mut pre = [std::mem::MaybeUninit::<[__m256d; 7]>::uninit(); PRE];
        let pre_n = if any_constant || terms.len() > PRE {
            0
        } else {
            terms.len()
        };
        for (p, &(b, lt)) in pre.iter_mut().zip(&terms[..pre_n]) {
            let (bx, by, bz, t) = (k(b.x), k(b.y), k(b.z), k(lt));
            p.write([
                bx,
                by,
                bz,
                t,
                _mm256_mul_pd(bx, t),
                _mm256_mul_pd(by, t),
                _mm256_mul_pd(bz, t),
            ]);
        }
        // SAFETY: the first `pre_n ≤ PRE` elements were written just above; `MaybeUninit<T>`
        // has the layout of `T`.
        let pre: &[[__m256d; 7]] =
            unsafe { std::slice::from_raw_parts(pre.as_ptr().cast(), pre_n) };
        let (mut na, mut nr) = (0, 0);
        let mut j = 0;
        while j < n {
            let len = (n - j).min(4);
            // SAFETY: a full group reads 4 f64 from `j` (< n − 3); a tail reads its `len` lanes
            // by a masked load (the other lanes 0.0 and not accessed). The loads are unaligned.
            let load = |s: &[f64]| unsafe {
                if len == 4 {
                    _mm256_loadu_pd(s.as_ptr().add(j))
                } else {
                    _mm256_maskload_pd(s.as_ptr().add(j), tail_mask)
                }
            };
            let (x, y, z, l) = (load(ax), load(ay), load(az), load(lam));
            let c = dot(x, y, z, fz);
            let h = _mm256_mul_pd(
                l,
                _mm256_sub_pd(
                    _mm256_sqrt_pd(_mm256_max_pd(_mm256_sub_pd(one, _mm256_mul_pd(c, c)), zero)),
                    one,
                ),
            );
            // Kept unless c < 0 and h ≤ −cutoff.
            let keep = _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_NLT_UQ>(c, zero),
                _mm256_cmp_pd::<_CMP_NLE_UQ>(h, neg_cut),
            );
            let hm = _mm256_movemask_pd(keep) & ((1i32 << len) - 1);
            if hm == 0 {
                j += 4;
                continue;
            }
            let (lx, ly, lz) = (dot(x, y, z, fx), dot(x, y, z, fy), c);
            // The exponent of the product with one term is above `−cutoff` (lanes as bits).
            let reach = |[bx, by, bz, t, bxt, byt, bzt]: [__m256d; 7]| {
                let sx = _mm256_add_pd(_mm256_mul_pd(lx, l), bxt);
                let sy = _mm256_add_pd(_mm256_mul_pd(ly, l), byt);
                let sz = _mm256_add_pd(_mm256_mul_pd(lz, l), bzt);
                let (dx, dy, dz) = (
                    _mm256_sub_pd(lx, bx),
                    _mm256_sub_pd(ly, by),
                    _mm256_sub_pd(lz, bz),
                );
                let num = _mm256_xor_pd(_mm256_mul_pd(_mm256_mul_pd(l, t), sq(dx, dy, dz)), sign);
                let den = _mm256_add_pd(_mm256_add_pd(_mm256_sqrt_pd(sq(sx, sy, sz)), l), t);
                let e = _mm256_div_pd(num, den);
                _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(e, neg_cut))
            };
            let mut rm = 0;
            if any_constant {
                rm = 0xf;
            } else if pre_n == terms.len() {
                for &p in pre {
                    rm |= reach(p);
                    if rm & hm == hm {
                        break;
                    }
                }
            } else {
                for &(b, lt) in terms {
                    let (bx, by, bz, t) = (k(b.x), k(b.y), k(b.z), k(lt));
                    let bt = (
                        _mm256_mul_pd(bx, t),
                        _mm256_mul_pd(by, t),
                        _mm256_mul_pd(bz, t),
                    );
                    rm |= reach([bx, by, bz, t, bt.0, bt.1, bt.2]);
                    if rm & hm == hm {
                        break;
                    }
                }
            }
            rm &= hm;
            let mut v = [[0.0; 4]; 4];
            for (s, r) in v.iter_mut().zip([lx, ly, lz, l]) {
                // SAFETY: `s` holds 4 f64; the store is unaligned.
                unsafe { _mm256_storeu_pd(s.as_mut_ptr(), r) };
            }
            let [vx, vy, vz, vl] = v;
            // SAFETY: `na` and `nr` stay below `j + i + 1 ≤ n`, within the reserved capacity;
            // each slot is written before the length covers it.
            unsafe {
                if hm == 0xf && rm == 0xf {
                    for i in 0..4 {
                        p_above.add(na + i).write(j + i);
                        p_idx.add(nr + i).write(j + i);
                        p_axes.add(nr + i).write(DVec3::new(vx[i], vy[i], vz[i]));
                    }
                    _mm256_storeu_pd(p_sharp.add(nr), l);
                    na += 4;
                    nr += 4;
                } else {
                    for i in 0..len {
                        p_above.add(na).write(j + i);
                        na += ((hm >> i) & 1) as usize;
                        p_idx.add(nr).write(j + i);
                        p_axes.add(nr).write(DVec3::new(vx[i], vy[i], vz[i]));
                        p_sharp.add(nr).write(vl[i]);
                        nr += ((rm >> i) & 1) as usize;
                    }
                }
            }
            j += 4;
        }
        // SAFETY: the first `na` / `nr` slots are written (above).
        unsafe {
            above.set_len(na);
            out.indices.set_len(nr);
            out.axes.set_len(nr);
            out.sharpness.set_len(nr);
        }
    }

    /// Into `out`, the lobes of `indices` (in order) whose exponent can exceed `−cutoff`
    /// somewhere in the cone of unit axis `m` and cosine `cos_t` (`sin_t = √(1 − cos_t²)`): a
    /// lobe with `c = a·m < cos_t` is at most `exp(λ (cos(ψ − θ) − 1))` there (`ψ = acos c`).
    /// Four lobes at a time where the CPU has AVX2 (the scalar route's operations, so the
    /// same lobes either way).
    ///
    /// # Panics
    ///
    /// If an index is not below [`len`](Self::len).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::sg::MixtureLanes;
    /// use glam::DVec3;
    /// let mut lanes = MixtureLanes::default();
    /// lanes.push(DVec3::Z, 100.0, DVec3::ONE); // in the cone
    /// lanes.push(DVec3::X, 100.0, DVec3::ONE); // far from it
    /// lanes.push(DVec3::X, 1.0, DVec3::ONE); // broad
    /// let mut out = Vec::new();
    /// let c: f64 = 0.9;
    /// lanes.cull_to_cone(&[0, 1, 2], DVec3::Z, c, (1.0 - c * c).sqrt(), 40.0, &mut out);
    /// assert_eq!(out, [0, 2]);
    /// ```
    pub fn cull_to_cone(
        &self,
        indices: &[usize],
        m: DVec3,
        cos_t: f64,
        sin_t: f64,
        cutoff: f64,
        out: &mut Vec<usize>,
    ) {
        out.clear();
        out.resize(indices.len(), 0);
        let n = self.len();
        assert!(
            indices.iter().all(|&j| j < n),
            "cull_to_cone: index out of range"
        );
        #[cfg(target_arch = "x86_64")]
        let count = if crate::hemisphere::has_avx2_fma() {
            // SAFETY: the CPU has AVX2; every index is in range (checked above).
            #[allow(unsafe_code)]
            unsafe {
                self.cull_to_cone_avx2(indices, m, [cos_t, sin_t, cutoff], out)
            }
        } else {
            self.cull_to_cone_scalar(indices, m, [cos_t, sin_t, cutoff], out)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let count = self.cull_to_cone_scalar(indices, m, [cos_t, sin_t, cutoff], out);
        out.truncate(count);
    }

    /// [`cull_to_cone`](Self::cull_to_cone) and [`gather`](Self::gather) in one pass: into
    /// `out` (cleared first; the allocations stay), the lobes of `indices` (in order) that
    /// `cull_to_cone` keeps, the same lobes with the same values (where the CPU has AVX2: one
    /// set of gathers per four lobes, the kept lanes packed by a permutation and stored into
    /// the arrays' reserved capacity).
    ///
    /// # Panics
    ///
    /// If an index is not below [`len`](Self::len).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::sg::MixtureLanes;
    /// use glam::DVec3;
    /// let mut lanes = MixtureLanes::default();
    /// lanes.push(DVec3::Z, 100.0, DVec3::ONE); // in the cone
    /// lanes.push(DVec3::X, 100.0, DVec3::ONE); // far from it
    /// lanes.push(DVec3::X, 1.0, DVec3::Y); // broad
    /// let c: f64 = 0.9;
    /// let mut out = MixtureLanes::default();
    /// lanes.cull_to_cone_gather(&[0, 1, 2], DVec3::Z, c, (1.0 - c * c).sqrt(), 40.0, &mut out);
    /// let mut direct = MixtureLanes::default();
    /// direct.gather(&lanes, &[0, 2]);
    /// assert_eq!(out, direct);
    /// ```
    pub fn cull_to_cone_gather(
        &self,
        indices: &[usize],
        m: DVec3,
        cos_t: f64,
        sin_t: f64,
        cutoff: f64,
        out: &mut MixtureLanes,
    ) {
        let n = self.len();
        assert!(
            indices.iter().all(|&j| j < n),
            "cull_to_cone_gather: index out of range"
        );
        out.clear();
        #[cfg(target_arch = "x86_64")]
        if crate::hemisphere::has_avx2_fma() {
            for l in &mut out.lanes {
                l.reserve(indices.len() + 3);
            }
            // SAFETY: the CPU has AVX2; every index is in range (checked above); every array
            // of `out` is empty with capacity for `indices.len() + 3` values.
            #[allow(unsafe_code)]
            unsafe {
                self.cull_to_cone_gather_avx2(indices, m, [cos_t, sin_t, cutoff], out);
            }
            return;
        }
        let mut keep = vec![0; indices.len()];
        let count = self.cull_to_cone_scalar(indices, m, [cos_t, sin_t, cutoff], &mut keep);
        out.gather(self, &keep[..count]);
    }

    /// [`cull_to_cone_gather`](Self::cull_to_cone_gather) four lobes at a time: the test of
    /// [`cull_to_cone_avx2`](Self::cull_to_cone_avx2) (the same operations), the seven arrays
    /// gathered, the kept lanes moved to the front (a 32-bit permutation per mask) and stored
    /// four at a time at the running count (the lanes past it are overwritten by the next store
    /// or left past the length). Safety: every index below `self.len()`; every array of `out`
    /// empty with capacity for `indices.len() + 3` values.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(unsafe_code)]
    unsafe fn cull_to_cone_gather_avx2(
        &self,
        indices: &[usize],
        m: DVec3,
        [cos_t, sin_t, cutoff]: [f64; 3],
        out: &mut MixtureLanes,
    ) {
        use std::arch::x86_64::{
            __m256i, _mm256_add_pd, _mm256_castpd_si256, _mm256_castsi256_pd, _mm256_cmp_pd,
            _mm256_i64gather_pd, _mm256_loadu_si256, _mm256_max_pd, _mm256_min_pd,
            _mm256_movemask_pd, _mm256_mul_pd, _mm256_or_pd, _mm256_permutevar8x32_epi32,
            _mm256_set1_pd, _mm256_setzero_pd, _mm256_sqrt_pd, _mm256_storeu_pd, _mm256_sub_pd,
            _CMP_GE_OQ, _CMP_GT_OQ,
        };
        /// Per 4-bit lane mask, the 32-bit permutation that moves the set 64-bit lanes to the
        /// front in order.
        const PACK: [[i32; 8]; 16] = {
            let mut t = [[0i32; 8]; 16];
            let mut mask = 0;
            while mask < 16 {
                let mut at = 0;
                let mut lane = 0;
                while lane < 4 {
                    if mask >> lane & 1 == 1 {
                        t[mask][2 * at] = 2 * lane;
                        t[mask][2 * at + 1] = 2 * lane + 1;
                        at += 1;
                    }
                    lane += 1;
                }
                mask += 1;
            }
            t
        };
        let [ax, ay, az, lam, cr, cg, cb] = &self.lanes;
        let dst: [*mut f64; 7] = std::array::from_fn(|i| {
            debug_assert!(out.lanes[i].is_empty() && out.lanes[i].capacity() >= indices.len() + 3);
            out.lanes[i].as_mut_ptr()
        });
        let k = _mm256_set1_pd;
        let (mx, my, mz) = (k(m.x), k(m.y), k(m.z));
        let (zero, one, neg_one) = (_mm256_setzero_pd(), k(1.0), k(-1.0));
        let (ct, st, neg_cut) = (k(cos_t), k(sin_t), k(-cutoff));
        let mut count = 0;
        for chunk in indices.chunks(4) {
            // SAFETY: a full chunk is 4 `usize` = 4 i64 on x86_64, a tail is copied into a
            // 4-i64 buffer (unaligned loads); every index is below the arrays' length (the
            // caller's contract), the padding 0 too (non-empty arrays).
            let vi = unsafe {
                if chunk.len() == 4 {
                    _mm256_loadu_si256(chunk.as_ptr().cast::<__m256i>())
                } else {
                    let mut idx = [0usize; 4];
                    idx[..chunk.len()].copy_from_slice(chunk);
                    _mm256_loadu_si256(idx.as_ptr().cast::<__m256i>())
                }
            };
            let g = |s: &[f64]| unsafe { _mm256_i64gather_pd::<8>(s.as_ptr(), vi) };
            let (x, y, z, l) = (g(ax), g(ay), g(az), g(lam));
            let dot = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(x, mx), _mm256_mul_pd(y, my)),
                _mm256_mul_pd(z, mz),
            );
            let c = _mm256_max_pd(_mm256_min_pd(dot, one), neg_one);
            let s = _mm256_sqrt_pd(_mm256_max_pd(_mm256_sub_pd(one, _mm256_mul_pd(c, c)), zero));
            let best = _mm256_add_pd(_mm256_mul_pd(c, ct), _mm256_mul_pd(s, st));
            let keep = _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(c, ct),
                _mm256_cmp_pd::<_CMP_GT_OQ>(_mm256_mul_pd(l, _mm256_sub_pd(best, one)), neg_cut),
            );
            let bits = (_mm256_movemask_pd(keep) & ((1 << chunk.len()) - 1)) as usize;
            if bits == 0 {
                continue;
            }
            // SAFETY: `PACK[bits]` is 8 readable i32 (unaligned load).
            let perm = unsafe { _mm256_loadu_si256(PACK[bits].as_ptr().cast::<__m256i>()) };
            let pack =
                |v| _mm256_castsi256_pd(_mm256_permutevar8x32_epi32(_mm256_castpd_si256(v), perm));
            let v = [x, y, z, l, g(cr), g(cg), g(cb)];
            for (&d, &v) in dst.iter().zip(&v) {
                // SAFETY: `count` ≤ 4 × the chunks before, so `count + 4 ≤ indices.len() + 3`,
                // within the capacity.
                unsafe { _mm256_storeu_pd(d.add(count), pack(v)) };
            }
            count += bits.count_ones() as usize;
        }
        for l in &mut out.lanes {
            // SAFETY: the first `count` values of every array were written above.
            unsafe { l.set_len(count) };
        }
    }

    /// [`cull_to_cone`](Self::cull_to_cone) one lobe at a time, into the pre-sized `out`;
    /// returns the count.
    fn cull_to_cone_scalar(
        &self,
        indices: &[usize],
        m: DVec3,
        [cos_t, sin_t, cutoff]: [f64; 3],
        out: &mut [usize],
    ) -> usize {
        let [ax, ay, az, lam, ..] = &self.lanes;
        let mut count = 0;
        for &j in indices {
            let c = DVec3::new(ax[j], ay[j], az[j]).dot(m).clamp(-1.0, 1.0);
            let keep = c >= cos_t || {
                let best = c * cos_t + (1.0 - c * c).max(0.0).sqrt() * sin_t;
                lam[j] * (best - 1.0) > -cutoff
            };
            out[count] = j;
            count += usize::from(keep);
        }
        count
    }

    /// [`cull_to_cone_scalar`](Self::cull_to_cone_scalar) four lobes at a time (AVX2
    /// gathers, no FMA). Safety: every index below [`len`](Self::len).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(unsafe_code)]
    unsafe fn cull_to_cone_avx2(
        &self,
        indices: &[usize],
        m: DVec3,
        [cos_t, sin_t, cutoff]: [f64; 3],
        out: &mut [usize],
    ) -> usize {
        use std::arch::x86_64::{
            __m256i, _mm256_add_pd, _mm256_cmp_pd, _mm256_i64gather_pd, _mm256_loadu_si256,
            _mm256_max_pd, _mm256_min_pd, _mm256_movemask_pd, _mm256_mul_pd, _mm256_or_pd,
            _mm256_set1_pd, _mm256_setzero_pd, _mm256_sqrt_pd, _mm256_sub_pd, _CMP_GE_OQ,
            _CMP_GT_OQ,
        };
        let [ax, ay, az, lam, ..] = &self.lanes;
        let k = _mm256_set1_pd;
        let (mx, my, mz) = (k(m.x), k(m.y), k(m.z));
        let (zero, one, neg_one) = (_mm256_setzero_pd(), k(1.0), k(-1.0));
        let (ct, st, neg_cut) = (k(cos_t), k(sin_t), k(-cutoff));
        let mut count = 0;
        for chunk in indices.chunks(4) {
            // SAFETY: a full chunk is 4 `usize` = 4 i64 on x86_64, a tail is copied into a
            // 4-i64 buffer (unaligned loads); every index is below the arrays' length (the
            // caller's contract), the padding 0 too (non-empty arrays).
            let vi = unsafe {
                if chunk.len() == 4 {
                    _mm256_loadu_si256(chunk.as_ptr().cast::<__m256i>())
                } else {
                    let mut idx = [0usize; 4];
                    idx[..chunk.len()].copy_from_slice(chunk);
                    _mm256_loadu_si256(idx.as_ptr().cast::<__m256i>())
                }
            };
            let g = |s: &[f64]| unsafe { _mm256_i64gather_pd::<8>(s.as_ptr(), vi) };
            let (x, y, z, l) = (g(ax), g(ay), g(az), g(lam));
            let dot = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(x, mx), _mm256_mul_pd(y, my)),
                _mm256_mul_pd(z, mz),
            );
            let c = _mm256_max_pd(_mm256_min_pd(dot, one), neg_one);
            let s = _mm256_sqrt_pd(_mm256_max_pd(_mm256_sub_pd(one, _mm256_mul_pd(c, c)), zero));
            let best = _mm256_add_pd(_mm256_mul_pd(c, ct), _mm256_mul_pd(s, st));
            let keep = _mm256_or_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(c, ct),
                _mm256_cmp_pd::<_CMP_GT_OQ>(_mm256_mul_pd(l, _mm256_sub_pd(best, one)), neg_cut),
            );
            let bits = _mm256_movemask_pd(keep);
            if bits == 0xf && chunk.len() == 4 {
                out[count..count + 4].copy_from_slice(chunk);
                count += 4;
                continue;
            }
            for (i, &j) in chunk.iter().enumerate() {
                out[count] = j;
                count += ((bits >> i) & 1) as usize;
            }
        }
        count
    }
}

#[cfg(test)]
mod tests {
    use super::MixtureLanes;
    use glam::DVec3;

    /// Uniform numbers in [0, 1) from a xorshift64 stream (reproducible test data).
    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// [`MixtureLanes::value`] equals the per-lobe sum to rounding for every tail length (the
    /// last 1–3 lobes of the 4-lane route are a masked group), on lobes picked by
    /// [`MixtureLanes::gather`], with and without the cutoff.
    #[test]
    fn value_of_gathered_lobes_equals_the_direct_sum() {
        let mut next = uniform(0x9e37_79b9_7f4a_7c15);
        let mut unit = || {
            DVec3::new(2.0 * next() - 1.0, 2.0 * next() - 1.0, 2.0 * next() - 1.0)
                .normalize_or(DVec3::Z)
        };
        let n = 23;
        let axes: Vec<DVec3> = (0..n).map(|_| unit()).collect();
        let sharpness: Vec<f64> = (0..n).map(|i| [0.0, 2.0, 30.0, 300.0][i % 4]).collect();
        let colors: Vec<DVec3> = (0..n).map(|_| unit().abs()).collect();
        let mut all = MixtureLanes::default();
        for j in 0..n {
            all.push(axes[j], sharpness[j], colors[j]);
        }
        let mut some = MixtureLanes::default();
        for m in 0..=9 {
            let picked: Vec<usize> = (0..m).map(|i| (i * 7 + 3) % n).collect();
            some.gather(&all, &picked);
            assert_eq!(some.len(), m);
            for _ in 0..50 {
                let w = unit();
                for cutoff in [f64::INFINITY, 40.0] {
                    let v = some.value(w, cutoff);
                    // The exponent `λ (w·a − 1)` itself carries a rounding error of ≈ λ ε (the
                    // 4-lane dot is fused), so each term is compared to (1 + λ) ε of itself.
                    let (mut direct, mut scale) = (DVec3::ZERO, 0.0f64);
                    for &j in &picked {
                        let t = sharpness[j] * (w.dot(axes[j]) - 1.0);
                        if t > -cutoff {
                            direct += colors[j] * t.exp();
                            scale += colors[j].max_element() * t.exp() * (1.0 + sharpness[j]);
                        }
                    }
                    let tol = 4.0 * f64::EPSILON * scale + 1e-300;
                    assert!(
                        (v - direct).abs().max_element() <= tol,
                        "{m} lobes: {v} vs {direct}"
                    );
                }
            }
        }
    }

    /// [`MixtureLanes::cull_to_frame`], [`MixtureLanes::cull_to_cone`] and
    /// [`MixtureLanes::gather`] (4-lane where the CPU has AVX2) equal their scalar routes
    /// exactly: the same lobes, the same local axes bit for bit, for every tail length, normals
    /// across the sphere, sharp and broad lobes, and constant, broad and sharp measure terms.
    #[test]
    fn culls_and_gather_equal_the_scalar_routes() {
        use super::FrameLobes;
        use crate::frame::Frame;
        let mut next = uniform(0x2545_f491_4f6c_dd1d);
        let mut unit = move || {
            let v = DVec3::new(2.0 * next() - 1.0, 2.0 * next() - 1.0, 2.0 * next() - 1.0);
            let s = [0.0, 1.0, 8.0, 45.0, 300.0, 3000.0][(next() * 6.0) as usize % 6];
            (v.normalize_or(DVec3::Z), s)
        };
        let (mut checked_above, mut checked_reach, mut checked_cone) = (0, 0, 0);
        for n in 0..41 {
            let mut lanes = MixtureLanes::default();
            for _ in 0..n {
                let (a, l) = unit();
                lanes.push(a, l, DVec3::new(l, 1.0, 2.0));
            }
            for _ in 0..6 {
                let (nrm, _) = unit();
                let frame = Frame::from_normal(nrm).expect("unit normal");
                // 1–3 terms (a constant among them for some n), or 5–6 non-constant terms
                // (more than `cull_to_frame_avx2` prepares up front).
                let count = if n % 5 == 4 { 5 + n % 2 } else { 1 + n % 3 };
                let terms: Vec<(DVec3, f64)> = (0..count)
                    .map(|k| {
                        let (b, _) = unit();
                        let s = if count > 4 {
                            [20.0, 150.0, 1000.0, 3.0][(n + k) % 4]
                        } else {
                            [20.0, 150.0, 1000.0, 0.0][(n + k) % 4]
                        };
                        (b, s)
                    })
                    .collect();
                let (mut above, mut out) = (Vec::new(), FrameLobes::default());
                lanes.cull_to_frame(&frame, &terms, 40.0, &mut above, &mut out);
                let (mut above_s, mut out_s) = (Vec::new(), FrameLobes::default());
                lanes.cull_to_frame_scalar(&frame, &terms, 40.0, &mut above_s, &mut out_s);
                assert_eq!(above, above_s);
                assert_eq!(out.indices, out_s.indices);
                assert_eq!(out.sharpness, out_s.sharpness);
                for (a, b) in out.axes.iter().zip(&out_s.axes) {
                    assert_eq!(
                        a.to_array().map(f64::to_bits),
                        b.to_array().map(f64::to_bits)
                    );
                }
                checked_above += n - above_s.len();
                checked_reach += above_s.len() - out_s.indices.len();
                let (m, _) = unit();
                let cos_t = [1.0, 0.99, 0.7, 0.0][n % 4];
                let sin_t = (1.0f64 - cos_t * cos_t).max(0.0).sqrt();
                let mut cone = Vec::new();
                lanes.cull_to_cone(&above, m, cos_t, sin_t, 40.0, &mut cone);
                let mut cone_s = vec![0; above.len()];
                let c = lanes.cull_to_cone_scalar(&above, m, [cos_t, sin_t, 40.0], &mut cone_s);
                cone_s.truncate(c);
                assert_eq!(cone, cone_s);
                checked_cone += above.len() - c;
                let mut fused = MixtureLanes::default();
                // (Twice: the second time into used arrays.)
                for _ in 0..2 {
                    lanes.cull_to_cone_gather(&above, m, cos_t, sin_t, 40.0, &mut fused);
                    let mut two = MixtureLanes::default();
                    two.gather(&lanes, &cone);
                    assert_eq!(fused, two);
                }
                let mut g = MixtureLanes::default();
                g.gather(&lanes, &above);
                let mut direct = MixtureLanes::default();
                for &j in &above {
                    let l = &lanes.lanes;
                    direct.push(
                        DVec3::new(l[0][j], l[1][j], l[2][j]),
                        l[3][j],
                        DVec3::new(l[4][j], l[5][j], l[6][j]),
                    );
                }
                assert_eq!(g, direct);
            }
        }
        // Every test left some lobes out somewhere.
        assert!(checked_above > 0 && checked_reach > 0 && checked_cone > 0);
    }
}

//! Stable 64-bit keys from the bit patterns of parameters: cache keys
//! ([`PlanCache`](crate::cache::PlanCache)), point-set fingerprints and plan checksums.

use glam::DVec3;

use crate::kernel::{Kernel, SeKernel};
use crate::measure::SgMeasure;
use crate::points::PointSet;
use crate::prior::{ConstantMean, GpPrior};

/// A small, deterministic 64-bit hasher over exact bit patterns (no `RandomState`, so keys are
/// stable across runs and processes): every word is mixed with the SplitMix64 finaliser.
///
/// `-0.0` and `0.0` give different keys, as do NaNs with different payloads: keys identify
/// parameters bit for bit.
///
/// # Example
/// ```
/// use adaptive_bmc::quadrature::KeyHasher;
/// let mut a = KeyHasher::new(1);
/// a.write_f64(0.5);
/// let mut b = KeyHasher::new(1);
/// b.write_f64(0.5);
/// assert_eq!(a.finish(), b.finish());
/// b.write_f64(0.0);
/// assert_ne!(a.finish(), b.finish());
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KeyHasher(u64);

#[inline]
fn mix(mut x: u64) -> u64 {
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

impl KeyHasher {
    /// A hasher with a domain tag (different tags give unrelated keys).
    #[must_use]
    pub fn new(tag: u64) -> Self {
        Self(mix(tag ^ 0x243f_6a88_85a3_08d3))
    }

    /// Mixes in one word.
    #[inline]
    pub fn write_u64(&mut self, v: u64) {
        self.0 = mix(self.0.rotate_left(23) ^ v).wrapping_add(0x9e37_79b9_7f4a_7c15);
    }

    /// Mixes in the bit pattern of an `f64`.
    #[inline]
    pub fn write_f64(&mut self, v: f64) {
        self.write_u64(v.to_bits());
    }

    /// Mixes in the three components of a vector.
    #[inline]
    pub fn write_dvec3(&mut self, v: DVec3) {
        self.write_f64(v.x);
        self.write_f64(v.y);
        self.write_f64(v.z);
    }

    /// The key.
    #[must_use]
    pub fn finish(&self) -> u64 {
        mix(self.0)
    }
}

/// The fingerprint of a list of levels: every direction's bits, the level sizes and densities.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use adaptive_bmc::quadrature::point_set_key;
/// let a = Sobol::new(HemisphereMap::Uniform).levels(&[8, 8])?;
/// let b = Sobol::new(HemisphereMap::Uniform).levels(&[8, 8])?;
/// assert_eq!(point_set_key(&a), point_set_key(&b));
/// assert_ne!(point_set_key(&a), point_set_key(&a[..1]));
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[must_use]
pub fn point_set_key(levels: &[PointSet]) -> u64 {
    let mut h = KeyHasher::new(0x706f_696e_7473);
    h.write_u64(levels.len() as u64);
    for l in levels {
        h.write_u64(l.len() as u64);
        h.write_u64(l.density() as u64);
        for &d in l.directions() {
            h.write_dvec3(d);
        }
    }
    h.finish()
}

/// The key of a prior: length scale, signal variance, noise variance and the constant mean.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use adaptive_bmc::quadrature::prior_key;
/// let a = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
/// let b = GpPrior::new(SeKernel::new(0.5000001, 1.0)?, ConstantMean::grey(0.0));
/// assert_ne!(prior_key(&a), prior_key(&b));
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[must_use]
pub fn prior_key(prior: &GpPrior<SeKernel, ConstantMean>) -> u64 {
    let mut h = KeyHasher::new(0x70_7269_6f72);
    h.write_f64(prior.kernel().length_scale());
    h.write_f64(prior.kernel().variance());
    h.write_f64(prior.noise_variance());
    h.write_dvec3(prior.mean().0);
    h.finish()
}

/// The key of an [`SgMeasure`]: every term's axis, sharpness, amplitude and cosine flag, and the
/// route.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use adaptive_bmc::quadrature::measure_key;
/// let a = SgMeasure::diffuse(0.5)?;
/// assert_eq!(measure_key(&a), measure_key(&SgMeasure::diffuse(0.5)?));
/// assert_ne!(measure_key(&a), measure_key(&a.clone().with_route(Route::Fast)));
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[must_use]
pub fn measure_key(measure: &SgMeasure) -> u64 {
    let mut h = KeyHasher::new(0x6d65_6173);
    h.write_u64(measure.route() as u64);
    for t in measure.terms() {
        h.write_dvec3(t.lobe.axis());
        h.write_f64(t.lobe.sharpness());
        h.write_f64(t.lobe.amplitude());
        h.write_u64(u64::from(t.cosine));
    }
    h.finish()
}

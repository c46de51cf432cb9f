//! The SG-mixture prior mean at render time: per shading point, only the lobes that reach its
//! upper hemisphere, each evaluated only where it is not negligible.
//!
//! A lobe `c · exp(λ (ω·a − 1))` is at most `c · exp(λ (√(1 − (a·n)²) − 1))` on the hemisphere
//! of normal `n` when its axis is below the horizon (`a·n < 0`), and `c · exp(λ (ω·a − 1))` at a
//! direction ω: a lobe (or a lobe's value at ω) whose exponent is below −[`CUTOFF`] is skipped,
//! which changes the mean by less than `e^{−40} ≈ 4e-18` of that lobe's peak colour. The narrow
//! lobes of a fitted mixture cover a small part of the sphere, so most of them are skipped at
//! most samples; the value and integral are otherwise exactly [`SgMixture`]'s.

use adaptive_bmc::prelude::*;
use glam::DVec3;

/// The exponent below which a lobe's contribution is dropped (`e^{−40} ≈ 4e-18` of its peak).
pub const CUTOFF: f64 = 40.0;

/// A mixture's lobes in flat arrays: axis, sharpness, colour × amplitude.
#[derive(Clone, Debug, Default)]
pub struct MixtureLobes {
    axis: Vec<DVec3>,
    sharpness: Vec<f64>,
    color: Vec<DVec3>,
}

impl MixtureLobes {
    /// The lobes of `mixture`.
    pub fn new(mixture: &SgMixture) -> Self {
        let mut m = Self::default();
        for l in mixture.lobes() {
            m.axis.push(l.shape.axis());
            m.sharpness.push(l.shape.sharpness());
            m.color.push(l.color * l.shape.amplitude());
        }
        m
    }

    /// The indices of the lobes that reach the upper hemisphere of unit normal `n` (above the
    /// cutoff), into `active`.
    pub fn cull(&self, n: DVec3, active: &mut Vec<usize>) {
        active.clear();
        active.extend((0..self.axis.len()).filter(|&j| {
            let c = self.axis[j].dot(n);
            c >= 0.0 || self.sharpness[j] * ((1.0 - c * c).max(0.0).sqrt() - 1.0) > -CUTOFF
        }));
    }

    /// The mixture's value at unit world direction `w` from the `active` lobes.
    pub fn value(&self, active: &[usize], w: DVec3) -> DVec3 {
        let mut v = DVec3::ZERO;
        for &j in active {
            let t = self.sharpness[j] * (w.dot(self.axis[j]) - 1.0);
            if t > -CUTOFF {
                v += self.color[j] * t.exp();
            }
        }
        v
    }

    /// `∫ mixture · p` of the `active` lobes for the measure `measure` in the local frame
    /// `frame` ([`SgMixture::integral_in`] on those lobes).
    pub fn integral_in(&self, active: &[usize], frame: &Frame, measure: &SgMeasure) -> DVec3 {
        active
            .iter()
            .map(|&j| {
                let shape = SphericalGaussian::from_normalized(
                    frame.to_local(self.axis[j]).normalize(),
                    self.sharpness[j],
                    1.0,
                );
                self.color[j] * measure.sg_integral(&shape)
            })
            .sum()
    }
}

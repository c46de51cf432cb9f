//! The SG-mixture prior mean at render time: per shading point, only the lobes that reach it,
//! each evaluated only where it is not negligible.
//!
//! A lobe `c · exp(λ (ω·a − 1))` is at most `c · exp(λ (√(1 − (a·n)²) − 1))` on the hemisphere
//! of normal `n` when its axis is below the horizon (`a·n < 0`), and `c · exp(λ (ω·a − 1))` at a
//! direction ω: a lobe (or a lobe's value at ω) whose exponent is below −[`CUTOFF`] is skipped,
//! which changes the mean by less than `e^{−40} ≈ 4e-18` of that lobe's peak colour. In the
//! integral against a glossy measure, a lobe whose product with the BRDF's lobe is below that
//! cutoff is skipped as well ([`MixtureLobes::prepare`]). The narrow lobes of a fitted mixture
//! cover a small part of the sphere, so most of them are skipped at most samples (and, on a
//! glossy sphere, in most pixels' integrals); the value and integral are otherwise
//! [`SgMixture`]'s.

use adaptive_bmc::prelude::*;
use adaptive_bmc::sg::{FrameLobes, MixtureLanes};
use glam::DVec3;

/// The exponent below which a lobe's contribution is dropped (`e^{−40} ≈ 4e-18` of its peak).
pub const CUTOFF: f64 = 40.0;

/// Per-row buffers of [`MixtureLobes::prepare`].
#[derive(Clone, Debug, Default)]
pub struct PrepareScratch {
    terms: Vec<(DVec3, f64)>,
    lobes: FrameLobes,
    integrals: Vec<f64>,
}

/// A mixture's lobes in flat arrays: axis, sharpness, colour × amplitude (and the same in the
/// library's [`MixtureLanes`] form, for [`gather`](Self::gather)).
#[derive(Clone, Debug, Default)]
pub struct MixtureLobes {
    axis: Vec<DVec3>,
    sharpness: Vec<f64>,
    color: Vec<DVec3>,
    lanes: MixtureLanes,
}

impl MixtureLobes {
    /// The lobes of `mixture`.
    pub fn new(mixture: &SgMixture) -> Self {
        let mut m = Self::default();
        for l in mixture.lobes() {
            m.axis.push(l.shape.axis());
            m.sharpness.push(l.shape.sharpness());
            m.color.push(l.color * l.shape.amplitude());
            m.lanes.push(
                l.shape.axis(),
                l.shape.sharpness(),
                l.color * l.shape.amplitude(),
            );
        }
        m
    }

    /// Prepares the prior mean of one shading point with measure `measure` in the local frame
    /// `frame` (normal `frame.normal()`): puts the lobes that reach its upper hemisphere (above
    /// the cutoff) into `active`, for [`value`](Self::value), and returns their `∫ mixture · p`
    /// in closed form (the route of `measure`), by the library's batched
    /// [`SgMeasure::sg_integrals`] (4 lobes at a time on the fast route).
    ///
    /// The integral leaves out every lobe whose SG products with the measure's terms all have
    /// an amplitude below `e^{−CUTOFF}` of the two amplitudes' product (against a glossy
    /// measure: a narrow lobe far from the BRDF's lobe); such a lobe's integral is below
    /// `4π e^{−40} ≈ 5e-17` of that amplitude product per term. The test forms the products'
    /// exponents in the local frame (`−λ_j λ_t |a_j − b_t|² / (|λ_j a_j + λ_t b_t| + λ_j + λ_t)`,
    /// the stable form of [`SphericalGaussian::product`]).
    pub fn prepare(
        &self,
        frame: &Frame,
        measure: &SgMeasure,
        active: &mut Vec<usize>,
        scratch: &mut PrepareScratch,
    ) -> DVec3 {
        let PrepareScratch {
            terms,
            lobes,
            integrals,
        } = scratch;
        terms.clear();
        terms.extend(
            measure
                .terms()
                .iter()
                .map(|t| (t.lobe.axis(), t.lobe.sharpness())),
        );
        self.lanes
            .cull_to_frame(frame, terms, CUTOFF, active, lobes);
        integrals.resize(lobes.indices.len(), 0.0);
        measure.sg_integrals(&lobes.axes, &lobes.sharpness, integrals);
        lobes
            .indices
            .iter()
            .zip(integrals.iter())
            .fold(DVec3::ZERO, |total, (&j, &h)| total + self.color[j] * h)
    }

    /// Gathers the lobes `reach` (indices) into `out`, for [`residuals`](Self::residuals).
    pub fn gather(&self, reach: &[usize], out: &mut MixtureLanes) {
        out.gather(&self.lanes, reach);
    }

    /// The residuals `values[i] − mixture(dirs[i])` at the unit world directions `dirs` from
    /// the gathered lobes `g`, into `out` (cleared first): the same terms as
    /// [`value`](Self::value) of those lobes, by the library's [`MixtureLanes::values`] (4 lobes
    /// at a time, all the directions in one call; equal to rounding).
    pub fn residuals(g: &MixtureLanes, values: &[DVec3], dirs: &[DVec3], out: &mut Vec<DVec3>) {
        out.clear();
        out.resize(dirs.len(), DVec3::ZERO);
        g.values(dirs, CUTOFF, out)
            .expect("the output was sized to the directions");
        for (o, v) in out.iter_mut().zip(values) {
            *o = *v - *o;
        }
    }

    /// The lobes of `active` that reach at least one of the unit world directions `dirs` above
    /// the cutoff, gathered into `out` ([`gather`](Self::gather)'s arrays, in one pass: the
    /// library's [`MixtureLanes::cull_to_cone_gather`]): the directions lie in the cone about
    /// their mean direction `m` with `cos θ = min_i m·ω_i`, and a lobe with `c = a·m < cos θ` is
    /// at most `exp(λ (cos(ψ − θ) − 1))` there (`ψ = acos c`), so one skipped here would be skipped by
    /// [`value`](Self::value) at every direction: the values are the same, bit for bit, at the
    /// cost of one test per lobe instead of one per lobe and direction.
    pub fn gather_reaching(&self, active: &[usize], dirs: &[DVec3], out: &mut MixtureLanes) {
        let Some(m) = dirs.iter().copied().sum::<DVec3>().try_normalize() else {
            out.gather(&self.lanes, active);
            return;
        };
        let cos_t = dirs
            .iter()
            .map(|w| m.dot(*w))
            .fold(1.0f64, f64::min)
            .clamp(-1.0, 1.0);
        let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
        self.lanes
            .cull_to_cone_gather(active, m, cos_t, sin_t, CUTOFF, out);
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
}

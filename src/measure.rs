//! Integration measures: the known factor `p` of the integrand (BRDF × clamped cosine), and the
//! kernel embeddings of a kernel against a measure.
//!
//! Measures live on the upper hemisphere `H = {ω : ω·n ≥ 0}` of the local frame, `n = +z`
//! ([`Frame`](crate::frame::Frame) converts from world space). [`SgMeasure`] is a sum of terms
//! `μ · exp(λ(ω·a − 1)) · (n·ω)^c` with `c ∈ {0, 1}` (a spherical Gaussian, optionally times the
//! clamped cosine), which covers the uniform measure (`p = 1`), the Lambertian measure
//! (`p = ρ cos/π`), SG glossy lobes and their sums. Every quantity the quadrature needs is a
//! closed-form SG integral (THEORY §1–3):
//!
//! * the kernel embedding `z(x) = ∫_H k(x, ω) p(ω) dω` (kernel SG × lobe SG = one SG, then the
//!   hemisphere integral `H` or `Hcos`);
//! * the mass `∫_H p`;
//! * the initial variance `V0 = ∫_H ∫_H k(ω, ω') p(ω) p(ω') dω dω' = ∫_H z(ω) p(ω) dω`, computed by
//!   a fixed high-order rule over the closed-form inner integral `z` (see
//!   [`KernelEmbedding::kernel_variance`]).

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use glam::DVec3;

use crate::error::{Error, Result};
use crate::hemisphere::{
    accumulate_fast, hemisphere_cosine_integral, hemisphere_integral, Route, SectionProducts,
};
use crate::kernel::{Kernel, SeKernel};
use crate::sg::SphericalGaussian;
use crate::special::{integrate_panels, peak_breaks};

/// A measure (a non-negative weight function) on the upper hemisphere of the local frame.
pub trait Measure: std::fmt::Debug + Send + Sync {
    /// The density `p(ω)` at a unit direction in the local frame; `0` below the horizon.
    fn density(&self, w: DVec3) -> f64;
    /// The total mass `∫_H p(ω) dω`.
    fn mass(&self) -> f64;
}

/// The integrals of a kernel against a measure (a "kernel embedding"), implemented per
/// (kernel, measure) pair: an unsupported pair does not compile.
pub trait KernelEmbedding<M: Measure + ?Sized>: Kernel {
    /// The kernel mean `z(x) = ∫_H k(x, ω) p(ω) dω` (emukit's `qK`).
    #[doc(alias = "qK")]
    fn kernel_mean(&self, measure: &M, x: DVec3) -> f64;
    /// The initial variance `V0 = ∫_H ∫_H k(ω, ω') p(ω) p(ω') dω dω'` (emukit's `qKq`).
    #[doc(alias = "qKq")]
    fn kernel_variance(&self, measure: &M) -> f64;

    /// The kernel means at every point of `xs`, appended to `out`: the batch form of
    /// [`kernel_mean`](Self::kernel_mean), which an implementation may speed up by sharing the
    /// per-measure work (the per-shading-point path of view-dependent plans uses it). Equal to
    /// `kernel_mean` up to rounding.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// use adaptive_bmc::measure::KernelEmbedding;
    /// let k = SeKernel::new(0.4, 1.0)?;
    /// let m = SgMeasure::glossy(SphericalGaussian::new(glam::DVec3::new(0.6, 0.0, 0.8), 50.0, 2.0)?);
    /// let xs = [glam::DVec3::Z, glam::DVec3::X];
    /// let mut z = Vec::new();
    /// k.kernel_means(&m, &xs, &mut z);
    /// for (zi, &x) in z.iter().zip(&xs) {
    ///     assert!((zi - k.kernel_mean(&m, x)).abs() <= 1e-14 * zi.abs());
    /// }
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    fn kernel_means(&self, measure: &M, xs: &[DVec3], out: &mut Vec<f64>) {
        out.extend(xs.iter().map(|&x| self.kernel_mean(measure, x)));
    }
}

/// One term `lobe(ω) · (n·ω)^c` of an [`SgMeasure`], `c = 1` when `cosine` is set.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct MeasureTerm {
    /// The spherical Gaussian factor (sharpness 0 makes it the constant `amplitude`).
    pub lobe: SphericalGaussian,
    /// Whether the term is multiplied by the clamped cosine `max(0, n·ω)`.
    pub cosine: bool,
}

/// A sum of spherical-Gaussian terms, optionally times the clamped cosine, on the hemisphere
/// around `n = +z`.
///
/// # Example
/// ```
/// use adaptive_bmc::measure::{Measure, SgMeasure};
/// let p = SgMeasure::diffuse(0.8)?;
/// assert!((p.mass() - 0.8).abs() < 1e-12); // ∫ ρ cos/π = ρ
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SgMeasure {
    #[cfg_attr(feature = "serde", serde(with = "terms_serde"))]
    terms: Terms,
    route: Route,
}

impl Clone for SgMeasure {
    fn clone(&self) -> Self {
        Self {
            terms: self.terms.clone(),
            route: self.route,
        }
    }

    /// Reuses the allocation of the terms.
    fn clone_from(&mut self, source: &Self) {
        self.terms.clone_from(&source.terms);
        self.route = source.route;
    }
}

/// The terms of an [`SgMeasure`]: one term inline (the BRDF measures built per shading point,
/// without a heap allocation), or any number in a `Vec`. Compared and serialised as the slice
/// of terms, so the two forms of the same terms are equal.
#[derive(Debug)]
enum Terms {
    One(MeasureTerm),
    Many(Vec<MeasureTerm>),
}

impl Terms {
    fn as_slice(&self) -> &[MeasureTerm] {
        match self {
            Terms::One(t) => std::slice::from_ref(t),
            Terms::Many(v) => v,
        }
    }
}

impl From<Vec<MeasureTerm>> for Terms {
    fn from(v: Vec<MeasureTerm>) -> Self {
        match v[..] {
            [t] => Terms::One(t),
            _ => Terms::Many(v),
        }
    }
}

impl std::ops::Deref for Terms {
    type Target = [MeasureTerm];
    fn deref(&self) -> &[MeasureTerm] {
        self.as_slice()
    }
}

impl<'a> IntoIterator for &'a Terms {
    type Item = &'a MeasureTerm;
    type IntoIter = std::slice::Iter<'a, MeasureTerm>;
    fn into_iter(self) -> Self::IntoIter {
        self.as_slice().iter()
    }
}

impl PartialEq for Terms {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl Clone for Terms {
    fn clone(&self) -> Self {
        match self {
            Terms::One(t) => Terms::One(*t),
            Terms::Many(v) => Terms::Many(v.clone()),
        }
    }

    /// Reuses a `Vec`'s allocation when both are `Many`.
    fn clone_from(&mut self, source: &Self) {
        match (&mut *self, source) {
            (Terms::Many(a), Terms::Many(b)) => a.clone_from(b),
            _ => *self = source.clone(),
        }
    }
}

/// Serialises [`Terms`] as the sequence of terms (the format of a `Vec<MeasureTerm>`).
#[cfg(feature = "serde")]
mod terms_serde {
    use super::{MeasureTerm, Terms};

    pub fn serialize<S: serde::Serializer>(t: &Terms, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(t.as_slice(), s)
    }

    pub fn deserialize<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Terms, D::Error> {
        let v: Vec<MeasureTerm> = serde::Deserialize::deserialize(d)?;
        Ok(Terms::from(v))
    }
}

impl SgMeasure {
    /// The uniform measure `p = 1` on the hemisphere (mass `2π`).
    #[must_use]
    pub fn uniform() -> Self {
        Self::from_term(MeasureTerm {
            lobe: SphericalGaussian::from_normalized(DVec3::Z, 0.0, 1.0),
            cosine: false,
        })
    }

    /// The Lambertian measure `p = ρ (n·ω)/π` (mass `ρ`).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if `albedo` is negative or not finite.
    pub fn diffuse(albedo: f64) -> Result<Self> {
        if !(albedo.is_finite() && albedo >= 0.0) {
            return Err(Error::InvalidParameter {
                name: "albedo",
                value: albedo,
                reason: "must be finite and >= 0",
            });
        }
        Ok(Self::from_term(MeasureTerm {
            lobe: SphericalGaussian::from_normalized(DVec3::Z, 0.0, albedo / std::f64::consts::PI),
            cosine: true,
        }))
    }

    /// A glossy lobe times the clamped cosine, `p = G(ω) max(0, n·ω)` (the exact cosine is kept,
    /// THEORY §1.7 option (c)).
    #[must_use]
    pub fn glossy(lobe: SphericalGaussian) -> Self {
        Self::from_term(MeasureTerm { lobe, cosine: true })
    }

    /// A glossy lobe times the clamped cosine normalised to unit mass, `∫_H p = 1`:
    /// `p = G(ω; axis, sharpness, μ) max(0, n·ω)` with `μ = 1 / Hcos(sharpness, axis·n)` (exact
    /// route), e.g. a BRDF-times-cosine lobe used as a probability density.
    ///
    /// # Errors
    /// The errors of [`SphericalGaussian::new`] for `axis` and `sharpness`;
    /// [`Error::InvalidParameter`] `sharpness` if the lobe's mass on the hemisphere underflows
    /// (a sharp lobe far below the horizon), so that no finite amplitude normalises it.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// let axis = glam::DVec3::new(0.6, 0.0, 0.8);
    /// let p = SgMeasure::glossy_normalized(axis, 40.0)?;
    /// assert!((p.mass() - 1.0).abs() < 1e-14);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn glossy_normalized(axis: DVec3, sharpness: f64) -> Result<Self> {
        Self::glossy(SphericalGaussian::new(axis, sharpness, 1.0)?).normalized()
    }

    /// The same measure scaled to unit mass, `∫_H p = 1` (every amplitude divided by
    /// [`mass`](Measure::mass), computed by the exact route).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `sharpness` if the mass is 0 or not finite (e.g. only lobes
    /// far below the horizon, or zero amplitudes).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// let p = SgMeasure::diffuse(0.3)?.normalized()?;
    /// assert!((p.mass() - 1.0).abs() < 1e-15);
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn normalized(&self) -> Result<Self> {
        let mass = self.clone().with_route(Route::Exact).mass();
        if !(mass.is_finite() && mass > 0.0) {
            return Err(Error::InvalidParameter {
                name: "sharpness",
                value: self
                    .terms
                    .iter()
                    .map(|t| t.lobe.sharpness())
                    .fold(0.0, f64::max),
                reason: "the measure's mass on the hemisphere is 0 or not finite, it cannot be normalised",
            });
        }
        let scaled = |t: &MeasureTerm| MeasureTerm {
            lobe: t.lobe.with_amplitude(t.lobe.amplitude() / mass),
            cosine: t.cosine,
        };
        let terms = match &self.terms {
            Terms::One(t) => Terms::One(scaled(t)),
            Terms::Many(v) => Terms::Many(v.iter().map(scaled).collect()),
        };
        Ok(Self {
            terms,
            route: self.route,
        })
    }

    /// A bare SG lobe on the hemisphere, without the cosine, `p = G(ω)`.
    #[must_use]
    pub fn lobe(lobe: SphericalGaussian) -> Self {
        Self::from_term(MeasureTerm {
            lobe,
            cosine: false,
        })
    }

    /// A measure from explicit terms.
    ///
    /// # Errors
    /// [`Error::Empty`] if `terms` is empty; [`Error::InvalidParameter`] if an amplitude is
    /// negative (the measure must be non-negative).
    pub fn from_terms(terms: Vec<MeasureTerm>) -> Result<Self> {
        if terms.is_empty() {
            return Err(Error::Empty {
                what: "measure terms",
            });
        }
        if let Some(t) = terms
            .iter()
            .find(|t| t.lobe.amplitude().is_nan() || t.lobe.amplitude() < 0.0)
        {
            return Err(Error::InvalidParameter {
                name: "amplitude",
                value: t.lobe.amplitude(),
                reason: "measure terms must have non-negative amplitudes",
            });
        }
        Ok(Self::from_terms_unchecked(terms))
    }

    fn from_terms_unchecked(terms: Vec<MeasureTerm>) -> Self {
        Self {
            terms: Terms::from(terms),
            route: Route::Exact,
        }
    }

    /// A one-term measure (inline, no allocation).
    fn from_term(term: MeasureTerm) -> Self {
        Self {
            terms: Terms::One(term),
            route: Route::Exact,
        }
    }

    /// The sum of two measures (e.g. a diffuse plus a glossy layer).
    #[must_use]
    pub fn plus(&self, other: &SgMeasure) -> SgMeasure {
        let mut terms = self.terms.to_vec();
        terms.extend_from_slice(&other.terms);
        SgMeasure {
            terms: Terms::from(terms),
            route: self.route,
        }
    }

    /// The same measure, evaluating its SG integrals by `route` (the default is
    /// [`Route::Exact`]; [`Route::Fast`] is the render-time table).
    #[must_use]
    pub fn with_route(mut self, route: Route) -> Self {
        self.route = route;
        self
    }

    /// The route used for SG integrals.
    #[must_use]
    pub fn route(&self) -> Route {
        self.route
    }

    /// The terms of the sum.
    #[must_use]
    pub fn terms(&self) -> &[MeasureTerm] {
        self.terms.as_slice()
    }

    /// Whether the measure is rotationally symmetric about the normal (every lobe is constant or
    /// centred on `n`). Then `z(x)` depends only on `x·n`: the quadrature weights are unchanged
    /// when the sample set is rotated about the normal.
    #[must_use]
    pub fn is_axially_symmetric(&self) -> bool {
        self.terms
            .iter()
            .all(|t| t.lobe.sharpness() == 0.0 || t.lobe.axis().z >= 1.0 - 1e-15)
    }

    /// `∫_H g(ω) p(ω) dω` for a spherical Gaussian `g`, in closed form through the SG product.
    #[must_use]
    pub fn sg_integral(&self, g: &SphericalGaussian) -> f64 {
        self.terms.iter().map(|t| self.term_integral(t, g)).sum()
    }

    /// [`sg_integral`](Self::sg_integral) of many unit-amplitude lobes at once:
    /// `out[j] = ∫_H g_j p` for `g_j(ω) = exp(λ_j (ω·a_j − 1))` with unit axis `axes[j]` (in
    /// this measure's local frame) and sharpness `sharpness[j] ≥ 0` — an SG-mixture prior's
    /// integral against a BRDF measure, for example, is `Σ_j colour_j · out[j]`. The SG products
    /// are formed in their stable form (`λm = |λ_j a_j + λ_t b_t|`, amplitude exponent
    /// `−λ_j λ_t |a_j − b_t|²/(λm + λ_j + λ_t)`) and, on [`Route::Fast`] where the CPU has AVX2
    /// and FMA, evaluated four lobes at a time (the 4-lane fast route; `exp` within 2 ulp of
    /// libm's). The values equal [`sg_integral`](Self::sg_integral)'s up to rounding in the last
    /// bits (example below: 1e-13 relative).
    ///
    /// # Panics
    ///
    /// If `axes`, `sharpness` and `out` differ in length.
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::hemisphere::Route;
    /// use adaptive_bmc::measure::SgMeasure;
    /// use adaptive_bmc::sg::SphericalGaussian;
    /// use glam::DVec3;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let p = SgMeasure::glossy_normalized(DVec3::new(0.6, 0.0, 0.8), 150.0)?.with_route(Route::Fast);
    /// let axes = [DVec3::Z, DVec3::new(0.0, 0.6, 0.8), DVec3::X, -DVec3::Z, DVec3::Y];
    /// let sharpness = [0.0, 30.0, 300.0, 5.0, 1.0];
    /// let mut out = [0.0; 5];
    /// p.sg_integrals(&axes, &sharpness, &mut out);
    /// for j in 0..5 {
    ///     let g = SphericalGaussian::new(axes[j], sharpness[j], 1.0)?;
    ///     let one = p.sg_integral(&g);
    ///     assert!((out[j] - one).abs() <= 1e-13 * one.abs() + 1e-300);
    /// }
    /// # Ok(())
    /// # }
    /// ```
    pub fn sg_integrals(&self, axes: &[DVec3], sharpness: &[f64], out: &mut [f64]) {
        assert!(
            axes.len() == sharpness.len() && sharpness.len() == out.len(),
            "sg_integrals: slices of different lengths"
        );
        out.fill(0.0);
        for t in &self.terms {
            let l = &t.lobe;
            crate::hemisphere::accumulate_sg_term(
                t.cosine,
                self.route,
                (l.axis(), l.sharpness(), l.amplitude()),
                axes,
                sharpness,
                out,
            );
        }
    }

    /// `∫_H g · term` (one term of [`sg_integral`](Self::sg_integral)).
    fn term_integral(&self, t: &MeasureTerm, g: &SphericalGaussian) -> f64 {
        let m = g.product(&t.lobe);
        m.amplitude() * hemisphere_term(t.cosine, m.sharpness(), m.axis().z, self.route)
    }

    /// The breakpoints in polar angle θ ∈ [0, π/2] and the sharpest lobe scale, used by the 2D rule.
    fn theta_breaks(&self, kernel_sharpness: f64) -> Vec<f64> {
        let half_pi = std::f64::consts::FRAC_PI_2;
        let mut breaks = Vec::new();
        // The inner integral z(ω) changes fastest near the horizon, on the kernel's scale.
        let hk = 1.0 / kernel_sharpness.max(1e-12).sqrt();
        breaks.extend(peak_breaks(half_pi, hk, 0.0, half_pi));
        for t in &self.terms {
            let lam = t.lobe.sharpness();
            if lam > 0.0 {
                let th = t.lobe.axis().z.clamp(-1.0, 1.0).acos().min(half_pi);
                breaks.extend(peak_breaks(th, 1.0 / lam.sqrt(), 0.0, half_pi));
            }
        }
        breaks.sort_by(f64::total_cmp);
        breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-14);
        breaks
    }
}

/// `Hcos(λ, c)` if `cosine`, else `H(λ, c)`.
#[inline]
fn hemisphere_term(cosine: bool, lambda: f64, c: f64, route: Route) -> f64 {
    if cosine {
        hemisphere_cosine_integral(lambda, c, route)
    } else {
        hemisphere_integral(lambda, c, route)
    }
}

impl Measure for SgMeasure {
    fn density(&self, w: DVec3) -> f64 {
        if w.z < 0.0 {
            return 0.0;
        }
        self.terms
            .iter()
            .map(|t| {
                let g = t.lobe.eval(w);
                if t.cosine {
                    g * w.z
                } else {
                    g
                }
            })
            .sum()
    }

    fn mass(&self) -> f64 {
        self.sg_integral(&SphericalGaussian::from_normalized(DVec3::Z, 0.0, 1.0))
    }
}

impl KernelEmbedding<SgMeasure> for SeKernel {
    fn kernel_mean(&self, measure: &SgMeasure, x: DVec3) -> f64 {
        measure.sg_integral(&self.section(x))
    }

    /// The SG product of the kernel section `k(x, ·)` with each measure term, with the
    /// per-term constants (`√(λk λ)`, `(λk − λ)²`, …) hoisted out of the loop over `x` and no
    /// `hypot` (the sharpnesses are bounded, see below); then the hemisphere integral by the
    /// measure's route. A term whose sharpness could overflow the squares (> 1e150) takes the
    /// general [`SphericalGaussian::product`].
    fn kernel_means(&self, measure: &SgMeasure, xs: &[DVec3], out: &mut Vec<f64>) {
        let lk = self.sharpness();
        let route = measure.route;
        let start = out.len();
        out.resize(start + xs.len(), 0.0);
        let out = &mut out[start..];
        for t in &measure.terms {
            let (a, l) = (t.lobe.axis(), t.lobe.sharpness());
            let mu = self.signal_variance() * t.lobe.amplitude();
            if l > 1e150 {
                for (o, &x) in out.iter_mut().zip(xs) {
                    *o += measure.term_integral(t, &self.section(x));
                }
                continue;
            }
            let products = SectionProducts::new(lk, l, a);
            if route == Route::Fast {
                // One batch: one CPU dispatch, the products and the fast route in one loop.
                accumulate_fast(t.cosine, mu, &products, xs, out);
            } else {
                for (o, &x) in out.iter_mut().zip(xs) {
                    let (lm, c, arg) = products.at(x);
                    *o += (mu * arg.exp()) * hemisphere_term(t.cosine, lm, c, route);
                }
            }
        }
    }

    /// `V0 = ∫_H z(ω) p(ω) dω` with the closed-form `z`, by a product Gauss–Legendre rule in the
    /// normal frame: in θ ∈ [0, π/2] with 16-point panels refined geometrically around every lobe
    /// elevation and around the horizon (on the kernel's scale), and — unless the measure is
    /// axially symmetric, when the φ integral is exactly `2π` times one evaluation — in φ with
    /// panels refined around every lobe azimuth. The rule matches an independent fully
    /// discretised double sum to better than 1e-10 relative in the test suite
    /// (`tests/embeddings.rs`). Computed once per (kernel, measure) pair per process and shared
    /// (see [`cached_kernel_variances`]).
    fn kernel_variance(&self, measure: &SgMeasure) -> f64 {
        cached_kernel_variance(self, measure, || self.uncached_kernel_variance(measure))
    }
}

/// Entries kept by the process-wide `V0` cache before it is cleared.
const V0_CACHE_CAPACITY: usize = 4096;

type V0Cache = HashMap<(u64, u64, u64), Vec<(SgMeasure, f64)>>;

fn v0_cache() -> &'static Mutex<V0Cache> {
    static CACHE: OnceLock<Mutex<V0Cache>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// `V0` from the process-wide cache, keyed by the kernel's sharpness and variance bits and the
/// measure (compared exactly on a hit, so a hash collision cannot return another measure's
/// value); computed by `compute` outside the lock on a miss.
fn cached_kernel_variance(
    kernel: &SeKernel,
    measure: &SgMeasure,
    compute: impl FnOnce() -> f64,
) -> f64 {
    let key = (
        kernel.sharpness().to_bits(),
        kernel.variance().to_bits(),
        crate::quadrature::measure_key(measure),
    );
    let lookup = |cache: &V0Cache| {
        cache
            .get(&key)
            .and_then(|v| v.iter().find(|(m, _)| m == measure).map(|&(_, v0)| v0))
    };
    if let Some(v0) = lookup(&v0_cache().lock().unwrap_or_else(|e| e.into_inner())) {
        return v0;
    }
    let v0 = compute();
    let mut cache = v0_cache().lock().unwrap_or_else(|e| e.into_inner());
    if lookup(&cache).is_none() {
        if cache.values().map(Vec::len).sum::<usize>() >= V0_CACHE_CAPACITY {
            cache.clear();
        }
        cache.entry(key).or_default().push((measure.clone(), v0));
    }
    v0
}

/// The number of `(kernel, measure)` pairs whose initial variance `V0 = ∫∫ k p p` is held by the
/// process-wide cache of [`KernelEmbedding::kernel_variance`] for [`SgMeasure`].
///
/// `V0` is a 2D quadrature (≈ 1–100 ms for a glossy lobe); it depends only on the kernel and the
/// measure, so it is computed once per pair and shared by every plan, glossy table node and
/// view state that needs it (at most 4096 pairs are kept; the cache is cleared when full).
///
/// # Example
/// ```
/// use adaptive_bmc::measure::{cached_kernel_variances, KernelEmbedding, SgMeasure};
/// use adaptive_bmc::kernel::SeKernel;
/// let k = SeKernel::new(0.437, 1.0)?;
/// let m = SgMeasure::diffuse(0.71)?;
/// let a = k.kernel_variance(&m);
/// let n = cached_kernel_variances();
/// assert_eq!(k.kernel_variance(&m), a); // from the cache
/// assert!(cached_kernel_variances() >= n.min(1));
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[must_use]
pub fn cached_kernel_variances() -> usize {
    v0_cache()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .values()
        .map(Vec::len)
        .sum()
}

impl SeKernel {
    /// `V0` without the cache (see [`KernelEmbedding::kernel_variance`]).
    fn uncached_kernel_variance(&self, measure: &SgMeasure) -> f64 {
        let two_pi = 2.0 * std::f64::consts::PI;
        let theta_breaks = measure.theta_breaks(self.sharpness());
        let half_pi = std::f64::consts::FRAC_PI_2;
        let dir = |theta: f64, phi: f64| {
            let (st, ct) = theta.sin_cos();
            let (sp, cp) = phi.sin_cos();
            DVec3::new(st * cp, st * sp, ct)
        };
        let integrand = |w: DVec3| {
            let p = measure.density(w);
            if p == 0.0 {
                0.0
            } else {
                p * self.kernel_mean(measure, w)
            }
        };
        if measure.is_axially_symmetric() {
            return two_pi
                * integrate_panels(
                    |theta| integrand(dir(theta, 0.0)) * theta.sin(),
                    0.0,
                    half_pi,
                    &theta_breaks,
                );
        }
        // φ breakpoints around each lobe's azimuth (period 2π, integrate over [φ0 − π, φ0 + π]
        // centred on the sharpest lobe so its peak is never split by the wrap-around).
        let sharpest = measure
            .terms
            .iter()
            .filter(|t| t.lobe.sharpness() > 0.0)
            .max_by(|a, b| a.lobe.sharpness().total_cmp(&b.lobe.sharpness()));
        let phi0 = sharpest.map_or(0.0, |t| t.lobe.axis().y.atan2(t.lobe.axis().x));
        integrate_panels(
            |theta| {
                let st = theta.sin();
                let mut phi_breaks = Vec::new();
                for t in &measure.terms {
                    let lam = t.lobe.sharpness();
                    if lam > 0.0 {
                        let a = t.lobe.axis();
                        let mut az = a.y.atan2(a.x) - phi0;
                        az = (az + std::f64::consts::PI).rem_euclid(two_pi) - std::f64::consts::PI;
                        let h = 1.0 / (lam.sqrt() * st.max(1e-3));
                        phi_breaks.extend(peak_breaks(
                            az,
                            h,
                            -std::f64::consts::PI,
                            std::f64::consts::PI,
                        ));
                    }
                }
                phi_breaks.sort_by(f64::total_cmp);
                let inner = integrate_panels(
                    |phi| integrand(dir(theta, phi + phi0)),
                    -std::f64::consts::PI,
                    std::f64::consts::PI,
                    &phi_breaks,
                );
                inner * st
            },
            0.0,
            half_pi,
            &theta_breaks,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::{KernelEmbedding, Measure, MeasureTerm, SgMeasure, Terms};
    use crate::hemisphere::Route;
    use crate::kernel::SeKernel;
    use crate::sg::SphericalGaussian;
    use glam::DVec3;

    /// A one-term measure built inline (`Terms::One`) and the same term in a `Vec`
    /// (`Terms::Many`, as the measure was stored before) give the same values bit for bit, and
    /// compare, clone and hash alike.
    #[test]
    fn inline_term_equals_the_vec_form() {
        let lobes = [
            SphericalGaussian::new(DVec3::new(0.6, 0.0, 0.8), 50.0, 2.0).unwrap(),
            SphericalGaussian::new(DVec3::new(-0.2, 0.3, 0.5).normalize(), 3.0, 0.7).unwrap(),
            SphericalGaussian::from_normalized(DVec3::Z, 0.0, 0.8 / std::f64::consts::PI),
        ];
        let k = SeKernel::new(0.4, 1.0).unwrap();
        let xs = [
            DVec3::Z,
            DVec3::X,
            DVec3::new(0.3, -0.4, 0.5).normalize(),
            DVec3::new(-0.9, 0.1, 0.05).normalize(),
        ];
        let axes = [
            DVec3::Z,
            DVec3::new(0.0, 0.6, 0.8),
            DVec3::X,
            -DVec3::Z,
            DVec3::Y,
        ];
        let sharpness = [0.0, 30.0, 300.0, 5.0, 1.0];
        for lobe in lobes {
            for cosine in [false, true] {
                let term = MeasureTerm { lobe, cosine };
                for route in [Route::Exact, Route::Fast] {
                    let inline = SgMeasure::from_term(term).with_route(route);
                    let vec = SgMeasure {
                        terms: Terms::Many(vec![term]),
                        route,
                    };
                    assert!(matches!(inline.terms, Terms::One(_)));
                    assert_eq!(inline, vec);
                    assert_eq!(inline.terms(), vec.terms());
                    assert_eq!(
                        crate::quadrature::measure_key(&inline),
                        crate::quadrature::measure_key(&vec)
                    );
                    assert_eq!(inline.mass().to_bits(), vec.mass().to_bits());
                    for &x in &xs {
                        assert_eq!(inline.density(x).to_bits(), vec.density(x).to_bits());
                        assert_eq!(
                            k.kernel_mean(&inline, x).to_bits(),
                            k.kernel_mean(&vec, x).to_bits()
                        );
                    }
                    let (mut a, mut b) = (Vec::new(), Vec::new());
                    k.kernel_means(&inline, &xs, &mut a);
                    k.kernel_means(&vec, &xs, &mut b);
                    assert_eq!(a, b);
                    let (mut a, mut b) = ([0.0; 5], [0.0; 5]);
                    inline.sg_integrals(&axes, &sharpness, &mut a);
                    vec.sg_integrals(&axes, &sharpness, &mut b);
                    assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
                    if lobe.amplitude() > 0.0 {
                        assert_eq!(inline.normalized().unwrap(), vec.normalized().unwrap());
                    }
                    assert_eq!(inline.plus(&inline), vec.plus(&vec));
                    // Clones, and `clone_from` between the two forms either way.
                    assert_eq!(inline.clone(), vec.clone());
                    let mut c = vec.clone();
                    c.clone_from(&inline);
                    assert_eq!(c, inline);
                    let mut c = inline.clone();
                    c.clone_from(&vec);
                    assert_eq!(c, vec);
                }
            }
        }
        // A one-term `Vec` given to `from_terms` is stored inline; more terms stay a `Vec`.
        let t = MeasureTerm {
            lobe: lobes[0],
            cosine: true,
        };
        assert!(matches!(
            SgMeasure::from_terms(vec![t]).unwrap().terms,
            Terms::One(_)
        ));
        let two = SgMeasure::from_terms(vec![t, t]).unwrap();
        assert!(matches!(two.terms, Terms::Many(_)));
        assert_eq!(two.terms().len(), 2);
        let mut c = two.clone();
        c.clone_from(&two);
        assert_eq!(c, two);
    }

    /// Both forms serialise as the sequence of terms (the format of the `Vec` field before),
    /// and read back equal.
    #[cfg(feature = "serde")]
    #[test]
    fn inline_term_serialises_as_a_sequence() {
        let term = MeasureTerm {
            lobe: SphericalGaussian::new(DVec3::new(0.6, 0.0, 0.8), 50.0, 2.0).unwrap(),
            cosine: true,
        };
        let inline = SgMeasure::from_term(term);
        let vec = SgMeasure {
            terms: Terms::Many(vec![term]),
            route: Route::Exact,
        };
        let a = serde_json::to_string(&inline).unwrap();
        assert_eq!(a, serde_json::to_string(&vec).unwrap());
        let v: serde_json::Value = serde_json::from_str(&a).unwrap();
        assert_eq!(v["terms"].as_array().map(Vec::len), Some(1));
        let back: SgMeasure = serde_json::from_str(&a).unwrap();
        assert_eq!(back, inline);
        assert!(matches!(back.terms, Terms::One(_)));
        let two = inline.plus(&inline);
        let back: SgMeasure = serde_json::from_str(&serde_json::to_string(&two).unwrap()).unwrap();
        assert_eq!(back, two);
    }
}

//! Multiple importance sampling of `∫ f(ω) p(ω) dω` as a good renderer builds it (pbrt-v4's
//! image infinite light + BSDF sampling; THEORY §11.2), as a small reusable module:
//!
//! - **light strategy**: any [`LightSampler`] (a direction with its pdf, and the pdf anywhere);
//!   here an [`EnvSampler`], normally [`EnvSampler::compensated`] — the map's luminance per
//!   solid angle minus its mean, clamped at 0 (Karlík et al. 2019, "MIS compensation"; a
//!   constant map gives the uniform density) — and the occlusion renderer's texel densities;
//! - **material strategy**: any [`Lobe`] (the known factor p = BRDF × cos with a sampling warp and
//!   its exact pdf); [`MaterialLobe`] wraps the paper scene's materials;
//! - **combination**: the multi-sample power heuristic (β = 2) with ⌈n/2⌉ light and ⌊n/2⌋
//!   material samples, which gives every sample the weight
//!   `c = p · n_s q_s / ((n_l q_l)² + (n_m q_m)²)` (q = the strategies' pdfs, s = its own), so
//!   the estimate is `Σ c_i f(ω_i)`;
//! - **sample streams**: any [`SampleStream`]; here per-pixel Owen-scrambled Sobol points
//!   ([`SobolStream`], Burley 2020 via `sobol_burley`, one seed per pixel): dimensions 0–1 drive
//!   the light strategy, 2–3 the material strategy, sample index i the i-th draw of each.
//!
//! [`plan`] is the `paper_fig1` form (⌈n/2⌉ + ⌊n/2⌋ on an [`EnvSampler`] and a
//! [`SobolStream`]); [`plan_counts`] takes any light, lobe, stream and counts (the occlusion
//! renderer's MIS family).
//!
//! The weights depend only on the positions, p and the pdfs, never on f, so [`plan`] returns the
//! positions with their weights and the caller evaluates f however it likes (a map lookup here; a
//! lookup times a shadow ray's visibility in an occluded renderer — [`estimate`] takes that
//! closure). Positions with p = 0 (a lobe sample below the surface) keep weight 0 and still count
//! as samples, as a renderer's wasted BSDF sample does.
//!
//! ```ignore
//! let light = EnvSampler::compensated(&map);
//! let lobe = MaterialLobe::new(material, s.normal, s.mirror());
//! let stream = SobolStream::for_pixel(seed, k);
//! let value = mis::estimate(&light, &lobe, &stream, 40, |w| map.lookup(w) * visibility(w));
//! ```

use super::envsampling::EnvSampler;
use super::rng::hash_seed;
use super::scene::{MaterialKind, PointMaterial};
use glam::DVec3;

/// A light (environment) sampling strategy.
pub trait LightSampler {
    /// A direction drawn from two uniforms in [0, 1), with its pdf per solid angle.
    fn sample(&self, u: [f64; 2]) -> (DVec3, f64);
    /// The pdf per solid angle at ω.
    fn pdf(&self, w: DVec3) -> f64;
}

impl LightSampler for EnvSampler {
    fn sample(&self, u: [f64; 2]) -> (DVec3, f64) {
        EnvSampler::sample(self, u)
    }
    fn pdf(&self, w: DVec3) -> f64 {
        EnvSampler::pdf(self, w)
    }
}

/// A source of uniforms: two coordinates `(dim, dim + 1)` of sample `index` (a random stream may
/// ignore both and advance).
pub trait SampleStream {
    /// Two uniforms in [0, 1).
    fn get_2d(&mut self, index: u32, dim: u32) -> [f64; 2];
}

impl SampleStream for SobolStream {
    fn get_2d(&mut self, index: u32, dim: u32) -> [f64; 2] {
        SobolStream::get_2d(self, index, dim)
    }
}

/// The known factor of the integrand with a sampling strategy for it.
pub trait Lobe {
    /// p(ω) = BRDF × clamped cosine (0 below the surface).
    fn eval(&self, w: DVec3) -> f64;
    /// A direction drawn by the strategy's warp from two uniforms in [0, 1), with its pdf per
    /// solid angle (the same value [`Lobe::pdf`] gives).
    fn sample(&self, u: [f64; 2]) -> (DVec3, f64);
    /// The strategy's pdf per solid angle at ω.
    fn pdf(&self, w: DVec3) -> f64;
}

/// A scene material at one shading point (normal `n`, mirror direction `r`) as a [`Lobe`]:
/// cosine sampling for diffuse, the vMF lobe about r for glossy.
#[derive(Clone, Copy, Debug)]
pub struct MaterialLobe(PointMaterial);

impl MaterialLobe {
    /// The lobe of `material` at normal `n` with mirror direction `r`.
    pub fn new(material: &MaterialKind, n: DVec3, r: DVec3) -> Self {
        Self(material.at(n, r))
    }
}

impl Lobe for MaterialLobe {
    fn eval(&self, w: DVec3) -> f64 {
        self.0.density(w)
    }
    fn sample(&self, u: [f64; 2]) -> (DVec3, f64) {
        self.0.sample(u)
    }
    fn pdf(&self, w: DVec3) -> f64 {
        self.0.sample_pdf(w)
    }
}

/// One pixel's Owen-scrambled Sobol sample stream (Burley's hash-based scrambling, seeded per
/// pixel, so neighbouring pixels get decorrelated point sets and each pixel a well-stratified
/// one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SobolStream {
    seed: u32,
}

/// The largest sample index a [`SobolStream`] supports (`sobol_burley`'s 2^16 points).
pub const MAX_STREAM_SAMPLES: u32 = 1 << 16;

impl SobolStream {
    /// The stream of pixel `pixel` of a render seeded with `seed`.
    pub fn for_pixel(seed: u64, pixel: u64) -> Self {
        Self {
            seed: (hash_seed(seed ^ 0x50b0_1b57, pixel) >> 32) as u32,
        }
    }

    /// Coordinate `dim` (< 256) of point `index` (< 2^16), in [0, 1).
    pub fn get(&self, index: u32, dim: u32) -> f64 {
        f64::from(sobol_burley::sample(
            index % MAX_STREAM_SAMPLES,
            dim,
            self.seed,
        ))
    }

    /// Coordinates (`dim`, `dim` + 1) of point `index`.
    pub fn get_2d(&self, index: u32, dim: u32) -> [f64; 2] {
        [self.get(index, dim), self.get(index, dim + 1)]
    }
}

/// Which strategy drew a sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Strategy {
    /// The environment (light) sampler.
    Light,
    /// The material lobe.
    Material,
}

/// One MIS sample: its direction and the weight its radiance enters the estimate with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MisSample {
    /// Unit direction (world).
    pub dir: DVec3,
    /// `c` in `estimate = Σ c · f(dir)` (0 where p = 0).
    pub weight: f64,
    /// The strategy that drew it.
    pub strategy: Strategy,
    /// Its index among its strategy's draws (the stream's sample index).
    pub index: u32,
    /// The known factor `p(dir)`.
    pub p: f64,
    /// The combination factor `n_s q_s / ((n_l q_l)² + (n_m q_m)²)` without `p`: `Σ factor · g`
    /// estimates `∫ g` for any `g` (0 where p = 0).
    pub factor: f64,
}

/// The light/material split of `n` samples: (⌈n/2⌉, ⌊n/2⌋).
pub fn split_count(n: usize) -> (usize, usize) {
    (n - n / 2, n / 2)
}

/// The `n` samples of one MIS estimate (⌈n/2⌉ light, ⌊n/2⌋ material, power heuristic) with their
/// weights; light samples first. The first `m` light (material) samples of a plan with more
/// samples are the same directions, so an adaptive renderer can extend a pixel's stream.
pub fn plan(
    light: &EnvSampler,
    lobe: &impl Lobe,
    stream: &SobolStream,
    n: usize,
) -> Vec<MisSample> {
    let (nl, nm) = split_count(n);
    plan_counts(light, lobe, &mut stream.clone(), nl, nm)
}

/// The samples of one MIS estimate with `nl` light and `nm` material draws (power heuristic),
/// light samples first; light sample `i` uses the stream's dimensions 0–1 of index `i`, material
/// sample `i` dimensions 2–3.
pub fn plan_counts(
    light: &impl LightSampler,
    lobe: &impl Lobe,
    stream: &mut impl SampleStream,
    nl: usize,
    nm: usize,
) -> Vec<MisSample> {
    let (fl, fm) = (nl as f64, nm as f64);
    let factor = |p: f64, ql: f64, qm: f64, own: f64| {
        let (a, b) = (fl * ql, fm * qm);
        let den = a * a + b * b;
        if p > 0.0 && den > 0.0 {
            (p * own / den, own / den)
        } else {
            (0.0, 0.0)
        }
    };
    let mut out = Vec::with_capacity(nl + nm);
    for i in 0..nl {
        let (dir, ql) = light.sample(stream.get_2d(i as u32, 0));
        let p = lobe.eval(dir);
        let qm = if p > 0.0 { lobe.pdf(dir) } else { 0.0 };
        let (weight, f) = factor(p, ql, qm, fl * ql);
        out.push(MisSample {
            dir,
            weight,
            strategy: Strategy::Light,
            index: i as u32,
            p,
            factor: f,
        });
    }
    for i in 0..nm {
        let (dir, qm) = lobe.sample(stream.get_2d(i as u32, 2));
        let p = lobe.eval(dir);
        let ql = if p > 0.0 { light.pdf(dir) } else { 0.0 };
        let (weight, f) = factor(p, ql, qm, fm * qm);
        out.push(MisSample {
            dir,
            weight,
            strategy: Strategy::Material,
            index: i as u32,
            p,
            factor: f,
        });
    }
    out
}

/// The MIS estimate `Σ c_i f(ω_i)` of [`plan`]; `f` is called only for samples of non-zero
/// weight (a renderer traces no ray below the surface), in plan order. The zero-weight samples
/// still count towards `n`.
pub fn estimate(
    light: &EnvSampler,
    lobe: &impl Lobe,
    stream: &SobolStream,
    n: usize,
    mut f: impl FnMut(DVec3) -> DVec3,
) -> DVec3 {
    plan(light, lobe, stream, n)
        .iter()
        .filter(|s| s.weight > 0.0)
        .map(|s| f(s.dir) * s.weight)
        .sum()
}

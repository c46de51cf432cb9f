//! Per-pixel estimators built on importance-sampled directions: the pbrt-v4-grade MIS and its
//! variants, and BQ over the visibility on the MIS's own samples.
//!
//! Every estimator gets a budget of `n` *samples* per pixel; each sample casts the rays the
//! configuration needs ([`Integrand::trace`]), and every ray is counted. A sample whose direction
//! the BRDF × cosine gives zero weight (below the horizon) casts no ray and contributes 0.
//!
//! * `mis`: `n/2` environment samples from the MIS-compensated density (`max(Y − Ȳ, 0)` per
//!   solid angle, Karlík et al. 2019, as pbrt-v4) + `n/2` BRDF samples, power heuristic, on a
//!   per-pixel Owen-scrambled Sobol stream (`sobol_burley`).
//! * `mis_basic`: the previous renderer's MIS: bilinear-blurred luminance density with a 10 %
//!   uniform floor, independent random numbers, power heuristic.
//! * `mis_split`: next-event estimation on the split lights (`n/4` shadow rays, texels ∝ light
//!   luminance) + `mis` on the remainder with the remainder's compensated density.
//! * `mis_cv`: `mis` with the unoccluded known integrand as control variate:
//!   `Î = ∫ μ + MIS[f ρ − μ]`, `μ = (S + mixture)·ρ_SG`.
//! * `bq_visibility`: `Î = ∫ μ + zᵀQ⁻¹(V − 1) + MIS[f ρ − μ V]` on the same samples (the GP
//!   models the visibility; what the known radiance misses, and the noisy indirect term, are
//!   left to MIS, so the estimate stays consistent).

use adaptive_bmc::measure::Measure;
use adaptive_bmc::visibility::VisibilityQuadrature;
use glam::DVec3;

use crate::common::envsampling::EnvSampler;
use crate::common::rng::{hash_seed, PixelRng};
use rand::{Rng, SeedableRng};

use super::bsdf;
use super::integrand::{Integrand, RaySample};
use super::lighting::TexelDistribution;
use super::scene::ShadingPoint;

/// A per-pixel source of uniforms: an Owen-scrambled Sobol stream, or independent randoms.
pub enum Stream {
    /// `sobol_burley` with a per-pixel seed.
    Sobol(u32),
    /// SplitMix64 (`rand_xoshiro`).
    Random(PixelRng),
}

impl Stream {
    /// The stream of pixel `k` for a method salt and replicate.
    pub fn sobol(k: usize, salt: u64, replicate: u64) -> Stream {
        Stream::Sobol(hash_seed(hash_seed(salt, k as u64), replicate) as u32)
    }

    /// Independent randoms for pixel `k`.
    pub fn random(k: usize, salt: u64, replicate: u64) -> Stream {
        Stream::Random(PixelRng::seed_from_u64(hash_seed(
            hash_seed(salt, k as u64),
            replicate,
        )))
    }

    /// Two uniforms for sample `i` in dimensions `(d, d + 1)`.
    pub fn get2(&mut self, i: u32, d: u32) -> [f64; 2] {
        match self {
            Stream::Sobol(seed) => [
                f64::from(sobol_burley::sample(i, d, *seed)),
                f64::from(sobol_burley::sample(i, d + 1, *seed)),
            ],
            Stream::Random(r) => r.random::<[f64; 2]>(),
        }
    }
}

/// The environment strategy of an MIS estimator.
#[derive(Clone, Copy)]
pub enum EnvStrategy<'a> {
    /// A texel density (compensated).
    Texel(&'a TexelDistribution),
    /// The uniform-floored sampler of `mis_basic`.
    Basic(&'a EnvSampler),
}

impl EnvStrategy<'_> {
    fn sample(&self, u: [f64; 2]) -> (DVec3, f64) {
        match self {
            EnvStrategy::Texel(t) => t.sample(u),
            EnvStrategy::Basic(b) => b.sample(u),
        }
    }
    fn pdf(&self, d: DVec3) -> f64 {
        match self {
            EnvStrategy::Texel(t) => t.pdf(d),
            EnvStrategy::Basic(b) => b.pdf(d),
        }
    }
}

/// One MIS sample with a non-zero BRDF weight.
#[derive(Clone, Copy, Debug)]
pub struct MisSample {
    /// Local direction.
    pub local: DVec3,
    /// World direction.
    pub world: DVec3,
    /// `ρ = f_r cos`.
    pub rho: f64,
    /// The MIS factor `w / (n_s p_s)`: `Σ c g` estimates `∫ g`.
    pub c: f64,
    /// What the rays returned.
    pub ray: RaySample,
}

/// Draws `n_env + n_bsdf` MIS samples at `sp` and traces them. Returns the samples with a
/// non-zero weight and the rays cast.
pub fn mis_samples(
    ig: &Integrand,
    sp: &ShadingPoint,
    n_env: usize,
    n_bsdf: usize,
    env: EnvStrategy,
    stream: &mut Stream,
) -> (Vec<MisSample>, u32) {
    let brdf = ig.brdf(sp);
    let (ne, nb) = (n_env as f64, n_bsdf as f64);
    let mut out = Vec::with_capacity(n_env + n_bsdf);
    let mut rays = 0;
    for i in 0..n_env {
        let (world, pe) = env.sample(stream.get2(i as u32, 0));
        let local = sp.frame.to_local(world);
        let rho = brdf.eval_cos(sp.wo, local);
        if !(rho > 0.0 && pe > 0.0) {
            continue;
        }
        let pb = bsdf::pdf(brdf, sp.wo, local);
        let (a, b) = (ne * pe, nb * pb);
        let c = a / (a * a + b * b);
        let ray = ig.trace(sp, world, stream.get2(i as u32, 4));
        rays += ray.rays;
        out.push(MisSample {
            local,
            world,
            rho,
            c,
            ray,
        });
    }
    for i in 0..n_bsdf {
        let local = bsdf::sample(brdf, sp.wo, stream.get2(i as u32, 2));
        let pb = bsdf::pdf(brdf, sp.wo, local);
        let rho = brdf.eval_cos(sp.wo, local);
        if !(rho > 0.0 && pb > 0.0) {
            continue;
        }
        let world = sp.frame.to_world(local);
        let pe = env.pdf(world);
        let (a, b) = (ne * pe, nb * pb);
        let c = b / (a * a + b * b);
        let ray = ig.trace(sp, world, stream.get2(i as u32, 6));
        rays += ray.rays;
        out.push(MisSample {
            local,
            world,
            rho,
            c,
            ray,
        });
    }
    (out, rays)
}

/// A pixel's estimate and the rays it cost.
#[derive(Clone, Copy, Debug, Default)]
pub struct PixelValue {
    /// Outgoing radiance.
    pub value: DVec3,
    /// Rays cast.
    pub rays: u32,
}

fn full_f(ig: &Integrand, s: &MisSample) -> DVec3 {
    ig.light.radiance(s.world) * s.ray.vis + s.ray.indirect
}

/// `mis` (pbrt-grade) with `n` samples.
pub fn mis(ig: &Integrand, sp: &ShadingPoint, n: usize, stream: &mut Stream) -> PixelValue {
    let (ne, nb) = (n / 2, n - n / 2);
    let (s, rays) = mis_samples(
        ig,
        sp,
        ne,
        nb,
        EnvStrategy::Texel(&ig.light.mis_env),
        stream,
    );
    PixelValue {
        value: s.iter().map(|s| full_f(ig, s) * (s.c * s.rho)).sum(),
        rays,
    }
}

/// `mis_basic` with `n` samples.
pub fn mis_basic(ig: &Integrand, sp: &ShadingPoint, n: usize, stream: &mut Stream) -> PixelValue {
    let (ne, nb) = (n / 2, n - n / 2);
    let (s, rays) = mis_samples(ig, sp, ne, nb, EnvStrategy::Basic(&ig.light.basic), stream);
    PixelValue {
        value: s.iter().map(|s| full_f(ig, s) * (s.c * s.rho)).sum(),
        rays,
    }
}

/// The split sampling of `mis_split` and `abmc_env`: next-event estimation of the light part
/// (`n/4` shadow rays when the split found lights) and MIS samples of the remainder (its
/// compensated density + BRDF). Returns the NEE estimate of `∫ S V ρ`, the NEE directions (local)
/// with their visibility, the remainder samples and the rays cast.
#[allow(clippy::type_complexity)]
fn split_samples(
    ig: &Integrand,
    sp: &ShadingPoint,
    n: usize,
    stream: &mut Stream,
) -> (DVec3, Vec<(DVec3, f64)>, Vec<MisSample>, u32) {
    let n_light = if ig.light.has_lights() { n / 4 } else { 0 };
    let brdf = ig.brdf(sp);
    let mut value = DVec3::ZERO;
    let mut rays = 0;
    let mut nee = Vec::with_capacity(n_light);
    let o = ig.origin(sp);
    for i in 0..n_light {
        let u_select = stream.get2(i as u32, 10)[0];
        let Some(ls) = ig.light.split.sample(u_select, stream.get2(i as u32, 8)) else {
            continue;
        };
        let (world, p) = (ls.direction, ls.pdf);
        let local = sp.frame.to_local(world);
        let rho = brdf.eval_cos(sp.wo, local);
        if !(rho > 0.0 && p > 0.0) {
            continue;
        }
        rays += 1;
        let vis = if ig.scene.accel.occluded(o, world, 0.0) {
            0.0
        } else {
            value += ls.radiance * (rho / (p * n_light as f64));
            1.0
        };
        nee.push((local, vis));
    }
    let m = n - n_light;
    let (s, r) = mis_samples(
        ig,
        sp,
        m / 2,
        m - m / 2,
        EnvStrategy::Texel(&ig.light.mis_remainder),
        stream,
    );
    (value, nee, s, rays + r)
}

fn remainder_f(ig: &Integrand, s: &MisSample) -> DVec3 {
    ig.light.remainder(s.world) * s.ray.vis + s.ray.indirect
}

/// `mis_split` with `n` samples (`n/4` on the lights when the split found any).
pub fn mis_split(ig: &Integrand, sp: &ShadingPoint, n: usize, stream: &mut Stream) -> PixelValue {
    let (nee, _, s, rays) = split_samples(ig, sp, n, stream);
    let value = nee
        + s.iter()
            .map(|s| remainder_f(ig, s) * (s.c * s.rho))
            .sum::<DVec3>();
    PixelValue { value, rays }
}

/// `abmc_env` with `n` samples: the split sampling of `mis_split`; NEE on the lights, BQ over the
/// visibility for the remainder (its measure `R ρ`), using every visibility sample (NEE and
/// remainder), and MIS on what the remainder's measure misses (`f_R ρ − R ρ_SG V`).
pub fn abmc_env(
    ig: &Integrand,
    sp: &ShadingPoint,
    n: usize,
    stream: &mut Stream,
    bq: &VisibilityQuadrature,
) -> PixelValue {
    let (nee, nee_dirs, s, rays) = split_samples(ig, sp, n, stream);
    let plain = |s: &[MisSample]| {
        nee + s
            .iter()
            .map(|s| remainder_f(ig, s) * (s.c * s.rho))
            .sum::<DVec3>()
    };
    let Some(m) = sg_measure(ig, sp) else {
        return PixelValue {
            value: plain(&s),
            rays,
        };
    };
    let mut dirs: Vec<DVec3> = s.iter().map(|s| s.local).collect();
    let mut vis: Vec<f64> = s.iter().map(|s| s.ray.vis).collect();
    for (d, v) in &nee_dirs {
        dirs.push(*d);
        vis.push(*v);
    }
    let bq_part = if dirs.is_empty() {
        Ok(ig.light.known.integral(&sp.frame, &m))
    } else {
        bq.integrate(&sp.frame, &m, &ig.light.known, &dirs, &vis)
            .map(|e| e.mean)
    };
    let Ok(bq_part) = bq_part else {
        return PixelValue {
            value: plain(&s),
            rays,
        };
    };
    let resid: DVec3 = s
        .iter()
        .map(|s| {
            (remainder_f(ig, s) * s.rho
                - ig.light.known_value(s.world) * (m.density(s.local) * s.ray.vis))
                * s.c
        })
        .sum();
    PixelValue {
        value: nee + bq_part + resid,
        rays,
    }
}

/// The known integrand's SG measure at a shading point (`ρ_SG`), or `None` if the crate rejects
/// the view (then the estimators fall back to plain MIS).
fn sg_measure(ig: &Integrand, sp: &ShadingPoint) -> Option<adaptive_bmc::measure::SgMeasure> {
    ig.brdf(sp).to_measure(sp.wo).ok()
}

/// `mis_cv` with `n` samples.
pub fn mis_cv(ig: &Integrand, sp: &ShadingPoint, n: usize, stream: &mut Stream) -> PixelValue {
    let (ne, nb) = (n / 2, n - n / 2);
    let (s, rays) = mis_samples(
        ig,
        sp,
        ne,
        nb,
        EnvStrategy::Texel(&ig.light.mis_env),
        stream,
    );
    let Some(m) = sg_measure(ig, sp) else {
        return PixelValue {
            value: s.iter().map(|s| full_f(ig, s) * (s.c * s.rho)).sum(),
            rays,
        };
    };
    let known = ig.light.known.integral(&sp.frame, &m);
    let resid: DVec3 = s
        .iter()
        .map(|s| (full_f(ig, s) * s.rho - ig.light.known_value(s.world) * m.density(s.local)) * s.c)
        .sum();
    PixelValue {
        value: known + resid,
        rays,
    }
}

/// The BQ rule of `bq_visibility`: the crate's recommended visibility rule.
pub fn visibility_rule() -> VisibilityQuadrature {
    VisibilityQuadrature::recommended()
}

/// `bq_visibility` with `n` samples (the MIS's own positions).
pub fn bq_visibility(
    ig: &Integrand,
    sp: &ShadingPoint,
    n: usize,
    stream: &mut Stream,
    bq: &VisibilityQuadrature,
) -> PixelValue {
    let (ne, nb) = (n / 2, n - n / 2);
    let (s, rays) = mis_samples(
        ig,
        sp,
        ne,
        nb,
        EnvStrategy::Texel(&ig.light.mis_env),
        stream,
    );
    let plain = || PixelValue {
        value: s.iter().map(|s| full_f(ig, s) * (s.c * s.rho)).sum(),
        rays,
    };
    let Some(m) = sg_measure(ig, sp) else {
        return plain();
    };
    if s.is_empty() {
        return PixelValue {
            value: ig.light.known.integral(&sp.frame, &m),
            rays,
        };
    }
    let dirs: Vec<DVec3> = s.iter().map(|s| s.local).collect();
    let vis: Vec<f64> = s.iter().map(|s| s.ray.vis).collect();
    let Ok(est) = bq.integrate(&sp.frame, &m, &ig.light.known, &dirs, &vis) else {
        return plain();
    };
    let resid: DVec3 = s
        .iter()
        .map(|s| {
            (full_f(ig, s) * s.rho
                - ig.light.known_value(s.world) * (m.density(s.local) * s.ray.vis))
                * s.c
        })
        .sum();
    PixelValue {
        value: est.mean + resid,
        rays,
    }
}

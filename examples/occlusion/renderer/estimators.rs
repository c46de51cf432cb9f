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
//!   `Î = ∫ μ + MIS[f ρ − μ]`, `μ = L·ρ_SG` (`L` the map as cells, [`Lighting::known_integral`](super::lighting::Lighting::known_integral)).
//! * `bq_visibility`: `Î = ∫ μ + zᵀQ⁻¹(V − 1) + MIS[f ρ − μ V]` on the same samples (the GP
//!   models the visibility; what the known radiance misses, and the noisy indirect term, are
//!   left to MIS, so the estimate stays consistent).
//! * `abmc_env`: the same GP on the split sampling of `mis_split` (NEE samples of the lights and
//!   MIS samples of the remainder, all in the GP), the residual `f ρ − μ V` estimated by each
//!   strategy on its part of the map (NEE on `S`, MIS on `R`).

use adaptive_bmc::brdf::Brdf;
use adaptive_bmc::measure::Measure;
use adaptive_bmc::visibility::{VisibilityEstimate, VisibilityQuadrature};
use glam::DVec3;

use crate::common::envmap::luminance;
use crate::common::envsampling::EnvSampler;
use crate::common::mis;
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

impl mis::SampleStream for Stream {
    fn get_2d(&mut self, index: u32, dim: u32) -> [f64; 2] {
        self.get2(index, dim)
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

impl mis::LightSampler for EnvStrategy<'_> {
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

/// A shading point's BRDF × cosine as the shared MIS module's [`mis::Lobe`] (world directions;
/// BRDF sampling by [`bsdf`]).
struct BrdfLobe<'a> {
    brdf: &'a Brdf,
    sp: &'a ShadingPoint,
}

impl mis::Lobe for BrdfLobe<'_> {
    fn eval(&self, w: DVec3) -> f64 {
        self.brdf.eval_cos(self.sp.wo, self.sp.frame.to_local(w))
    }
    fn sample(&self, u: [f64; 2]) -> (DVec3, f64) {
        let local = bsdf::sample(self.brdf, self.sp.wo, u);
        (
            self.sp.frame.to_world(local),
            bsdf::pdf(self.brdf, self.sp.wo, local),
        )
    }
    fn pdf(&self, w: DVec3) -> f64 {
        bsdf::pdf(self.brdf, self.sp.wo, self.sp.frame.to_local(w))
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
    /// The strategy that drew it.
    pub strategy: mis::Strategy,
    /// What the rays returned.
    pub ray: RaySample,
}

/// Draws `n_env + n_bsdf` MIS samples at `sp` ([`mis::plan_counts`], the MIS shared with
/// `paper_fig1`) and traces those with a non-zero weight (the bounce of environment sample `i`
/// draws from the stream's dimensions 4–5, of BRDF sample `i` from 6–7). Returns the traced
/// samples and the rays cast.
pub fn mis_samples(
    ig: &Integrand,
    sp: &ShadingPoint,
    n_env: usize,
    n_bsdf: usize,
    env: EnvStrategy,
    stream: &mut Stream,
) -> (Vec<MisSample>, u32) {
    let lobe = BrdfLobe {
        brdf: ig.brdf(sp),
        sp,
    };
    let plan = mis::plan_counts(&env, &lobe, stream, n_env, n_bsdf);
    let mut out = Vec::with_capacity(plan.len());
    let mut rays = 0;
    for s in plan.iter().filter(|s| s.weight > 0.0) {
        let dim = match s.strategy {
            mis::Strategy::Light => 4,
            mis::Strategy::Material => 6,
        };
        let ray = ig.trace(sp, s.dir, stream.get2(s.index, dim));
        rays += ray.rays;
        out.push(MisSample {
            local: sp.frame.to_local(s.dir),
            world: s.dir,
            rho: s.p,
            c: s.factor,
            strategy: s.strategy,
            ray,
        });
    }
    (out, rays)
}

/// One next-event sample of the split lights.
#[derive(Clone, Copy, Debug)]
pub struct NeeSample {
    /// Local direction.
    pub local: DVec3,
    /// Visibility (0 or 1).
    pub vis: f64,
    /// `ρ = f_r cos`.
    pub rho: f64,
    /// `S(ω) / (n_light q(ω))`, `q` the lights' sampling pdf: `Σ g · weight` estimates `∫ g S`.
    pub weight: DVec3,
}

/// The NEE estimate of `∫ S V ρ` from a pixel's NEE samples.
fn nee_value(nee: &[NeeSample]) -> DVec3 {
    nee.iter()
        .filter(|s| s.vis > 0.0)
        .map(|s| s.weight * s.rho)
        .sum()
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
/// ([`Lighting::light_rays`](super::lighting::Lighting::light_rays) shadow rays) and MIS samples of the remainder (its
/// compensated density + BRDF). Returns the NEE samples, the remainder samples and the rays
/// cast.
fn split_samples(
    ig: &Integrand,
    sp: &ShadingPoint,
    n: usize,
    stream: &mut Stream,
) -> (Vec<NeeSample>, Vec<MisSample>, u32) {
    let n_light = ig.light.light_rays(n);
    let brdf = ig.brdf(sp);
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
            1.0
        };
        nee.push(NeeSample {
            local,
            vis,
            rho,
            weight: ls.radiance / (p * n_light as f64),
        });
    }
    let (ne, nb) = split_counts(n, n_light);
    let (s, r) = mis_samples(
        ig,
        sp,
        ne,
        nb,
        EnvStrategy::Texel(&ig.light.mis_remainder),
        stream,
    );
    (nee, s, rays + r)
}

fn remainder_f(ig: &Integrand, s: &MisSample) -> DVec3 {
    ig.light.remainder(s.world) * s.ray.vis + s.ray.indirect
}

/// The remainder's MIS draws (environment, BRDF) of a split pixel with `n` samples, `n_light`
/// of them NEE: the BRDF strategy keeps `mis`'s share `n − ⌊n/2⌋`, and the NEE rays come out
/// of the environment's `⌊n/2⌋` (the lights are part of the environment). The BRDF samples are
/// what estimates everything the map does not predict (the one-bounce radiance of occluded
/// directions); taking the NEE rays from both halves left 25 % fewer of them on lamp maps and
/// lost to `mis` in one bounce (`docs/occlusion.md`).
pub fn split_counts(n: usize, n_light: usize) -> (usize, usize) {
    let ne = (n / 2).saturating_sub(n_light);
    (ne, n - n_light - ne)
}

/// `mis_split` with `n` samples (`n/4` on the lights when the split found any).
pub fn mis_split(ig: &Integrand, sp: &ShadingPoint, n: usize, stream: &mut Stream) -> PixelValue {
    let (nee, s, rays) = split_samples(ig, sp, n, stream);
    let value = nee_value(&nee)
        + s.iter()
            .map(|s| remainder_f(ig, s) * (s.c * s.rho))
            .sum::<DVec3>();
    PixelValue { value, rays }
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
    let known = ig.light.known_integral(&sp.frame, &m);
    let resid: DVec3 = s
        .iter()
        .map(|s| (full_f(ig, s) * s.rho - ig.light.known_value(s.world) * m.density(s.local)) * s.c)
        .sum();
    PixelValue {
        value: known + resid,
        rays,
    }
}

/// The BQ rule of `bq_visibility` and `abmc_env` before the per-image choice of `(ℓ, η)`: the
/// crate's recommended grid ([`VisibilityQuadrature::recommended`]), fixed per material by
/// [`VisibilityQuadrature::pooled`] over a pilot subset of the pixels
/// ([`render`](super::render)).
pub fn visibility_rule() -> VisibilityQuadrature {
    VisibilityQuadrature::recommended()
}

/// The traced samples of a BQ-over-the-visibility estimator at one pixel, before the GP:
/// `bq_visibility` (the MIS samples of the full map) or `abmc_env` (the split sampling: NEE on
/// the lights + MIS samples of the remainder).
pub struct VisibilitySamples {
    /// The NEE samples (none for `bq_visibility`).
    pub nee_samples: Vec<NeeSample>,
    /// NEE draws (including those that cast no ray).
    pub n_light: usize,
    /// The MIS samples.
    pub mis: Vec<MisSample>,
    /// MIS draws per strategy (environment, BRDF).
    pub counts: (usize, usize),
    /// Whether the MIS samples estimate the remainder (`abmc_env`) or the full map.
    pub split: bool,
    /// Rays cast.
    pub rays: u32,
}

impl VisibilitySamples {
    /// `bq_visibility`'s samples: `mis`'s own (same stream).
    pub fn full(ig: &Integrand, sp: &ShadingPoint, n: usize, stream: &mut Stream) -> Self {
        let (ne, nb) = (n / 2, n - n / 2);
        let env = EnvStrategy::Texel(&ig.light.mis_env);
        let (mis, rays) = mis_samples(ig, sp, ne, nb, env, stream);
        Self {
            nee_samples: Vec::new(),
            n_light: 0,
            mis,
            counts: (ne, nb),
            split: false,
            rays,
        }
    }

    /// `abmc_env`'s samples: the split sampling of `mis_split` (same stream).
    pub fn split(ig: &Integrand, sp: &ShadingPoint, n: usize, stream: &mut Stream) -> Self {
        let (nee_samples, mis, rays) = split_samples(ig, sp, n, stream);
        let n_light = ig.light.light_rays(n);
        Self {
            nee_samples,
            n_light,
            mis,
            counts: split_counts(n, n_light),
            split: true,
            rays,
        }
    }

    /// The radiance the MIS samples estimate at sample `s` (the remainder or the full map).
    fn f(&self, ig: &Integrand, s: &MisSample) -> DVec3 {
        if self.split {
            remainder_f(ig, s)
        } else {
            full_f(ig, s)
        }
    }

    /// The visibility samples of the GP (local directions, values): every MIS and NEE sample.
    pub fn gp_samples(&self) -> (Vec<DVec3>, Vec<f64>) {
        self.mis
            .iter()
            .map(|s| (s.local, s.ray.vis))
            .chain(self.nee_samples.iter().map(|s| (s.local, s.vis)))
            .unzip()
    }

    /// Whether the samples show both occluded and unoccluded directions (only such pixels tell
    /// the pooled rule anything about `(ℓ, η)`).
    pub fn has_contrast(&self) -> bool {
        let vis = || {
            self.mis
                .iter()
                .map(|s| s.ray.vis)
                .chain(self.nee_samples.iter().map(|s| s.vis))
        };
        vis().any(|v| v < 1.0) && vis().any(|v| v > 0.0)
    }

    /// Plain MIS (plus NEE) on these samples: the fallback where the crate rejects the BRDF's
    /// SG form or the GP fails.
    fn plain(&self, ig: &Integrand) -> DVec3 {
        nee_value(&self.nee_samples)
            + self
                .mis
                .iter()
                .map(|s| self.f(ig, s) * (s.c * s.rho))
                .sum::<DVec3>()
    }

    /// The estimate `∫ μ + zᵀQ⁻¹(V − 1) + MC[f ρ − μ V]` with the GP rule `bq`, the known
    /// radiance `μ = (R + β S) ρ_SG` and every sample in the GP, and with `want_std` its
    /// standard deviation (luminance).
    ///
    /// The split lights `S` enter the measure with a per-pixel weight `β ∈ [0, 1]`, the
    /// coefficient that combines the two estimates of `∫ S ρ_SG V`: the GP's (its calibrated σ,
    /// [`VisibilityQuadrature::integrate_with_std`] on the lights' cells) and Monte Carlo's on
    /// the samples that carry the lights (NEE on split samples, MIS otherwise; its sample
    /// variance), `β = σ²_MC / (σ²_MC + σ²_GP)`. Where the lights' samples agree (a sun wholly
    /// visible or wholly occluded) Monte Carlo has no variance and `β = 0`: a GP whose length
    /// scale suits the scene's shadows would smear a compact light's visibility across the edge
    /// next to it. Where they disagree (lamps partly occluded) the GP's interpolation between
    /// the samples wins. Either way the residual `MC[f ρ − μ V]` keeps the estimate consistent:
    /// on split samples `MIS[R V (ρ − ρ_SG)] + NEE[S V (ρ − β ρ_SG)]`, each strategy on the part
    /// of the map it samples.
    ///
    /// The σ: the GP's σ of the remainder part (with `want_std` only) and `β σ_GP` of the
    /// lights' part, and the residual's sample variance (per strategy,
    /// `Var[Σ c g] ≈ Σ_s s²(n_s c g)/n_s` over its `n_s` draws), added in quadrature and
    /// widened to the Student-t half-width of their degrees of freedom ([`student_t_sigma`]);
    /// the lights' part of the residual's variance is floored where the samples that carry the
    /// lights all agree ([`agreement_floor`]).
    pub fn estimate(
        &self,
        ig: &Integrand,
        sp: &ShadingPoint,
        bq: &VisibilityQuadrature,
        want_std: bool,
    ) -> (PixelValue, f64) {
        let rays = self.rays;
        let (ne, nb) = self.counts;
        let plain = || {
            let var = mis_variance(&self.mis, |x| luminance(self.f(ig, x) * x.rho), ne, nb);
            (
                PixelValue {
                    value: self.plain(ig),
                    rays,
                },
                var.sqrt(),
            )
        };
        let Some(m) = sg_measure(ig, sp) else {
            return plain();
        };
        let light = &ig.light;
        let (dirs, vis) = self.gp_samples();
        if dirs.is_empty() {
            // Every direction below the horizon of ρ: nothing to estimate.
            let u = light.known_integral(&sp.frame, &m);
            return (PixelValue { value: u, rays }, luminance(u) * 0.5);
        }
        // One bounce: the occluded share of ∫ ρ (a uniform sky in the measure) on the same
        // factorisation ([`VisibilityQuadrature::integrate_many`]).
        let bounce = self.mis.iter().any(|s| s.ray.indirect != DVec3::ZERO);
        // Monte Carlo's variance of the lights' ∫ S ρ_SG V, on the samples that carry them.
        let var_mc = if self.split {
            sample_variance(
                self.nee_samples
                    .iter()
                    .map(|s| luminance(s.weight) * s.vis * m.density(s.local)),
                self.n_light,
            )
        } else {
            mis_variance(
                &self.mis,
                |x| luminance(light.light(x.world)) * x.ray.vis * m.density(x.local),
                ne,
                nb,
            )
        };
        // One factorisation for the remainder, the lights (with their σ, for β; only where
        // Monte Carlo has a variance, since β = 0 otherwise) and, in one bounce, the uniform sky
        // ([`VisibilityQuadrature::integrate_many_with_std`]).
        let with_lights = light.has_lights() && var_mc > 0.0;
        let mut knowns = vec![(&light.known_remainder, want_std)];
        if with_lights {
            knowns.push((&light.known_lights, true));
        }
        if bounce {
            knowns.push((&light.uniform, false));
        }
        let Ok(mut est) = bq.integrate_many_with_std(&sp.frame, &m, &knowns, &dirs, &vis) else {
            return plain();
        };
        let share = if bounce { est.pop() } else { None };
        let lights = if with_lights { est.pop() } else { None };
        let rem = est[0];
        // The lights' weight β: Monte Carlo's variance against the GP's.
        let (lights_mean, lights_std) = lights.map_or((DVec3::ZERO, 0.0), |e| {
            (e.mean, luminance(e.std.unwrap_or(DVec3::ZERO)))
        });
        let beta = if var_mc > 0.0 {
            var_mc / (var_mc + lights_std * lights_std)
        } else {
            0.0
        };
        // The direct part's residual: what the known radiance misses where the sample is
        // unoccluded.
        let resid_f = |s: &MisSample| {
            let (f, known) = self.direct_and_known(ig, s, beta);
            f * s.rho - known * (m.density(s.local) * s.ray.vis)
        };
        let resid: DVec3 = self.mis.iter().map(|s| resid_f(s) * s.c).sum();
        // The lights' residual on the NEE samples.
        let nee_resid: Vec<DVec3> = self
            .nee_samples
            .iter()
            .map(|s| s.weight * (s.vis * (s.rho - beta * m.density(s.local))))
            .collect();
        let (indirect, indirect_std) = self.indirect(ig, sp, &m, share.as_ref());
        let sigma = if want_std {
            let rem_std = luminance(rem.std.unwrap_or(DVec3::ZERO));
            // The lights' part, floored where the samples that carry them all agree.
            let floor = if self.split {
                let u = self
                    .nee_samples
                    .iter()
                    .map(|s| luminance(s.weight) * (s.rho - beta * m.density(s.local)))
                    .sum();
                agreement_floor(self.nee_samples.iter().map(|s| s.vis), u)
            } else {
                let on_lights = || {
                    self.mis
                        .iter()
                        .map(|s| (s, luminance(light.light(s.world))))
                        .filter(|(_, l)| *l > 0.0)
                };
                let u = on_lights()
                    .map(|(s, l)| s.c * l * (s.rho - beta * m.density(s.local)))
                    .sum();
                agreement_floor(on_lights().map(|(s, _)| s.ray.vis), u)
            };
            // Each part's variance with its degrees of freedom (∞ for a model's floor), summed
            // and widened to a Student-t's 68.3 % half-width ([`student_t_sigma`]).
            let n_gp = dirs.len() as f64;
            let mut parts = vec![(rem_std.powi(2), n_gp), ((beta * lights_std).powi(2), n_gp)];
            let mis_parts = mis_variance_parts(&self.mis, |x| luminance(resid_f(x)), ne, nb);
            let var_mis: f64 = mis_parts.iter().map(|p| p.0).sum();
            parts.extend(mis_parts.iter().map(|&(v, ns)| (v, ns as f64 - 1.0)));
            if self.split {
                let var_nee =
                    sample_variance(nee_resid.iter().map(|&g| luminance(g)), self.n_light);
                parts.push(if floor > var_nee {
                    (floor, f64::INFINITY)
                } else {
                    (var_nee, self.n_light as f64 - 1.0)
                });
            } else if floor > var_mis {
                parts.push((floor - var_mis, f64::INFINITY));
            }
            let occluded = self.mis.iter().filter(|s| s.ray.vis < 1.0).count();
            parts.push((indirect_std.powi(2), occluded as f64 - 1.0));
            student_t_sigma(&parts)
        } else {
            0.0
        };
        (
            PixelValue {
                value: rem.mean
                    + lights_mean * beta
                    + resid
                    + nee_resid.iter().sum::<DVec3>()
                    + indirect,
                rays,
            },
            sigma,
        )
    }

    /// The radiance the MIS samples estimate at `s` without the bounce, `R·V` (split) or `L·V`,
    /// and the part of the known radiance `(R + β S)` whose residual they carry (split: `R`, the
    /// NEE samples carry the lights').
    fn direct_and_known(&self, ig: &Integrand, s: &MisSample, beta: f64) -> (DVec3, DVec3) {
        let remainder = ig.light.remainder(s.world);
        if self.split {
            (remainder * s.ray.vis, remainder)
        } else {
            let f = ig.light.radiance(s.world) * s.ray.vis;
            (f, remainder + ig.light.light(s.world) * beta)
        }
    }

    /// The one-bounce term `∫ (1 − V) J ρ` (`J` the radiance reflected by the hit surface) as
    /// `Ĵ · Â`: `Â` the occluded part of `∫ ρ` by BQ over the same visibility samples (a uniform
    /// sky in the measure) plus the MIS estimate of what the SG form of ρ misses there, and `Ĵ`
    /// the ratio `MIS[(1 − V) J ρ] / MIS[(1 − V) ρ]` (the mean bounce radiance over the occluded
    /// samples), with its standard deviation (luminance, delta method; the BQ share's own error
    /// is not included). Without occluded MIS samples, or if the BQ fails, the plain MIS
    /// estimate and its sample σ; zero in the direct configuration.
    fn indirect(
        &self,
        ig: &Integrand,
        sp: &ShadingPoint,
        m: &adaptive_bmc::measure::SgMeasure,
        share: Option<&VisibilityEstimate>,
    ) -> (DVec3, f64) {
        let env = if self.split {
            &ig.light.mis_remainder
        } else {
            &ig.light.mis_env
        };
        let brdf = ig.brdf(sp);
        let (ne, nb) = (self.counts.0 as f64, self.counts.1 as f64);
        // MIS[(1 − V) J ρ] (the plain estimate, power heuristic) and the ratio's numerator and
        // denominator with the balance heuristic's weights `ρ / (n_e q_e + n_b q_b)` (a
        // self-normalised mean needs no unbiased weights; these are the most even).
        let (mut plain, mut num, mut den, mut misfit) = (DVec3::ZERO, DVec3::ZERO, 0.0, 0.0);
        let mut weighted = Vec::new();
        for s in self.mis.iter().filter(|s| s.ray.vis < 1.0) {
            let occluded = 1.0 - s.ray.vis;
            plain += s.ray.indirect * (s.c * occluded * s.rho);
            misfit += s.c * occluded * (s.rho - m.density(s.local));
            let q = ne * env.pdf(s.world) + nb * bsdf::pdf(brdf, sp.wo, s.local);
            let w = if q > 0.0 { occluded * s.rho / q } else { 0.0 };
            num += s.ray.indirect * w;
            den += w;
            weighted.push((w, luminance(s.ray.indirect)));
        }
        let fallback = || {
            let var = mis_variance(
                &self.mis,
                |x| luminance(x.ray.indirect) * (1.0 - x.ray.vis) * x.rho,
                self.counts.0,
                self.counts.1,
            );
            (plain, var.sqrt())
        };
        if den <= 0.0 || num == DVec3::ZERO {
            return fallback();
        }
        let Some(e) = share else {
            return fallback();
        };
        let share = ((e.unoccluded - e.mean).x + misfit).max(0.0);
        // σ of the ratio (delta method): Â · √(Σ w² (J − Ĵ)²) / Σ w, luminance.
        let mean_j = luminance(num) / den;
        let spread: f64 = weighted
            .iter()
            .map(|(w, j)| (w * (j - mean_j)).powi(2))
            .sum();
        (num * (share / den), share * spread.sqrt() / den)
    }
}

/// The variance of a sum `Σ g_i` of `n` i.i.d. draws' terms `g_i` (the `n` draws include those
/// listed as zero by their absence: `terms` may be shorter than `n`), from their sample variance.
fn sample_variance(terms: impl Iterator<Item = f64>, n: usize) -> f64 {
    if n < 2 {
        return 0.0;
    }
    let nf = n as f64;
    let (sum, sum2) = terms.fold((0.0, 0.0), |a, g| (a.0 + nf * g, a.1 + (nf * g).powi(2)));
    ((sum2 - sum * sum / nf) / (nf - 1.0)).max(0.0) / nf
}

/// The variance of a visible share that binary samples cannot resolve where they all agree
/// (all visible or all occluded; a sample variance is then 0 or nearly so): `U² p(1 − p)/(m + 1)`
/// with `p = (k + ½)/(m + 1)` for `k` occluded of `m` samples and `U` the estimate's unoccluded
/// value (`unoccluded`); 0 where the samples disagree or there are none. The rule of the GP's own
/// floor where its samples show no contrast
/// ([`VisibilityQuadrature::integrate_many_with_std`]): without it a sun wholly visible to the
/// NEE rays of a penumbra pixel had a σ of 0.
fn agreement_floor(vis: impl Iterator<Item = f64>, unoccluded: f64) -> f64 {
    let (mut m, mut occluded) = (0usize, 0usize);
    for v in vis {
        m += 1;
        if v == 0.0 {
            occluded += 1;
        }
    }
    if m == 0 || (occluded != 0 && occluded != m) {
        return 0.0;
    }
    let p = (occluded as f64 + 0.5) / (m as f64 + 1.0);
    unoccluded * unoccluded * p * (1.0 - p) / (m as f64 + 1.0)
}

/// The sample variance of a multi-sample MIS estimate `Σ c_i g_i` (luminance), per strategy
/// over its `n_s` draws (zero-weight draws count as 0).
fn mis_variance(
    s: &[MisSample],
    g: impl Fn(&MisSample) -> f64,
    n_env: usize,
    n_bsdf: usize,
) -> f64 {
    mis_variance_parts(s, g, n_env, n_bsdf)
        .iter()
        .map(|p| p.0)
        .sum()
}

/// [`mis_variance`] per strategy (environment, BRDF): each part's variance and its draws.
fn mis_variance_parts(
    s: &[MisSample],
    g: impl Fn(&MisSample) -> f64,
    n_env: usize,
    n_bsdf: usize,
) -> [(f64, usize); 2] {
    [
        (mis::Strategy::Light, n_env),
        (mis::Strategy::Material, n_bsdf),
    ]
    .map(|(strategy, ns)| {
        let terms = s
            .iter()
            .filter(|x| x.strategy == strategy)
            .map(|x| x.c * g(x));
        (sample_variance(terms, ns), ns)
    })
}

/// The 68.3 % half-width of a sum of independent parts `(variance, degrees of freedom)`: the
/// sum's standard deviation times the Student-t quantile `t_ν⁻¹(0.8413)` at the
/// Welch–Satterthwaite `ν = (Σ v)² / Σ v²/ν_k` (THEORY §11.5: a variance estimated from `ν`
/// degrees of freedom gives a Student-t pivot). Parts with `ν = ∞` (a model's floor) add no
/// uncertainty about the variance; parts with `ν < 1` count as `ν = 1`. Quantiles are tabulated
/// at integer `ν ≤ 1000` on first use and interpolated in `1/ν`.
pub fn student_t_sigma(parts: &[(f64, f64)]) -> f64 {
    let total: f64 = parts.iter().map(|p| p.0).sum();
    if total <= 0.0 {
        return 0.0;
    }
    let denominator: f64 = parts
        .iter()
        .filter(|p| p.1.is_finite() && p.0 > 0.0)
        .map(|&(v, nu)| v * v / nu.max(1.0))
        .sum();
    if denominator <= 0.0 {
        return total.sqrt();
    }
    total.sqrt() * t_half_width(total * total / denominator)
}

/// `t_ν⁻¹(0.8413)`, the Student-t's 68.3 % half-width in units of its scale (1 for a normal).
fn t_half_width(nu: f64) -> f64 {
    const MAX: usize = 1000;
    static TABLE: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    let p = adaptive_bmc::calibration::normal_cdf(1.0);
    let table = TABLE.get_or_init(|| {
        (0..=MAX)
            .map(|k| adaptive_bmc::calibration::student_t_quantile(p, k.max(1) as f64))
            .collect()
    });
    let nu = nu.max(1.0);
    if nu >= MAX as f64 {
        return 1.0 + (table[MAX] - 1.0) * MAX as f64 / nu;
    }
    let (k, f) = (nu.floor() as usize, nu.fract());
    if f == 0.0 {
        return table[k];
    }
    // Linear in 1/ν between the two integers.
    let (a, b) = (1.0 / k as f64, 1.0 / (k + 1) as f64);
    let w = (a - 1.0 / nu) / (a - b);
    table[k] + w * (table[k + 1] - table[k])
}

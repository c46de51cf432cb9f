//! The adaptive estimators of the paper-reproduction renderer, on the library's public API:
//! per surface pixel, level-1 samples, colour-entropy refinement, level 2, and the estimate by
//! ABMC (constant weights for the diffuse sphere, tabulated `GlossyPlan`s for the glossy ones),
//! AQMC on the same samples, and the SG-mixture variants (`abmc_sgprior`: BMC with the mixture as
//! prior mean; `aqmc_sgcv`: QMC with the mixture as control variate). Shared by
//! `examples/paper_fig1.rs` and `tests/paper_pipeline.rs`.

use std::sync::Arc;

use adaptive_bmc::hyper;
use adaptive_bmc::lights::direction_to_uv;
use adaptive_bmc::prelude::*;
use adaptive_bmc::quadrature::KeyHasher;
use adaptive_bmc::refine::LevelInfo;
use glam::DVec3;
use rayon::prelude::*;

use super::envmap::EnvMap;
use super::envsampling::EnvSampler;
use super::hdrimage::HdrImage;
use super::hybrid::{self, PosteriorMean};
use super::lobe::{LobeBin, LobePlans};
use super::mis;
use super::mixture::{MixtureLobes, PrepareScratch};
use super::reference::mis_estimate;
use super::render::{par_pixels, par_pixels_with};
use super::rng::pixel_rng;
use super::scene::{Frame as Pixels, MaterialKind, Pixel, Scene, Shading};
use super::split_lights::SceneLights;
use adaptive_bmc::sg::MixtureLanes;

/// What the estimators see of one map and scene.
pub struct Scenario<'a> {
    /// The environment (radiance = bilinear lookup).
    pub map: &'a EnvMap,
    /// Its importance sampler with a 10 % uniform floor (the `mis_basic` row).
    pub sampler: &'a EnvSampler,
    /// Its MIS-compensated sampler (the pbrt-grade `mis` row, [`EnvSampler::compensated`]).
    pub light: &'a EnvSampler,
    /// The scene (materials).
    pub scene: &'a Scene,
    /// The traced primary hits.
    pub pixels: &'a Pixels,
    /// The SG mixture fitted to the map (world frame).
    pub mixture: &'a SgMixture,
    /// The light strategy of `abmc_env_hybrid`'s MIS correction of the residual
    /// ([`super::hybrid`]):
    /// the compensated sampler of `|map − mixture|`, the residual's own magnitude
    /// ([`EnvSampler::residual`]); `None`: [`Scenario::light`].
    pub residual_light: Option<&'a EnvSampler>,
    /// Seed of the per-pixel rotation of the diffuse sample set.
    pub seed: u64,
    /// The compact lights split out of the environment, if this scenario renders a split: then
    /// `map` (and `sampler`, `light`, `mixture`) describe the remainder, and every surface pixel
    /// adds the lights' integral against its material ([`light_integral`]: the material's
    /// cluster cut, [`SceneLights::integral`]), which costs no samples here (no visibility).
    /// `None`: `map` is the whole environment.
    pub lights: Option<&'a SceneLights>,
    /// The excess rule of the constant-mean BMC rows (`abmc`, `abmc_lobe`; THEORY §11.3 applied
    /// to the samples): a sample whose luminance `Y` exceeds this level `t` (the light split's
    /// clamp level) is split like the map, `y = y·min(1, t/Y) + excess`; BMC integrates the
    /// clamped values (with plans fitted on the split's remainder) and the excess is integrated
    /// with the QMC weights of the same samples, `(1/N) Σ excess_i p_i / pdf_i`. A sample's
    /// value alone decides, so the radiance stays unknown; `None`: BMC on the values as they are.
    pub clamp: Option<f64>,
}

impl Scenario<'_> {
    /// The environment radiance seen by a camera ray (remainder + lights for a split).
    #[inline(always)]
    pub fn background(&self, dir: DVec3) -> DVec3 {
        match self.lights {
            Some(s) => self.split_background(s, dir),
            None => self.map.lookup(dir) + DVec3::ZERO,
        }
    }

    /// [`background`](Self::background) of a split: the remainder and the lights at the same
    /// texture coordinates, computed once (the library's `direction_to_uv` is the map's
    /// `dir_to_uv`, operation for operation, so the same values).
    fn split_background(&self, lights: &SceneLights, dir: DVec3) -> DVec3 {
        let uv = direction_to_uv(dir);
        let l = lights.radiance_uv(dir, uv);
        self.map.lookup_uv(uv.0, uv.1) + l
    }
}

/// `∫ S p` of the split's light part against the pixel's material (the material's cluster cut,
/// [`SceneLights::integral`]); 0 without a split.
pub fn light_integral(sc: &Scenario, s: &Shading) -> DVec3 {
    sc.lights.map_or(DVec3::ZERO, |l| l.integral(sc.scene, s))
}

/// Splits `values` in place at the luminance level `t` (colour kept, as the light split does
/// with texels): `values[i]` becomes `y·min(1, t/Y(y))` and `excess[i]` the rest.
fn split_excess(values: &mut [DVec3], t: f64, excess: &mut Vec<DVec3>) {
    excess.clear();
    excess.extend(values.iter_mut().map(|y| {
        let l = hyper::luminance(*y);
        if l > t {
            let kept = *y * (t / l);
            let rest = *y - kept;
            *y = kept;
            rest
        } else {
            DVec3::ZERO
        }
    }));
}

/// The QMC estimate `(1/N) Σ y_i p(ω_i) / pdf(ω_i)` of `ys` sampled at the pixel's directions
/// `world` (the first `ys.len()`): the diffuse plan's weights, or the glossy material's density
/// over the pdf of the directions (the lobe bin's warp, or the paper's cosine set).
fn qmc_estimate(
    sc: &Scenario,
    plans: &Plans,
    s: &Shading,
    pf: &PixelFrame,
    lobe_bin: Option<&LobeBin>,
    world: &[DVec3],
    ys: &[DVec3],
) -> adaptive_bmc::Result<DVec3> {
    match pf {
        PixelFrame::Diffuse(..) => plans.qmc.estimate_rgb(ys).map(|e| e.mean),
        PixelFrame::Glossy(..) => {
            let material = sc.scene.material(s).at(s.normal, s.mirror());
            let inv_pdf = lobe_bin.map_or(&plans.inv_pdf, |b| &b.inv_pdf);
            let sum: DVec3 = ys
                .iter()
                .zip(world)
                .zip(inv_pdf)
                .map(|((y, &wd), ip)| *y * (material.density(wd) * ip))
                .sum();
            Ok(sum / ys.len() as f64)
        }
    }
}

/// The example's glossy BRDF × cos as the library's view-dependent measure: in the canonical
/// frame (view in the xz-plane) the lobe axis is the mirror direction `r = (sin θ, 0, cos θ)`;
/// `p(ω) = albedo · vMF(ω; r, λ) · max(0, n·ω)`, exactly the scene's `MaterialKind::Glossy`.
#[derive(Debug)]
pub struct VmfMaterial {
    /// vMF concentration λ.
    pub sharpness: f64,
    /// Scale of the normalised lobe.
    pub albedo: f64,
}

impl ViewMeasure for VmfMaterial {
    fn measure(&self, cos_theta_view: f64) -> adaptive_bmc::Result<SgMeasure> {
        let c = cos_theta_view.clamp(0.0, 1.0);
        let r = DVec3::new((1.0 - c * c).max(0.0).sqrt(), 0.0, c);
        let l = self.sharpness;
        let amplitude = self.albedo * l / (std::f64::consts::TAU * -(-2.0 * l).exp_m1());
        Ok(SgMeasure::glossy(SphericalGaussian::new(r, l, amplitude)?))
    }
    fn key(&self) -> u64 {
        let mut h = KeyHasher::new(0x0076_6d66);
        h.write_f64(self.sharpness);
        h.write_f64(self.albedo);
        h.finish()
    }
}

/// The GLS constant mean (THEORY §2.3) of the constant-mean rows: per level, the weights
/// `g` of the constant's estimate `ĉ = gᵀY` on the paper's directions and, per glossy material
/// and lobe bin and edge, on the lobe's directions; GLS weights are `w + g (P − Σ w)`
/// ([`hyper::gls_correct`]).
pub struct Gls {
    /// `g` per level of the paper's directions.
    pub paper: Vec<Vec<f64>>,
    /// Per material index (glossy only), per bin, per edge, per level.
    pub lobes: Vec<Option<Vec<[LevelWeights; 2]>>>,
}

/// One vector of weights per level.
pub type LevelWeights = Vec<Vec<f64>>;

impl Gls {
    fn levels<K, M, F>(
        plan: &BmcQuadrature<K, M, F>,
        count: usize,
    ) -> adaptive_bmc::Result<LevelWeights> {
        (1..=count)
            .map(|l| hyper::gls_constant_weights(plan, l))
            .collect()
    }

    /// The GLS data of `plans` (of their constant-mean plans).
    ///
    /// # Errors
    /// The library's errors.
    pub fn new(plans: &Plans, levels: usize) -> adaptive_bmc::Result<Gls> {
        let lobes = plans.map_lobe_edges(|b, e| Gls::levels(&*b.bmc_const[e], levels))?;
        Ok(Gls {
            paper: Gls::levels(&*plans.bmc_const, levels)?,
            lobes,
        })
    }
}

/// `Σ (w + g (P − Σ w))_i y_i` per channel (the estimate with [`hyper::gls_correct`]'s weights,
/// without building them: `wᵀy + (P − Σ w) gᵀy`).
fn gls_estimate(w: &[f64], g: &[f64], mass: f64, values: &[DVec3]) -> DVec3 {
    let n = values.len();
    let (mut wy, mut gy, mut sw) = (DVec3::ZERO, DVec3::ZERO, 0.0);
    for ((wi, gi), y) in w[..n].iter().zip(&g[..n]).zip(values) {
        wy += *y * *wi;
        gy += *y * *gi;
        sw += wi;
    }
    wy + gy * (mass - sw)
}

/// Per-row buffers of [`render_with`]: a pixel's world directions, samples and residuals.
#[derive(Default)]
struct Scratch {
    world: Vec<DVec3>,
    values: Vec<DVec3>,
    residual: Vec<DVec3>,
    /// The excess of the samples above the clamp level ([`Scenario::clamp`]).
    excess: Vec<DVec3>,
    alpha: Vec<DVec3>,
    /// The mixture lobes that reach the pixel's hemisphere.
    active: Vec<usize>,
    /// The buffers of the prior's integral.
    prepare: PrepareScratch,
    /// Those of them that reach the pixel's sample directions, in flat arrays.
    gathered: MixtureLanes,
}

/// The (constant-mean, zero-mean) priors of one material.
pub type PriorPair = (
    GpPrior<SeKernel, ConstantMean>,
    GpPrior<SeKernel, ConstantMean>,
);

/// Everything a render pass needs for one configuration.
pub struct Plans {
    /// Constant-mean BMC (the paper's model), diffuse measure per albedo.
    pub bmc_const: Arc<BmcQuadrature>,
    /// Zero-mean BMC with the hyperparameters of the SG-mixture prior (residual of the mixture).
    pub bmc_zero: Arc<BmcQuadrature>,
    /// The level-1 posterior mean of `bmc_zero` (`abmc_env_hybrid`'s MIS correction of the
    /// residual).
    pub posterior: PosteriorMean,
    /// The QMC baseline for the diffuse measure.
    pub qmc: QmcQuadrature,
    /// Per material index: (constant-mean, zero-mean) glossy plans.
    pub glossy: Vec<Option<(GlossyPlan, GlossyPlan)>>,
    /// 1 / pdf of each direction (QMC weights of the glossy spheres).
    pub inv_pdf: Vec<f64>,
    /// Per material index: the lobe-adapted directions and plans (glossy materials only).
    pub lobes: Vec<Option<LobePlans>>,
    /// The constant-mean rows (`abmc`, `abmc_lobe`, `abmc_split`) estimate the constant per
    /// pixel by GLS ([`Gls`]) instead of using the prior's fixed constant; `None`: fixed.
    pub gls: Option<Gls>,
    /// Colour-entropy threshold (one for every method).
    pub threshold: f64,
    /// Level-1 size.
    pub n1: usize,
    /// Total size of both levels.
    pub n: usize,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Method {
    /// Adaptive BMC, constant prior mean (the paper).
    Abmc,
    /// Adaptive QMC on the same samples.
    Aqmc,
    /// ABMC with the SG-mixture prior mean.
    AbmcSgPrior,
    /// AQMC with the SG mixture as control variate.
    AqmcSgCv,
    /// ABMC on lobe-adapted fixed directions (glossy: the set warped into the vMF lobe per view
    /// bin, [`super::lobe`]; diffuse: the cosine set, i.e. [`Method::Abmc`]).
    AbmcLobe,
    /// AQMC on the same lobe-adapted directions, `(1/N) Σ f p / pdf` with the warp's exact pdf.
    AqmcLobe,
    /// The recommended configuration (`abmc_env`): BMC with the SG-mixture prior mean on the
    /// lobe-adapted directions, both levels; rendered on a split scenario, so it models the
    /// remainder and the lights are added exactly.
    AbmcEnv,
    /// The hybrid of THEORY §11.4 (`abmc_env_hybrid`, [`super::hybrid`]), an extra row, not
    /// the recommended one: level 1 as [`Method::AbmcEnv`]; a refined pixel spends its level-2
    /// budget on MIS samples of the residual against the level-1 posterior mean instead of the
    /// fixed level-2 directions, which makes it unbiased given level 1. Measured above
    /// `abmc_env`'s relMSE on 3 of 3 maps at 40 + 40 (docs/reproduction.md, "The BMC + MIS
    /// hybrid"): MIS on the residual converges as n₂^(−1/2), BMC on the smooth remainder faster.
    AbmcEnvHybrid,
}

impl Method {
    /// The method's name in `results.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Method::Abmc => "abmc",
            Method::Aqmc => "aqmc",
            Method::AbmcSgPrior => "abmc_sgprior",
            Method::AqmcSgCv => "aqmc_sgcv",
            Method::AbmcLobe => "abmc_lobe",
            Method::AqmcLobe => "aqmc_lobe",
            Method::AbmcEnvHybrid => "abmc_env_hybrid",
            Method::AbmcEnv => "abmc_env",
        }
    }

    /// Whether the method samples the lobe-adapted directions.
    pub fn lobe_adapted(self) -> bool {
        matches!(
            self,
            Method::AbmcLobe | Method::AqmcLobe | Method::AbmcEnv | Method::AbmcEnvHybrid
        )
    }
}

impl Plans {
    /// `edge(bin, e)` for both edges `e ∈ {0, 1}` of every view bin of every glossy material
    /// (bins in parallel), laid out like [`Plans::lobes`]: `None` for materials without lobe
    /// plans.
    ///
    /// # Errors
    /// The first error of `edge`.
    pub fn map_lobe_edges<T: Send>(
        &self,
        edge: impl Fn(&LobeBin, usize) -> adaptive_bmc::Result<T> + Sync,
    ) -> adaptive_bmc::Result<Vec<Option<Vec<[T; 2]>>>> {
        self.lobes
            .iter()
            .map(|l| {
                l.as_ref()
                    .map(|l| {
                        l.bins
                            .par_iter()
                            .map(|b| Ok([edge(b, 0)?, edge(b, 1)?]))
                            .collect::<adaptive_bmc::Result<Vec<_>>>()
                    })
                    .transpose()
            })
            .collect()
    }

    /// Builds every plan of one configuration from one prior pair per material (index as in
    /// `scene.materials`): constant mean (the paper's model) and zero mean (hyperparameters
    /// fitted to the residual of the SG mixture), the QMC baseline, one pair of tabulated glossy plans per glossy material
    /// (their tables filled now, so render passes time the per-pixel cost only), and the QMC
    /// weights `1/pdf` of the directions.
    ///
    /// # Errors
    /// The library's build errors.
    pub fn new(
        scene: &Scene,
        levels: &[PointSet],
        priors: &[PriorPair],
    ) -> adaptive_bmc::Result<Plans> {
        Self::with_lobe_priors(scene, levels, priors, priors)
    }

    /// [`new`](Self::new) with other priors for the lobe-adapted plans (`lobe_priors`, one pair
    /// per material: e.g. fitted on the lobe-warped directions with the material's own measure).
    ///
    /// # Errors
    /// The library's build errors; [`adaptive_bmc::Error::LengthMismatch`] for a prior list of
    /// the wrong length.
    pub fn with_lobe_priors(
        scene: &Scene,
        levels: &[PointSet],
        priors: &[PriorPair],
        lobe_priors: &[PriorPair],
    ) -> adaptive_bmc::Result<Plans> {
        for (what, p) in [
            ("priors (one pair per material)", priors),
            ("lobe priors (one pair per material)", lobe_priors),
        ] {
            if p.len() != scene.materials.len() {
                return Err(adaptive_bmc::Error::LengthMismatch {
                    what,
                    expected: scene.materials.len(),
                    found: p.len(),
                });
            }
        }
        // One diffuse plan serves every diffuse sphere, so they must share the albedo.
        let mut albedos = scene.materials.iter().filter_map(|m| match *m {
            MaterialKind::Diffuse { albedo } => Some(albedo),
            MaterialKind::Glossy { .. } => None,
        });
        let albedo = albedos.next().unwrap_or(1.0);
        if let Some(other) = albedos.find(|&a| a != albedo) {
            return Err(adaptive_bmc::Error::InvalidParameter {
                name: "albedo",
                value: other,
                reason: "the renderer's diffuse plan assumes one diffuse albedo per scene",
            });
        }
        let diffuse = SgMeasure::diffuse(albedo)?;
        let build = |prior: GpPrior<SeKernel, ConstantMean>| {
            BmcQuadrature::builder(prior, diffuse.clone())
                .levels(levels.iter().cloned())
                .with_variance(false)
                .build()
                .map(Arc::new)
        };
        let diffuse_index = scene
            .materials
            .iter()
            .position(|m| matches!(m, MaterialKind::Diffuse { .. }))
            .unwrap_or(0);
        let bmc_const = build(priors[diffuse_index].0.clone())?;
        let bmc_zero = build(priors[diffuse_index].1.clone())?;
        // An optimised design has no sampling density; its QMC row weights it as uniform
        // (2π/N per unit of p), as the glossy `inv_pdf` below does.
        let qmc_levels = levels
            .iter()
            .map(|l| match l.density() {
                SampleDensity::Unknown => {
                    PointSet::from_directions(l.directions().to_vec(), SampleDensity::Uniform)
                }
                _ => Ok(l.clone()),
            })
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        let qmc = QmcQuadrature::new(&diffuse, qmc_levels)?;
        let glossy = scene
            .materials
            .iter()
            .zip(priors)
            .map(|(m, (pc, pz))| match *m {
                MaterialKind::Glossy { sharpness, albedo } => {
                    let mat: Arc<dyn ViewMeasure> = Arc::new(VmfMaterial { sharpness, albedo });
                    let a =
                        build(pc.clone()).and_then(|q| GlossyPlan::builder(q, mat.clone()).build());
                    let b = build(pz.clone()).and_then(|q| GlossyPlan::builder(q, mat).build());
                    Some(a.and_then(|a| b.map(|b| (a, b))))
                }
                MaterialKind::Diffuse { .. } => None,
            })
            .map(|o| o.transpose())
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        // Build every glossy table now (each is built once, on first use), the plans side by
        // side: each table's calibration is sequential.
        glossy
            .par_iter()
            .flatten()
            .flat_map(|(a, b)| [a, b])
            .try_for_each(|plan| -> adaptive_bmc::Result<()> {
                for i in 0..=1024 {
                    let cos = (i as f64 / 1024.0).max(1e-3);
                    for level in 1..=levels.len() {
                        plan.weights(cos, level)?;
                    }
                }
                Ok(())
            })?;
        let inv_pdf = levels
            .iter()
            .flat_map(|l| {
                l.directions().iter().map(move |&d| {
                    let pdf = l.density().pdf(d).unwrap_or(1.0 / std::f64::consts::TAU);
                    // A direction the density never draws (e.g. the horizon under the cosine
                    // map) gets weight 0, as in `QmcQuadrature`.
                    if pdf > 0.0 {
                        1.0 / pdf
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        let lobes = scene
            .materials
            .iter()
            .zip(lobe_priors)
            .map(|(m, pair)| match *m {
                MaterialKind::Glossy { sharpness, albedo } => {
                    LobePlans::new(&VmfMaterial { sharpness, albedo }, levels, pair).map(Some)
                }
                MaterialKind::Diffuse { .. } => Ok(None),
            })
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        Ok(Plans {
            lobes,
            posterior: PosteriorMean::new(&bmc_zero, levels[0].len())?,
            n1: levels[0].len(),
            n: bmc_const.directions().len(),
            bmc_const,
            bmc_zero,
            qmc,
            glossy,
            inv_pdf,
            gls: None,
            threshold: 0.5,
        })
    }
}

/// A pixel's local frame and what its material needs.
pub enum PixelFrame {
    /// Diffuse: the normal's frame rotated by a seeded angle (exact decorrelation), albedo.
    Diffuse(Frame, f64),
    /// Glossy: the canonical frame of (normal, view), cos θ of the view, material index.
    Glossy(Frame, f64, usize),
}

/// The local frame of a surface pixel `k`.
pub fn pixel_frame(scene: &Scene, s: &Shading, k: usize, seed: u64) -> PixelFrame {
    match *scene.material(s) {
        MaterialKind::Diffuse { albedo } => {
            let f = Frame::from_normal(s.normal).expect("unit normal");
            PixelFrame::Diffuse(rotate_frame(&f, seeded_angle(seed, k as u64)), albedo)
        }
        MaterialKind::Glossy { .. } => {
            // Silhouette pixels can see the view a hair below the tangent plane.
            let n = s.normal;
            let wo = (s.view + n * (1e-4 - n.dot(s.view)).max(0.0)).normalize();
            let (f, cos) = canonical_frame(n, wo).expect("view above the surface");
            PixelFrame::Glossy(f, cos, s.material_index)
        }
    }
}

/// The (1 − f) quantile of the level-1 colour contrast over the surface pixels.
pub fn auto_threshold(sc: &Scenario, plans: &Plans, fraction: f64) -> f64 {
    auto_threshold_on(sc, &plans.bmc_const.directions()[..plans.n1], fraction)
}

/// [`auto_threshold`] for the level-1 directions `dirs` (before any plan is built).
pub fn auto_threshold_on(sc: &Scenario, dirs: &[DVec3], fraction: f64) -> f64 {
    let mut c: Vec<f64> = sc
        .pixels
        .pixels
        .par_iter()
        .enumerate()
        .filter_map(|(k, p)| match p {
            Pixel::Surface(s) => {
                let frame = match pixel_frame(sc.scene, s, k, sc.seed) {
                    PixelFrame::Diffuse(f, _) | PixelFrame::Glossy(f, _, _) => f,
                };
                let v: Vec<DVec3> = dirs
                    .iter()
                    .map(|&d| sc.map.lookup(frame.to_world(d)))
                    .collect();
                Some(ColorEntropy::contrast(&v))
            }
            Pixel::Background { .. } => None,
        })
        .collect();
    c.sort_by(f64::total_cmp);
    let q = ((1.0 - fraction.clamp(0.0, 1.0)) * (c.len().max(1) - 1) as f64).round() as usize;
    c.get(q).copied().unwrap_or(0.5).clamp(0.0, 1.0)
}

/// One render pass: every surface pixel samples level 1, refines by colour entropy, and is
/// estimated by `method`. Returns the image and the refinement mask.
pub fn render(sc: &Scenario, plans: &Plans, method: Method) -> (HdrImage, Vec<bool>) {
    render_with(sc, plans, method, None)
}

/// [`render`] with an optional given sample allocation: where `allocation` is `Some`, a pixel
/// takes level 2 exactly where it is set (so rows on other directions get the same sample count
/// per pixel as the paper's rows); otherwise by its own level-1 colour entropy.
pub fn render_with(
    sc: &Scenario,
    plans: &Plans,
    method: Method,
    allocation: Option<&[bool]>,
) -> (HdrImage, Vec<bool>) {
    let (w, h) = (sc.pixels.width, sc.pixels.height);
    let paper_dirs = plans.bmc_const.directions();
    let criterion = ColorEntropy::new(plans.threshold).expect("threshold in [0, 1]");
    let lobes = MixtureLobes::new(sc.mixture);
    let out: Vec<(DVec3, bool)> = par_pixels_with(w, h, Scratch::default, |scratch, x, y| {
        let k = y * w + x;
        let s = match &sc.pixels.pixels[k] {
            Pixel::Background { dir } => return (sc.background(*dir), false),
            Pixel::Surface(s) => s,
        };
        let Scratch {
            world,
            values,
            residual,
            excess,
            alpha,
            active,
            prepare,
            gathered,
        } = scratch;
        let pf = pixel_frame(sc.scene, s, k, sc.seed);
        let frame = match &pf {
            PixelFrame::Diffuse(f, _) | PixelFrame::Glossy(f, _, _) => *f,
        };
        let lobe_bin = match (&pf, method.lobe_adapted()) {
            (PixelFrame::Glossy(_, cos, mi), true) => {
                plans.lobes[*mi].as_ref().map(|l| l.bin(*cos))
            }
            _ => None,
        };
        let dirs: &[DVec3] = lobe_bin.map_or(paper_dirs, |b| &b.directions);
        world.clear();
        values.clear();
        residual.clear();
        for &d in &dirs[..plans.n1] {
            let wd = frame.to_world(d);
            world.push(wd);
            values.push(sc.map.lookup(wd));
        }
        let info_est = Estimate::new(DVec3::ZERO, DVec3::ZERO);
        let refine = match allocation {
            Some(a) => a[k],
            None => criterion.should_refine(&LevelInfo {
                level: 1,
                values,
                estimate: info_est,
                scaled_std: None,
            }),
        };
        // `abmc_env_hybrid` spends a refined pixel's level 2 on MIS samples of the residual
        // (below) instead of the fixed level-2 directions.
        let use_hybrid = refine && method == Method::AbmcEnvHybrid;
        if refine && !use_hybrid {
            for &d in &dirs[plans.n1..plans.n] {
                let wd = frame.to_world(d);
                world.push(wd);
                values.push(sc.map.lookup(wd));
            }
        }
        // The excess rule of the constant-mean BMC rows ([`Scenario::clamp`]).
        let clamp = sc
            .clamp
            .filter(|_| matches!(method, Method::Abmc | Method::AbmcLobe));
        match clamp {
            Some(t) => split_excess(values, t, excess),
            None => excess.clear(),
        }
        let sg = matches!(
            method,
            Method::AbmcSgPrior | Method::AqmcSgCv | Method::AbmcEnv | Method::AbmcEnvHybrid
        );
        // The SG-mixture prior mean (or control variate) in this pixel's frame, and the
        // pixel's own measure (render time: the fast SG route, the same for every SG variant,
        // so the comparison stays fair).
        let (mean_integral, measure) = if sg {
            let m = match &pf {
                PixelFrame::Diffuse(_, albedo) => SgMeasure::diffuse(*albedo)
                    .expect("albedo")
                    .with_route(Route::Fast),
                PixelFrame::Glossy(_, cos, mi) => {
                    let (_, zero) = plans.glossy[*mi].as_ref().expect("glossy plan");
                    zero.material()
                        .measure(*cos)
                        .expect("measure")
                        .with_route(Route::Fast)
                }
            };
            let integral = lobes.prepare(&frame, &m, active, prepare);
            lobes.gather_reaching(active, world, gathered);
            MixtureLobes::residuals(gathered, values, world, residual);
            (integral, Some(m))
        } else {
            (DVec3::ZERO, None)
        };
        if use_hybrid {
            let posterior = lobe_bin.map_or(&plans.posterior, |b| &b.posterior);
            let lobe = mis::MaterialLobe::new(sc.scene.material(s), s.normal, s.mirror());
            let stream = mis::SobolStream::for_pixel(sc.seed ^ HYBRID_STREAM, k as u64);
            let light = sc.residual_light.unwrap_or(sc.light);
            let samples = mis::plan(light, &lobe, &stream, plans.n - plans.n1);
            let est = hybrid::estimate(
                posterior,
                measure.as_ref().expect("the hybrid is an SG-mixture row"),
                mean_integral,
                &dirs[..plans.n1],
                world,
                residual,
                &samples,
                |d| sc.map.lookup(d),
                |d| lobes.value(active, d),
                alpha,
            );
            return (est + light_integral(sc, s), true);
        }
        let est = match (&pf, method) {
            (PixelFrame::Glossy(_, cos, _), Method::AbmcEnv | Method::AbmcEnvHybrid) => lobe_bin
                .expect("lobe plans of a glossy material")
                .estimate(true, *cos, residual)
                .map(|e| mean_integral + e),
            (PixelFrame::Glossy(_, cos, mi), Method::AbmcLobe) => {
                let bin = lobe_bin.expect("lobe plans of a glossy material");
                match &plans.gls {
                    Some(g) => {
                        let b = plans.lobes[*mi].as_ref().expect("lobes").index(*cos);
                        let gl = &g.lobes[*mi].as_ref().expect("GLS of the lobes")[b];
                        // Each edge's GLS estimate per unit mass, interpolated in θ_view and
                        // scaled by this pixel's own mass: constants stay exact at every view.
                        let (_, zero) = plans.glossy[*mi].as_ref().expect("glossy plan");
                        // The pixel's mass by the fast route (1e-12, no panel quadrature).
                        zero.material().measure(*cos).and_then(|m| {
                            let mass = m.with_route(Route::Fast).mass();
                            bin.estimate_with(*cos, |e, plan| {
                                let level = if values.len() > plans.n1 { 2 } else { 1 };
                                let w = plan.weights(level)?;
                                let m = bin.const_mass[e];
                                Ok(gls_estimate(w, &gl[e][level - 1], m, values) / m)
                            })
                            .map(|e| e * mass)
                        })
                    }
                    None => bin.estimate(false, *cos, values),
                }
            }
            (PixelFrame::Diffuse(..), Method::Abmc | Method::AbmcLobe) => match &plans.gls {
                Some(g) => {
                    let level = if values.len() > plans.n1 { 2 } else { 1 };
                    let q = &plans.bmc_const;
                    q.weights(level)
                        .map(|w| gls_estimate(w, &g.paper[level - 1], q.measure().mass(), values))
                }
                None => plans.bmc_const.estimate_rgb(values).map(|e| e.mean),
            },
            (
                PixelFrame::Diffuse(..),
                Method::AbmcSgPrior | Method::AbmcEnv | Method::AbmcEnvHybrid,
            ) => plans
                .bmc_zero
                .estimate_rgb(residual)
                .map(|e| mean_integral + e.mean),
            (PixelFrame::Glossy(_, cos, mi), Method::Abmc) => {
                let (p, _) = plans.glossy[*mi].as_ref().expect("glossy plan");
                match &plans.gls {
                    Some(g) => {
                        let level = if values.len() > plans.n1 { 2 } else { 1 };
                        let mass = p
                            .material()
                            .measure(*cos)
                            .map(|m| m.with_route(Route::Fast).mass());
                        mass.and_then(|mass| {
                            p.weights(*cos, level)
                                .map(|w| gls_estimate(&w, &g.paper[level - 1], mass, values))
                        })
                    }
                    None => p
                        .estimate_local(GlossyMode::Tabulated, *cos, values)
                        .map(|e| e.mean),
                }
            }
            (PixelFrame::Glossy(_, cos, mi), Method::AbmcSgPrior) => {
                let (_, p) = plans.glossy[*mi].as_ref().expect("glossy plan");
                p.estimate_local(GlossyMode::Tabulated, *cos, residual)
                    .map(|e| mean_integral + e.mean)
            }
            (_, Method::Aqmc | Method::AqmcLobe | Method::AqmcSgCv) => {
                let ys: &[DVec3] = if sg { residual } else { values };
                qmc_estimate(sc, plans, s, &pf, lobe_bin, world, ys).map(|e| mean_integral + e)
            }
        };
        // The clamped-off excess by the QMC weights of the same samples.
        let est = match clamp {
            Some(_) => est.and_then(|e| {
                qmc_estimate(sc, plans, s, &pf, lobe_bin, world, excess).map(|x| e + x)
            }),
            None => est,
        };
        (est.expect("finite samples") + light_integral(sc, s), refine)
    });
    let (pixels, mask): (Vec<DVec3>, Vec<bool>) = out.into_iter().unzip();
    (HdrImage::from_pixels(w, h, pixels), mask)
}

/// Seed offset of `abmc_env_hybrid`'s MIS streams (independent of the `mis` row's streams).
const HYBRID_STREAM: u64 = 0x6879_6272;

/// The pbrt-grade MIS row `mis` ([`super::mis`]: MIS-compensated environment sampling + BRDF
/// sampling, power heuristic, per-pixel Owen-scrambled Sobol streams) with `n_lo` samples per
/// pixel, or `n_hi` where `mask` is set (the first `n_lo` of the stream's draws are the same).
pub fn render_mis_pbrt(sc: &Scenario, mask: &[bool], n_lo: usize, n_hi: usize) -> HdrImage {
    let (w, h) = (sc.pixels.width, sc.pixels.height);
    let px: Vec<DVec3> = par_pixels(w, h, None, |x, y| {
        let k = y * w + x;
        match &sc.pixels.pixels[k] {
            Pixel::Background { dir } => sc.background(*dir),
            Pixel::Surface(s) => {
                let lobe = mis::MaterialLobe::new(sc.scene.material(s), s.normal, s.mirror());
                let stream = mis::SobolStream::for_pixel(sc.seed, k as u64);
                let n = if mask[k] { n_hi } else { n_lo };
                mis::estimate(sc.light, &lobe, &stream, n, |d| sc.map.lookup(d))
                    + light_integral(sc, s)
            }
        }
    });
    HdrImage::from_pixels(w, h, px)
}

/// Today's random MIS, the `mis_basic` row: env-map importance sampling with a 10 % uniform floor
/// (no compensation) + BRDF sampling, power heuristic, jittered independent uniforms, with `n_lo`
/// samples per pixel, or `n_hi` where `mask` is set.
pub fn render_mis(sc: &Scenario, mask: &[bool], n_lo: usize, n_hi: usize) -> HdrImage {
    let (w, h) = (sc.pixels.width, sc.pixels.height);
    let px: Vec<DVec3> = par_pixels(w, h, None, |x, y| {
        let k = y * w + x;
        match &sc.pixels.pixels[k] {
            Pixel::Background { dir } => sc.background(*dir),
            Pixel::Surface(s) => {
                let mut rng = pixel_rng(sc.seed ^ 0x6d15, k as u64);
                let spp = if mask[k] { n_hi } else { n_lo };
                mis_estimate(
                    s,
                    sc.scene.material(s),
                    sc.map,
                    sc.sampler,
                    spp,
                    1,
                    &mut rng,
                )
                .mean
                    + light_integral(sc, s)
            }
        }
    });
    let mut img = HdrImage::new(w, h);
    img.pixels = px;
    img
}

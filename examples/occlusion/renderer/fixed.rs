//! The paper's estimators on fixed directions (precomputed plans), applied to the occluded
//! integrand: `aqmc` / `abmc` (cosine-distributed Sobol directions, two levels, colour-entropy
//! refinement; Lambertian materials use one constant-weight plan per albedo rotated per pixel,
//! other materials a tabulated `GlossyPlan` of the crate's `Brdf`). The lobe-adapted rows are in
//! [`super::lobe`].
//!
//! Budget: level 1 has `N/2` directions, level 2 another `N`; the colour-entropy threshold is the
//! median level-1 contrast over the image, so half of the pixels refine and the image averages
//! `N` samples per pixel (the CSV reports the measured rays). The GP prior (constant mean = the
//! map's average, `ℓ` and `η` by the crate's default held-out rule on the *unoccluded* map) is the
//! paper's model: it knows nothing of the occluders.

use std::sync::Arc;

use adaptive_bmc::brdf::Brdf;
use adaptive_bmc::hyper::{self, fibonacci_sphere, FitOptions, MeanModel, TrainingSet};
use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::LevelInfo;
use glam::DVec3;

use super::estimators::{PixelValue, Stream};
use super::integrand::Integrand;
use super::scene::{Pixel, ShadingPoint};

/// The plans of one material.
enum MaterialPlan {
    /// Lambertian: BMC and QMC plans for `ρ cos/π`.
    Diffuse(Arc<BmcQuadrature>, QmcQuadrature),
    /// Anything else: a tabulated glossy plan.
    Glossy(GlossyPlan),
}

/// Precomputed plans for a sample budget `N`.
pub struct FixedPlans {
    plans: Vec<MaterialPlan>,
    dirs: Vec<DVec3>,
    inv_pdf: Vec<f64>,
    n1: usize,
    n: usize,
    /// The fitted length scale and noise ratio.
    pub hyper: (f64, f64),
    /// The fitted prior (shared with the lobe-adapted rows, [`super::lobe`]).
    pub prior: super::lobe::Prior,
    seed: u64,
}

/// The level sizes for a budget `N`: `(N/2, N)`.
pub fn level_sizes(n: usize) -> (usize, usize) {
    ((n / 2).max(2), n.max(2))
}

impl FixedPlans {
    /// Fits the prior on the unoccluded map and builds every material's plan.
    pub fn new(ig: &Integrand, n: usize, seed: u64) -> adaptive_bmc::Result<FixedPlans> {
        let (n1, n2) = level_sizes(n);
        let levels = Sobol::new(HemisphereMap::Cosine).levels(&[n1, n2])?;
        let union = levels[0].concat(&levels[1])?;
        let light = ig.light;
        let f = |d: DVec3| light.radiance(d);
        let normals = fibonacci_sphere(128, 0.5);
        let measure = SgMeasure::diffuse(1.0)?;
        let training = TrainingSet::from_fn(&union, &normals, f)?.with_references(
            &measure,
            2048,
            Some(&light.mixture),
            f,
        )?;
        let average = light.map.mean_radiance();
        let fitted = hyper::fit(
            &training,
            &FitOptions {
                mean: MeanModel::Constant(average),
                measure,
                ..FitOptions::default()
            },
        )?;
        let prior = fitted.prior(ConstantMean(average))?;
        let mut plans = Vec::new();
        for m in &ig.scene.materials {
            let plan = match m.brdf {
                Brdf::Lambert { albedo } => {
                    let meas = SgMeasure::diffuse(albedo)?;
                    let b = BmcQuadrature::builder(prior.clone(), meas.clone())
                        .levels(levels.iter().cloned())
                        .with_variance(false)
                        .build()?;
                    MaterialPlan::Diffuse(Arc::new(b), QmcQuadrature::new(&meas, levels.clone())?)
                }
                ref other => {
                    let b = BmcQuadrature::builder(prior.clone(), SgMeasure::diffuse(1.0)?)
                        .levels(levels.iter().cloned())
                        .with_variance(false)
                        .build()?;
                    let mat: Arc<dyn ViewMeasure> = Arc::new(other.clone());
                    let g = GlossyPlan::builder(Arc::new(b), mat).build()?;
                    // Fill the tables now so render passes time the per-pixel cost only.
                    for i in 0..=256 {
                        let cos = (i as f64 / 256.0).max(1e-3);
                        g.weights(cos, 1)?;
                        g.weights(cos, 2)?;
                    }
                    MaterialPlan::Glossy(g)
                }
            };
            plans.push(plan);
        }
        let dirs = union.directions().to_vec();
        let inv_pdf = dirs
            .iter()
            .map(|d| {
                if d.z > 0.0 {
                    std::f64::consts::PI / d.z
                } else {
                    0.0
                }
            })
            .collect();
        Ok(FixedPlans {
            plans,
            dirs,
            inv_pdf,
            n1,
            n: n1 + n2,
            hyper: (fitted.length_scale, fitted.noise_ratio),
            prior,
            seed,
        })
    }

    /// The frame of a pixel for its material: rotated normal frame (diffuse) or canonical view
    /// frame with cos θ_view (glossy).
    fn frame(&self, sp: &ShadingPoint, k: usize) -> (Frame, f64) {
        match self.plans[sp.material] {
            MaterialPlan::Diffuse(..) => (
                rotate_frame(&sp.frame, seeded_angle(self.seed, k as u64)),
                1.0,
            ),
            MaterialPlan::Glossy(_) => {
                let n = sp.frame.normal();
                let wo = sp.frame.to_world(sp.wo);
                canonical_frame(n, wo).unwrap_or((sp.frame, sp.wo.z))
            }
        }
    }

    /// Renders `aqmc` and `abmc` (same samples, same rays) for all `pixels`.
    pub fn render(
        &self,
        ig: &Integrand,
        pixels: &[Pixel],
    ) -> (Vec<PixelValue>, Vec<PixelValue>, Vec<bool>) {
        use rayon::prelude::*;
        // Pass 1: level 1 everywhere.
        let level1: Vec<Option<(Vec<DVec3>, u32, f64)>> = pixels
            .par_iter()
            .enumerate()
            .map(|(k, p)| match p {
                Pixel::Background(_) => None,
                Pixel::Surface(sp) => {
                    let (fr, _) = self.frame(sp, k);
                    let mut stream = Stream::random(k, 0xf1, 0);
                    let mut rays = 0;
                    let values: Vec<DVec3> = self.dirs[..self.n1]
                        .iter()
                        .map(|&d| {
                            let w = fr.to_world(d);
                            let r = ig.trace(sp, w, stream.get2(0, 0));
                            rays += r.rays;
                            ig.light.radiance(w) * r.vis + r.indirect
                        })
                        .collect();
                    let c = ColorEntropy::contrast(&values);
                    Some((values, rays, c))
                }
            })
            .collect();
        let mut contrasts: Vec<f64> = level1.iter().flatten().map(|l| l.2).collect();
        contrasts.sort_by(f64::total_cmp);
        let threshold = contrasts
            .get(contrasts.len() / 2)
            .copied()
            .unwrap_or(0.5)
            .clamp(0.0, 1.0);
        let criterion = ColorEntropy::new(threshold).expect("threshold in [0, 1]");
        let out: Vec<(PixelValue, PixelValue, bool)> = pixels
            .par_iter()
            .zip(level1.into_par_iter())
            .enumerate()
            .map(|(k, (p, l1))| {
                let (Pixel::Surface(sp), Some((mut values, mut rays, _))) = (p, l1) else {
                    return (PixelValue::default(), PixelValue::default(), false);
                };
                let (fr, cos) = self.frame(sp, k);
                let refine = criterion.should_refine(&LevelInfo {
                    level: 1,
                    values: &values,
                    estimate: Estimate::new(DVec3::ZERO, DVec3::ZERO),
                    scaled_std: None,
                });
                let mut stream = Stream::random(k, 0xf2, 0);
                if refine {
                    for &d in &self.dirs[self.n1..self.n] {
                        let w = fr.to_world(d);
                        let r = ig.trace(sp, w, stream.get2(0, 0));
                        rays += r.rays;
                        values.push(ig.light.radiance(w) * r.vis + r.indirect);
                    }
                }
                let (q, b) = match &self.plans[sp.material] {
                    MaterialPlan::Diffuse(b, q) => (
                        q.estimate_rgb(&values).map(|e| e.mean),
                        b.estimate_rgb(&values).map(|e| e.mean),
                    ),
                    MaterialPlan::Glossy(g) => {
                        let brdf = ig.brdf(sp);
                        let wo_c = fr.to_local(sp.frame.to_world(sp.wo));
                        let nn = values.len() as f64;
                        let qv: DVec3 = values
                            .iter()
                            .zip(&self.dirs)
                            .zip(&self.inv_pdf)
                            .map(|((y, &d), ip)| *y * (brdf.eval_cos(wo_c, d) * ip))
                            .sum::<DVec3>()
                            / nn;
                        (
                            Ok(qv),
                            g.estimate_local(GlossyMode::Tabulated, cos, &values)
                                .map(|e| e.mean),
                        )
                    }
                };
                (
                    PixelValue {
                        value: q.unwrap_or(DVec3::ZERO),
                        rays,
                    },
                    PixelValue {
                        value: b.unwrap_or(DVec3::ZERO),
                        rays,
                    },
                    refine,
                )
            })
            .collect();
        let mut a = Vec::with_capacity(out.len());
        let mut b = Vec::with_capacity(out.len());
        let mut m = Vec::with_capacity(out.len());
        for (x, y, r) in out {
            a.push(x);
            b.push(y);
            m.push(r);
        }
        (a, b, m)
    }
}

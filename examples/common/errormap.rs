//! The calibrated error bars of a render (issue 12 §3–§4) for the recommended configuration
//! `abmc_env` (light split + SG-mixture prior mean on the remainder + lobe-adapted directions):
//!
//! - **σ per pixel**: the luminance σ of the remainder's BMC estimate
//!   ([`Calibrator::calibrate_luminance`], one triangular solve per pixel) with the crate's
//!   calibration rule ([`fit_environment_levels`]: empirical-Bayes scale prior + held-out inflation
//!   and pooling on 256 training normals), fitted per level and **per material**: the diffuse
//!   materials on the diffuse plan and measure, each glossy material on its middle view bin's
//!   plan with that bin's measure (the inflation and pooling of a sharp lobe differ from the
//!   diffuse ones; shared, the glossy pixels over-covered at 1σ). The lights of the split are
//!   integrated exactly, so they add no σ.
//! - **Error map** ([`ErrorMap::write`]): `abmc_env_errormap.png`, the per-pixel σ next to the
//!   true per-pixel error `|Y − Y_ref|`, both divided by `Y_ref` and drawn on one logarithmic
//!   colour scale (the `_relerr` maps' scale), so equal colours mean "the error bar is as large
//!   as the error"; plus the share of surface pixels with `|Y − Y_ref| ≤ σ` and `≤ 2σ`.
//! - **Error-targeted refinement** ([`ErrorMap::error_targeted`]): refine the pixels whose
//!   level-1 σ is above a target, relative (`σ / |Ŷ|`) or absolute (`σ`), with the target set so
//!   that exactly as many pixels refine as colour entropy refined: the same total number of
//!   samples over the image as the `abmc_env` row.
//!
//! The plans of [`Plans`] are built without variances (the render path does not need them); the
//! σ pass rebuilds the remainder plans with variances from the same priors, measures and
//! directions, so its estimate is the `abmc_env` row's.

use std::path::Path;

use adaptive_bmc::calibration::{fit_environment_levels, Calibrator, HeldOutOptions};
use adaptive_bmc::envprior::MixtureControlVariate;
use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::LUMINANCE;
use glam::DVec3;
use image::{GenericImage, RgbImage};

use super::abmc::{light_integral, pixel_frame, render_with, Method, PixelFrame, Plans, Scenario};
use super::hdrimage::HdrImage;
use super::heatmap::{heat_map, HeatScale};
use super::render::par_pixels;
use super::scene::Pixel;

/// `plan` rebuilt with posterior variances (same prior, measure, directions and levels).
fn with_variances(plan: &BmcQuadrature) -> adaptive_bmc::Result<BmcQuadrature> {
    let dirs = plan.directions();
    let levels = (1..=plan.num_levels())
        .map(|l| {
            let set = &dirs[plan.level_end(l - 1)..plan.level_end(l)];
            PointSet::from_directions(set.to_vec(), SampleDensity::Unknown)
        })
        .collect::<adaptive_bmc::Result<Vec<_>>>()?;
    BmcQuadrature::builder(plan.prior().clone(), plan.measure().clone())
        .levels(levels)
        .build()
}

/// The remainder's zero-mean plans of a split configuration with variances, and the calibration
/// rule's calibrator per level.
pub struct SigmaPlans {
    diffuse: BmcQuadrature,
    /// Seconds spent rebuilding the plans and fitting the calibrators.
    pub seconds: [f64; 2],
    /// Per material, per view bin, the two edge plans (glossy materials only).
    lobes: Vec<Option<Vec<[BmcQuadrature; 2]>>>,
    /// Per level (1-based index − 1), fitted on the diffuse plan.
    calibrators: Vec<Calibrator>,
    /// Per material, per level, fitted on the middle view bin's plan (glossy materials only).
    lobe_calibrators: Vec<Option<Vec<Calibrator>>>,
}

impl SigmaPlans {
    /// Rebuilds `plans`' zero-mean plans with variances and fits the calibration rule on the
    /// scenario's remainder (`sc.map`) for each level.
    ///
    /// # Errors
    /// The library's build and fitting errors.
    pub fn new(sc: &Scenario, plans: &Plans) -> adaptive_bmc::Result<Self> {
        let t = std::time::Instant::now();
        let diffuse = with_variances(&plans.bmc_zero)?;
        let lobes = plans.map_lobe_edges(|b, e| with_variances(&b.bmc_zero[e]))?;
        let rebuild = t.elapsed().as_secs_f64();
        // The calibrators are fitted on the plans built above: the diffuse one, and per glossy
        // material its middle view bin's first edge plan.
        let fit = |plan: &BmcQuadrature| {
            let measure = plan.measure().clone();
            let cv = MixtureControlVariate::new(
                plan.clone(),
                sc.mixture.clone(),
                measure.clone().with_route(Route::Fast),
            );
            let levels: Vec<usize> = (1..=plan.num_levels()).collect();
            fit_environment_levels(
                &cv,
                &levels,
                &measure,
                |d| sc.map.lookup(d),
                &HeldOutOptions::default(),
            )
        };
        let calibrators = fit(&diffuse)?;
        let lobe_calibrators = lobes
            .iter()
            .map(|bins| {
                bins.as_ref()
                    .map(|bins| fit(&bins[bins.len() / 2][0]))
                    .transpose()
            })
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        Ok(Self {
            seconds: [rebuild, t.elapsed().as_secs_f64() - rebuild],
            diffuse,
            lobes,
            calibrators,
            lobe_calibrators,
        })
    }

    /// The diffuse materials' calibrator of `level` (1-based).
    pub fn calibrator(&self, level: usize) -> &Calibrator {
        &self.calibrators[level - 1]
    }

    /// The calibrator of `level` (1-based) for the pixels of glossy material `material`
    /// (the diffuse one for a material without lobe plans).
    pub fn lobe_calibrator(&self, material: usize, level: usize) -> &Calibrator {
        self.lobe_calibrators
            .get(material)
            .and_then(Option::as_ref)
            .map_or(self.calibrator(level), |c| &c[level - 1])
    }
}

/// One surface pixel after each level: the remainder's luminance estimate and its σ.
#[derive(Clone, Copy, Debug)]
pub struct PixelSigma {
    /// `(Ŷ_remainder, σ_Y)` after level 1 and after both levels.
    pub levels: [(f64, f64); 2],
    /// Whether the pixel's material is glossy (its own calibrator).
    pub glossy: bool,
    /// The σ after level 1 and both levels with the diffuse calibrator for every material (the
    /// previous rule, for the comparison the run prints).
    pub shared: [f64; 2],
}

/// The σ pass: for every surface pixel, the `abmc_env` estimator's samples of both levels, the
/// remainder's luminance estimate and calibrated σ after level 1 and after level 2.
pub fn sigma_pass(sc: &Scenario, plans: &Plans, sp: &SigmaPlans) -> Vec<Option<PixelSigma>> {
    let (w, h) = (sc.pixels.width, sc.pixels.height);
    par_pixels(w, h, None, |x, y| {
        let k = y * w + x;
        let Pixel::Surface(s) = &sc.pixels.pixels[k] else {
            return None;
        };
        let pf = pixel_frame(sc.scene, s, k, sc.seed);
        // The plans (two edge plans and the interpolation weight for a glossy pixel).
        let (frame, edge_plans, t, measure, material) = match &pf {
            PixelFrame::Diffuse(f, albedo) => (
                *f,
                [&sp.diffuse, &sp.diffuse],
                0.0,
                SgMeasure::diffuse(*albedo).expect("albedo"),
                None,
            ),
            PixelFrame::Glossy(f, cos, mi) => {
                let lobes = plans.lobes[*mi].as_ref().expect("lobe plans");
                let bin = lobes.bin(*cos);
                let b = lobes
                    .bins
                    .iter()
                    .position(|x| std::ptr::eq(x, bin))
                    .expect("a bin of this material");
                let edges = &sp.lobes[*mi].as_ref().expect("lobe σ plans")[b];
                let theta = cos.clamp(0.0, 1.0).acos();
                let t = ((theta - bin.theta[0]) / (bin.theta[1] - bin.theta[0])).clamp(0.0, 1.0);
                let (_, zero) = plans.glossy[*mi].as_ref().expect("glossy plan");
                let m = zero.material().measure(*cos).expect("measure");
                (*f, [&edges[0], &edges[1]], t, m, Some(*mi))
            }
        };
        let dirs = edge_plans[0].directions();
        let residual: Vec<DVec3> = dirs
            .iter()
            .map(|&d| {
                let wd = frame.to_world(d);
                sc.map.lookup(wd) - sc.mixture.value(wd)
            })
            .collect();
        let mean = sc
            .mixture
            .integral_in(&frame, &measure.with_route(Route::Fast))
            .dot(LUMINANCE);
        let mut levels = [(0.0, 0.0); 2];
        let mut shared = [0.0; 2];
        for l in 0..2 {
            let end = edge_plans[0].level_end(l + 1);
            let estimate = |cal: &Calibrator| {
                let [a, b] = edge_plans.map(|p| {
                    cal.calibrate_luminance(p, &residual[..end])
                        .expect("finite samples")
                });
                (
                    mean + a.mean + (b.mean - a.mean) * t,
                    a.std_dev() + (b.std_dev() - a.std_dev()) * t,
                )
            };
            let own = material.map_or(sp.calibrator(l + 1), |mi| sp.lobe_calibrator(mi, l + 1));
            levels[l] = estimate(own);
            shared[l] = if material.is_some() {
                estimate(sp.calibrator(l + 1)).1
            } else {
                levels[l].1
            };
        }
        Some(PixelSigma {
            levels,
            glossy: material.is_some(),
            shared,
        })
    })
}

/// The σ of one render of `abmc_env` (with colour-entropy allocation `mask`) and what it is
/// compared with.
pub struct ErrorMap<'a> {
    sigma: Vec<Option<PixelSigma>>,
    /// The `abmc_env` image the σ belongs to.
    image: &'a HdrImage,
    /// Its sample allocation (level 2 where set).
    mask: &'a [bool],
    /// Largest |Ŷ_σ-pass + lights − Y_image| / Y_image over the checked pixels.
    pub consistency: f64,
}

impl<'a> ErrorMap<'a> {
    /// Runs the σ pass for the `abmc_env` render `image` made with allocation `mask` on the
    /// split scenario `sc` and its plans; checks on a few pixels that the σ pass's estimate plus
    /// the exact light integral reproduces the image.
    pub fn new(
        sc: &Scenario,
        plans: &Plans,
        sp: &SigmaPlans,
        mask: &'a [bool],
        image: &'a HdrImage,
    ) -> Self {
        let sigma = sigma_pass(sc, plans, sp);
        let surface: Vec<usize> = (0..sigma.len()).filter(|&k| sigma[k].is_some()).collect();
        let step = (surface.len() / 16).max(1);
        let mut consistency: f64 = 0.0;
        for &k in surface.iter().step_by(step) {
            let Pixel::Surface(s) = &sc.pixels.pixels[k] else {
                continue;
            };
            let p = sigma[k].expect("surface");
            let lights = light_integral(sc, s).dot(LUMINANCE);
            let y = image.pixels[k].dot(LUMINANCE);
            let mine = p.levels[usize::from(mask[k])].0 + lights;
            consistency = consistency.max((mine - y).abs() / y.abs().max(1e-12));
        }
        Self {
            sigma,
            image,
            mask,
            consistency,
        }
    }

    /// The σ of each surface pixel at its own allocation (`None` off the surface).
    pub fn final_sigma(&self) -> Vec<Option<f64>> {
        self.sigma
            .iter()
            .zip(self.mask)
            .map(|(p, &m)| p.map(|p| p.levels[usize::from(m)].1))
            .collect()
    }

    /// Share of surface pixels whose true luminance error is within 1σ and 2σ (the reference's
    /// own noise counts as error here), and the median |z|; `glossy` selects the pixels of
    /// glossy (`Some(true)`) or diffuse (`Some(false)`) materials only.
    /// With `shared`, the σ of the previous rule (the diffuse calibrator for every material).
    pub fn coverage(
        &self,
        reference: &HdrImage,
        glossy: Option<bool>,
        shared: bool,
    ) -> (f64, f64, f64) {
        let sigma: Vec<Option<f64>> = if shared {
            self.sigma
                .iter()
                .zip(self.mask)
                .map(|(p, &m)| p.map(|p| p.shared[usize::from(m)]))
                .collect()
        } else {
            self.final_sigma()
        };
        let mut z: Vec<f64> = sigma
            .iter()
            .enumerate()
            .filter(|(k, _)| glossy.is_none_or(|g| self.sigma[*k].is_some_and(|p| p.glossy == g)))
            .filter_map(|(k, s)| {
                s.map(|s| {
                    let e = (self.image.pixels[k] - reference.pixels[k])
                        .dot(LUMINANCE)
                        .abs();
                    if s > 0.0 {
                        e / s
                    } else {
                        f64::INFINITY
                    }
                })
            })
            .collect();
        z.sort_by(f64::total_cmp);
        let m = z.len().max(1) as f64;
        let share = |x: f64| z.partition_point(|&v| v <= x) as f64 / m;
        (
            share(1.0),
            share(2.0),
            z.get(z.len() / 2).copied().unwrap_or(0.0),
        )
    }

    /// Writes `<out>/abmc_env_errormap.png`: the σ (left) and the true error (right), both
    /// relative to the reference luminance, on one colour scale.
    ///
    /// # Errors
    /// I/O errors.
    pub fn write(&self, out: &Path, reference: &HdrImage) -> std::io::Result<()> {
        let (w, h) = (self.image.width, self.image.height);
        let rel = |k: usize, v: f64| {
            let r = reference.pixels[k].dot(LUMINANCE).abs();
            (r > 0.0).then(|| v / r)
        };
        let sigma: Vec<Option<f64>> = self
            .final_sigma()
            .iter()
            .enumerate()
            .map(|(k, s)| s.and_then(|s| rel(k, s)))
            .collect();
        let error: Vec<Option<f64>> = self
            .sigma
            .iter()
            .enumerate()
            .map(|(k, p)| {
                p.and_then(|_| {
                    rel(
                        k,
                        (self.image.pixels[k] - reference.pixels[k])
                            .dot(LUMINANCE)
                            .abs(),
                    )
                })
            })
            .collect();
        let scale = HeatScale::default();
        let left = heat_map(w, h, &sigma, scale, "abmc_env: calibrated sigma / Yref");
        let right = heat_map(w, h, &error, scale, "abmc_env: |Y - Yref| / Yref");
        let gap = 4;
        let mut both =
            RgbImage::from_pixel(left.width() * 2 + gap, left.height(), image::Rgb([0, 0, 0]));
        both.copy_from(&left, 0, 0).map_err(std::io::Error::other)?;
        both.copy_from(&right, left.width() + gap, 0)
            .map_err(std::io::Error::other)?;
        let path = out.join("abmc_env_errormap.png");
        both.save_with_format(&path, image::ImageFormat::Png)
            .map_err(|e| std::io::Error::other(format!("cannot write {}: {e}", path.display())))
    }

    /// The error-targeted allocations at the colour-entropy row's total samples: for the
    /// relative and the absolute target, the mask refining the same number of surface pixels
    /// as `self.mask`, those with the largest level-1 σ (relative to the level-1 estimate, the
    /// lights included, or absolute). A target equal to the k-th largest σ refines exactly them.
    pub fn error_targeted_masks(&self, sc: &Scenario) -> [(&'static str, Vec<bool>); 2] {
        let count = self
            .sigma
            .iter()
            .zip(self.mask)
            .filter(|(p, &m)| p.is_some() && m)
            .count();
        // The lights' part of each pixel: the image minus the remainder's final estimate.
        let lights = |k: usize, p: &PixelSigma| {
            self.image.pixels[k].dot(LUMINANCE) - p.levels[usize::from(self.mask[k])].0
        };
        let score = |relative: bool| -> Vec<bool> {
            let mut s: Vec<(usize, f64)> = self
                .sigma
                .iter()
                .enumerate()
                .filter_map(|(k, p)| {
                    p.map(|p| {
                        let (y1, s1) = p.levels[0];
                        let total = (y1 + lights(k, &p)).abs().max(1e-12);
                        (k, if relative { s1 / total } else { s1 })
                    })
                })
                .collect();
            s.sort_by(|a, b| b.1.total_cmp(&a.1));
            let mut mask = vec![false; sc.pixels.pixels.len()];
            for &(k, _) in &s[..count.min(s.len())] {
                mask[k] = true;
            }
            mask
        };
        [
            ("abmc_env_sigma_rel", score(true)),
            ("abmc_env_sigma_abs", score(false)),
        ]
    }
}

/// One error-targeted render of `abmc_env`.
pub struct TargetedRender {
    /// Its row name in `results.csv`.
    pub name: &'static str,
    /// The image.
    pub image: HdrImage,
    /// The sample allocation (level 2 where set).
    pub mask: Vec<bool>,
    /// Render seconds.
    pub seconds: f64,
}

/// Renders `abmc_env` with the error-targeted allocations of [`ErrorMap::error_targeted_masks`].
pub fn error_targeted(sc: &Scenario, plans: &Plans, map: &ErrorMap) -> Vec<TargetedRender> {
    map.error_targeted_masks(sc)
        .into_iter()
        .map(|(name, mask)| {
            let t = std::time::Instant::now();
            let (img, _) = render_with(sc, plans, Method::AbmcEnv, Some(&mask));
            TargetedRender {
                name,
                image: img,
                mask,
                seconds: t.elapsed().as_secs_f64(),
            }
        })
        .collect()
}

/// What `paper_fig1` calls for its main configuration: fits the σ plans, writes the error map of
/// the `abmc_env` render `image` (allocation `mask`), prints its coverage, and with
/// `error_target` renders the error-targeted rows ([`error_targeted`]).
///
/// # Errors
/// The library's build and fitting errors; I/O errors.
#[allow(clippy::too_many_arguments)]
pub fn run(
    out: &Path,
    name: &str,
    sc: &Scenario,
    plans: &Plans,
    mask: &[bool],
    image: &HdrImage,
    reference: &HdrImage,
    error_target: bool,
) -> std::result::Result<Vec<TargetedRender>, Box<dyn std::error::Error>> {
    let t = std::time::Instant::now();
    let sp = SigmaPlans::new(sc, plans)?;
    let fit_seconds = t.elapsed().as_secs_f64();
    let map = ErrorMap::new(sc, plans, &sp, mask, image);
    map.write(out, reference)?;
    let (c1, c2, med) = map.coverage(reference, None, false);
    let (d1, d2, _) = map.coverage(reference, Some(false), false);
    let (g1, g2, _) = map.coverage(reference, Some(true), false);
    let (s1, s2, _) = map.coverage(reference, Some(true), true);
    let (a1, a2, _) = map.coverage(reference, None, true);
    eprintln!(
        "{name}: abmc_env error bars by material, within 1 / 2 sigma: diffuse pixels {:.1} % / {:.1} %; glossy pixels {:.1} % / {:.1} % (with the diffuse calibrator: {:.1} % / {:.1} %); all pixels with the diffuse calibrator {:.1} % / {:.1} %",
        100.0 * d1,
        100.0 * d2,
        100.0 * g1,
        100.0 * g2,
        100.0 * s1,
        100.0 * s2,
        100.0 * a1,
        100.0 * a2
    );
    eprintln!(
        "{name}: abmc_env error bars: |Y - Yref| <= sigma on {:.1} % of the surface pixels, <= 2 sigma on {:.1} % (median |z| {med:.2}; inflation {:.2}/{:.2} at level 1/2; sigma-pass estimate vs image {:.1e}; plans {:.1} s, calibration fit {:.1} s, sigma pass {:.1} s)",
        100.0 * c1,
        100.0 * c2,
        sp.calibrator(1).inflation(),
        sp.calibrator(2).inflation(),
        map.consistency,
        sp.seconds[0],
        sp.seconds[1],
        t.elapsed().as_secs_f64() - fit_seconds
    );
    Ok(if error_target {
        error_targeted(sc, plans, &map)
    } else {
        Vec::new()
    })
}

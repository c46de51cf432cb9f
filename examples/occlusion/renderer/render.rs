//! Image passes: one estimator over every pixel (rayon over rows, optional progress bar), the
//! method list, and the high-sample MIS reference with its own error estimate.
//!
//! Background pixels show the environment; a non-finite estimate is written as 0 and counted
//! (never a NaN pixel).

use std::time::Instant;

use glam::DVec3;
use rayon::prelude::*;

use crate::common::hdrimage::HdrImage;
use crate::common::render::progress_bar;

use adaptive_bmc::visibility::VisibilityQuadrature;

use super::estimators::{self, PixelValue, Stream, VisibilitySamples};
use super::fixed::FixedPlans;
use super::integrand::Integrand;
use super::lobe::LobePlans;
use super::scene::{Pixel, Primary};

/// The estimators of the study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// QMC on the paper's fixed cosine directions, two levels.
    Aqmc,
    /// The paper's BMC on the same samples.
    Abmc,
    /// QMC on lobe-warped fixed directions.
    AqmcLobe,
    /// BMC on the same lobe-warped fixed directions (precomputed plans per view bin).
    AbmcLobe,
    /// pbrt-v4-grade MIS.
    Mis,
    /// The previous renderer's MIS.
    MisBasic,
    /// NEE on the split lights + MIS on the remainder.
    MisSplit,
    /// MIS with the unoccluded known integrand as control variate.
    MisCv,
    /// BQ over the visibility on the MIS samples.
    BqVisibility,
    /// The crate's recommended configuration: split lights by NEE, BQ over the visibility for
    /// the remainder on the split's samples.
    AbmcEnv,
}

impl Method {
    /// Every method, in table order.
    pub const ALL: [Method; 10] = [
        Method::Aqmc,
        Method::Abmc,
        Method::AqmcLobe,
        Method::AbmcLobe,
        Method::MisBasic,
        Method::Mis,
        Method::MisSplit,
        Method::MisCv,
        Method::BqVisibility,
        Method::AbmcEnv,
    ];

    /// The name in `results.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Method::Aqmc => "aqmc",
            Method::Abmc => "abmc",
            Method::AqmcLobe => "aqmc_lobe",
            Method::AbmcLobe => "abmc_lobe",
            Method::Mis => "mis",
            Method::MisBasic => "mis_basic",
            Method::MisSplit => "mis_split",
            Method::MisCv => "mis_cv",
            Method::BqVisibility => "bq_visibility",
            Method::AbmcEnv => "abmc_env",
        }
    }

    /// Whether the method renders on fixed directions with precomputed plans
    /// ([`render_fixed`], [`render_lobe`]).
    pub fn is_fixed(self) -> bool {
        matches!(
            self,
            Method::Aqmc | Method::Abmc | Method::AqmcLobe | Method::AbmcLobe
        )
    }

    /// Parses a name.
    pub fn parse(s: &str) -> Option<Method> {
        Method::ALL.into_iter().find(|m| m.name() == s)
    }

    fn salt(self) -> u64 {
        // mis / mis_cv / bq_visibility share the MIS stream, mis_split / abmc_env the split
        // stream: same samples, so their differences are the estimators', not the samples'.
        match self {
            Method::Mis | Method::MisCv | Method::BqVisibility => 0x6d15,
            Method::MisBasic => 0xba51c,
            Method::MisSplit | Method::AbmcEnv => 0x5b11,
            _ => 0xf1fed,
        }
    }
}

/// One rendered image with its cost.
pub struct Rendered {
    /// The image.
    pub image: HdrImage,
    /// Rays cast (shading rays; primary rays excluded, the same for every method).
    pub rays: u64,
    /// Wall-clock seconds of the pass.
    pub seconds: f64,
    /// Non-finite estimates replaced by 0.
    pub non_finite: usize,
    /// Pixels refined to level 2 (fixed-direction methods).
    pub refined: Option<Vec<bool>>,
}

fn assemble(ig: &Integrand, primary: &Primary, values: Vec<PixelValue>, seconds: f64) -> Rendered {
    let (width, height, pixels) = (primary.width, primary.height, &primary.pixels);
    let mut image = HdrImage::new(width, height);
    let mut rays = 0;
    let mut non_finite = 0;
    for (k, (p, v)) in pixels.iter().zip(values).enumerate() {
        image.pixels[k] = match p {
            Pixel::Background(d) => ig.light.radiance(*d),
            Pixel::Surface(_) => {
                rays += u64::from(v.rays);
                if v.value.is_finite() {
                    v.value
                } else {
                    non_finite += 1;
                    DVec3::ZERO
                }
            }
        };
    }
    Rendered {
        image,
        rays,
        seconds,
        non_finite,
        refined: None,
    }
}

/// Pilot pixels per material for the per-image `(ℓ, η)` of the BQ rows
/// ([`VisibilityQuadrature::pooled`]): at most this many pixels with occlusion contrast, evenly
/// strided over the image. Two hyperparameters from the pooled likelihood of 32 pixels (about
/// 1300 visibility samples); the pilot costs `32 × 7` factorisations per material, not per pixel.
pub const PILOT_PIXELS: usize = 32;

/// Renders a BQ-over-the-visibility row in two passes over the same samples: trace every
/// pixel's samples, fix `(ℓ, η)` per material on a pilot subset ([`PILOT_PIXELS`],
/// [`VisibilityQuadrature::pooled`]), then estimate every pixel with one factorisation. No
/// sample is drawn twice; the time covers all three steps. Returns the values and each pixel's
/// σ (luminance; 0 unless `want_std`).
fn render_visibility(
    ig: &Integrand,
    primary: &Primary,
    method: Method,
    n: usize,
    replicate: u64,
    want_std: bool,
    pb: &indicatif::ProgressBar,
) -> Vec<(PixelValue, f64)> {
    let pixels = &primary.pixels;
    let samples: Vec<Option<VisibilitySamples>> = pixels
        .par_iter()
        .enumerate()
        .map(|(k, p)| {
            let Pixel::Surface(sp) = p else {
                return None;
            };
            let mut s = Stream::sobol(k, method.salt(), replicate);
            Some(if method == Method::AbmcEnv {
                VisibilitySamples::split(ig, sp, n, &mut s)
            } else {
                VisibilitySamples::full(ig, sp, n, &mut s)
            })
        })
        .collect();
    let rules = pooled_rules(ig, pixels, &samples);
    pb.inc(primary.height as u64 / 2);
    let out = pixels
        .par_iter()
        .zip(&samples)
        .map(|(p, s)| match (p, s) {
            (Pixel::Surface(sp), Some(s)) => s.estimate(ig, sp, &rules[sp.material], want_std),
            _ => (PixelValue::default(), 0.0),
        })
        .collect();
    pb.inc(primary.height as u64 - primary.height as u64 / 2);
    out
}

/// The BQ rule of each material: the recommended grid with `(ℓ, η)` fixed by the pooled
/// likelihood of up to [`PILOT_PIXELS`] of its pixels with contrast (evenly strided); a
/// material without such pixels keeps the grid's first values (its pixels are unoccluded or
/// fully occluded, where `ℓ` hardly matters).
fn pooled_rules(
    ig: &Integrand,
    pixels: &[Pixel],
    samples: &[Option<VisibilitySamples>],
) -> Vec<VisibilityQuadrature> {
    let base = estimators::visibility_rule();
    (0..ig.scene.materials.len())
        .map(|mat| {
            let candidates: Vec<&VisibilitySamples> = pixels
                .iter()
                .zip(samples)
                .filter_map(|(p, s)| match (p, s) {
                    (Pixel::Surface(sp), Some(s)) if sp.material == mat && s.has_contrast() => {
                        Some(s)
                    }
                    _ => None,
                })
                .collect();
            let stride = candidates.len().div_ceil(PILOT_PIXELS).max(1);
            let chosen: Vec<(Vec<_>, Vec<f64>)> = candidates
                .iter()
                .step_by(stride)
                .map(|s| s.gp_samples())
                .collect();
            let pilots: Vec<(&[_], &[f64])> = chosen
                .iter()
                .map(|(d, v)| (d.as_slice(), v.as_slice()))
                .collect();
            let rule = base.pooled(&pilots).unwrap_or_else(|_| base.clone());
            if std::env::var_os("OCCLUSION_VERBOSE").is_some() {
                eprintln!(
                    "    material {mat}: {} pilots of {} with contrast, (ℓ, η) = {:?}",
                    pilots.len(),
                    candidates.len(),
                    rule.fixed_hyperparameters()
                );
            }
            rule
        })
        .collect()
}

/// Renders one per-pixel method (`replicate` picks the random streams).
pub fn render(
    ig: &Integrand,
    primary: &Primary,
    method: Method,
    n: usize,
    replicate: u64,
    label: Option<&str>,
) -> Rendered {
    let (width, height, pixels) = (primary.width, primary.height, &primary.pixels);
    let pb = label.map_or_else(indicatif::ProgressBar::hidden, |l| {
        progress_bar(height as u64, l)
    });
    let t = Instant::now();
    if matches!(method, Method::BqVisibility | Method::AbmcEnv) {
        let values = render_visibility(ig, primary, method, n, replicate, false, &pb)
            .into_iter()
            .map(|v| v.0)
            .collect();
        pb.finish_and_clear();
        return assemble(ig, primary, values, t.elapsed().as_secs_f64());
    }
    let values: Vec<PixelValue> = (0..height)
        .into_par_iter()
        .flat_map_iter(|y| {
            let row: Vec<PixelValue> = (0..width)
                .map(|x| {
                    let k = y * width + x;
                    let Pixel::Surface(sp) = &pixels[k] else {
                        return PixelValue::default();
                    };
                    let mut s = if method == Method::MisBasic {
                        Stream::random(k, method.salt(), replicate)
                    } else {
                        Stream::sobol(k, method.salt(), replicate)
                    };
                    match method {
                        Method::Mis => estimators::mis(ig, sp, n, &mut s),
                        Method::MisBasic => estimators::mis_basic(ig, sp, n, &mut s),
                        Method::MisSplit => estimators::mis_split(ig, sp, n, &mut s),
                        Method::MisCv => estimators::mis_cv(ig, sp, n, &mut s),
                        Method::BqVisibility
                        | Method::AbmcEnv
                        | Method::Aqmc
                        | Method::Abmc
                        | Method::AqmcLobe
                        | Method::AbmcLobe => {
                            unreachable!(
                                "BQ rows render through render_visibility, fixed-plan rows through render_fixed / render_lobe"
                            )
                        }
                    }
                })
                .collect();
            pb.inc(1);
            row
        })
        .collect();
    pb.finish_and_clear();
    assemble(ig, primary, values, t.elapsed().as_secs_f64())
}

/// Renders `aqmc` and `abmc` in one pass (same samples); both get the pass's time.
pub fn render_fixed(ig: &Integrand, primary: &Primary, plans: &FixedPlans) -> (Rendered, Rendered) {
    let t = Instant::now();
    let (q, b, refined) = plans.render(ig, &primary.pixels);
    let s = t.elapsed().as_secs_f64();
    let mut rq = assemble(ig, primary, q, s);
    let mut rb = assemble(ig, primary, b, s);
    rq.refined = Some(refined.clone());
    rb.refined = Some(refined);
    (rq, rb)
}

/// Renders a BQ row (`bq_visibility` or `abmc_env`; `replicate` 0, the same samples and rule as
/// [`render`]) with its per-pixel standard deviation of the luminance
/// ([`VisibilitySamples::estimate`]; 0 off surfaces).
pub fn render_bq_std(
    ig: &Integrand,
    primary: &Primary,
    method: Method,
    n: usize,
) -> (Rendered, Vec<f64>) {
    let t = Instant::now();
    let pb = indicatif::ProgressBar::hidden();
    let (values, sigma): (Vec<PixelValue>, Vec<f64>) =
        render_visibility(ig, primary, method, n, 0, true, &pb)
            .into_iter()
            .unzip();
    (
        assemble(ig, primary, values, t.elapsed().as_secs_f64()),
        sigma,
    )
}

/// Renders `aqmc_lobe` and `abmc_lobe` in one pass (same samples); both get the pass's time.
pub fn render_lobe(ig: &Integrand, primary: &Primary, plans: &LobePlans) -> (Rendered, Rendered) {
    let t = Instant::now();
    let (q, b) = plans.render(ig, &primary.pixels);
    let s = t.elapsed().as_secs_f64();
    (assemble(ig, primary, q, s), assemble(ig, primary, b, s))
}

/// A reference: the mean of `replicates` independent `mis` renders of `spp` samples each, and the
/// per-pixel standard error of that mean (luminance).
pub struct Reference {
    /// The mean image.
    pub image: HdrImage,
    /// Per-pixel standard error of the mean (luminance).
    pub stderr: Vec<f64>,
    /// Samples per pixel in total.
    pub spp: usize,
}

/// Replicates per reference batch (the standard error is estimated from their spread).
pub const REFERENCE_REPLICATES: usize = 16;

impl Reference {
    /// The pooled reference of two independent ones: means weighted by their samples, standard
    /// errors combined accordingly.
    pub fn combine(&self, other: &Reference) -> Reference {
        let (a, b) = (self.spp as f64, other.spp as f64);
        let t = a + b;
        let image = HdrImage::from_pixels(
            self.image.width,
            self.image.height,
            self.image
                .pixels
                .iter()
                .zip(&other.image.pixels)
                .map(|(x, y)| (*x * a + *y * b) / t)
                .collect(),
        );
        let stderr = self
            .stderr
            .iter()
            .zip(&other.stderr)
            .map(|(x, y)| ((a * x).powi(2) + (b * y).powi(2)).sqrt() / t)
            .collect();
        Reference {
            image,
            stderr,
            spp: self.spp + other.spp,
        }
    }
}

/// Renders a reference of `spp` samples per pixel in [`REFERENCE_REPLICATES`] independent `mis`
/// replicates; `first` is the first replicate id (batches that are combined must not share
/// ids: [`extend_reference`]).
pub fn reference_batch(ig: &Integrand, primary: &Primary, spp: usize, first: u64) -> Reference {
    reference(ig, primary, spp, REFERENCE_REPLICATES, first)
}

/// `r` doubled: a new batch of `r.spp` samples (replicate ids after every id `r` used) combined
/// with it.
pub fn extend_reference(ig: &Integrand, primary: &Primary, r: &Reference) -> Reference {
    r.combine(&reference_batch(ig, primary, r.spp, 1000 + r.spp as u64))
}

/// Renders the reference (replicate ids `first..first + replicates`).
fn reference(
    ig: &Integrand,
    primary: &Primary,
    spp: usize,
    replicates: usize,
    first: u64,
) -> Reference {
    let (width, height) = (primary.width, primary.height);
    let per = (spp / replicates).max(2);
    let mut sum = vec![DVec3::ZERO; width * height];
    let mut sum2 = vec![0.0; width * height];
    let pb = progress_bar(replicates as u64, "reference");
    for r in 0..replicates {
        let img = render(ig, primary, Method::Mis, per, first + r as u64, None);
        for (k, c) in img.image.pixels.iter().enumerate() {
            sum[k] += *c;
            let y = crate::common::envmap::luminance(*c);
            sum2[k] += y * y;
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let rn = replicates as f64;
    let mut image = HdrImage::new(width, height);
    let mut stderr = vec![0.0; width * height];
    for k in 0..width * height {
        let m = sum[k] / rn;
        image.pixels[k] = m;
        let ym = crate::common::envmap::luminance(m);
        let var = ((sum2[k] / rn - ym * ym) * rn / (rn - 1.0).max(1.0)).max(0.0);
        stderr[k] = (var / rn).sqrt();
    }
    Reference {
        image,
        stderr,
        spp: per * replicates,
    }
}

//! Lobe-adapted fixed directions (`aqmc_lobe`, `abmc_lobe`): a fixed Sobol set pushed through the
//! BRDF's sampling warp (the library's [`LobeWarp`]) in the canonical view frame, precomputed per
//! material and view-angle bin, with its exact density (QMC) and BMC plans (one level of `N`
//! directions, so both rows cast exactly `N` samples' rays).
//!
//! * **Warp**: each component of the material (a `Brdf::Sum` has several) gets
//!   `N_c ∝` its sampling weight (the renderer's BRDF-sampling rule: albedo, specular, `max(f0,
//!   0.04)`) of the `N` directions, drawn by [`LobeWarp::for_brdf`] from a uniform-area Sobol set
//!   taken back to the unit square ([`LobeWarp::warp_set`], folded: nothing falls below the
//!   surface). The set's density is the mixture `q = Σ_c (N_c/N) q_c` (the multi-sample balance
//!   heuristic), so `aqmc_lobe = (1/N) Σ f ρ / q` is exact for every pixel of a bin.
//! * **Bins**: a material whose SG measure is axially symmetric at a grazing view (Lambert) has
//!   one bin and its directions are rotated about the normal per pixel (a seeded angle, as the
//!   paper's `abmc`); otherwise the view angle `θ ∈ [0, π/2]` is cut into
//!   `max(8, ⌈π √λ⌉)` equal bins (`λ` the sharpest lobe of the SG measure at normal view: half
//!   the lobe's angular width per bin, the rule of `paper_fig1`'s lobe rows), each warped for
//!   the view at its centre.
//! * **BMC**: the plans of the bin's two edge views (the crate's SG form of the `Brdf`,
//!   [`Brdf::to_measure`]) on the bin's directions, with the prior of the paper's `abmc`
//!   (fitted on the unoccluded map); a pixel's estimate interpolates the two linearly in θ.

use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

use adaptive_bmc::brdf::Brdf;
use adaptive_bmc::prelude::*;
use adaptive_bmc::warp::LobeWarp;
use glam::DVec3;
use rayon::prelude::*;

use super::estimators::{PixelValue, Stream};
use super::integrand::Integrand;
use super::scene::{Pixel, ShadingPoint};

/// The BMC prior of the fixed-direction rows.
pub type Prior = GpPrior<SeKernel, ConstantMean>;

/// One view bin: directions in the canonical frame, their inverse densities, the edge plans.
struct Bin {
    dirs: Vec<DVec3>,
    inv_q: Vec<f64>,
    theta: [f64; 2],
    plans: [Arc<BmcQuadrature>; 2],
}

/// The bins of one material.
struct MaterialBins {
    bins: Vec<Bin>,
    /// One isotropic bin, rotated per pixel.
    rotate: bool,
}

/// Lobe-adapted direction sets and plans of every material for a budget `N`.
pub struct LobePlans {
    materials: Vec<MaterialBins>,
    n: usize,
    seed: u64,
}

/// The components of a BRDF with their sampling weights (the renderer's BRDF-sampling rule).
fn components(b: &Brdf) -> Vec<(&Brdf, f64)> {
    match b {
        Brdf::Sum(parts) => parts.iter().flat_map(components).collect(),
        Brdf::Lambert { albedo } => vec![(b, albedo.max(1e-6))],
        Brdf::Phong { specular, .. } => vec![(b, specular.max(1e-6))],
        Brdf::Microfacet { f0, .. } => vec![(b, f0.max(0.04))],
        Brdf::SgSum(_) => vec![(b, 1.0)],
    }
}

/// `N_c` per component: proportional to the weights, at least 1 each, summing to `n`.
fn counts(weights: &[f64], n: usize) -> Vec<usize> {
    let total: f64 = weights.iter().sum();
    let mut c: Vec<usize> = weights
        .iter()
        .map(|w| ((w / total * n as f64).round() as usize).max(1))
        .collect();
    // Fix the sum on the largest component.
    let big = (0..c.len())
        .max_by(|&a, &b| weights[a].total_cmp(&weights[b]))
        .unwrap_or(0);
    let others: usize = c
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != big)
        .map(|x| x.1)
        .sum();
    c[big] = n.saturating_sub(others).max(1);
    c
}

/// The number of view bins of a material (module docs).
pub fn bin_count(brdf: &Brdf) -> adaptive_bmc::Result<usize> {
    let grazing = DVec3::new(-(1.2f64.sin()), 0.0, 1.2f64.cos());
    if brdf.to_measure(grazing)?.is_axially_symmetric() {
        return Ok(1);
    }
    let lam = brdf
        .to_measure(DVec3::Z)?
        .terms()
        .iter()
        .map(|t| t.lobe.sharpness())
        .fold(0.0, f64::max);
    Ok(((std::f64::consts::PI * lam.max(1.0).sqrt()).ceil() as usize).max(8))
}

/// The canonical-frame view at polar angle `theta`.
fn view(theta: f64) -> DVec3 {
    DVec3::new(-theta.sin(), 0.0, theta.cos().max(1e-3)).normalize()
}

fn build_bin(brdf: &Brdf, prior: &Prior, n: usize, theta: [f64; 2]) -> adaptive_bmc::Result<Bin> {
    let wo = view(0.5 * (theta[0] + theta[1]));
    let comps = components(brdf);
    let weights: Vec<f64> = comps.iter().map(|c| c.1).collect();
    let nc = counts(&weights, n);
    let mut warps = Vec::new();
    let mut dirs = Vec::new();
    for ((b, _), &k) in comps.iter().zip(&nc) {
        let warp = LobeWarp::for_brdf(b, wo)?;
        let base = Sobol::new(HemisphereMap::Uniform).generate(k)?;
        let (set, _) = warp.warp_set(&base, HemisphereMap::Uniform)?;
        dirs.extend_from_slice(set.directions());
        warps.push((warp, k as f64 / n as f64));
    }
    let inv_q = dirs
        .iter()
        .map(|&d| {
            let q: f64 = warps.iter().map(|(w, s)| s * w.pdf_folded(d)).sum();
            if q > 0.0 {
                1.0 / q
            } else {
                0.0
            }
        })
        .collect();
    let set = PointSet::from_directions(dirs.clone(), SampleDensity::Unknown)?;
    let plan = |th: f64| {
        BmcQuadrature::builder(prior.clone(), brdf.to_measure(view(th))?)
            .levels([set.clone()])
            .with_variance(false)
            .build()
            .map(Arc::new)
    };
    Ok(Bin {
        dirs,
        inv_q,
        theta,
        plans: [plan(theta[0])?, plan(theta[1])?],
    })
}

impl LobePlans {
    /// Builds every material's bins for `n` directions with the BMC `prior`.
    ///
    /// # Errors
    /// The library's errors (a warp the crate rejects, coinciding warped directions, a plan that
    /// does not factor).
    pub fn new(ig: &Integrand, n: usize, prior: &Prior, seed: u64) -> adaptive_bmc::Result<Self> {
        let materials = ig
            .scene
            .materials
            .iter()
            .map(|m| {
                let count = bin_count(&m.brdf)?;
                let bins = (0..count)
                    .into_par_iter()
                    .map(|b| {
                        let edge = |k: usize| k as f64 / count as f64 * FRAC_PI_2;
                        build_bin(&m.brdf, prior, n, [edge(b), edge(b + 1)])
                    })
                    .collect::<adaptive_bmc::Result<Vec<_>>>()?;
                Ok(MaterialBins {
                    bins,
                    rotate: count == 1,
                })
            })
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        Ok(LobePlans { materials, n, seed })
    }

    /// The same plans with the per-pixel rotation of the isotropic (Lambertian) sets on or off
    /// (off: every pixel casts the bin's local directions; a diagnostic of `docs/occlusion.md`).
    pub fn rotated(mut self, rotate: bool) -> Self {
        for m in &mut self.materials {
            m.rotate &= rotate;
        }
        self
    }

    /// `(aqmc_lobe, abmc_lobe)` at one pixel (same directions, same rays).
    fn pixel(&self, ig: &Integrand, sp: &ShadingPoint, k: usize) -> (PixelValue, PixelValue) {
        let mb = &self.materials[sp.material];
        let wo_world = sp.frame.to_world(sp.wo);
        let (frame, cos) =
            canonical_frame(sp.frame.normal(), wo_world).unwrap_or((sp.frame, sp.wo.z));
        let frame = if mb.rotate {
            rotate_frame(&frame, seeded_angle(self.seed, k as u64))
        } else {
            frame
        };
        let theta = cos.clamp(0.0, 1.0).acos();
        let b = ((theta / FRAC_PI_2 * mb.bins.len() as f64) as usize).min(mb.bins.len() - 1);
        let bin = &mb.bins[b];
        let wo = frame.to_local(wo_world);
        let brdf = ig.brdf(sp);
        let mut rays = 0;
        let mut q = DVec3::ZERO;
        let mut values = Vec::with_capacity(self.n);
        let mut stream = Stream::sobol(k, 0x10be, 0);
        for (i, (&d, &iq)) in bin.dirs.iter().zip(&bin.inv_q).enumerate() {
            let w = frame.to_world(d);
            let r = ig.trace(sp, w, stream.get2(i as u32, 4));
            rays += r.rays;
            let f = ig.light.radiance(w) * r.vis + r.indirect;
            q += f * (brdf.eval_cos(wo, d) * iq);
            values.push(f);
        }
        let t = ((theta - bin.theta[0]) / (bin.theta[1] - bin.theta[0])).clamp(0.0, 1.0);
        let bmc = match (
            bin.plans[0].estimate_rgb(&values),
            bin.plans[1].estimate_rgb(&values),
        ) {
            (Ok(a), Ok(c)) => a.mean + (c.mean - a.mean) * t,
            _ => DVec3::ZERO,
        };
        (
            PixelValue {
                value: q / bin.dirs.len() as f64,
                rays,
            },
            PixelValue { value: bmc, rays },
        )
    }

    /// Renders `aqmc_lobe` and `abmc_lobe` for all `pixels`.
    pub fn render(&self, ig: &Integrand, pixels: &[Pixel]) -> (Vec<PixelValue>, Vec<PixelValue>) {
        pixels
            .par_iter()
            .enumerate()
            .map(|(k, p)| match p {
                Pixel::Background(_) => (PixelValue::default(), PixelValue::default()),
                Pixel::Surface(sp) => self.pixel(ig, sp, k),
            })
            .unzip()
    }
}

//! Lobe-adapted fixed directions for the glossy spheres (THEORY §11.6): the renderer's fixed
//! point set pushed through the material lobe's sampling warp in the canonical view frame, one
//! direction set per view-angle bin, with the exact pdf (for QMC, `aqmc_lobe`) and a BMC plan per
//! bin (`abmc_lobe`), all precomputed.
//!
//! - **Warp**: the library's [`LobeWarp::warp_set`]: each level's directions go back to `[0, 1)²`
//!   by the inverse of the map they were drawn with (cosine for cosine sets, the uniform-area map
//!   otherwise, [`base_map`]), then through the vMF warp about the bin's mirror direction
//!   `r_b = (sin θ_b, 0, cos θ_b)`; a direction below the surface is reflected to the upper
//!   hemisphere, with the exact folded pdf `vMF(ω; r_b) + vMF(ω̄; r_b)` — no sample is wasted.
//! - **Bins**: uniform in θ_view over [0, π/2], of width at most `1 / (2 √λ)` (half the lobe's
//!   angular width; the mirror direction moves by twice the bin width), at least 8.
//!   QMC stays unbiased for every pixel of a bin (the pdf is the bin's). BMC has one plan per
//!   bin edge on the bin's directions and interpolates the two estimates linearly in θ_view, so
//!   the weights follow the pixel's own measure to second order in the bin width (with the
//!   bin centre's weights alone, relMSE over the surface rose 15–45 % at 4× finer bins on
//!   potsdamer_platz; with the interpolation, 4× finer bins change it by < 6 %).

use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

use adaptive_bmc::prelude::*;
use adaptive_bmc::warp::LobeWarp;
use glam::DVec3;
use rayon::prelude::*;

use super::abmc::VmfMaterial;
use super::hybrid::PosteriorMean;

/// One view-angle bin: the lobe-warped directions of every level, their pdfs, the plans.
pub struct LobeBin {
    /// All levels' directions in the canonical frame (level 1 first).
    pub directions: Vec<DVec3>,
    /// 1 / pdf of each direction under the folded warp.
    pub inv_pdf: Vec<f64>,
    /// θ_view at the bin's edges.
    pub theta: [f64; 2],
    /// Constant-mean BMC plans on these directions, for the measures at the two edges.
    pub bmc_const: [Arc<BmcQuadrature>; 2],
    /// The masses `∫ p` of the constant-mean plans' measures (computed once, not per pixel).
    pub const_mass: [f64; 2],
    /// Zero-mean BMC plans (residual of a prior mean), likewise.
    pub bmc_zero: [Arc<BmcQuadrature>; 2],
    /// The level-1 posterior mean of the zero-mean plans (both edges share directions and
    /// prior), for `abmc_env`'s MIS correction of the residual ([`super::hybrid`]).
    pub posterior: PosteriorMean,
}

impl LobeBin {
    /// The BMC estimate for a pixel at cos θ_view = `cos` from `values` at the first
    /// `values.len()` directions (level 1, or both levels): the two edge plans' estimates
    /// interpolated linearly in θ_view. `zero_mean` picks the zero-mean plans.
    ///
    /// # Errors
    /// The plans' estimate errors (length mismatch, non-finite values).
    pub fn estimate(
        &self,
        zero_mean: bool,
        cos: f64,
        values: &[DVec3],
    ) -> adaptive_bmc::Result<DVec3> {
        let plans = if zero_mean {
            &self.bmc_zero
        } else {
            &self.bmc_const
        };
        let theta = cos.clamp(0.0, 1.0).acos();
        let t = ((theta - self.theta[0]) / (self.theta[1] - self.theta[0])).clamp(0.0, 1.0);
        let a = plans[0].estimate_rgb(values)?.mean;
        let b = plans[1].estimate_rgb(values)?.mean;
        Ok(a + (b - a) * t)
    }

    /// [`estimate`](Self::estimate) with the per-edge estimate given by `edge(e, plan)` (edge
    /// `e` ∈ {0, 1} with its constant-mean plan), interpolated the same way.
    ///
    /// # Errors
    /// Those of `edge`.
    pub fn estimate_with(
        &self,
        cos: f64,
        edge: impl Fn(usize, &BmcQuadrature) -> adaptive_bmc::Result<DVec3>,
    ) -> adaptive_bmc::Result<DVec3> {
        self.interpolate(cos, &self.bmc_const, edge)
    }

    fn interpolate(
        &self,
        cos: f64,
        plans: &[Arc<BmcQuadrature>; 2],
        edge: impl Fn(usize, &BmcQuadrature) -> adaptive_bmc::Result<DVec3>,
    ) -> adaptive_bmc::Result<DVec3> {
        let theta = cos.clamp(0.0, 1.0).acos();
        let t = ((theta - self.theta[0]) / (self.theta[1] - self.theta[0])).clamp(0.0, 1.0);
        let a = edge(0, &plans[0])?;
        let b = edge(1, &plans[1])?;
        Ok(a + (b - a) * t)
    }
}

/// The lobe-adapted direction sets and plans of one glossy material.
pub struct LobePlans {
    /// The bins, by θ_view.
    pub bins: Vec<LobeBin>,
}

/// The number of view bins for a lobe of sharpness λ: θ-width ≤ 1/(2√λ), at least 8.
pub fn bin_count(sharpness: f64) -> usize {
    ((FRAC_PI_2 * 2.0 * sharpness.max(1.0).sqrt()).ceil() as usize).max(8)
}

/// The map a level's directions were drawn with (cosine for cosine sets, the uniform-area map
/// otherwise): its inverse takes them back to the unit square before the lobe warp.
pub fn base_map(set: &PointSet) -> HemisphereMap {
    match set.density() {
        SampleDensity::Cosine => HemisphereMap::Cosine,
        SampleDensity::Uniform | SampleDensity::Unknown => HemisphereMap::Uniform,
    }
}

impl LobePlans {
    /// Builds the bins of a vMF material for the given levels and (constant-mean, zero-mean)
    /// priors.
    ///
    /// # Errors
    /// The library's build errors (a degenerate warped set, a singular matrix).
    pub fn new(
        material: &VmfMaterial,
        levels: &[PointSet],
        priors: &(
            GpPrior<SeKernel, ConstantMean>,
            GpPrior<SeKernel, ConstantMean>,
        ),
    ) -> adaptive_bmc::Result<LobePlans> {
        let count = bin_count(material.sharpness);
        let bins = (0..count)
            .into_par_iter()
            .map(|b| {
                let edge = |k: usize| k as f64 / count as f64 * FRAC_PI_2;
                let centre = (b as f64 + 0.5) / count as f64 * FRAC_PI_2;
                let warp = LobeWarp::vmf(
                    DVec3::new(centre.sin(), 0.0, centre.cos()),
                    material.sharpness,
                )?;
                let mut directions = Vec::new();
                let mut inv_pdf = Vec::new();
                let mut sets = Vec::new();
                for level in levels {
                    let (set, pdf) = warp.warp_set(level, base_map(level))?;
                    directions.extend_from_slice(set.directions());
                    // A direction the warp gives density 0 (numerically) gets QMC weight 0.
                    inv_pdf.extend(pdf.iter().map(|&q| if q > 0.0 { 1.0 / q } else { 0.0 }));
                    sets.push(set);
                }
                let theta = [edge(b), edge(b + 1)];
                let n1 = levels[0].len();
                let build = |prior: &GpPrior<SeKernel, ConstantMean>, th: f64| {
                    BmcQuadrature::builder(prior.clone(), material.measure(th.cos())?)
                        .levels(sets.iter().cloned())
                        .with_variance(false)
                        .build()
                        .map(Arc::new)
                };
                let bmc_zero = [build(&priors.1, theta[0])?, build(&priors.1, theta[1])?];
                let bmc_const = [build(&priors.0, theta[0])?, build(&priors.0, theta[1])?];
                Ok(LobeBin {
                    directions,
                    inv_pdf,
                    theta,
                    const_mass: [bmc_const[0].measure().mass(), bmc_const[1].measure().mass()],
                    bmc_const,
                    posterior: PosteriorMean::new(&bmc_zero[0], n1)?,
                    bmc_zero,
                })
            })
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        Ok(LobePlans { bins })
    }

    /// The bin of a pixel whose view is at cos θ_view = `cos`.
    pub fn bin(&self, cos: f64) -> &LobeBin {
        &self.bins[self.index(cos)]
    }

    /// The index of [`bin`](Self::bin).
    pub fn index(&self, cos: f64) -> usize {
        let theta = cos.clamp(0.0, 1.0).acos();
        let b = ((theta / FRAC_PI_2) * self.bins.len() as f64) as usize;
        b.min(self.bins.len() - 1)
    }
}

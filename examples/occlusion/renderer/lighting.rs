//! The environment as the occlusion renderer sees it: a **piecewise-constant** lat-long map
//! (nearest texel, so texel sums are exact integrals and the light split is exact), its samplers,
//! the compact-light split, and the SG mixture fitted to the remainder.
//!
//! * `radiance(ω)` = the texel containing ω.
//! * Split (THEORY §11.3): the crate's `lights::LightSplit` with its default `ClampRule` (the
//!   same rule as `paper_fig1`: light texels cover ≤ 1 % of the sphere, clamp ≥ 8× the mean
//!   luminance, no split below 0.5 % of the energy), nearest-texel reconstruction; remainder
//!   `R = L·min(1, t/Y)`, lights `S = L − R`; NEE by the split's own sampler and pdf.
//! * Samplers: pbrt-v4's MIS-compensated density ∝ `max(Y − Ȳ, 0)` per solid angle on the full
//!   map (`mis`) and on the remainder (`mis_split`), the light texels ∝ `Y_S` (NEE), and the
//!   common module's uniform-floored sampler for `mis_basic`.
//! * Known radiance of the BQ measure and of `mis_cv`'s control variate: the whole map, the
//!   remainder `R` as [`KNOWN_CELLS`] × [`KNOWN_CELLS`]/2 cells and the split lights `S` as
//!   [`LIGHT_CELLS`] × [`LIGHT_CELLS`]/2 cells (power and centroid per cell; THEORY §11.7's
//!   `Σ_t k(x_i, ω_t) S_t ρ(ω_t) Ω_t` at a quarter of a 1k map's texel resolution). The BQ rows
//!   keep the two parts apart and weigh the lights' GP estimate against Monte Carlo per pixel
//!   ([`estimators`](super::estimators)). (Measured alternatives, `docs/occlusion.md`: the SG
//!   mixture fitted to the remainder, with its misfit left to MIS, was worse than plain MIS; the
//!   lights left to Monte Carlo alone, or put into the GP's measure with full weight, lost to
//!   this on four and five of the five maps with lights, direct, 40 samples.) The SG mixture (`envprior::fit_sg_mixture`, 256 × 128 grid) is
//!   still fitted: the fixed-direction plans use it as the control of their held-out references.

use adaptive_bmc::envprior::{fit_sg_mixture, EnvFitOptions};
use adaptive_bmc::lights::{
    Clamp, ClampRule, LatLongMap, LightSplit, Reconstruction, SplitOptions,
};
use adaptive_bmc::prior::SgMixture;
use adaptive_bmc::visibility::{KnownRadiance, PointLight};
use glam::DVec3;
use std::f64::consts::{PI, TAU};

use crate::common::envmap::{dir_to_uv, luminance, EnvMap};
use crate::common::envsampling::EnvSampler;

/// Columns of the cell grid (rows = half) that carries the known radiance into the BQ measure
/// (64 × 32 gave the same relMSE within 1 % as 128 × 64 on two maps, at 2.5× less cost).
pub const KNOWN_CELLS: usize = 64;

/// Columns of the cell grid (rows = half) that carries the split lights `S` into the BQ measure:
/// finer than [`KNOWN_CELLS`], since a cell's point at its centroid is where the lights' radiance
/// varies most; the lights cover at most 1 % of the sphere, so at most a few hundred cells are
/// non-empty.
pub const LIGHT_CELLS: usize = 256;

/// The map as `cw × cw/2` point lights: each cell's power `Σ L_t Ω_t` at its luminance-weighted
/// centroid (first order in the cell size, THEORY §11.7).
pub fn map_cells(map: &EnvMap, cw: usize) -> Vec<PointLight> {
    let (w, h) = (map.width, map.height);
    let cw = cw.min(w).max(1);
    let ch = (cw / 2).min(h).max(1);
    let mut power = vec![DVec3::ZERO; cw * ch];
    let mut dir = vec![DVec3::ZERO; cw * ch];
    let mut centre = vec![DVec3::ZERO; cw * ch];
    for i in 0..h {
        let om = map.pixel_solid_angle(i);
        let ci = i * ch / h;
        for j in 0..w {
            let c = ci * cw + j * cw / w;
            let l = map.texel(i, j);
            let d = map.pixel_center_dir(i, j);
            power[c] += l * om;
            dir[c] += d * (luminance(l) * om);
            centre[c] += d * om;
        }
    }
    (0..cw * ch)
        .filter(|&c| power[c].max_element() > 0.0)
        .map(|c| PointLight {
            direction: if dir[c].length_squared() > 0.0 {
                dir[c].normalize()
            } else {
                centre[c].normalize()
            },
            power: power[c],
        })
        .collect()
}

/// A piecewise-constant density over the texels of a lat-long grid, uniform in solid angle
/// inside each texel.
#[derive(Clone, Debug)]
pub struct TexelDistribution {
    width: usize,
    height: usize,
    marginal: Vec<f64>,
    conditional: Vec<f64>,
    /// Density per solid angle of each texel.
    pdf: Vec<f64>,
    cos_edges: Vec<f64>,
}

fn finish_cdf(c: &mut [f64]) -> f64 {
    let total = *c.last().unwrap_or(&0.0);
    if total > 0.0 {
        for v in c.iter_mut() {
            *v /= total;
        }
    } else {
        let n = c.len() - 1;
        for (i, v) in c.iter_mut().enumerate() {
            *v = i as f64 / n.max(1) as f64;
        }
    }
    total
}

fn pick(cdf: &[f64], u: f64) -> (usize, f64) {
    let n = cdf.len() - 1;
    let i = cdf.partition_point(|&c| c <= u).clamp(1, n) - 1;
    let w = cdf[i + 1] - cdf[i];
    let du = if w > 0.0 { (u - cdf[i]) / w } else { 0.5 };
    (i, du.clamp(0.0, 1.0 - 1e-12))
}

impl TexelDistribution {
    /// A density ∝ `weight[i·w + j]` per solid angle (weights ≥ 0); all-zero weights give the
    /// uniform sphere.
    pub fn new(width: usize, height: usize, weight: &[f64]) -> Self {
        let cos_edges: Vec<f64> = (0..=height)
            .map(|i| (i as f64 * PI / height as f64).cos())
            .collect();
        let omega = |i: usize| TAU / width as f64 * (cos_edges[i] - cos_edges[i + 1]);
        let all_zero = weight.iter().all(|&w| w.is_nan() || w <= 0.0);
        let wt = |k: usize| if all_zero { 1.0 } else { weight[k].max(0.0) };
        let mut conditional = vec![0.0; height * (width + 1)];
        let mut marginal = vec![0.0; height + 1];
        for i in 0..height {
            let row = &mut conditional[i * (width + 1)..(i + 1) * (width + 1)];
            for j in 0..width {
                row[j + 1] = row[j] + wt(i * width + j);
            }
            let s = finish_cdf(row);
            marginal[i + 1] = marginal[i] + s * omega(i);
        }
        let total = finish_cdf(&mut marginal);
        let pdf = (0..width * height)
            .map(|k| if total > 0.0 { wt(k) / total } else { 0.0 })
            .collect();
        Self {
            width,
            height,
            marginal,
            conditional,
            pdf,
            cos_edges,
        }
    }

    /// A direction and its pdf per solid angle.
    pub fn sample(&self, u: [f64; 2]) -> (DVec3, f64) {
        let (i, du) = pick(&self.marginal, u[0]);
        let w = self.width;
        let (j, dv) = pick(&self.conditional[i * (w + 1)..(i + 1) * (w + 1)], u[1]);
        let (c0, c1) = (self.cos_edges[i], self.cos_edges[i + 1]);
        let z = (c0 + (c1 - c0) * du).clamp(-1.0, 1.0);
        let phi = TAU * (j as f64 + dv) / w as f64;
        let s = (1.0 - z * z).max(0.0).sqrt();
        (
            DVec3::new(s * phi.cos(), s * phi.sin(), z),
            self.pdf[i * w + j],
        )
    }

    /// The pdf per solid angle at `dir`.
    pub fn pdf(&self, dir: DVec3) -> f64 {
        let (u, v) = dir_to_uv(dir);
        let i = ((v * self.height as f64) as usize).min(self.height - 1);
        let j = ((u * self.width as f64) as usize).min(self.width - 1);
        self.pdf[i * self.width + j]
    }
}

/// How many of a pixel's `n` samples next-event estimation spends on the split lights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LightBudget {
    /// `n/4` whenever the split found lights (the first study's rule).
    Quarter,
    /// Proportional to the lights' share of the map's energy `e` ([`LightSplit::energy_share`]),
    /// capped at a quarter: `clamp(round(n e), 1, n/4)` when the split found lights (a compact
    /// light's NEE rays have little variance each, so more than `n/4` starve the remainder:
    /// `docs/occlusion.md`).
    Energy,
}

/// Everything about the environment the estimators use.
pub struct Lighting {
    /// The light-ray rule of the split estimators.
    pub budget: LightBudget,
    /// Name (file stem).
    pub name: String,
    /// The map (nearest-texel radiance).
    pub map: EnvMap,
    /// The split (nearest-texel reconstruction).
    pub split: LightSplit,
    /// The SG mixture fitted to the remainder (world frame).
    pub mixture: SgMixture,
    /// The known radiance's remainder part: `R` as [`KNOWN_CELLS`] cells.
    pub known_remainder: KnownRadiance,
    /// The known radiance's lights part: `S` as [`LIGHT_CELLS`] cells (empty without lights).
    /// The BQ rows weigh its GP estimate against Monte Carlo per pixel
    /// ([`estimators`](super::estimators)).
    pub known_lights: KnownRadiance,
    /// A uniform sky of radiance 1 as [`KNOWN_CELLS`] cells (the measure `ρ` alone: the BQ of
    /// the occluded share of `∫ ρ` that carries the one-bounce term).
    pub uniform: KnownRadiance,
    /// Compensated density of the full map.
    pub mis_env: TexelDistribution,
    /// Compensated density of the remainder.
    pub mis_remainder: TexelDistribution,
    /// Today's sampler (bilinear-blurred luminance + 10 % uniform) for `mis_basic`.
    pub basic: EnvSampler,
    /// Mean luminance over the sphere.
    pub mean_luminance: f64,
    /// Relative L2 error of the mixture fit on the remainder.
    pub fit_relative_l2: f64,
}

fn compensated(w: usize, h: usize, y: &[f64], omega: &[f64]) -> TexelDistribution {
    let total: f64 = (0..w * h).map(|k| y[k] * omega[k / w]).sum();
    let mean = total / (4.0 * PI);
    let weight: Vec<f64> = y.iter().map(|&v| (v - mean).max(0.0)).collect();
    TexelDistribution::new(w, h, &weight)
}

impl Lighting {
    /// Prepares a map: sanitises texels (NaN/inf/negative → 0, counted), splits by the crate's
    /// default `ClampRule`, fits.
    pub fn new(name: &str, map: EnvMap) -> Result<Lighting, adaptive_bmc::Error> {
        Self::with_rule(name, map, ClampRule::default())
    }

    /// [`Lighting::new`] with the split's clamp rule given.
    pub fn with_rule(
        name: &str,
        mut map: EnvMap,
        rule: ClampRule,
    ) -> Result<Lighting, adaptive_bmc::Error> {
        let (w, h) = (map.width, map.height);
        let mut bad = 0usize;
        for t in map.texels.iter_mut() {
            for c in t.iter_mut() {
                if !(c.is_finite() && *c >= 0.0) {
                    *c = 0.0;
                    bad += 1;
                }
            }
        }
        if bad > 0 {
            eprintln!("{name}: {bad} non-finite or negative texel channels set to 0");
        }
        let omega: Vec<f64> = (0..h).map(|i| map.pixel_solid_angle(i)).collect();
        let rgb: Vec<DVec3> = (0..w * h).map(|k| map.texel(k / w, k % w)).collect();
        let y: Vec<f64> = rgb.iter().map(|&c| luminance(c)).collect();
        let total_y: f64 = (0..w * h).map(|k| y[k] * omega[k / w]).sum();
        let mean_luminance = total_y / (4.0 * PI);
        let ll = LatLongMap::new(w, h, map.texels.clone())?;
        let split = LightSplit::new(
            &ll,
            &SplitOptions {
                clamp: Clamp::Rule(rule),
                reconstruction: Reconstruction::Nearest,
                ..SplitOptions::default()
            },
        )?;
        let remainder_map = EnvMap {
            texels: split.remainder().texels().to_vec(),
            ..map.clone()
        };
        let remainder: Vec<DVec3> = (0..w * h)
            .map(|k| remainder_map.texel(k / w, k % w))
            .collect();
        let fit = fit_sg_mixture(
            |d| remainder_map.lookup_nearest(d),
            &EnvFitOptions {
                width: 256,
                height: 128,
                ..EnvFitOptions::default()
            },
        )?;
        let light_map = EnvMap {
            texels: map
                .texels
                .iter()
                .zip(&remainder_map.texels)
                .map(|(l, r)| [0, 1, 2].map(|c| (l[c] - r[c]).max(0.0)))
                .collect(),
            ..map.clone()
        };
        let known_remainder = KnownRadiance::new(None, map_cells(&remainder_map, KNOWN_CELLS))?;
        let known_lights = KnownRadiance::new(None, map_cells(&light_map, LIGHT_CELLS))?;
        let y_rem: Vec<f64> = remainder.iter().map(|&c| luminance(c)).collect();
        Ok(Lighting {
            budget: LightBudget::Energy,
            name: name.to_owned(),
            mis_env: compensated(w, h, &y, &omega),
            mis_remainder: compensated(w, h, &y_rem, &omega),
            basic: EnvSampler::new(&map),
            map,
            split,
            mixture: fit.mixture,
            known_remainder,
            known_lights,
            uniform: KnownRadiance::new(
                None,
                map_cells(
                    &EnvMap::constant(KNOWN_CELLS, KNOWN_CELLS / 2, DVec3::ONE),
                    KNOWN_CELLS,
                ),
            )?,
            mean_luminance,
            fit_relative_l2: fit.relative_l2,
        })
    }

    /// Radiance `L(ω)` (nearest texel).
    pub fn radiance(&self, dir: DVec3) -> DVec3 {
        self.map.lookup_nearest(dir)
    }

    /// The remainder `R(ω)`.
    pub fn remainder(&self, dir: DVec3) -> DVec3 {
        self.split.remainder_radiance(dir)
    }

    /// The light part `S(ω)`.
    pub fn light(&self, dir: DVec3) -> DVec3 {
        self.split.light_radiance(dir)
    }

    /// The NEE rays of `n` samples under [`Lighting::budget`] (0 without lights).
    pub fn light_rays(&self, n: usize) -> usize {
        if !self.has_lights() {
            return 0;
        }
        match self.budget {
            LightBudget::Quarter => n / 4,
            LightBudget::Energy => {
                let k = (n as f64 * self.split.energy_share()).round() as usize;
                k.clamp(1, (n / 4).max(1))
            }
        }
    }

    /// Whether the split found any light.
    pub fn has_lights(&self) -> bool {
        !self.split.is_empty()
    }

    /// The known radiance pointwise: the map `L = R + S` (its integral is
    /// [`Lighting::known_integral`]).
    pub fn known_value(&self, dir: DVec3) -> DVec3 {
        self.radiance(dir)
    }

    /// `∫ L ρ` of the known radiance against a shading point's measure: the cell sums of the
    /// remainder and of the lights ([`KnownRadiance::integral`]).
    pub fn known_integral(
        &self,
        frame: &adaptive_bmc::frame::Frame,
        measure: &adaptive_bmc::measure::SgMeasure,
    ) -> DVec3 {
        self.known_remainder.integral(frame, measure) + self.known_lights.integral(frame, measure)
    }
}

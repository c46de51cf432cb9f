//! Importance sampling of an environment map's luminance.
//!
//! The map part of the density is piecewise constant **per pixel with respect
//! to solid angle**: pixel (i, j) is chosen with probability
//! P_ij ∝ Ȳ_ij · Ω_i, where Ω_i = (2π/W)(cos θ_i − cos θ_{i+1}) is the pixel's
//! exact solid angle (the integrated form of the usual "Y · sin θ" weight) and
//! Ȳ_ij is the mean over the pixel of the *bilinearly interpolated* luminance
//! (the texel luminance blurred with the separable kernel [1/8, 3/4, 1/8],
//! wrapping in φ and clamping in θ exactly like [`EnvMap::lookup`]). Using Ȳ
//! rather than the texel's own Y keeps f/pdf bounded next to tiny bright
//! texels (sun, downlights): the bilinear radiance there is large although the
//! texel itself may be dark. Rows are chosen by a marginal CDF, columns by the
//! row's conditional CDF (binary search). Inside the chosen pixel the
//! direction is uniform in solid angle (φ uniform, cos θ uniform within the
//! row's band), so samples cover every pixel continuously and the density
//! there is P_ij / Ω_i — no 1/sin θ pole.
//!
//! A uniform-sphere component with weight `uniform_fraction` (default 10%) is
//! mixed in so that the pdf never vanishes wherever the (bilinear) radiance
//! or the material might be non-zero.

use super::envmap::{dir_to_uv, luminance, EnvMap};
use adaptive_bmc::distribution::PiecewiseConstant1D;
use glam::DVec3;
use std::f64::consts::{PI, TAU};

/// Default weight of the uniform-sphere mixture component.
pub const DEFAULT_UNIFORM_FRACTION: f64 = 0.1;

/// Piecewise-constant luminance sampler of an [`EnvMap`] (plus a uniform floor).
#[derive(Clone, Debug)]
pub struct EnvSampler {
    width: usize,
    height: usize,
    uniform_fraction: f64,
    /// Over the H rows.
    marginal: PiecewiseConstant1D,
    /// Per row, over its W pixels.
    conditional: Vec<PiecewiseConstant1D>,
    /// Map-part density w.r.t. solid angle, per pixel (P_ij / Ω_i).
    pixel_pdf: Vec<f64>,
    /// cos θ at the H + 1 row edges (1 … −1).
    cos_edges: Vec<f64>,
}

impl EnvSampler {
    /// Builds the sampler with the default 10% uniform mixture.
    pub fn new(map: &EnvMap) -> Self {
        Self::with_uniform_fraction(map, DEFAULT_UNIFORM_FRACTION)
    }

    /// Builds the sampler; `uniform_fraction` ∈ [0, 1] is the weight of the
    /// uniform-sphere component. A map with zero total luminance is sampled
    /// uniformly.
    pub fn with_uniform_fraction(map: &EnvMap, uniform_fraction: f64) -> Self {
        assert!(
            (0.0..=1.0).contains(&uniform_fraction),
            "uniform_fraction must be in [0, 1]"
        );
        Self::from_weights(map, &pixel_mean_luminance(map), uniform_fraction)
    }

    /// The MIS-compensated sampler of pbrt-v4's image infinite light (Karlík et al. 2019): per
    /// solid angle ∝ max(Ȳ_ij − Ȳ, 0), with Ȳ_ij the pixel's bilinear-mean luminance (as in
    /// [`Self::new`]) and Ȳ the map's solid-angle-weighted mean of Ȳ_ij; no uniform floor (the
    /// BRDF strategy of the MIS combination covers the dim part). If no pixel is above the mean
    /// (a constant map) the density is uniform. Only for use together with a strategy whose pdf
    /// is positive wherever the integrand is.
    pub fn compensated(map: &EnvMap) -> Self {
        let y = pixel_mean_luminance(map);
        let (w, h) = (map.width, map.height);
        let (mut sum, mut area) = (0.0, 0.0);
        for i in 0..h {
            let om = map.pixel_solid_angle(i);
            sum += y[i * w..(i + 1) * w].iter().sum::<f64>() * om;
            area += om * w as f64;
        }
        let mean = sum / area;
        let weights: Vec<f64> = y.iter().map(|&v| (v - mean).max(0.0)).collect();
        Self::from_weights(map, &weights, 0.0)
    }

    /// The compensated sampler ([`Self::compensated`]) of the residual magnitude
    /// `|map(ω) − mean(ω)|` (per channel, at the pixel centres) against a known prior mean: the
    /// light strategy for an MIS estimate of `∫ (f − mean) p` (`abmc_env`'s correction).
    pub fn residual(map: &EnvMap, mean: impl Fn(DVec3) -> DVec3) -> Self {
        let r = EnvMap::from_dir_fn(map.width, map.height, |d| (map.lookup(d) - mean(d)).abs());
        Self::compensated(&r)
    }

    /// A sampler whose map part is ∝ `weight[i·W + j]` per solid angle in pixel (i, j) (weights
    /// ≥ 0, row-major), mixed with `uniform_fraction` of the uniform sphere; all-zero (or
    /// non-finite) weights give the uniform density.
    pub fn from_weights(map: &EnvMap, weight: &[f64], uniform_fraction: f64) -> Self {
        assert!(
            (0.0..=1.0).contains(&uniform_fraction),
            "uniform_fraction must be in [0, 1]"
        );
        let (w, h) = (map.width, map.height);
        assert_eq!(weight.len(), w * h, "one weight per pixel");
        let cos_edges: Vec<f64> = (0..=h).map(|i| (i as f64 * PI / h as f64).cos()).collect();
        // Non-finite or negative weights count as 0 (the map part is then uniform where the
        // total is 0).
        let clean = |x: f64| if x >= 0.0 { x } else { 0.0 };
        let conditional: Vec<PiecewiseConstant1D> = (0..h)
            .map(|i| {
                PiecewiseConstant1D::from_weights(
                    weight[i * w..(i + 1) * w].iter().map(|&x| clean(x)),
                )
                .expect("a row has at least one pixel and clean weights")
            })
            .collect();
        let marginal = PiecewiseConstant1D::from_weights(
            conditional
                .iter()
                .enumerate()
                .map(|(i, c)| clean(c.total() * map.pixel_solid_angle(i))),
        )
        .expect("a map has at least one row and clean weights");
        let total = marginal.total();
        let mut pixel_pdf = vec![0.0; w * h];
        let uniform_fraction = if total > 0.0 && total.is_finite() {
            for i in 0..h {
                for j in 0..w {
                    // P_ij / Ω_i = (Ȳ_ij Ω_i / total) / Ω_i
                    pixel_pdf[i * w + j] = weight[i * w + j] / total;
                }
            }
            uniform_fraction
        } else {
            1.0
        };
        Self {
            width: w,
            height: h,
            uniform_fraction,
            marginal,
            conditional,
            pixel_pdf,
            cos_edges,
        }
    }

    /// Weight of the uniform-sphere component actually used.
    pub fn uniform_fraction(&self) -> f64 {
        self.uniform_fraction
    }

    /// Draws a direction from two uniforms in [0, 1); returns it with its pdf
    /// w.r.t. solid angle (the same value [`Self::pdf`] gives).
    pub fn sample(&self, u: [f64; 2]) -> (DVec3, f64) {
        let (dir, pdf, _) = self.sample_with_uv(u);
        (dir, pdf)
    }

    /// [`Self::sample`] that also returns the direction's texture coordinates
    /// (u, v) (saves a `dir_to_uv` before [`EnvMap::lookup_uv`]).
    pub fn sample_with_uv(&self, u: [f64; 2]) -> (DVec3, f64, (f64, f64)) {
        let a = self.uniform_fraction;
        let [u0, u1] = u;
        if u0 < a {
            let z = 1.0 - 2.0 * (u0 / a);
            let dir = dir_from_cos_phi(z, TAU * u1);
            let (tu, tv) = dir_to_uv(dir);
            return (dir, self.pdf_uv(tu, tv), (tu, tv));
        }
        let u0 = ((u0 - a) / (1.0 - a)).min(ONE_MINUS_EPS);
        let (i, du) = self.marginal.sample(u0);
        let w = self.width;
        let (j, dv) = self.conditional[i].sample(u1);
        let (c0, c1) = (self.cos_edges[i], self.cos_edges[i + 1]);
        let z = (c0 + (c1 - c0) * du).clamp(-1.0, 1.0);
        let tu = (j as f64 + dv) / w as f64;
        let dir = dir_from_cos_phi(z, TAU * tu);
        let pdf = (1.0 - a) * self.pixel_pdf[i * w + j] + a / (4.0 * PI);
        (dir, pdf, (tu, z.acos() / PI))
    }

    /// Density w.r.t. solid angle of [`Self::sample`] at direction `dir`.
    pub fn pdf(&self, dir: DVec3) -> f64 {
        let (u, v) = dir_to_uv(dir);
        self.pdf_uv(u, v)
    }

    /// Density w.r.t. solid angle at texture coordinates (u, v).
    pub fn pdf_uv(&self, u: f64, v: f64) -> f64 {
        let a = self.uniform_fraction;
        let i = ((v * self.height as f64) as usize).min(self.height - 1);
        let j = ((u * self.width as f64) as usize).min(self.width - 1);
        (1.0 - a) * self.pixel_pdf[i * self.width + j] + a / (4.0 * PI)
    }

    /// Probability that a sample lands in pixel (row `i`, column `j`).
    pub fn pixel_probability(&self, i: usize, j: usize, pixel_solid_angle: f64) -> f64 {
        let a = self.uniform_fraction;
        ((1.0 - a) * self.pixel_pdf[i * self.width + j] + a / (4.0 * PI)) * pixel_solid_angle
    }
}

/// Per-pixel mean of the bilinearly interpolated luminance, Ȳ_ij (row-major):
/// the texel luminance convolved with [1/8, 3/4, 1/8] in both directions
/// (φ wraps, θ clamps to the first/last row as the bilinear lookup does).
pub fn pixel_mean_luminance(map: &EnvMap) -> Vec<f64> {
    const K: [f64; 3] = [0.125, 0.75, 0.125];
    let (w, h) = (map.width, map.height);
    let y: Vec<f64> = (0..h)
        .flat_map(|i| (0..w).map(move |j| (i, j)))
        .map(|(i, j)| luminance(map.texel(i, j)).max(0.0))
        .collect();
    // horizontal pass (wrap)
    let mut tmp = vec![0.0; w * h];
    for i in 0..h {
        for j in 0..w {
            let l = (j + w - 1) % w;
            let r = (j + 1) % w;
            tmp[i * w + j] = K[0] * y[i * w + l] + K[1] * y[i * w + j] + K[2] * y[i * w + r];
        }
    }
    // vertical pass (clamp)
    let mut out = vec![0.0; w * h];
    for i in 0..h {
        let up = i.saturating_sub(1);
        let down = (i + 1).min(h - 1);
        for j in 0..w {
            out[i * w + j] =
                K[0] * tmp[up * w + j] + K[1] * tmp[i * w + j] + K[2] * tmp[down * w + j];
        }
    }
    out
}

const ONE_MINUS_EPS: f64 = 1.0 - f64::EPSILON / 2.0;

fn dir_from_cos_phi(z: f64, phi: f64) -> DVec3 {
    let z = z.clamp(-1.0, 1.0);
    let r = (1.0 - z * z).max(0.0).sqrt();
    let (s, c) = phi.sin_cos();
    DVec3::new(r * c, r * s, z)
}

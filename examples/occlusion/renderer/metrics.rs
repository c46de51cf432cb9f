//! Per-pixel error metrics over the surface pixels (luminance, THEORY §11.1) and the relative
//! error heat map.
//!
//! `relMSE = mean((x − r)² / (r² + ε))`, `ε = 1e-2 · mean(r)²` over the surface pixels;
//! `median_rel` / `p99_rel` are quantiles of `|x − r| / r` over surface pixels with `r > 0`.

use glam::DVec3;

use crate::common::envmap::luminance;
use crate::common::hdrimage::HdrImage;

/// The error of one image against a reference.
#[derive(Clone, Copy, Debug, Default)]
pub struct Errors {
    /// RGB RMSE.
    pub rmse: f64,
    /// Relative MSE (luminance).
    pub relmse: f64,
    /// Median relative error.
    pub median_rel: f64,
    /// 99th-percentile relative error.
    pub p99_rel: f64,
    /// The share of the relMSE sum held by the 1 % of pixels with the largest terms (near 1:
    /// a few fireflies rule it).
    pub top1_share: f64,
    /// Mean luminance of the image over the reference's (the image-wide bias).
    pub mean_ratio: f64,
}

/// `ε` of the relMSE for a reference over `mask`.
pub fn epsilon(reference: &[DVec3], mask: &[bool]) -> f64 {
    let (mut s, mut c) = (0.0, 0usize);
    for (r, &m) in reference.iter().zip(mask) {
        if m {
            s += luminance(*r);
            c += 1;
        }
    }
    let mean = s / c.max(1) as f64;
    1e-2 * mean * mean
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i]
}

/// The metrics of `x` against `r` on `mask`.
pub fn errors(x: &[DVec3], r: &[DVec3], mask: &[bool]) -> Errors {
    let eps = epsilon(r, mask);
    let (mut se, mut rel, mut c) = (0.0, 0.0, 0usize);
    let (mut sum_x, mut sum_r) = (0.0, 0.0);
    let mut rels = Vec::new();
    let mut terms = Vec::new();
    for ((a, b), &m) in x.iter().zip(r).zip(mask) {
        if !m {
            continue;
        }
        c += 1;
        se += (*a - *b).length_squared() / 3.0;
        let (ya, yb) = (luminance(*a), luminance(*b));
        let t = (ya - yb).powi(2) / (yb * yb + eps);
        rel += t;
        terms.push(t);
        sum_x += ya;
        sum_r += yb;
        if yb > 0.0 {
            rels.push((ya - yb).abs() / yb);
        }
    }
    let n = c.max(1) as f64;
    terms.sort_by(|a, b| b.total_cmp(a));
    let top: f64 = terms[..terms.len().div_ceil(100)].iter().sum();
    Errors {
        top1_share: if rel > 0.0 { top / rel } else { 0.0 },
        mean_ratio: if sum_r > 0.0 { sum_x / sum_r } else { 1.0 },
        rmse: (se / n).sqrt(),
        relmse: rel / n,
        median_rel: quantile(&mut rels.clone(), 0.5),
        p99_rel: quantile(&mut rels, 0.99),
    }
}

/// The relMSE a reference's own noise contributes (`stderr²/(r² + ε)` averaged).
pub fn reference_relmse(r: &[DVec3], stderr: &[f64], mask: &[bool]) -> f64 {
    let eps = epsilon(r, mask);
    let (mut s, mut c) = (0.0, 0usize);
    for ((b, e), &m) in r.iter().zip(stderr).zip(mask) {
        if m {
            let y = luminance(*b);
            s += e * e / (y * y + eps);
            c += 1;
        }
    }
    s / c.max(1) as f64
}

/// False colour for `t ∈ [0, 1]` (dark blue → cyan → yellow → red).
fn ramp(t: f64) -> [u8; 3] {
    let stops = [
        (0.0, [20.0, 20.0, 90.0]),
        (0.33, [30.0, 170.0, 200.0]),
        (0.66, [240.0, 220.0, 40.0]),
        (1.0, [200.0, 20.0, 20.0]),
    ];
    let t = t.clamp(0.0, 1.0);
    for w in stops.windows(2) {
        let ((t0, c0), (t1, c1)) = (w[0], w[1]);
        if t <= t1 {
            let f = (t - t0) / (t1 - t0);
            return [0, 1, 2].map(|i| (c0[i] + (c1[i] - c0[i]) * f) as u8);
        }
    }
    [200, 20, 20]
}

/// The per-pixel relative error `|x − r| / (r + √ε)` (luminance) as a false-colour image on one
/// log scale for every method: 1e-3 (dark blue) … 1 (red); background pixels black.
pub fn heat_map(x: &HdrImage, r: &HdrImage, mask: &[bool]) -> image::RgbImage {
    let eps = epsilon(&r.pixels, mask).sqrt();
    let mut img = image::RgbImage::new(x.width as u32, x.height as u32);
    for (k, p) in img.pixels_mut().enumerate() {
        if !mask[k] {
            *p = image::Rgb([0, 0, 0]);
            continue;
        }
        let (a, b) = (luminance(x.pixels[k]), luminance(r.pixels[k]));
        let e = (a - b).abs() / (b + eps);
        let t = (e.max(1e-3).log10() + 3.0) / 3.0;
        *p = image::Rgb(ramp(t));
    }
    img
}

/// Coverage of per-pixel standard deviations against the reference (luminance, surface pixels):
/// the shares of `|x − r| ≤ σ` and `≤ 2σ` (a calibrated σ gives 0.683 and 0.954, less the
/// reference's own noise). Pixels with `σ = 0` count as covered only if the error is 0.
pub fn coverage(x: &[DVec3], r: &[DVec3], sigma: &[f64], mask: &[bool]) -> (f64, f64) {
    let (mut one, mut two, mut count) = (0usize, 0usize, 0usize);
    for k in 0..x.len() {
        if !mask[k] {
            continue;
        }
        let e = (luminance(x[k]) - luminance(r[k])).abs();
        count += 1;
        one += usize::from(e <= sigma[k]);
        two += usize::from(e <= 2.0 * sigma[k]);
    }
    let c = count.max(1) as f64;
    (one as f64 / c, two as f64 / c)
}

/// Per-pixel relative values `v / (Y(r) + √ε)` on surface pixels (`None` elsewhere), for the
/// common heat map ([`crate::common::heatmap`]): the true error `|Y(x) − Y(r)|` or a σ.
pub fn relative_map(v: &[f64], r: &[DVec3], mask: &[bool]) -> Vec<Option<f64>> {
    let eps = epsilon(r, mask).sqrt();
    (0..v.len())
        .map(|k| mask[k].then(|| v[k] / (luminance(r[k]) + eps)))
        .collect()
}

//! Image error metrics over linear RGB, optionally restricted to a pixel mask.
//!
//! All functions take row-major pixel slices of equal length and an optional
//! mask (`true` = pixel counted). Errors are pooled over the three channels:
//! RMSE = sqrt(mean over counted pixels and channels of (a − b)²).

use super::envmap::luminance;
use glam::DVec3;

/// Whether pixel `k` is counted under an optional mask.
pub fn in_mask(mask: Option<&[bool]>, k: usize) -> bool {
    mask.is_none_or(|m| m[k])
}

fn check(a: &[DVec3], b: &[DVec3], mask: Option<&[bool]>) {
    assert_eq!(a.len(), b.len(), "images differ in size");
    if let Some(m) = mask {
        assert_eq!(m.len(), a.len(), "mask size differs from image size");
    }
}

/// Root-mean-square error over linear RGB of the counted pixels (0 if none).
pub fn rmse(a: &[DVec3], reference: &[DVec3], mask: Option<&[bool]>) -> f64 {
    check(a, reference, mask);
    let mut sum = 0.0;
    let mut count = 0usize;
    for (k, (x, r)) in a.iter().zip(reference).enumerate() {
        if in_mask(mask, k) {
            sum += (*x - *r).length_squared();
            count += 3;
        }
    }
    if count == 0 {
        0.0
    } else {
        (sum / count as f64).sqrt()
    }
}

/// Root-mean-square of the reference's values over the counted pixels.
pub fn rms(values: &[DVec3], mask: Option<&[bool]>) -> f64 {
    rmse(values, &vec![DVec3::ZERO; values.len()], mask)
}

/// Relative RMSE: `rmse(a, reference) / rms(reference)` over the counted
/// pixels (a normalised, scale-free error; ∞ if the reference is all 0).
pub fn relative_rmse(a: &[DVec3], reference: &[DVec3], mask: Option<&[bool]>) -> f64 {
    let e = rmse(a, reference, mask);
    let s = rms(reference, mask);
    if s > 0.0 {
        e / s
    } else if e == 0.0 {
        0.0
    } else {
        f64::INFINITY
    }
}

/// Median of |a − b| over all counted pixel channels (0 if none).
pub fn median_abs_error(a: &[DVec3], reference: &[DVec3], mask: Option<&[bool]>) -> f64 {
    check(a, reference, mask);
    let mut errs: Vec<f64> = a
        .iter()
        .zip(reference)
        .enumerate()
        .filter(|(k, _)| in_mask(mask, *k))
        .flat_map(|(_, (x, r))| (*x - *r).abs().to_array())
        .collect();
    median(&mut errs)
}

/// Median of a slice (sorted in place; mean of the two middle values for an
/// even count; 0 for an empty slice).
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Fraction of `true` entries (0 for an empty mask).
pub fn mask_fraction(mask: &[bool]) -> f64 {
    if mask.is_empty() {
        0.0
    } else {
        mask.iter().filter(|&&b| b).count() as f64 / mask.len() as f64
    }
}

/// How much larger `a` is than `b`, in percent: 100·(a/b − 1) (the paper's
/// "RMSE of QMC is 6.83% higher than that of BMC").
pub fn percent_higher(a: f64, b: f64) -> f64 {
    100.0 * (a / b - 1.0)
}

/// The per-pixel error summary every study reports (THEORY §11.1), over the counted pixels, on
/// luminance `Y` (Rec. 709) except RMSE, which stays pooled over RGB for continuity with the paper:
///
/// - `rmse`: [`rmse`] over linear RGB;
/// - `relmse`: mean of (Y(x) − Y(r))² / (Y(r)² + ε) with ε = [`RELMSE_EPS_FACTOR`] · mean(Y(r))²
///   (the mean over the same pixels), so the value does not depend on the map's exposure;
/// - `median_rel`, `p99_rel`: the median and 99th percentile of |Y(x) − Y(r)| / Y(r) (a pixel whose
///   reference is black counts as 0 if the estimate is black too, else as +∞ — none of the studies'
///   maps has one).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorStats {
    /// RMSE over linear RGB.
    pub rmse: f64,
    /// relMSE on luminance.
    pub relmse: f64,
    /// Median of the relative luminance error.
    pub median_rel: f64,
    /// 99th percentile of the relative luminance error.
    pub p99_rel: f64,
}

/// ε of relMSE as a multiple of the squared mean reference luminance.
pub const RELMSE_EPS_FACTOR: f64 = 1e-2;

impl ErrorStats {
    /// The summary of `a` against `reference` over the counted pixels (all zero if none).
    pub fn of(a: &[DVec3], reference: &[DVec3], mask: Option<&[bool]>) -> Self {
        check(a, reference, mask);
        let ys: Vec<(f64, f64)> = a
            .iter()
            .zip(reference)
            .enumerate()
            .filter(|(k, _)| in_mask(mask, *k))
            .map(|(_, (x, r))| (luminance(*x), luminance(*r)))
            .collect();
        if ys.is_empty() {
            return Self::default();
        }
        let n = ys.len() as f64;
        let mean_r = ys.iter().map(|p| p.1).sum::<f64>() / n;
        let eps = RELMSE_EPS_FACTOR * mean_r * mean_r;
        let relmse = ys
            .iter()
            .map(|&(x, r)| (x - r) * (x - r) / (r * r + eps))
            .sum::<f64>()
            / n;
        let mut rel: Vec<f64> = ys.iter().map(|&(x, r)| relative_error(x, r)).collect();
        rel.sort_by(f64::total_cmp);
        Self {
            rmse: rmse(a, reference, mask),
            relmse,
            median_rel: quantile_sorted(&rel, 0.5),
            p99_rel: quantile_sorted(&rel, 0.99),
        }
    }
}

/// |x − r| / r (0 when both are 0, +∞ when only r is).
pub fn relative_error(x: f64, r: f64) -> f64 {
    let d = (x - r).abs();
    if d == 0.0 {
        0.0
    } else if r > 0.0 {
        d / r
    } else {
        f64::INFINITY
    }
}

/// Per-pixel |Y(x) − Y(r)| / Y(r) on luminance (the heat maps' quantity); `None` outside the mask.
pub fn relative_error_map(
    a: &[DVec3],
    reference: &[DVec3],
    mask: Option<&[bool]>,
) -> Vec<Option<f64>> {
    check(a, reference, mask);
    a.iter()
        .zip(reference)
        .enumerate()
        .map(|(k, (x, r))| in_mask(mask, k).then(|| relative_error(luminance(*x), luminance(*r))))
        .collect()
}

/// The `q`-quantile (q ∈ [0, 1]) of sorted values, linear interpolation between order statistics
/// (0 for an empty slice).
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let t = pos - lo as f64;
    if t == 0.0 || sorted[lo] == sorted[hi] {
        sorted[lo]
    } else {
        sorted[lo] + t * (sorted[hi] - sorted[lo])
    }
}

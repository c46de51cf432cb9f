//! Image error metrics over linear RGB, optionally restricted to a pixel mask.
//!
//! All functions take row-major pixel slices of equal length and an optional
//! mask (`true` = pixel counted). Errors are pooled over the three channels:
//! RMSE = sqrt(mean over counted pixels and channels of (a − b)²).

use glam::DVec3;

/// Whether pixel `k` is counted under an optional mask.
pub fn in_mask(mask: Option<&[bool]>, k: usize) -> bool {
    mask.map_or(true, |m| m[k])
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

//! A piecewise-constant 1D distribution over `n` bins: the CDF of non-negative bin weights,
//! sampled by inversion. The building block of environment-map and light samplers (a marginal
//! over rows, a conditional per row; lights by power, texels by power), shared by
//! [`lights`](crate::lights) and the example renderer's environment sampler.

use crate::error::{Error, Result};

/// The largest `f64` below 1.
const ONE_MINUS_EPSILON: f64 = 1.0 - f64::EPSILON / 2.0;

/// A piecewise-constant distribution over `n ≥ 1` bins with probabilities ∝ the given weights.
///
/// The CDF is the running sum of the weights in order, divided by the total, with the last
/// entry exactly 1. Weights summing to 0 or to +∞ give the uniform distribution.
///
/// # Example
/// ```
/// use adaptive_bmc::distribution::PiecewiseConstant1D;
/// let d = PiecewiseConstant1D::from_weights([1.0, 0.0, 3.0])?;
/// assert_eq!(d.total(), 4.0);
/// assert_eq!(d.probability(2), 0.75);
/// // u in [0.25, 1) lands in bin 2 (bin 1 has zero width and is never drawn).
/// let (bin, t) = d.sample(0.625);
/// assert_eq!(bin, 2);
/// assert!((t - 0.5).abs() < 1e-12);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct PiecewiseConstant1D {
    /// `n + 1` entries from 0 to 1.
    cdf: Vec<f64>,
    /// The sum of the weights.
    total: f64,
}

impl PiecewiseConstant1D {
    /// The distribution of the bin weights `weights` (in bin order).
    ///
    /// # Errors
    /// [`Error::Empty`] for no weights; [`Error::InvalidParameter`] for a negative or NaN weight.
    pub fn from_weights(weights: impl IntoIterator<Item = f64>) -> Result<Self> {
        let mut cdf = vec![0.0];
        let mut acc = 0.0;
        for w in weights {
            if !(w >= 0.0) {
                return Err(Error::InvalidParameter {
                    name: "weight",
                    value: w,
                    reason: "bin weights must be >= 0 (and not NaN)",
                });
            }
            acc += w;
            cdf.push(acc);
        }
        let n = cdf.len() - 1;
        if n == 0 {
            return Err(Error::Empty {
                what: "bin weights of a piecewise-constant distribution",
            });
        }
        if acc > 0.0 && acc.is_finite() {
            for c in &mut cdf {
                *c /= acc;
            }
        } else {
            for (k, c) in cdf.iter_mut().enumerate() {
                *c = k as f64 / n as f64;
            }
        }
        cdf[n] = 1.0;
        Ok(Self { cdf, total: acc })
    }

    /// The number of bins.
    #[must_use]
    pub fn len(&self) -> usize {
        self.cdf.len() - 1
    }

    /// Always false (a distribution has at least one bin).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The sum of the weights it was built from.
    #[must_use]
    pub fn total(&self) -> f64 {
        self.total
    }

    /// The CDF, `len() + 1` entries from 0 to 1.
    #[must_use]
    pub fn cdf(&self) -> &[f64] {
        &self.cdf
    }

    /// The probability of bin `k` (0 for `k ≥ len()`).
    #[must_use]
    pub fn probability(&self, k: usize) -> f64 {
        if k < self.len() {
            self.cdf[k + 1] - self.cdf[k]
        } else {
            0.0
        }
    }

    /// The bin `k` with `cdf[k] ≤ u < cdf[k+1]` (never a zero-width bin) and the position of `u`
    /// inside it, in `[0, 1)` (0.5 for a bin of zero width, which only the uniform fallback can
    /// not produce). `u` is clamped to `[0, 1)`.
    #[must_use]
    pub fn sample(&self, u: f64) -> (usize, f64) {
        let n = self.len();
        let u = u.clamp(0.0, ONE_MINUS_EPSILON);
        let k = self.cdf[1..].partition_point(|&c| c <= u).min(n - 1);
        let width = self.cdf[k + 1] - self.cdf[k];
        let t = if width > 0.0 {
            ((u - self.cdf[k]) / width).clamp(0.0, ONE_MINUS_EPSILON)
        } else {
            0.5
        };
        (k, t)
    }
}

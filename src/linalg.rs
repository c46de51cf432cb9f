//! Private dense linear algebra: the jittered Cholesky factor of the noisy kernel matrix and the
//! triangular solves the quadrature needs. nalgebra stays inside this module.

use glam::DVec3;

use crate::error::{Error, Result};
use crate::kernel::Kernel;

/// How the builder regularises a numerically singular `Q = K + σn² I`.
///
/// If Cholesky fails, an extra diagonal `jitter · σf²` is added, starting at `initial` and
/// multiplied by `growth` until the factorisation succeeds or `max` is exceeded
/// ([`Error::NotPositiveDefinite`]). The extra jitter actually applied is reported by the built
/// plan, never silent.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct JitterPolicy {
    /// First extra diagonal tried, relative to the signal variance.
    pub initial: f64,
    /// Largest extra diagonal tried, relative to the signal variance.
    pub max: f64,
    /// Factor between consecutive attempts (> 1).
    pub growth: f64,
}

impl Default for JitterPolicy {
    /// `initial = 1e-10`, `max = 1e-4`, `growth = 10`.
    fn default() -> Self {
        Self {
            initial: 1e-10,
            max: 1e-4,
            growth: 10.0,
        }
    }
}

impl JitterPolicy {
    /// Never add jitter: a failed factorisation is an error at once.
    #[must_use]
    pub fn none() -> Self {
        Self {
            initial: 0.0,
            max: 0.0,
            growth: 10.0,
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !ok(self.initial) {
            return Err(Error::InvalidParameter {
                name: "jitter.initial",
                value: self.initial,
                reason: "must be finite and >= 0",
            });
        }
        if !ok(self.max) {
            return Err(Error::InvalidParameter {
                name: "jitter.max",
                value: self.max,
                reason: "must be finite and >= 0",
            });
        }
        if !(self.growth.is_finite() && self.growth > 1.0) {
            return Err(Error::InvalidParameter {
                name: "jitter.growth",
                value: self.growth,
                reason: "must be finite and > 1",
            });
        }
        Ok(())
    }
}

/// A lower-triangular Cholesky factor `L` (row-major, full square storage) with `Q = L Lᵀ`.
///
/// The leading `m × m` block of `L` is the factor of the leading block of `Q`, so one factor of
/// the joint matrix of all levels serves every level (THEORY §4.4).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub(crate) struct LowerFactor {
    n: usize,
    data: Vec<f64>,
}

impl LowerFactor {
    /// Factors `gram + diag·I` (row-major, symmetric), applying the jitter policy; returns the
    /// factor and the extra diagonal that was added (absolute).
    pub(crate) fn factor(
        gram: &[f64],
        n: usize,
        diag: f64,
        scale: f64,
        policy: &JitterPolicy,
    ) -> Result<(Self, f64)> {
        debug_assert_eq!(gram.len(), n * n);
        let mut extra = 0.0;
        loop {
            let m = nalgebra::DMatrix::from_fn(n, n, |i, j| {
                gram[i * n + j] + if i == j { diag + extra } else { 0.0 }
            });
            if let Some(ch) = m.cholesky() {
                let l = ch.l();
                let mut data = vec![0.0; n * n];
                for i in 0..n {
                    for j in 0..=i {
                        data[i * n + j] = l[(i, j)];
                    }
                }
                if data.iter().all(|v| v.is_finite()) {
                    return Ok((Self { n, data }, extra));
                }
            }
            let next = if extra == 0.0 {
                policy.initial * scale
            } else {
                extra * policy.growth
            };
            if next <= 0.0 || next > policy.max * scale * (1.0 + 1e-12) {
                return Err(Error::NotPositiveDefinite {
                    jitter: if extra > 0.0 { extra / scale } else { 0.0 },
                });
            }
            extra = next;
        }
    }

    #[inline]
    fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.n..i * self.n + i + 1]
    }

    /// Forward substitution `L[..m, ..m] y = b` with `m = b.len()`, in place, assuming rows
    /// `..start` are already solved (their entries of `b` hold `y`): this is the level-by-level
    /// reuse — extending a solve to the next level costs only the new rows.
    pub(crate) fn forward_from(&self, b: &mut [f64], start: usize) {
        let m = b.len();
        debug_assert!(m <= self.n && start <= m);
        for i in start..m {
            let row = self.row(i);
            let s: f64 = row[..i].iter().zip(&b[..i]).map(|(l, y)| l * y).sum();
            b[i] = (b[i] - s) / row[i];
        }
    }

    /// [`forward_from`](Self::forward_from)`(b, 0)` for three right-hand sides at once (one pass
    /// over `L`), returning `‖L⁻¹ b‖²` per channel; `b` is overwritten by the solution.
    pub(crate) fn forward_rgb_norm2(&self, b: &mut [glam::DVec3]) -> glam::DVec3 {
        let m = b.len();
        debug_assert!(m <= self.n);
        let mut norm2 = glam::DVec3::ZERO;
        for i in 0..m {
            let row = self.row(i);
            let s: glam::DVec3 = row[..i].iter().zip(&b[..i]).map(|(&l, &y)| l * y).sum();
            let y = (b[i] - s) / row[i];
            b[i] = y;
            norm2 += y * y;
        }
        norm2
    }

    /// `‖L[..m, ..m]⁻¹ b‖²` for one right-hand side (`m = b.len()`, `b` overwritten by the
    /// solution): the forward substitution with each row's dot product split over four
    /// accumulators, so that the multiply-adds are not one dependent chain (the luminance-only
    /// calibrated σ, [`crate::calibration::Calibrator::calibrate_luminance`]).
    pub(crate) fn forward_norm2(&self, b: &mut [f64]) -> f64 {
        let m = b.len();
        debug_assert!(m <= self.n);
        let mut norm2 = 0.0;
        for i in 0..m {
            let row = self.row(i);
            let (done, rest) = b.split_at_mut(i);
            let mut acc = [0.0f64; 4];
            let (l4, lt) = row[..i].split_at(i - i % 4);
            let (y4, yt) = done.split_at(i - i % 4);
            for (l, y) in l4.chunks_exact(4).zip(y4.chunks_exact(4)) {
                for k in 0..4 {
                    acc[k] += l[k] * y[k];
                }
            }
            let tail: f64 = lt.iter().zip(yt).map(|(l, y)| l * y).sum();
            let s = (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail;
            let y = (rest[0] - s) / row[i];
            rest[0] = y;
            norm2 += y * y;
        }
        norm2
    }

    /// Backward substitution `L[..m, ..m]ᵀ x = b` with `m = b.len()`, in place.
    pub(crate) fn backward(&self, b: &mut [f64]) {
        let m = b.len();
        debug_assert!(m <= self.n);
        for i in (0..m).rev() {
            let row = self.row(i);
            let xi = b[i] / row[i];
            b[i] = xi;
            for (bk, l) in b[..i].iter_mut().zip(&row[..i]) {
                *bk -= l * xi;
            }
        }
    }

    /// The solution of `Q[..m, ..m] x = b` with `m = b.len()` (forward, then backward
    /// substitution).
    pub(crate) fn solve(&self, b: &[f64]) -> Vec<f64> {
        let mut x = b.to_vec();
        self.forward_from(&mut x, 0);
        self.backward(&mut x);
        x
    }

    /// `log det` of the leading `m × m` block of `Q = L Lᵀ`.
    pub(crate) fn log_det(&self, m: usize) -> f64 {
        (0..m).map(|i| 2.0 * self.data[i * self.n + i].ln()).sum()
    }

    /// Bytes held by the factor.
    pub(crate) fn bytes(&self) -> usize {
        self.data.len() * std::mem::size_of::<f64>()
    }
}

/// The solution of the small symmetric positive-definite system `a x = b` (`a` row-major
/// `n × n`) by Cholesky, without jitter; `None` if `a` is not numerically positive definite.
pub(crate) fn solve_spd(a: &[f64], n: usize, b: &[f64]) -> Option<Vec<f64>> {
    debug_assert_eq!(b.len(), n);
    let (factor, _) = LowerFactor::factor(a, n, 0.0, 1.0, &JitterPolicy::none()).ok()?;
    Some(factor.solve(b))
}

/// The kernel (Gram) matrix `K_ij = k(x_i, x_j)` of `directions`, row-major and symmetric.
pub(crate) fn gram_matrix<K: Kernel + ?Sized>(kernel: &K, directions: &[DVec3]) -> Vec<f64> {
    let n = directions.len();
    let mut gram = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let k = kernel.eval(directions[i], directions[j]);
            gram[i * n + j] = k;
            gram[j * n + i] = k;
        }
    }
    gram
}

/// The 2-norm condition number of a symmetric positive-definite matrix (row-major), from its
/// eigenvalues.
pub(crate) fn condition_number(gram: &[f64], n: usize) -> f64 {
    let m = nalgebra::DMatrix::from_row_slice(n, n, gram);
    let eig = nalgebra::SymmetricEigen::new(m);
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for &v in eig.eigenvalues.iter() {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo <= 0.0 {
        f64::INFINITY
    } else {
        hi / lo
    }
}

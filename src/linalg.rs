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
#[derive(Clone, Debug)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub(crate) struct LowerFactor {
    n: usize,
    data: Vec<f64>,
    /// `L⁻¹` in row blocks for the calibrated σ ([`inverse_norm2`](Self::inverse_norm2)),
    /// computed on first use (not serialised, not compared).
    #[cfg_attr(feature = "serde", serde(skip))]
    inverse: std::sync::OnceLock<InverseBlocks>,
}

impl PartialEq for LowerFactor {
    fn eq(&self, other: &Self) -> bool {
        self.n == other.n && self.data == other.data
    }
}

/// Rows per block of [`InverseBlocks`]: eight f64 accumulators stay in registers.
const INV_BLOCK: usize = 8;

/// The inverse `M = L⁻¹` of a lower-triangular factor, stored for a dense mat-vec without a
/// dependency chain: row block `b` (rows `8b..8b+8`) holds, for each column `j < 8(b+1)`, the
/// eight entries `M[8b..8b+8, j]` contiguously (zeros above the diagonal and below row `n`).
/// The leading `m × m` block of `M` is the inverse of the leading block of `L`, so one `M`
/// serves every level.
#[derive(Clone, Debug, Default)]
struct InverseBlocks {
    /// The order of `M`.
    n: usize,
    data: Vec<f64>,
    /// `Mᵀ` in the same layout, for `Mᵀ ẑ`: column block `c` (columns `8c..8c+8`) holds, for
    /// each row `i` from `8c` to `n`, the eight entries `M[i, 8c..8c+8]` contiguously (zeros
    /// above the diagonal), so that the eight sums of a column block stay in registers.
    cols: Vec<f64>,
}

impl InverseBlocks {
    fn of(l: &LowerFactor) -> Self {
        let n = l.n;
        // Column j of M solves L x = e_j (x_i = 0 for i < j).
        let mut m = vec![0.0; n * n];
        let mut x = vec![0.0; n];
        for j in 0..n {
            x[j] = 1.0 / l.data[j * n + j];
            for i in j + 1..n {
                let row = l.row(i);
                let s: f64 = row[j..i].iter().zip(&x[j..i]).map(|(a, b)| a * b).sum();
                x[i] = -s / row[i];
            }
            for i in j..n {
                m[i * n + j] = x[i];
            }
        }
        let blocks = n.div_ceil(INV_BLOCK);
        let mut data = Vec::with_capacity(INV_BLOCK * INV_BLOCK * blocks * (blocks + 1) / 2);
        for b in 0..blocks {
            for j in 0..(b + 1) * INV_BLOCK {
                for k in 0..INV_BLOCK {
                    let i = b * INV_BLOCK + k;
                    data.push(if i < n && j <= i { m[i * n + j] } else { 0.0 });
                }
            }
        }
        let mut cols = Vec::with_capacity(data.len());
        for c in 0..blocks {
            for i in c * INV_BLOCK..n {
                for k in 0..INV_BLOCK {
                    let j = c * INV_BLOCK + k;
                    cols.push(if j < n && j <= i { m[i * n + j] } else { 0.0 });
                }
            }
        }
        Self { n, data, cols }
    }
}

/// The Cholesky factor of the symmetric row-major `a` (`n × n`, only its lower triangle read), in
/// place: on success `a` holds `L` (row-major, zeros above the diagonal, every entry finite) and
/// the result is `true`; `false` if a pivot is not positive and finite. Row-oriented (`L_ij` is a
/// dot product of the rows `i` and `j` already factored, in four independent accumulators so that
/// it vectorises), without nalgebra's copies to and from a column-major matrix (the factor is
/// the per-pixel solve of [`crate::visibility`]; `benches/visibility.rs` counts it).
///
/// Rows are factored [`ROW_BLOCK`] at a time: their entries left of the block's diagonal
/// sub-block need only rows already finished, so the block's dot products with one such row run
/// side by side and share its loads; each entry is still the same dot product, summed in the
/// same order, so `L` is bit-for-bit that of the row-by-row loop.
fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    debug_assert_eq!(a.len(), n * n);
    let mut i0 = 0;
    while i0 < n {
        let rows = ROW_BLOCK.min(n - i0);
        let (done, block) = a.split_at_mut(i0 * n);
        if rows == ROW_BLOCK {
            for j in 0..i0 {
                let (row_j, l_jj) = (&done[j * n..j * n + j], done[j * n + j]);
                let s = dot_rows(block, n, row_j);
                for (k, s) in s.iter().enumerate() {
                    let l = (block[k * n + j] - s) / l_jj;
                    if !l.is_finite() {
                        return false;
                    }
                    block[k * n + j] = l;
                }
            }
        } else {
            for k in 0..rows {
                for j in 0..i0 {
                    let s = dot(&block[k * n..k * n + j], &done[j * n..j * n + j]);
                    let l = (block[k * n + j] - s) / done[j * n + j];
                    if !l.is_finite() {
                        return false;
                    }
                    block[k * n + j] = l;
                }
            }
        }
        // The diagonal sub-block, row by row.
        for k in 0..rows {
            let i = i0 + k;
            for j in i0..=i {
                let kj = j - i0;
                let s = dot(&block[k * n..k * n + j], &block[kj * n..kj * n + j]);
                let v = block[k * n + j] - s;
                if i == j {
                    if !(v > 0.0 && v.is_finite()) {
                        return false;
                    }
                    block[k * n + j] = v.sqrt();
                } else {
                    let l = v / block[kj * n + j];
                    if !l.is_finite() {
                        return false;
                    }
                    block[k * n + j] = l;
                }
            }
            block[k * n + i + 1..(k + 1) * n].fill(0.0);
        }
        i0 += rows;
    }
    true
}

/// Rows of `Lᵀ` per panel of [`cholesky_panels`].
const PANEL: usize = 4;

/// The Cholesky factor of the symmetric row-major `a` in place, with the contract of
/// [`cholesky_in_place`] (on success `L` row-major, zeros above the diagonal, every entry
/// finite; `false` if a pivot is not positive and finite), but only the **upper** triangle
/// read. Right-looking, on `U = Lᵀ` (row `i` of `U` is column `i` of `L`, contiguous): the
/// [`PANEL`] rows of a panel are factored one after another, then every later row of the
/// trailing triangle is updated by all of them in one contiguous pass, `PANEL` multiply-adds per
/// load and store, so the `n³/6` multiply-adds run in long vectorised loops (AVX2/FMA where the
/// CPU has them, detected once). This is the per-pixel factorisation of [`crate::visibility`]
/// (`benches/visibility.rs` counts it). It is as accurate as `cholesky_in_place` (both are the
/// textbook algorithm, backward stable) but not the same bits: another summation order, a
/// reciprocal of the pivot instead of a division, and FMA. The deterministic builders (plans,
/// the design tables that regenerate bit for bit) keep `cholesky_in_place`.
pub(crate) fn cholesky_panels(a: &mut [f64], n: usize) -> bool {
    #[cfg(target_arch = "x86_64")]
    if crate::hemisphere::has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { cholesky_panels_avx2(a, n) };
    }
    cholesky_panels_impl::<false>(a, n)
}

/// [`cholesky_panels_impl`] compiled for AVX2 and FMA (callable only where the CPU has them).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn cholesky_panels_avx2(a: &mut [f64], n: usize) -> bool {
    cholesky_panels_impl::<true>(a, n)
}

/// `x ← x − Σ_k f_k y_k` over whole 4-lane chunks, in AVX2 registers with FMA (the same
/// products, fused, in the same order as the portable loop of [`cholesky_panels_impl`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn rank4_update_fma(x: &mut [[f64; 4]], f: [f64; 4], y: [&[[f64; 4]]; 4]) {
    use std::arch::x86_64::{_mm256_fnmadd_pd, _mm256_loadu_pd, _mm256_set1_pd, _mm256_storeu_pd};
    let m = x.len();
    let (y0, y1, y2, y3) = (&y[0][..m], &y[1][..m], &y[2][..m], &y[3][..m]);
    let (f0, f1, f2, f3) = (
        _mm256_set1_pd(f[0]),
        _mm256_set1_pd(f[1]),
        _mm256_set1_pd(f[2]),
        _mm256_set1_pd(f[3]),
    );
    for k in 0..m {
        // SAFETY: every operand is one `[f64; 4]` (32 readable or writable bytes); the loads and
        // the store are unaligned.
        #[allow(unsafe_code)]
        unsafe {
            let mut v = _mm256_loadu_pd(x[k].as_ptr());
            v = _mm256_fnmadd_pd(f0, _mm256_loadu_pd(y0[k].as_ptr()), v);
            v = _mm256_fnmadd_pd(f1, _mm256_loadu_pd(y1[k].as_ptr()), v);
            v = _mm256_fnmadd_pd(f2, _mm256_loadu_pd(y2[k].as_ptr()), v);
            v = _mm256_fnmadd_pd(f3, _mm256_loadu_pd(y3[k].as_ptr()), v);
            _mm256_storeu_pd(x[k].as_mut_ptr(), v);
        }
    }
}

/// `acc − f x`, fused where `FMA` (only inside a function compiled with the `fma` feature:
/// elsewhere `mul_add` is a libm call).
#[inline(always)]
fn mul_sub<const FMA: bool>(acc: f64, f: f64, x: f64) -> f64 {
    if FMA {
        (-f).mul_add(x, acc)
    } else {
        acc - f * x
    }
}

/// The body of [`cholesky_panels`]. `U` is kept in a copy of `a` whose rows are padded to a
/// multiple of four columns (zeros), as `[f64; 4]` chunks, and every row update runs over whole
/// chunks from the one holding its first column: the entries it also touches left of that column
/// lie in the lower triangle, which the algorithm never reads (the result's lower triangle is
/// written from `U` at the end), so no update has a scalar remainder.
#[inline(always)]
fn cholesky_panels_impl<const FMA: bool>(a: &mut [f64], n: usize) -> bool {
    debug_assert_eq!(a.len(), n * n);
    let c = n.div_ceil(4);
    // Each row of `a`, then zeros to the chunk boundary (no zero-filled allocation to copy over).
    let mut flat: Vec<f64> = Vec::with_capacity(4 * n * c);
    for src in a.chunks_exact(n) {
        flat.extend_from_slice(src);
        flat.resize(flat.len() + 4 * c - n, 0.0);
    }
    let (chunks, _) = flat.as_chunks_mut::<4>();
    let u = chunks;
    let mut j0 = 0;
    while j0 < n {
        let b = PANEL.min(n - j0);
        let first = j0 / 4;
        // The panel's rows: pivot, scale, then update the panel's later rows.
        for j in j0..j0 + b {
            let (head, tail) = u.split_at_mut((j + 1) * c);
            let uj = head[j * c..].as_flattened_mut();
            let d = uj[j];
            if !(d > 0.0 && d.is_finite()) {
                return false;
            }
            let d = d.sqrt();
            let r = 1.0 / d;
            uj[j] = d;
            let mut finite = true;
            for v in &mut uj[j + 1..] {
                *v *= r;
                finite &= v.is_finite();
            }
            if !finite {
                return false;
            }
            let uj = &head[j * c + first..];
            for i in j + 1..j0 + b {
                let f = uj[i / 4 - first][i % 4];
                let ui = &mut tail[(i - j - 1) * c + first..(i - j) * c];
                for (x, y) in ui.iter_mut().zip(uj) {
                    for k in 0..4 {
                        x[k] = mul_sub::<FMA>(x[k], f, y[k]);
                    }
                }
            }
        }
        // The trailing rows by all four panel rows at once (a partial panel is the last one:
        // nothing trails it).
        if b == PANEL && j0 + b < n {
            let (head, tail) = u.split_at_mut((j0 + b) * c);
            let p = &head[j0 * c..];
            let (p0, p1, p2, p3) = (&p[..c], &p[c..2 * c], &p[2 * c..3 * c], &p[3 * c..4 * c]);
            for (t, ui) in tail.chunks_exact_mut(c).enumerate() {
                let i = j0 + b + t;
                let (q, l) = (i / 4, i % 4);
                let f = [p0[q][l], p1[q][l], p2[q][l], p3[q][l]];
                let y = [&p0[q..], &p1[q..], &p2[q..], &p3[q..]];
                #[cfg(target_arch = "x86_64")]
                if FMA {
                    // SAFETY: `FMA` is only set by `cholesky_panels_avx2`, which runs only where
                    // the CPU has AVX2 and FMA.
                    #[allow(unsafe_code)]
                    unsafe {
                        rank4_update_fma(&mut ui[q..], f, y);
                    }
                    continue;
                }
                for (k, x) in ui[q..].iter_mut().enumerate() {
                    for lane in 0..4 {
                        let v = mul_sub::<FMA>(x[lane], f[0], y[0][k][lane]);
                        let v = mul_sub::<FMA>(v, f[1], y[1][k][lane]);
                        let v = mul_sub::<FMA>(v, f[2], y[2][k][lane]);
                        x[lane] = mul_sub::<FMA>(v, f[3], y[3][k][lane]);
                    }
                }
            }
        }
        j0 += b;
    }
    // L = Uᵀ, zeros above the diagonal.
    let u = u.as_flattened();
    let stride = 4 * c;
    for (i, row) in a.chunks_exact_mut(n).enumerate() {
        let (lower, upper) = row.split_at_mut(i + 1);
        for (j, l) in lower.iter_mut().enumerate() {
            *l = u[j * stride + i];
        }
        upper.fill(0.0);
    }
    true
}

/// Rows factored together by [`cholesky_in_place`].
const ROW_BLOCK: usize = 4;

/// `Σ_k a_k b_k` in four independent accumulators (equal lengths).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (ca, ra) = a.as_chunks::<4>();
    let (cb, rb) = b.as_chunks::<4>();
    for (x, y) in ca.iter().zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// [`dot`] of the first `b.len()` entries of each of the four rows of `rows` (row-major, `n`
/// wide) with `b`, side by side (one load of `b` per four products): each result is bit for bit
/// `dot(row, b)`.
#[inline]
fn dot_rows(rows: &[f64], n: usize, b: &[f64]) -> [f64; ROW_BLOCK] {
    let m = b.len();
    let (r0, r1, r2, r3) = (
        &rows[..m],
        &rows[n..n + m],
        &rows[2 * n..2 * n + m],
        &rows[3 * n..3 * n + m],
    );
    let (cb, tb) = b.as_chunks::<4>();
    let ((c0, t0), (c1, t1), (c2, t2), (c3, t3)) = (
        r0.as_chunks::<4>(),
        r1.as_chunks::<4>(),
        r2.as_chunks::<4>(),
        r3.as_chunks::<4>(),
    );
    let (mut a0, mut a1, mut a2, mut a3) = ([0.0f64; 4], [0.0f64; 4], [0.0f64; 4], [0.0f64; 4]);
    for ((((y, x0), x1), x2), x3) in cb.iter().zip(c0).zip(c1).zip(c2).zip(c3) {
        for k in 0..4 {
            a0[k] += x0[k] * y[k];
            a1[k] += x1[k] * y[k];
            a2[k] += x2[k] * y[k];
            a3[k] += x3[k] * y[k];
        }
    }
    let tail = |t: &[f64]| -> f64 { t.iter().zip(tb).map(|(x, y)| x * y).sum() };
    let total = |a: [f64; 4], t: &[f64]| (a[0] + a[1]) + (a[2] + a[3]) + tail(t);
    [total(a0, t0), total(a1, t1), total(a2, t2), total(a3, t3)]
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
        Self::factor_with(gram, n, diag, scale, policy, cholesky_in_place)
    }

    /// [`factor`](Self::factor) by a given in-place Cholesky: [`cholesky_in_place`] (reads the
    /// lower triangle) or [`cholesky_panels`] (the render-time per-pixel factorisation: faster,
    /// as accurate, not the same bits; reads the upper triangle).
    pub(crate) fn factor_with(
        gram: &[f64],
        n: usize,
        diag: f64,
        scale: f64,
        policy: &JitterPolicy,
        cholesky: fn(&mut [f64], usize) -> bool,
    ) -> Result<(Self, f64)> {
        debug_assert_eq!(gram.len(), n * n);
        let mut extra = 0.0;
        let mut data = Vec::with_capacity(n * n);
        loop {
            data.clear();
            data.extend_from_slice(gram);
            for i in 0..n {
                data[i * n + i] += diag + extra;
            }
            if cholesky(&mut data, n) {
                let inverse = std::sync::OnceLock::new();
                return Ok((Self { n, data, inverse }, extra));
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

    /// `‖L[..m, ..m]⁻¹ r_c‖²` for `C` right-hand sides at once, `r_{j,c} = residual(j)[c]`,
    /// `j < m`: a dense mat-vec with the precomputed inverse factor (computed on the first
    /// call, `n³/6` multiply-adds, and kept), row block by row block with eight independent
    /// accumulators per right-hand side, so that the `C m²/2` multiply-adds vectorise instead
    /// of forming the forward substitution's dependent chain (the calibrated σ,
    /// [`crate::calibration`]). Each residual is evaluated once, in order.
    pub(crate) fn inverse_norm2<const C: usize>(
        &self,
        m: usize,
        residual: impl FnMut(usize) -> [f64; C],
    ) -> [f64; C] {
        debug_assert!(m <= self.n);
        let inv = self.inverse();
        RESIDUALS.with_borrow_mut(|rs| {
            if rs.len() < m * C {
                rs.resize(m * C, 0.0);
            }
            inv.norm2(&mut rs[..m * C], m, residual)
        })
    }
}

thread_local! {
    /// Scratch for the residuals of [`LowerFactor::inverse_norm2`] (grows, never shrinks).
    static RESIDUALS: std::cell::RefCell<Vec<f64>> = const { std::cell::RefCell::new(Vec::new()) };
}

impl InverseBlocks {
    /// The row blocks covering rows `..m` with their column counts: `(b, cols, block)`,
    /// `block[j]` = the eight entries `M[8b..8b+8, j]`, `j < cols = min(8(b+1), m)`.
    fn blocks(&self, m: usize) -> impl Iterator<Item = (usize, &[[f64; INV_BLOCK]])> {
        let mut start = 0;
        (0..m.div_ceil(INV_BLOCK)).map(move |b| {
            let cols = ((b + 1) * INV_BLOCK).min(m);
            let (block, _) = self.data[start..start + cols * INV_BLOCK].as_chunks::<INV_BLOCK>();
            start += (b + 1) * INV_BLOCK * INV_BLOCK;
            (b, block)
        })
    }

    /// `out[i] = (M z)_i` for `start ≤ i < m = z.len()`.
    fn mul_rows(&self, z: &[f64], out: &mut [f64], start: usize) {
        let m = z.len();
        for (b, block) in self.blocks(m) {
            let rows = b * INV_BLOCK..((b + 1) * INV_BLOCK).min(m);
            if rows.end <= start {
                continue;
            }
            let acc = combine8(block, z);
            let lo = rows.start.max(start);
            out[lo..rows.end].copy_from_slice(&acc[lo - rows.start..rows.len()]);
        }
    }

    /// `w = Mᵀ ẑ` over the leading `m = zhat.len()` rows and columns, column block by column
    /// block: `w[8c..8c+8] = Σ_{8c ≤ i < m} M[i, 8c..8c+8] ẑ_i`, eight independent
    /// accumulators in registers (the same products, summed in the same order of `i`, as the
    /// row-block traversal this replaces; only exact zeros are left out).
    fn mul_transposed(&self, zhat: &[f64], w: &mut Vec<f64>) {
        let m = zhat.len();
        w.clear();
        w.resize(m, 0.0);
        let n = self.n;
        let mut start = 0;
        for c in 0..m.div_ceil(INV_BLOCK) {
            let first = c * INV_BLOCK;
            let len = (n - first) * INV_BLOCK;
            let (block, _) = self.cols[start..start + len].as_chunks::<INV_BLOCK>();
            start += len;
            let acc = combine8(block, &zhat[first..]);
            let end = (first + INV_BLOCK).min(m);
            w[first..end].copy_from_slice(&acc[..end - first]);
        }
    }

    /// The kernel of [`LowerFactor::inverse_norm2`], `rs` (length `C m`) as scratch.
    fn norm2<const C: usize>(
        &self,
        rs: &mut [f64],
        m: usize,
        mut residual: impl FnMut(usize) -> [f64; C],
    ) -> [f64; C] {
        for (j, r) in rs.as_chunks_mut::<C>().0.iter_mut().enumerate() {
            *r = residual(j);
        }
        let rs = rs.as_chunks::<C>().0;
        let mut norm2 = [0.0; C];
        for (b, block) in self.blocks(m) {
            let cols = block.len();
            let mut acc = [[0.0f64; INV_BLOCK]; C];
            for (col, rj) in block.iter().zip(&rs[..cols]) {
                for c in 0..C {
                    for k in 0..INV_BLOCK {
                        acc[c][k] += col[k] * rj[c];
                    }
                }
            }
            let rows = cols - b * INV_BLOCK;
            for c in 0..C {
                norm2[c] += acc[c][..rows].iter().map(|y| y * y).sum::<f64>();
            }
        }
        norm2
    }
}

#[cfg(test)]
pub(crate) mod inverse_blocks_tests {
    use super::*;

    /// `n` directions on a golden-angle spiral over the upper hemisphere (the test matrices'
    /// points).
    pub(crate) fn spiral(n: usize) -> Vec<DVec3> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 2.399_963;
                let z = 1.0 - (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                DVec3::new(r * t.cos(), r * t.sin(), z)
            })
            .collect()
    }

    /// `Mᵀ ẑ` by the column blocks against the plain sum over the row-block layout in increasing
    /// row order (what the row-block traversal computed), with `==`, and against the backward
    /// substitution `Lᵀ w = ẑ`, for orders around the block size and every leading block size.
    #[test]
    fn unwhiten_matches_row_order_sum_and_backward_substitution() {
        for n in [1usize, 5, 8, 9, 16, 23, 40, 81] {
            let x = spiral(n);
            let mut gram = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    gram[i * n + j] = (3.0 * (x[i].dot(x[j]) - 1.0)).exp();
                }
            }
            let (l, _) = LowerFactor::factor(&gram, n, 1e-8, 1.0, &JitterPolicy::none()).unwrap();
            let inv = l.inverse();
            // M[i, j] from the row-block layout (which stores columns j < 8(b+1) only).
            let entry = |i: usize, j: usize| {
                let b = i / INV_BLOCK;
                if j >= (b + 1) * INV_BLOCK {
                    return 0.0;
                }
                inv.data[INV_BLOCK * INV_BLOCK * b * (b + 1) / 2 + j * INV_BLOCK + i % INV_BLOCK]
            };
            for m in 1..=n {
                let zhat: Vec<f64> = (0..m).map(|i| ((i * 7 % 11) as f64 - 5.0) / 3.0).collect();
                let mut w = Vec::new();
                l.unwhiten(&zhat, &mut w);
                let mut back = zhat.clone();
                l.backward(&mut back);
                let scale = back.iter().map(|v| v.abs()).fold(0.0, f64::max);
                for j in 0..m {
                    let mut want = 0.0;
                    for (i, &z) in zhat.iter().enumerate() {
                        want += entry(i, j) * z;
                    }
                    assert!(
                        (w[j] - back[j]).abs() <= 1e-9 * scale,
                        "n = {n}, m = {m}, w[{j}] {} back {} want {want}",
                        w[j],
                        back[j]
                    );
                    assert_eq!(w[j], want, "n = {n}, m = {m}, w[{j}]");
                }
            }
        }
    }
}

/// `Σ_j block[j] z_j` over `j < min(len)`, in increasing `j` per lane, two entries per
/// iteration (the loop overhead halved; the same sums in the same order as one at a time).
#[inline(always)]
fn combine8(block: &[[f64; INV_BLOCK]], z: &[f64]) -> [f64; INV_BLOCK] {
    let len = block.len().min(z.len());
    let (pairs, rest) = block[..len].as_chunks::<2>();
    let (zpairs, zrest) = z[..len].as_chunks::<2>();
    let mut acc = [0.0f64; INV_BLOCK];
    for ([c0, c1], &[z0, z1]) in pairs.iter().zip(zpairs) {
        for k in 0..INV_BLOCK {
            acc[k] += c0[k] * z0;
        }
        for k in 0..INV_BLOCK {
            acc[k] += c1[k] * z1;
        }
    }
    for (c, &zj) in rest.iter().zip(zrest) {
        for k in 0..INV_BLOCK {
            acc[k] += c[k] * zj;
        }
    }
    acc
}

impl LowerFactor {
    /// The inverse factor, computed on first use.
    fn inverse(&self) -> &InverseBlocks {
        self.inverse.get_or_init(|| InverseBlocks::of(self))
    }

    /// Rows `start..m` of the whitened `ẑ = L[..m, ..m]⁻¹ z`, `m = z.len()`, into
    /// `zhat[start..m]` (rows `..start` are left as they are: the level-by-level reuse). A dense
    /// mat-vec with the inverse factor, eight rows at a time with independent accumulators, so
    /// that it vectorises (the forward substitution is a chain of dependent dot products).
    pub(crate) fn whiten_from(&self, z: &[f64], zhat: &mut [f64], start: usize) {
        debug_assert!(z.len() <= self.n && zhat.len() >= z.len() && start <= z.len());
        self.inverse().mul_rows(z, zhat, start);
    }

    /// `w = L[..m, ..m]⁻ᵀ ẑ` with `m = zhat.len()`, into `w` (resized to `m`): with
    /// [`whiten_from`](Self::whiten_from), `w = Q[..m, ..m]⁻¹ z`. A dense mat-vec with the
    /// inverse factor (eight-entry column dot products).
    pub(crate) fn unwhiten(&self, zhat: &[f64], w: &mut Vec<f64>) {
        debug_assert!(zhat.len() <= self.n);
        self.inverse().mul_transposed(zhat, w);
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

#[cfg(test)]
mod tests {
    use super::inverse_blocks_tests::spiral;
    use super::*;

    /// The in-place factor against nalgebra's on kernel matrices of several sizes (with the
    /// diagonal added), entry by entry, and a failure on an indefinite matrix.
    #[test]
    fn in_place_cholesky_matches_nalgebra() {
        for n in [1usize, 2, 3, 4, 5, 7, 8, 9, 13, 40, 81] {
            let x = spiral(n);
            let mut a = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    a[i * n + j] =
                        (4.0 * (x[i].dot(x[j]) - 1.0)).exp() + if i == j { 0.01 } else { 0.0 };
                }
            }
            let reference = nalgebra::DMatrix::from_row_slice(n, n, &a)
                .cholesky()
                .unwrap()
                .l();
            let mut l = a.clone();
            assert!(cholesky_in_place(&mut l, n));
            for i in 0..n {
                for j in 0..n {
                    let d = (l[i * n + j] - reference[(i, j)]).abs();
                    assert!(d < 1e-12, "n = {n}, L[{i},{j}] off by {d}");
                }
            }
            // Bit for bit the row-by-row loop (the blocked rows change no sum's order).
            let mut rowwise = a.clone();
            for i in 0..n {
                for j in 0..=i {
                    let s = dot(&rowwise[i * n..i * n + j], &rowwise[j * n..j * n + j]);
                    let v = rowwise[i * n + j] - s;
                    rowwise[i * n + j] = if i == j {
                        v.sqrt()
                    } else {
                        v / rowwise[j * n + j]
                    };
                }
                rowwise[i * n + i + 1..(i + 1) * n].fill(0.0);
            }
            assert!(
                l.iter()
                    .zip(&rowwise)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "n = {n}: blocked factor differs from the row-by-row loop"
            );
        }
        let mut indefinite = vec![1.0, 2.0, 2.0, 1.0];
        assert!(!cholesky_in_place(&mut indefinite, 2));
        let mut nan = vec![f64::NAN];
        assert!(!cholesky_in_place(&mut nan, 1));
    }

    /// The panel factorisation, through the dispatch and through the portable body, against
    /// nalgebra on kernel matrices of every residue of `n` mod the panel (and a near-singular
    /// one: relative to `‖L‖`, scaled by the conditioning); a failed pivot and a NaN are
    /// refused as by `cholesky_in_place`.
    #[test]
    fn panel_cholesky_matches_nalgebra() {
        for (n, eta) in [
            (1usize, 0.01),
            (2, 0.01),
            (3, 0.01),
            (4, 0.01),
            (5, 0.01),
            (7, 0.01),
            (8, 0.01),
            (9, 0.01),
            (13, 0.01),
            (40, 0.01),
            (81, 0.01),
            (80, 1e-8),
        ] {
            let x = spiral(n);
            let mut a = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    a[i * n + j] =
                        (4.0 * (x[i].dot(x[j]) - 1.0)).exp() + if i == j { eta } else { 0.0 };
                }
            }
            let reference = nalgebra::DMatrix::from_row_slice(n, n, &a)
                .cholesky()
                .unwrap()
                .l();
            let tol = 1e-13 * (1.0 + 1.0 / eta).sqrt();
            for path in [
                cholesky_panels as fn(&mut [f64], usize) -> bool,
                cholesky_panels_impl::<false>,
            ] {
                let mut l = a.clone();
                assert!(path(&mut l, n));
                for i in 0..n {
                    for j in 0..n {
                        let d = (l[i * n + j] - reference[(i, j)]).abs();
                        assert!(d < tol, "n = {n}, η = {eta}: L[{i},{j}] off by {d}");
                    }
                }
            }
        }
        for path in [
            cholesky_panels as fn(&mut [f64], usize) -> bool,
            cholesky_panels_impl::<false>,
        ] {
            let mut indefinite = vec![1.0, 2.0, 2.0, 1.0];
            assert!(!path(&mut indefinite, 2));
            let mut nan = vec![1.0, f64::NAN, f64::NAN, 1.0];
            assert!(!path(&mut nan, 2));
            // A pivot that underflows to a subnormal makes the next row overflow: refused.
            let mut tiny = vec![1e-320, 1.0, 1.0, 2.0];
            assert!(!path(&mut tiny, 2));
        }
    }
}

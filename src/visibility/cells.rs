//! The known radiance's point lights as cells for the kernel means `z` (THEORY §11.7).
//!
//! `z_i = Σ_p k(x_i, ω_p) μ_p` over every point light costs one exponential per (sample, point)
//! pair. For a broad kernel the points are grouped into the cells of a coarse lat-long grid
//! ([`COARSE_COLUMNS`], chosen by `ℓ` through [`CELL_WIDTH_PER_LENGTH`]), and each cell's share of
//! the **per-pixel** measure `μ_p = Φ_p ρ(ω_p)` is summed exactly, with its first moment: the
//! cell is the von Mises–Fisher distribution `vMF(ω; m, κ) = κ e^{κ m·ω} / (4π sinh κ)` with the
//! same `μ`-weighted mean resultant vector `m̄` (axis `m = m̄/|m̄|`, `κ` from `|m̄|`). Its kernel
//! mean is closed form (`λ = 1/ℓ²`, `k = e^{λ(x·ω − 1)}`):
//!
//! ```text
//! ∫ e^{λ(x·ω − 1)} vMF(ω; m, κ) dω = κ sinh r / (r sinh κ) e^{−λ}
//!                                  = (κ/r) e^{r − κ − λ} (1 − e^{−2r})/(1 − e^{−2κ}),
//! r = |λ x + κ m|.
//! ```
//!
//! The vMF matches the cell's mean direction and, to leading order in the cell's width, its total
//! spread (`1 − |m̄|`); what it misses is the spread's anisotropy and higher moments, so cells
//! much wider than a centroid would allow keep the kernel means accurate (measured against the
//! exact point sum in `tests/visibility.rs`). The unoccluded integral `∫ μ = Σ_p μ_p` is the
//! exact point sum either way. Horizon and lobe shapes inside a cell enter through `μ_p` itself,
//! not through a centroid.
//!
//! The cell pass is one walk over the points, cell by cell, culled by each cell's bounding cone:
//! cells below the horizon are skipped, lobe terms that are below `e^−30` on the whole cone are
//! skipped, and a constant (Lambert) term over a cell wholly above the horizon comes from the
//! cell's precomputed power moments instead of its points.

use glam::{DMat3, DVec3};

use super::{exp_masked, exp_small_f32, PointLight};
use crate::frame::Frame;
use crate::kernel::SeKernel;
use crate::measure::SgMeasure;

/// The column counts of the coarse cell grids (rows: half).
pub const COARSE_COLUMNS: [usize; 7] = [48, 40, 32, 24, 20, 16, 12];

/// The kernel means `z` of length scale `ℓ` use the coarsest grid of [`COARSE_COLUMNS`] whose
/// cell width `2π/cols` is at most `CELL_WIDTH_PER_LENGTH · ℓ`, or every point if none is fine
/// enough. Measured against the exact point sum (`tests/visibility.rs`): see the test's
/// comment for the errors at this value.
pub const CELL_WIDTH_PER_LENGTH: f64 = 0.8;

/// A cell more concentrated than this is a point at its axis: a vMF of concentration `κ` and a
/// point differ in the kernel mean by about `λ²/κ` relative (`2e-6` for `ℓ = 0.15` at `1e9`),
/// below the `f32` lanes' precision.
const KAPPA_POINT: f64 = 1e9;

/// Cells with `κ ≥ λ + NEAR_FIELD` use the kernel mean without the factor
/// `(1 − e^{−2r})/(1 − e^{−2κ})` (module docs): there `r ≥ κ − λ ≥ NEAR_FIELD`, so the factor
/// is 1 to within `e^{−2·NEAR_FIELD} = 2e-9`.
const NEAR_FIELD: f64 = 10.0;

/// Point lights as structure of arrays (world directions by component, powers), so that the
/// density pass over them vectorises.
#[derive(Clone, Debug)]
pub(super) struct Points {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    power: Vec<DVec3>,
}

impl Points {
    pub(super) fn new(points: &[PointLight]) -> Self {
        Self {
            x: points.iter().map(|p| p.direction.x).collect(),
            y: points.iter().map(|p| p.direction.y).collect(),
            z: points.iter().map(|p| p.direction.z).collect(),
            power: points.iter().map(|p| p.power).collect(),
        }
    }

    fn len(&self) -> usize {
        self.power.len()
    }

    fn direction(&self, i: usize) -> DVec3 {
        DVec3::new(self.x[i], self.y[i], self.z[i])
    }

    /// `ρ(ω_p)` of every point in the shading frame (0 at and below the horizon): each term
    /// `a e^{λ(ω·axis − 1)} [max(0, n·ω)]` evaluated in the world frame (axes taken there once),
    /// in lanes of a branch-free exponential (terms below `e^−30` are 0).
    fn density(&self, frame: &Frame, measure: &SgMeasure) -> Vec<f64> {
        let n = frame.normal();
        let m = self.len();
        let cos: Vec<f64> = self
            .x
            .iter()
            .zip(&self.y)
            .zip(&self.z)
            .map(|((x, y), z)| x * n.x + y * n.y + z * n.z)
            .collect();
        let mut rho = vec![0.0; m];
        for t in measure.terms() {
            let (a, lam, amp, cosine) = (
                frame.to_world(t.lobe.axis()),
                t.lobe.sharpness(),
                t.lobe.amplitude(),
                t.cosine,
            );
            if lam == 0.0 {
                // A constant term (Lambert): no exponential.
                for (r, c) in rho.iter_mut().zip(&cos) {
                    *r += if cosine { amp * c } else { amp };
                }
                continue;
            }
            let xyz = self.x.iter().zip(&self.y).zip(&self.z);
            for ((r, c), ((x, y), z)) in rho.iter_mut().zip(&cos).zip(xyz) {
                let e = lam * (x * a.x + y * a.y + z * a.z - 1.0);
                let g = amp * exp_masked(e);
                *r += if cosine { g * c } else { g };
            }
        }
        for (r, c) in rho.iter_mut().zip(&cos) {
            if *c <= 0.0 {
                *r = 0.0;
            }
        }
        rho
    }

    /// `Σ_p Φ_p ρ(ω_p)`.
    pub(super) fn integral(&self, frame: &Frame, measure: &SgMeasure) -> DVec3 {
        let rho = self.density(frame, measure);
        let mut sum = [0.0; 3];
        for (p, r) in self.power.iter().zip(&rho) {
            sum[0] += p.x * r;
            sum[1] += p.y * r;
            sum[2] += p.z * r;
        }
        DVec3::from_array(sum)
    }

    /// The points with a positive density: (local direction, `Φ_p ρ(ω_p)`).
    pub(super) fn local(&self, frame: &Frame, measure: &SgMeasure) -> Vec<(DVec3, DVec3)> {
        let rho = self.density(frame, measure);
        (0..self.len())
            .filter(|&i| rho[i] > 0.0)
            .map(|i| (frame.to_local(self.direction(i)), self.power[i] * rho[i]))
            .collect()
    }
}

/// The points grouped by the cells of one grid: a copy of the points in cell order, and each
/// cell's range in it.
#[derive(Clone, Debug)]
pub(super) struct Grid {
    /// Columns of the lat-long grid (`0`: every point its own cell).
    pub(super) cols: usize,
    points: Points,
    /// Cell `c` holds the points `offsets[c]..offsets[c + 1]`.
    offsets: Vec<usize>,
    /// Each cell's bounding cone: unit centre (world) and `(cos α, sin α)` of its half-angle.
    cones: Vec<(DVec3, f64, f64)>,
    /// Each cell's power moments, for the constant (Lambert) terms in closed form.
    moments: Vec<Moments>,
}

/// The power moments of a cell's points (`s_p = Φ_p,r + Φ_p,g + Φ_p,b`): with them a constant
/// measure term `a [n·ω]` contributes `Σ_p Φ_p a n·ω_p = a (n·M_c)_c` and first moment
/// `Σ_p s_p a (n·ω_p) ω_p = a S n` exactly wherever the whole cell is above the horizon.
#[derive(Clone, Copy, Debug)]
struct Moments {
    /// `Σ_p Φ_p`.
    power: DVec3,
    /// `Σ_p s_p`.
    mass: f64,
    /// `Σ_p Φ_p,c ω_p` per channel `c`.
    first: [DVec3; 3],
    /// `Σ_p s_p ω_p`.
    mean: DVec3,
    /// `Σ_p s_p ω_p ω_pᵀ`.
    second: DMat3,
}

/// The moments of the cells `offsets` over `points`.
fn moments(points: &Points, offsets: &[usize]) -> Vec<Moments> {
    offsets
        .windows(2)
        .map(|w| {
            let mut m = Moments {
                power: DVec3::ZERO,
                mass: 0.0,
                first: [DVec3::ZERO; 3],
                mean: DVec3::ZERO,
                second: DMat3::ZERO,
            };
            for k in w[0]..w[1] {
                let (d, p) = (points.direction(k), points.power[k]);
                let s = p.element_sum();
                m.power += p;
                m.mass += s;
                for c in 0..3 {
                    m.first[c] += d * p[c];
                }
                m.mean += d * s;
                m.second += DMat3::from_cols(d * d.x, d * d.y, d * d.z) * s;
            }
            m
        })
        .collect()
}

/// The bounding cones of the cells `offsets` over `points`.
fn cones(points: &Points, offsets: &[usize]) -> Vec<(DVec3, f64, f64)> {
    offsets
        .windows(2)
        .map(|w| {
            let sum: DVec3 = (w[0]..w[1]).map(|k| points.direction(k)).sum();
            let c = sum.try_normalize().unwrap_or(DVec3::Z);
            // The widest point, widened by a relative 1e-9 against rounding.
            let cos_a = (w[0]..w[1])
                .map(|k| points.direction(k).dot(c))
                .fold(1.0f64, f64::min)
                .clamp(-1.0, 1.0)
                - 1e-9;
            let cos_a = cos_a.max(-1.0);
            (c, cos_a, (1.0 - cos_a * cos_a).max(0.0).sqrt())
        })
        .collect()
}

/// Whether some direction of a cone (centre `c`, half-angle `α`) lies strictly above the plane
/// of normal `u`: `max_cos(u, cone) > 0`, i.e. `∠(u, c) < π/2 + α`, without the square root
/// (`cos ∠(u, c) > cos(π/2 + α) = −sin α`; always for `α > π/2`).
#[inline(always)]
fn reaches_above(u: DVec3, cone: &(DVec3, f64, f64)) -> bool {
    let (c, cos_a, sin_a) = *cone;
    cos_a < 0.0 || u.dot(c) > -sin_a
}

/// Whether the whole cone lies strictly above the plane of normal `u`: the largest angle to `u`,
/// `∠(u, c) + α`, is below `π/2`, i.e. `∠(u, c) + α < π/2` (`cos ∠(u, c) > sin α`, never for `α ≥ π/2`), without the square
/// root.
#[inline(always)]
fn wholly_above(u: DVec3, cone: &(DVec3, f64, f64)) -> bool {
    let (c, cos_a, sin_a) = *cone;
    cos_a > 0.0 && u.dot(c) > sin_a
}

/// An upper bound of `u·ω` over a cone (centre `c`, half-angle `α`): `cos(max(0, ∠(u, c) − α))`.
fn max_cos(u: DVec3, cone: &(DVec3, f64, f64)) -> f64 {
    let (c, cos_a, sin_a) = *cone;
    let cos_t = u.dot(c).clamp(-1.0, 1.0);
    if cos_t >= cos_a {
        return 1.0;
    }
    let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
    cos_t * cos_a + sin_t * sin_a
}

/// A cell of the per-pixel measure: its vMF axis (local frame), concentration (`∞`: a point at
/// the axis) and `Σ μ_p`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Cell {
    pub(super) axis: DVec3,
    pub(super) kappa: f64,
    pub(super) weight: DVec3,
}

impl Grid {
    /// The points, each its own cell.
    pub(super) fn points(points: &[PointLight]) -> Self {
        let pts = Points::new(points);
        let offsets: Vec<usize> = (0..=points.len()).collect();
        Self {
            cols: 0,
            cones: cones(&pts, &offsets),
            moments: moments(&pts, &offsets),
            points: pts,
            offsets,
        }
    }

    /// The points binned into `cols × cols/2` lat-long cells of the world sphere (z up).
    pub(super) fn lat_long(points: &[PointLight], cols: usize) -> Self {
        let rows = cols / 2;
        let cell = |d: DVec3| {
            let theta = d.z.clamp(-1.0, 1.0).acos();
            let phi = d.y.atan2(d.x).rem_euclid(std::f64::consts::TAU);
            let i = ((theta / std::f64::consts::PI * rows as f64) as usize).min(rows - 1);
            let j = ((phi / std::f64::consts::TAU * cols as f64) as usize).min(cols - 1);
            i * cols + j
        };
        let mut order: Vec<(usize, usize)> = points
            .iter()
            .enumerate()
            .map(|(k, p)| (cell(p.direction), k))
            .collect();
        order.sort_unstable();
        let mut offsets = Vec::with_capacity(cols * rows + 1);
        let mut k = 0;
        for c in 0..=cols * rows {
            while k < order.len() && order[k].0 < c {
                k += 1;
            }
            offsets.push(k);
        }
        let sorted: Vec<PointLight> = order.iter().map(|&(_, k)| points[k]).collect();
        let pts = Points::new(&sorted);
        Self {
            cols,
            cones: cones(&pts, &offsets),
            moments: moments(&pts, &offsets),
            points: pts,
            offsets,
        }
    }

    /// Non-empty cells of the grid.
    pub(super) fn occupied(&self) -> usize {
        self.offsets.windows(2).filter(|w| w[1] > w[0]).count()
    }

    /// `∫ μ = Σ_p Φ_p ρ(ω_p)` and the cells with a positive measure, in the local frame. One
    /// pass over the points, cell by cell: a cell whose bounding cone lies below the horizon is
    /// skipped, and a lobe term is skipped in a cell where its exponent is below `−30` at every
    /// direction of the cone (the density treats such terms as 0 anyway, so the culling does
    /// not change the result).
    ///
    /// Compiled twice, for the baseline target and for AVX2, dispatched on the CPU (detected
    /// once); the same operations in the same order, so both give the same bits.
    pub(super) fn local_cells(&self, frame: &Frame, measure: &SgMeasure) -> (DVec3, Vec<Cell>) {
        #[cfg(target_arch = "x86_64")]
        if crate::hemisphere::has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA.
            #[allow(unsafe_code)]
            return unsafe { self.local_cells_avx2(frame, measure) };
        }
        self.local_cells_impl(frame, measure)
    }

    /// [`local_cells_impl`](Self::local_cells_impl) compiled for AVX2 (callable only where the
    /// CPU has it).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn local_cells_avx2(&self, frame: &Frame, measure: &SgMeasure) -> (DVec3, Vec<Cell>) {
        self.local_cells_impl(frame, measure)
    }

    /// The body of [`local_cells`](Self::local_cells).
    #[inline(always)]
    fn local_cells_impl(&self, frame: &Frame, measure: &SgMeasure) -> (DVec3, Vec<Cell>) {
        let n = frame.normal();
        let terms: Vec<(DVec3, f64, f64, bool)> = measure
            .terms()
            .iter()
            .map(|t| {
                (
                    frame.to_world(t.lobe.axis()),
                    t.lobe.sharpness(),
                    t.lobe.amplitude(),
                    t.cosine,
                )
            })
            .collect();
        let p = &self.points;
        let mut total = DVec3::ZERO;
        let mut cells = Vec::with_capacity(self.cones.len());
        let mut active: Vec<(DVec3, f64, f64, bool)> = Vec::with_capacity(terms.len());
        let (mut cos, mut rho): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
        for ((w, cone), mom) in self.offsets.windows(2).zip(&self.cones).zip(&self.moments) {
            if w[0] == w[1] || !reaches_above(n, cone) {
                continue;
            }
            // Whole cell above the horizon: the constant terms from the moments.
            let above = wholly_above(n, cone);
            active.clear();
            active.extend(terms.iter().filter(|t| {
                if t.1 == 0.0 {
                    !above
                } else {
                    t.1 * (max_cos(t.0, cone) - 1.0) >= -30.0
                }
            }));
            let mut sums = [0.0f64; 7];
            if above {
                for &(_, lam, amp, cosine) in &terms {
                    if lam != 0.0 {
                        continue;
                    }
                    let (weight, mean, mass) = if cosine {
                        (
                            DVec3::new(
                                mom.first[0].dot(n),
                                mom.first[1].dot(n),
                                mom.first[2].dot(n),
                            ),
                            mom.second * n,
                            mom.mean.dot(n),
                        )
                    } else {
                        (mom.power, mom.mean, mom.mass)
                    };
                    let v = [weight.x, weight.y, weight.z, mean.x, mean.y, mean.z, mass];
                    for (s, v) in sums.iter_mut().zip(v) {
                        *s += amp * v;
                    }
                }
            }
            if !active.is_empty() {
                // ρ of the cell's points, term by term (so the exponentials run in lanes),
                // each point's terms summed in the order of `active`.
                let (xs, ys, zs) = (&p.x[w[0]..w[1]], &p.y[w[0]..w[1]], &p.z[w[0]..w[1]]);
                cos.clear();
                cos.extend(
                    xs.iter()
                        .zip(ys)
                        .zip(zs)
                        .map(|((x, y), z)| x * n.x + y * n.y + z * n.z),
                );
                rho.clear();
                rho.resize(cos.len(), 0.0);
                for &(a, lam, amp, cosine) in &active {
                    if lam == 0.0 {
                        for (r, c) in rho.iter_mut().zip(&cos) {
                            *r += if cosine { amp * c } else { amp };
                        }
                        continue;
                    }
                    for ((r, c), ((x, y), z)) in
                        rho.iter_mut().zip(&cos).zip(xs.iter().zip(ys).zip(zs))
                    {
                        let g = amp * exp_masked(lam * (x * a.x + y * a.y + z * a.z - 1.0));
                        *r += if cosine { g * c } else { g };
                    }
                }
                for (k, (&c, &rho)) in (w[0]..w[1]).zip(cos.iter().zip(rho.iter())) {
                    if c <= 0.0 {
                        continue;
                    }
                    let (x, y, z) = (p.x[k], p.y[k], p.z[k]);
                    let mu = p.power[k] * rho;
                    let s = mu.x + mu.y + mu.z;
                    sums[0] += mu.x;
                    sums[1] += mu.y;
                    sums[2] += mu.z;
                    sums[3] += x * s;
                    sums[4] += y * s;
                    sums[5] += z * s;
                    sums[6] += s;
                }
            }
            let mass = sums[6];
            if mass <= 0.0 {
                continue;
            }
            let weight = DVec3::new(sums[0], sums[1], sums[2]);
            total += weight;
            let mean = DVec3::new(sums[3], sums[4], sums[5]) / mass;
            let r2 = mean.length_squared();
            if r2 <= 0.0 {
                continue;
            }
            // Banerjee et al.'s κ(r̄) = r̄ (3 − r̄²)/(1 − r̄²) for the mean resultant length r̄
            // (the inverse of A(κ) = coth κ − 1/κ to within 1 % for r̄ > 0.9, and exact as
            // r̄ → 1, where κ ≈ 1/(1 − r̄)); a point above KAPPA_POINT.
            let kappa = if r2 >= 1.0 {
                f64::INFINITY
            } else {
                let r = r2.sqrt();
                let k = r * (3.0 - r2) / (1.0 - r2);
                if k > KAPPA_POINT {
                    f64::INFINITY
                } else {
                    k
                }
            };
            cells.push(Cell {
                axis: frame.to_local(mean / r2.sqrt()),
                kappa,
                weight,
            });
        }
        (total, cells)
    }
}

/// `Σ_i w_i z_i = Σ_c μ_c Σ_i w_i k̄(x_i, c)` over the cells, `k̄` the vMF kernel mean of the
/// module docs (a point's kernel `e^{λ(x·m − 1)}` for `κ = ∞`): for each cell, every sample in
/// `f32` lanes (eight independent accumulators, a branch-free exponential, terms below `e^−30`
/// are 0), the cell sums in `f64`. Kernel values are exact to ~1e-6 relative, far below the
/// Monte Carlo error of any renderer input.
///
/// Compiled twice: for the baseline target and for AVX2 (eight `f32` lanes to a register),
/// dispatched on the CPU (detected once); the same operations in the same order, so both give
/// the same bits.
pub(super) fn cells_correction(
    kernel: &SeKernel,
    directions: &[DVec3],
    w: &[f64],
    cells: &[Cell],
) -> DVec3 {
    #[cfg(target_arch = "x86_64")]
    if crate::hemisphere::has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA.
        #[allow(unsafe_code)]
        return unsafe { cells_correction_avx2(kernel, directions, w, cells) };
    }
    cells_correction_impl(kernel, directions, w, cells)
}

/// [`cells_correction_impl`] compiled for AVX2 (callable only where the CPU has it).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn cells_correction_avx2(
    kernel: &SeKernel,
    directions: &[DVec3],
    w: &[f64],
    cells: &[Cell],
) -> DVec3 {
    cells_correction_impl(kernel, directions, w, cells)
}

/// The body of [`cells_correction`].
#[inline(always)]
fn cells_correction_impl(
    kernel: &SeKernel,
    directions: &[DVec3],
    w: &[f64],
    cells: &[Cell],
) -> DVec3 {
    let (s2, lam) = (kernel.signal_variance(), kernel.sharpness());
    let lanes = Lanes::new(directions, w);
    let mut total = DVec3::ZERO;
    for cell in cells {
        let sum = if cell.kappa.is_infinite() {
            lanes.sum(cell.axis, |c| PointMean::new(lam).eval(c))
        } else if cell.kappa >= lam + NEAR_FIELD {
            let m = VmfMean::new(lam, cell.kappa);
            lanes.sum(cell.axis, |c| m.eval(c))
        } else {
            let m = VmfMean::new(lam, cell.kappa);
            lanes.sum(cell.axis, |c| m.eval_near(c))
        };
        total += cell.weight * sum;
    }
    total * s2
}

/// The samples (directions and weights) in `f32` lanes, padded with zero weights.
struct Lanes {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    w: Vec<f32>,
}

/// Independent accumulators of [`Lanes::sum`] (one running sum is a dependent chain the
/// compiler must keep scalar).
const LANES: usize = 8;

impl Lanes {
    #[inline(always)]
    fn new(directions: &[DVec3], w: &[f64]) -> Self {
        let padded = directions.len().div_ceil(LANES) * LANES;
        let lane = |f: &dyn Fn(usize) -> f64| -> Vec<f32> {
            (0..padded)
                .map(|i| {
                    if i < directions.len() {
                        f(i) as f32
                    } else {
                        0.0
                    }
                })
                .collect()
        };
        Self {
            x: lane(&|i| directions[i].x),
            y: lane(&|i| directions[i].y),
            z: lane(&|i| directions[i].z),
            w: lane(&|i| w[i]),
        }
    }

    /// `Σ_i w_i f(x_i·m)`.
    #[inline(always)]
    fn sum(&self, m: DVec3, f: impl Fn(f32) -> f32) -> f64 {
        let (mx, my, mz) = (m.x as f32, m.y as f32, m.z as f32);
        let mut acc = [0.0f32; LANES];
        for (((x, y), z), w) in self
            .x
            .chunks_exact(LANES)
            .zip(self.y.chunks_exact(LANES))
            .zip(self.z.chunks_exact(LANES))
            .zip(self.w.chunks_exact(LANES))
        {
            let v: [f32; LANES] = std::array::from_fn(|j| f(x[j] * mx + y[j] * my + z[j] * mz));
            for j in 0..LANES {
                acc[j] += w[j] * v[j];
            }
        }
        f64::from(acc.iter().sum::<f32>())
    }
}

/// A point's kernel `e^{λ(c − 1)}`, `c = x·m` (0 below `e^−30`).
#[derive(Clone, Copy)]
struct PointMean {
    lam: f32,
}

impl PointMean {
    #[inline(always)]
    fn new(lam: f64) -> Self {
        Self { lam: lam as f32 }
    }

    #[inline(always)]
    fn eval(self, c: f32) -> f32 {
        let e = self.lam * (c - 1.0);
        let g = exp_small_f32(e);
        if e < -30.0 {
            0.0
        } else {
            g
        }
    }
}

/// The vMF kernel mean `κ sinh r / (r sinh κ) e^{−λ}` of one cell as a function of
/// `c = x·m`: `r² = κ² + 2κλc + λ²`, and `r − κ − λ = 2κλ(c − 1)/(r + κ + λ)` (from
/// `r² − (κ + λ)² = 2κλ(c − 1)`), so the exponent has no cancellation beyond the point kernel's
/// own `c − 1`, and tends to it as `κ → ∞`.
#[derive(Clone, Copy)]
struct VmfMean {
    lam: f32,
    kappa: f32,
    /// `κ²`, `2κλ`, `λ²`.
    kk: f32,
    kl2: f32,
    ll: f32,
    /// `κ / (1 − e^{−2κ})` (the near-field factor's denominator folded in).
    kappa_near: f32,
}

impl VmfMean {
    #[inline(always)]
    fn new(lam: f64, kappa: f64) -> Self {
        Self {
            lam: lam as f32,
            kappa: kappa as f32,
            kk: (kappa * kappa) as f32,
            kl2: (2.0 * kappa * lam) as f32,
            ll: (lam * lam) as f32,
            kappa_near: (kappa / -(-2.0 * kappa).exp_m1()) as f32,
        }
    }

    /// `e^{r − κ − λ} κ / r`, 0 below `e^−30`: the kernel mean without the factor
    /// `(1 − e^{−2r})/(1 − e^{−2κ})` (for `κ ≥ λ + NEAR_FIELD`, so `r ≥ NEAR_FIELD`).
    #[inline(always)]
    fn eval(self, c: f32) -> f32 {
        let r = (self.kk + self.kl2 * c + self.ll).max(0.0).sqrt();
        let e = self.lam * (c - 1.0) * (2.0 * self.kappa / (r + self.kappa + self.lam));
        let g = exp_small_f32(e) * (self.kappa / r);
        if e < -30.0 {
            0.0
        } else {
            g
        }
    }

    /// The kernel mean with the factor `(1 − e^{−2r})/(1 − e^{−2κ})` (for `κ < λ + NEAR_FIELD`,
    /// where `r` may be small; `(1 − e^{−2r})/r → 2` as `r → 0`).
    #[inline(always)]
    fn eval_near(self, c: f32) -> f32 {
        let r = (self.kk + self.kl2 * c + self.ll).max(0.0).sqrt();
        let e = self.lam * (c - 1.0) * (2.0 * self.kappa / (r + self.kappa + self.lam));
        let q = if r > 1e-3 {
            (1.0 - exp_small_f32(-2.0 * r)) / r
        } else {
            2.0 - 2.0 * r
        };
        let g = exp_small_f32(e) * self.kappa_near * q;
        if e < -30.0 {
            0.0
        } else {
            g
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prelude::*;

    /// `∫ e^{λ(x·ω − 1)} vMF(ω; z, κ) dω` by quadrature, `x` at angle `γ` from the axis: in
    /// `t = κ(1 − cos θ)` the vMF is `e^{−t} dt / (1 − e^{−2κ})` times `dφ / 2π`; Simpson in
    /// `t`, the trapezoid rule (spectral for periodic integrands) in `φ`.
    fn vmf_mean_by_quadrature(lam: f64, kappa: f64, gamma: f64) -> f64 {
        let t_max = (2.0 * kappa).min(80.0);
        let (nt, nphi) = (2_000, 96);
        let h = t_max / nt as f64;
        let (sg, cg) = gamma.sin_cos();
        let inner = |t: f64| {
            let u = (1.0 - t / kappa).max(-1.0);
            let s = (1.0 - u * u).max(0.0).sqrt();
            let phi_mean: f64 = (0..nphi)
                .map(|j| {
                    let phi = j as f64 / nphi as f64 * std::f64::consts::TAU;
                    (lam * (cg * u + sg * s * phi.cos() - 1.0)).exp()
                })
                .sum::<f64>()
                / nphi as f64;
            (-t).exp() * phi_mean
        };
        let simpson: f64 = (0..=nt)
            .map(|k| {
                let wgt = if k == 0 || k == nt {
                    1.0
                } else if k % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                wgt * inner(k as f64 * h)
            })
            .sum::<f64>()
            * h
            / 3.0;
        simpson / -(-2.0 * kappa).exp_m1()
    }

    #[test]
    fn vmf_kernel_means_match_quadrature() {
        // The f32 lanes' formulas (far and near field) against the vMF integral by quadrature,
        // relative to the kernel mean's peak (at x = m), over concentrations from a near-point
        // cell to one broader than the kernel.
        let mut worst = 0.0f64;
        for lam in [2.0, 4.0, 9.2, 20.7, 44.4] {
            for kappa in [0.5, 3.0, 12.0, 40.0, 300.0, 5e4] {
                let m = VmfMean::new(lam, kappa);
                let peak = vmf_mean_by_quadrature(lam, kappa, 0.0);
                for gamma in [0.0, 0.05, 0.2, 0.5, 1.0, 2.0, 3.1] {
                    let exact = vmf_mean_by_quadrature(lam, kappa, gamma);
                    let c = gamma.cos() as f32;
                    let near = f64::from(m.eval_near(c));
                    let d = (near - exact).abs() / peak;
                    worst = worst.max(d);
                    assert!(
                        d < 2e-6,
                        "near λ {lam} κ {kappa} γ {gamma}: {near} vs {exact}"
                    );
                    if kappa >= lam + NEAR_FIELD {
                        let far = f64::from(m.eval(c));
                        let d = (far - exact).abs() / peak;
                        assert!(
                            d < 2e-6,
                            "far λ {lam} κ {kappa} γ {gamma}: {far} vs {exact}"
                        );
                    }
                }
            }
        }
        eprintln!("worst |Δ| / peak: {worst:.2e}");
    }

    #[test]
    fn a_concentrated_vmf_is_the_point_kernel() {
        let (lam, kappa) = (44.4, 2e8);
        let (m, p) = (VmfMean::new(lam, kappa), PointMean::new(lam));
        for gamma in [0.0, 0.1, 0.3, 0.6, 0.8] {
            let c = f64::cos(gamma);
            let exact = (lam * (c - 1.0)).exp();
            let (v, q) = (f64::from(m.eval(c as f32)), f64::from(p.eval(c as f32)));
            assert!(
                (v - exact).abs() < 1e-5 * exact.max(1e-12),
                "{gamma}: {v} {exact}"
            );
            assert!(
                (q - exact).abs() < 1e-5 * exact.max(1e-12),
                "{gamma}: {q} {exact}"
            );
        }
    }

    /// A few hundred points of uneven power spread over the sphere.
    fn scattered_points() -> Vec<PointLight> {
        (0..600)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / 600.0;
                let r = (1.0 - z * z).sqrt();
                let phi = i as f64 * 2.399_963_229_728_653;
                let t = i as f64;
                PointLight {
                    direction: DVec3::new(r * phi.cos(), r * phi.sin(), z),
                    power: DVec3::new(
                        1.0 + (0.7 * t).sin(),
                        0.5 + (0.3 * t).cos().abs(),
                        (1.3 * t).sin().abs() * 3.0,
                    ) * if i % 37 == 0 { 40.0 } else { 1.0 },
                }
            })
            .collect()
    }

    #[test]
    fn the_dispatched_kernels_give_the_portable_bits() {
        // The AVX2 builds of the kernel matrix and of the cell pass (where the CPU has AVX2)
        // against their portable bodies: the same operations in the same order, the same bits.
        let points = scattered_points();
        let dirs = crate::linalg::inverse_blocks_tests::spiral(37);
        let w: Vec<f64> = (0..dirs.len()).map(|i| (i as f64 * 0.37).sin()).collect();
        let frame = Frame::from_normal(DVec3::new(0.3, -0.2, 0.9).normalize()).unwrap();
        let ggx = Brdf::microfacet(Distribution::Ggx, 0.2, 0.8).unwrap();
        let m = ggx
            .to_measure(DVec3::new(0.5, 0.1, 0.86).normalize())
            .unwrap();
        for ell in [0.15, 0.33, 0.5] {
            let kernel = SeKernel::new(ell, 1.0).unwrap();
            let a = super::super::unit_gram(&kernel, &dirs);
            let b = super::super::unit_gram_impl(&kernel, &dirs);
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
            for cols in [0, 24] {
                let grid = if cols == 0 {
                    Grid::points(&points)
                } else {
                    Grid::lat_long(&points, cols)
                };
                let (total, cells) = grid.local_cells(&frame, &m);
                let (total_p, cells_p) = grid.local_cells_impl(&frame, &m);
                assert_eq!(
                    total.to_array().map(f64::to_bits),
                    total_p.to_array().map(f64::to_bits)
                );
                assert_eq!(cells.len(), cells_p.len());
                for (a, b) in cells.iter().zip(&cells_p) {
                    assert_eq!(
                        a.weight.to_array().map(f64::to_bits),
                        b.weight.to_array().map(f64::to_bits)
                    );
                    assert_eq!(
                        a.axis.to_array().map(f64::to_bits),
                        b.axis.to_array().map(f64::to_bits)
                    );
                    assert_eq!(a.kappa.to_bits(), b.kappa.to_bits());
                }
                let x = cells_correction(&kernel, &dirs, &w, &cells);
                let y = cells_correction_impl(&kernel, &dirs, &w, &cells);
                assert_eq!(
                    x.to_array().map(f64::to_bits),
                    y.to_array().map(f64::to_bits)
                );
            }
        }
    }

    /// A lower bound of `u·ω` over a cone: `cos(min(π, ∠(u, c) + α))` (the horizon test
    /// [`wholly_above`] replaced).
    fn min_cos(u: DVec3, cone: &(DVec3, f64, f64)) -> f64 {
        let (c, cos_a, sin_a) = *cone;
        let cos_t = u.dot(c).clamp(-1.0, 1.0);
        let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
        if cos_t >= -cos_a {
            cos_t * cos_a - sin_t * sin_a
        } else {
            -1.0
        }
    }

    #[test]
    fn the_horizon_tests_match_the_cone_bounds() {
        // reaches_above ⟺ max_cos > 0 and wholly_above ⟺ min_cos > 0, away from ties, over
        // cones of every half-angle against normals all around them.
        let mut checked = 0;
        for i in 0..400 {
            let t = i as f64 * 0.618_033_988_749_895;
            let c = DVec3::new(
                (3.1 * t).cos() * t.sin(),
                (3.1 * t).sin() * t.sin(),
                t.cos(),
            )
            .normalize();
            let alpha = (i % 40) as f64 / 39.0 * std::f64::consts::PI;
            let cone = (c, alpha.cos(), alpha.sin());
            for j in 0..50 {
                let s = j as f64 * 2.399_963_229_728_653 + 0.3;
                let z = 1.0 - 2.0 * (j as f64 + 0.5) / 50.0;
                let r = (1.0 - z * z).sqrt();
                let u = DVec3::new(r * s.cos(), r * s.sin(), z);
                let (hi, lo) = (max_cos(u, &cone), min_cos(u, &cone));
                if hi.abs() > 1e-9 {
                    assert_eq!(reaches_above(u, &cone), hi > 0.0, "{u:?} {cone:?}");
                    checked += 1;
                }
                if lo.abs() > 1e-9 {
                    assert_eq!(wholly_above(u, &cone), lo > 0.0, "{u:?} {cone:?}");
                    checked += 1;
                }
            }
        }
        // Ties (a bound within 1e-9 of 0) are the only cases skipped.
        assert!(checked > 39_000, "{checked}");
    }

    #[test]
    fn the_culled_cell_pass_is_the_plain_per_point_sum() {
        // Each cell's weight and mean direction from the culled pass (cones, skipped terms,
        // moments for the constant terms) against the plain density of every point.
        let points = scattered_points();
        let ggx = Brdf::microfacet(Distribution::Ggx, 0.2, 0.8).unwrap();
        let phong = Brdf::phong(40.0, 0.6).unwrap();
        for cols in [0, 12, 24, 48] {
            let grid = if cols == 0 {
                Grid::points(&points)
            } else {
                Grid::lat_long(&points, cols)
            };
            for normal in [
                DVec3::Z,
                DVec3::new(0.6, 0.0, 0.8),
                DVec3::new(-0.3, 0.9, 0.3).normalize(),
                DVec3::new(0.2, -0.4, -0.9).normalize(),
            ] {
                let frame = Frame::from_normal(normal).unwrap();
                let wo = DVec3::new(0.5, 0.1, 0.86).normalize();
                for m in [
                    SgMeasure::diffuse(0.5).unwrap(),
                    ggx.to_measure(wo).unwrap(),
                    phong.to_measure(wo).unwrap(),
                ] {
                    let (total, cells) = grid.local_cells(&frame, &m);
                    let rho = grid.points.density(&frame, &m);
                    let mut reference = Vec::new();
                    for w in grid.offsets.windows(2) {
                        let (mut weight, mut first) = (DVec3::ZERO, DVec3::ZERO);
                        for (k, r) in rho.iter().enumerate().take(w[1]).skip(w[0]) {
                            let mu = grid.points.power[k] * *r;
                            weight += mu;
                            first += grid.points.direction(k) * mu.element_sum();
                        }
                        if weight.element_sum() > 0.0 {
                            reference.push((weight, frame.to_local(first.normalize())));
                        }
                    }
                    let sum: DVec3 = reference.iter().map(|r| r.0).sum();
                    let scale = sum.max_element();
                    assert!((total - sum).abs().max_element() < 1e-12 * scale);
                    let exact = grid.points.integral(&frame, &m);
                    assert!((total - exact).abs().max_element() < 1e-12 * scale);
                    assert_eq!(cells.len(), reference.len(), "cols {cols}");
                    for (c, (weight, axis)) in cells.iter().zip(&reference) {
                        assert!((c.weight - *weight).abs().max_element() < 1e-12 * scale);
                        assert!(c.axis.dot(*axis) > 1.0 - 1e-12, "{:?} {axis:?}", c.axis);
                        if cols == 0 {
                            assert!(c.kappa.is_infinite());
                        }
                    }
                }
            }
        }
    }
}

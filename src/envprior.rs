//! Environment-aware priors: an SG mixture fitted to an environment map as the GP prior mean, so
//! the GP models only the smooth residual (suns and lamps become narrow lobes whose integrals are
//! exact through the SG algebra), and a one-call helper from an environment to a fitted prior.
//!
//! The environment enters as a closure `Fn(DVec3) -> DVec3` (world direction → linear RGB
//! radiance); nothing here depends on an image library.
//!
//! * [`fit_sg_mixture`] — deterministic fit: box-filtered samples on a lat-long grid with
//!   solid-angle weights; a constant term and broad lobes on spherical-Fibonacci axes; greedy
//!   narrow lobes at the residual peaks with a moment estimate of their sharpness; non-negative
//!   least squares (Lawson–Hanson) for the RGB amplitudes; then coordinate sweeps over the narrow
//!   lobes' sharpness.
//! * [`MixtureControlVariate`] — any [`Quadrature`] applied to the residual `f − mix` plus the
//!   exact `∫ mix p`: with a zero-mean BMC plan it *is* BMC with the mixture as prior mean, with a
//!   QMC plan it is QMC with the mixture as control variate ([`ControlVariateQmc`]).
//! * [`EnvironmentPrior::from_fn`] — the mean fit, the training set around Fibonacci normals,
//!   references and the hyperparameter rule in one call; [`EnvironmentPrior::from_split`] does
//!   the same on the bounded remainder of a compact-light split ([`crate::lights`]).

use glam::DVec3;

use crate::error::{Error, Result};
use crate::estimate::{Estimate, Quadrature};
use crate::frame::Frame;
use crate::hemisphere::sphere_integral;
use crate::hemisphere::Route;
use crate::hyper::{
    self, fibonacci_sphere, luminance, FitOptions, FittedHyper, MeanModel, TrainingSet,
};
use crate::kernel::SeKernel;
use crate::lights::LightSplit;
use crate::linalg::solve_spd;
use crate::measure::SgMeasure;
use crate::points::PointSet;
use crate::prior::{ConstantMean, GpPrior, PriorMean, RgbLobe, SgMixture};
use crate::qmc::QmcQuadrature;
use crate::quadrature::BmcQuadrature;
use crate::sg::SphericalGaussian;

/// Box-filtered radiance on a lat-long grid of the sphere with exact cell solid angles.
#[derive(Clone, Debug)]
pub struct SphereGrid {
    /// Cell-centre directions (row-major, row 0 at the +z pole).
    pub directions: Vec<DVec3>,
    /// Cell solid angles (sum 4π).
    pub solid_angles: Vec<f64>,
    /// Cell-average radiance.
    pub values: Vec<DVec3>,
    /// Columns (azimuth).
    pub width: usize,
    /// Rows (polar angle).
    pub height: usize,
}

impl SphereGrid {
    /// Samples `f` on a `width × height` grid, averaging `supersample²` stratified samples
    /// (uniform in `cos θ` and `φ`) per cell.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a zero size; [`Error::NonFiniteSample`] if `f` returns
    /// NaN/inf.
    pub fn sample(
        f: impl Fn(DVec3) -> DVec3,
        width: usize,
        height: usize,
        supersample: usize,
    ) -> Result<Self> {
        for (name, v) in [
            ("width", width),
            ("height", height),
            ("supersample", supersample),
        ] {
            if v == 0 {
                return Err(Error::InvalidParameter {
                    name,
                    value: 0.0,
                    reason: "grid sizes must be at least 1",
                });
            }
        }
        let (pi, tau) = (std::f64::consts::PI, std::f64::consts::TAU);
        let m = width * height;
        let mut directions = Vec::with_capacity(m);
        let mut solid_angles = Vec::with_capacity(m);
        let mut values = Vec::with_capacity(m);
        let s = supersample as f64;
        for i in 0..height {
            let c0 = (i as f64 * pi / height as f64).cos();
            let c1 = ((i + 1) as f64 * pi / height as f64).cos();
            let omega = tau / width as f64 * (c0 - c1);
            for j in 0..width {
                let mut acc = DVec3::ZERO;
                for a in 0..supersample {
                    let z = c0 + (c1 - c0) * (a as f64 + 0.5) / s;
                    let r = (1.0 - z * z).max(0.0).sqrt();
                    for b in 0..supersample {
                        let phi = tau * (j as f64 + (b as f64 + 0.5) / s) / width as f64;
                        acc += f(DVec3::new(r * phi.cos(), r * phi.sin(), z));
                    }
                }
                let v = acc / (s * s);
                if !v.is_finite() {
                    return Err(Error::NonFiniteSample {
                        index: values.len(),
                        value: v.x + v.y + v.z,
                    });
                }
                let zc = 0.5 * (c0 + c1);
                let rc = (1.0 - zc * zc).max(0.0).sqrt();
                let phic = tau * (j as f64 + 0.5) / width as f64;
                directions.push(DVec3::new(rc * phic.cos(), rc * phic.sin(), zc));
                solid_angles.push(omega);
                values.push(v);
            }
        }
        Ok(Self {
            directions,
            solid_angles,
            values,
            width,
            height,
        })
    }

    /// The average radiance `(1/4π) ∫ f dω` of the grid.
    #[must_use]
    pub fn average(&self) -> DVec3 {
        self.values
            .iter()
            .zip(&self.solid_angles)
            .map(|(v, w)| *v * *w)
            .sum::<DVec3>()
            / (4.0 * std::f64::consts::PI)
    }
}

/// Options of [`fit_sg_mixture`].
#[derive(Clone, Debug, PartialEq)]
pub struct EnvFitOptions {
    /// Total number of lobes including the constant term (≥ 2).
    pub lobes: usize,
    /// How many of them are narrow lobes placed greedily at residual peaks (< `lobes`).
    pub narrow_lobes: usize,
    /// Grid columns.
    pub width: usize,
    /// Grid rows.
    pub height: usize,
    /// Stratified samples per cell and axis.
    pub supersample: usize,
    /// Largest narrow-lobe sharpness; `None`: `(height/π)²`, one grid cell per standard deviation.
    pub max_sharpness: Option<f64>,
    /// Coordinate sweeps over the narrow lobes' sharpness (×0.5, ×0.71, ×1.41, ×2 trials).
    pub sharpness_sweeps: usize,
}

impl Default for EnvFitOptions {
    /// 24 lobes (1 constant, 15 broad, 8 narrow) on a 512 × 256 grid with 2 × 2 samples per cell,
    /// 2 sharpness sweeps.
    fn default() -> Self {
        Self {
            lobes: 24,
            narrow_lobes: 8,
            width: 512,
            height: 256,
            supersample: 2,
            max_sharpness: None,
            sharpness_sweeps: 2,
        }
    }
}

/// The result of [`fit_sg_mixture`].
#[derive(Clone, Debug, PartialEq)]
pub struct EnvFit {
    /// The fitted mixture (world frame, non-negative RGB amplitudes).
    pub mixture: SgMixture,
    /// `‖f − mix‖ / ‖f‖` in L2 over the sphere (RGB, on the grid).
    pub relative_l2: f64,
    /// `(∫ mix − ∫ f)/∫ f` over the sphere, luminance (mixture integral in closed form).
    pub integral_error: f64,
    /// Number of narrow lobes placed.
    pub narrow_lobes: usize,
    /// The grid's average radiance `(1/4π)∫ f`.
    pub average: DVec3,
}

struct Design<'a> {
    grid: &'a SphereGrid,
    /// Lobe shapes (unit amplitude).
    shapes: Vec<(DVec3, f64)>,
    /// Dense columns (grid values of each lobe).
    cols: Vec<Vec<f64>>,
    /// Support of each column (cells where it is > 1e-16).
    supp: Vec<Vec<u32>>,
    /// Cached Gram matrix `Σ Ω g_j g_k` (row-major, `cap × cap`, only the leading `K × K` used).
    g: Vec<f64>,
    /// Cached right-hand sides `Σ Ω f g_j`.
    h: Vec<DVec3>,
    cap: usize,
    /// The whole-sphere energy constraint (always present), kept up to date by `push`/`set`.
    sphere: Constraint,
    /// From this lobe on every lobe is narrow and carries a cap constraint (`usize::MAX` until
    /// [`Design::start_narrow`]).
    narrow_from: usize,
    /// The cap constraint of each narrow lobe (`caps[j − narrow_from]`).
    caps: Vec<Constraint>,
}

/// One energy constraint `Σ_k x_k ∫_C g_k = ∫_C f` over a set `C` of cells: its cells (in cell
/// order), `area = Σ_C Ω`, `b = Σ_C Ω f` and `a_k = Σ_C Ω g_k` per column, every sum taken in
/// cell order (so the cached rows are bit for bit the rows a full pass over the grid gives).
#[derive(Clone, Debug)]
struct Constraint {
    /// The cells of `C` in increasing order; `None`: every cell (the whole sphere).
    cells: Option<Vec<u32>>,
    area: f64,
    b: DVec3,
    a: Vec<f64>,
}

impl Constraint {
    fn new(grid: &SphereGrid, cells: Option<Vec<u32>>) -> Self {
        let mut area = 0.0;
        let mut b = DVec3::ZERO;
        let mut add = |m: usize| {
            let w = grid.solid_angles[m];
            area += w;
            b += grid.values[m] * w;
        };
        match &cells {
            Some(c) => c.iter().for_each(|&m| add(m as usize)),
            None => (0..grid.directions.len()).for_each(add),
        }
        Self {
            cells,
            area,
            b,
            a: Vec::new(),
        }
    }

    /// `Σ_C Ω g` for a column `col` with support `supp`, in cell order. Cells outside the
    /// support add exactly zero, so the whole sphere sums the support only.
    fn row_entry(&self, grid: &SphereGrid, col: &[f64], supp: &[u32]) -> f64 {
        let w = &grid.solid_angles;
        let mut acc = 0.0;
        for &m in self.cells.as_deref().unwrap_or(supp) {
            let m = m as usize;
            acc += w[m] * col[m];
        }
        acc
    }
}

/// A [`Design::snapshot`] of one lobe.
struct LobeState {
    shape: (DVec3, f64),
    col: Vec<f64>,
    supp: Vec<u32>,
    g_row: Vec<f64>,
    h: DVec3,
    /// Entry `j` of the sphere's and then every cap's constraint row.
    a: Vec<f64>,
    cap: Option<Constraint>,
}

fn lobe_column(grid: &SphereGrid, axis: DVec3, lam: f64) -> (Vec<f64>, Vec<u32>) {
    let mut col = vec![0.0; grid.directions.len()];
    let mut supp = Vec::new();
    for (m, d) in grid.directions.iter().enumerate() {
        let e = -0.5 * lam * (*d - axis).length_squared();
        if e > -37.0 {
            col[m] = e.exp();
            supp.push(m as u32);
        }
    }
    (col, supp)
}

/// The cells of the cap constraint of a narrow lobe: within `max(3/√λ, 2 cells)` of its axis.
fn cap_cells(grid: &SphereGrid, axis: DVec3, lam: f64) -> Vec<u32> {
    let cell = std::f64::consts::PI / grid.height as f64;
    let rho = (3.0 / lam.sqrt()).max(2.0 * cell);
    grid.directions
        .iter()
        .enumerate()
        .filter(|(_, d)| !((**d - axis).length() >= rho))
        .map(|(m, _)| m as u32)
        .collect()
}

impl<'a> Design<'a> {
    fn new(grid: &'a SphereGrid, cap: usize) -> Self {
        Self {
            grid,
            shapes: Vec::new(),
            cols: Vec::new(),
            supp: Vec::new(),
            g: vec![0.0; cap * cap],
            h: vec![DVec3::ZERO; cap],
            cap,
            sphere: Constraint::new(grid, None),
            narrow_from: usize::MAX,
            caps: Vec::new(),
        }
    }
    /// Every lobe pushed from now on is narrow and gets a cap constraint.
    fn start_narrow(&mut self) {
        self.narrow_from = self.shapes.len();
    }
    fn refresh(&mut self, j: usize) {
        for k in 0..self.shapes.len() {
            let v = self.gram_entry(j, k);
            self.g[j * self.cap + k] = v;
            self.g[k * self.cap + j] = v;
        }
        self.h[j] = self.rhs_entry(j);
    }
    /// The constraint rows' entries of column `j` (just set), and the cap of lobe `j` if it is
    /// narrow (its shape just changed).
    fn refresh_constraints(&mut self, j: usize) {
        let (grid, col, supp) = (self.grid, &self.cols[j], &self.supp[j]);
        for c in std::iter::once(&mut self.sphere).chain(self.caps.iter_mut()) {
            let v = c.row_entry(grid, col, supp);
            if j < c.a.len() {
                c.a[j] = v;
            } else {
                c.a.push(v);
            }
        }
        if j >= self.narrow_from {
            let (axis, lam) = self.shapes[j];
            let mut cap = Constraint::new(grid, Some(cap_cells(grid, axis, lam)));
            cap.a = self
                .cols
                .iter()
                .zip(&self.supp)
                .map(|(col, supp)| cap.row_entry(grid, col, supp))
                .collect();
            let i = j - self.narrow_from;
            if i < self.caps.len() {
                self.caps[i] = cap;
            } else {
                self.caps.push(cap);
            }
        }
    }
    fn push(&mut self, axis: DVec3, lam: f64) {
        let (c, s) = lobe_column(self.grid, axis, lam);
        self.shapes.push((axis, lam));
        self.cols.push(c);
        self.supp.push(s);
        let j = self.shapes.len() - 1;
        self.refresh(j);
        self.refresh_constraints(j);
    }
    fn set(&mut self, j: usize, axis: DVec3, lam: f64) {
        let (c, s) = lobe_column(self.grid, axis, lam);
        self.shapes[j] = (axis, lam);
        self.cols[j] = c;
        self.supp[j] = s;
        self.refresh(j);
        self.refresh_constraints(j);
    }
    /// Everything the design holds about lobe `j` (its column, Gram row, right-hand side and
    /// constraint entries, its cap), for [`restore`](Self::restore) while no other lobe changes.
    fn snapshot(&self, j: usize) -> LobeState {
        let k = self.shapes.len();
        LobeState {
            shape: self.shapes[j],
            col: self.cols[j].clone(),
            supp: self.supp[j].clone(),
            g_row: self.g[j * self.cap..j * self.cap + k].to_vec(),
            h: self.h[j],
            a: std::iter::once(&self.sphere)
                .chain(&self.caps)
                .map(|c| c.a[j])
                .collect(),
            cap: (j >= self.narrow_from).then(|| self.caps[j - self.narrow_from].clone()),
        }
    }
    /// Puts back a [`snapshot`](Self::snapshot) of lobe `j`: the same state as `set` with its
    /// shape (every value is a function of the shapes only).
    fn restore(&mut self, j: usize, s: LobeState) {
        for (k, &v) in s.g_row.iter().enumerate() {
            self.g[j * self.cap + k] = v;
            self.g[k * self.cap + j] = v;
        }
        self.h[j] = s.h;
        for (c, v) in std::iter::once(&mut self.sphere)
            .chain(self.caps.iter_mut())
            .zip(s.a)
        {
            c.a[j] = v;
        }
        if let Some(cap) = s.cap {
            self.caps[j - self.narrow_from] = cap;
        }
        self.shapes[j] = s.shape;
        self.cols[j] = s.col;
        self.supp[j] = s.supp;
    }
    /// Energy constraints: for the whole sphere and for a cap around every narrow lobe,
    /// `Σ_k x_k ∫_C g_k = ∫_C f`, as heavily weighted extra rows `(a, b, w)` (empty caps are
    /// skipped).
    fn constraints(&self) -> impl Iterator<Item = (&[f64], DVec3, f64)> {
        std::iter::once(&self.sphere)
            .chain(&self.caps)
            .filter(|c| c.area > 0.0)
            .map(|c| (c.a.as_slice(), c.b, 1000.0 / c.area))
    }
    fn gram_entry(&self, j: usize, k: usize) -> f64 {
        let (a, b) = if self.supp[j].len() <= self.supp[k].len() {
            (j, k)
        } else {
            (k, j)
        };
        let w = &self.grid.solid_angles;
        self.supp[a]
            .iter()
            .map(|&m| {
                let m = m as usize;
                w[m] * self.cols[a][m] * self.cols[b][m]
            })
            .sum()
    }
    fn rhs_entry(&self, j: usize) -> DVec3 {
        let w = &self.grid.solid_angles;
        self.supp[j]
            .iter()
            .map(|&m| {
                let m = m as usize;
                self.grid.values[m] * (w[m] * self.cols[j][m])
            })
            .sum()
    }
}

/// Lawson–Hanson NNLS in normal-equation form: `min xᵀGx − 2hᵀx`, `x ≥ 0` (`G` unit-diagonal
/// scaled by the caller).
fn nnls(g: &[f64], h: &[f64], k: usize) -> Vec<f64> {
    let mut x = vec![0.0; k];
    let mut passive = vec![false; k];
    let tol = 1e-12 * h.iter().map(|v| v.abs()).fold(1e-300, f64::max);
    for _outer in 0..3 * k + 10 {
        let w: Vec<f64> = (0..k)
            .map(|i| h[i] - (0..k).map(|j| g[i * k + j] * x[j]).sum::<f64>())
            .collect();
        let cand = (0..k)
            .filter(|&i| !passive[i] && w[i] > tol)
            .max_by(|&a, &b| w[a].total_cmp(&w[b]));
        let Some(j) = cand else { break };
        passive[j] = true;
        for _inner in 0..3 * k + 10 {
            let idx: Vec<usize> = (0..k).filter(|&i| passive[i]).collect();
            let p = idx.len();
            let mut a = vec![0.0; p * p];
            let mut b = vec![0.0; p];
            for (r, &i) in idx.iter().enumerate() {
                b[r] = h[i];
                for (c, &jj) in idx.iter().enumerate() {
                    a[r * p + c] = g[i * k + jj] + if r == c { 1e-10 } else { 0.0 };
                }
            }
            let Some(s) = solve_spd(&a, p, &b) else {
                passive[j] = false;
                break;
            };
            if s.iter().all(|&v| v > 0.0) {
                for (r, &i) in idx.iter().enumerate() {
                    x[i] = s[r];
                }
                break;
            }
            let mut alpha = f64::INFINITY;
            for (r, &i) in idx.iter().enumerate() {
                if s[r] <= 0.0 {
                    let d = x[i] - s[r];
                    if d > 0.0 {
                        alpha = alpha.min(x[i] / d);
                    }
                }
            }
            if !alpha.is_finite() {
                alpha = 0.0;
            }
            for (r, &i) in idx.iter().enumerate() {
                x[i] += alpha * (s[r] - x[i]);
                if x[i] <= 1e-15 * x[i].abs().max(1.0) || s[r] <= 0.0 && x[i] <= 0.0 {
                    x[i] = 0.0;
                    passive[i] = false;
                }
            }
        }
    }
    x
}

/// Amplitudes by NNLS per channel (grid least squares plus the energy constraints of
/// [`Design::constraints`]); returns them, the augmented objective and the plain grid
/// `Σ Ω |f − mix|²`.
fn solve_amplitudes(d: &Design<'_>, total_sq: f64) -> (Vec<DVec3>, f64, f64) {
    let k = d.shapes.len();
    let g0: Vec<f64> = (0..k * k)
        .map(|ij| d.g[(ij / k) * d.cap + ij % k])
        .collect();
    let h0: Vec<DVec3> = d.h[..k].to_vec();
    let mut g = g0.clone();
    let mut h = h0.clone();
    let mut aug_const = 0.0;
    for (a, b, w) in d.constraints() {
        for i in 0..k {
            h[i] += b * (w * a[i]);
            for j in 0..k {
                g[i * k + j] += w * a[i] * a[j];
            }
        }
        aug_const += w * b.length_squared();
    }
    let scale: Vec<f64> = (0..k)
        .map(|j| 1.0 / g[j * k + j].max(1e-300).sqrt())
        .collect();
    let gs: Vec<f64> = (0..k * k)
        .map(|ij| g[ij] * scale[ij / k] * scale[ij % k])
        .collect();
    let mut amps = vec![DVec3::ZERO; k];
    for c in 0..3 {
        let hc: Vec<f64> = (0..k).map(|j| h[j][c] * scale[j]).collect();
        let y = nnls(&gs, &hc, k);
        for j in 0..k {
            amps[j][c] = y[j] * scale[j];
        }
    }
    let objective = |g: &[f64], h: &[DVec3], base: f64| -> f64 {
        let mut v = base;
        for c in 0..3 {
            for i in 0..k {
                v -= 2.0 * amps[i][c] * h[i][c];
                for j in 0..k {
                    v += amps[i][c] * g[i * k + j] * amps[j][c];
                }
            }
        }
        v.max(0.0)
    };
    let aug = objective(&g, &h, total_sq + aug_const);
    let sse = objective(&g0, &h0, total_sq);
    (amps, aug, sse)
}

/// Fits a non-negative RGB SG mixture to the environment `f` (world direction → radiance).
/// Deterministic: same closure and options, same mixture.
///
/// # Errors
/// [`Error::InvalidParameter`] for `lobes < 2`, `narrow_lobes >= lobes` or bad grid sizes;
/// [`Error::NonFiniteSample`] if `f` returns NaN/inf.
pub fn fit_sg_mixture(f: impl Fn(DVec3) -> DVec3, options: &EnvFitOptions) -> Result<EnvFit> {
    if options.lobes < 2 || options.narrow_lobes >= options.lobes {
        return Err(Error::InvalidParameter {
            name: "lobes",
            value: options.lobes as f64,
            reason: "need lobes >= 2 and narrow_lobes < lobes",
        });
    }
    let grid = SphereGrid::sample(f, options.width, options.height, options.supersample)?;
    fit_on_grid(&grid, options)
}

/// [`fit_sg_mixture`] on an already sampled grid.
///
/// # Errors
/// As [`fit_sg_mixture`] for the options; [`Error::LengthMismatch`] if the grid's vectors do not
/// all have `width · height` entries; [`Error::NonFiniteSample`] for a non-finite value or solid
/// angle.
pub fn fit_on_grid(grid: &SphereGrid, options: &EnvFitOptions) -> Result<EnvFit> {
    if options.lobes < 2 || options.narrow_lobes >= options.lobes {
        return Err(Error::InvalidParameter {
            name: "lobes",
            value: options.lobes as f64,
            reason: "need lobes >= 2 and narrow_lobes < lobes",
        });
    }
    let cells = grid.width * grid.height;
    for (what, len) in [
        ("grid directions", grid.directions.len()),
        ("grid solid angles", grid.solid_angles.len()),
        ("grid values", grid.values.len()),
    ] {
        if len != cells || cells == 0 {
            return Err(Error::LengthMismatch {
                what,
                expected: cells,
                found: len,
            });
        }
    }
    if let Some((index, v)) = grid
        .values
        .iter()
        .zip(&grid.solid_angles)
        .enumerate()
        .find(|(_, (v, w))| !v.is_finite() || !w.is_finite())
        .map(|(i, (v, w))| (i, v.x + v.y + v.z + w))
    {
        return Err(Error::NonFiniteSample { index, value: v });
    }
    let total_sq: f64 = grid
        .values
        .iter()
        .zip(&grid.solid_angles)
        .map(|(v, w)| v.length_squared() * w)
        .sum();
    let broad = options.lobes - 1 - options.narrow_lobes;
    let mut d = Design::new(grid, options.lobes);
    d.push(DVec3::Z, 0.0);
    if broad > 0 {
        let spacing = (4.0 * std::f64::consts::PI / broad as f64).sqrt();
        let lam_b = 2.0 / (spacing * spacing);
        for a in fibonacci_sphere(broad, 0.0) {
            d.push(a, lam_b);
        }
    }
    let cell = std::f64::consts::PI / grid.height as f64;
    let lam_max = options
        .max_sharpness
        .unwrap_or(1.0 / (cell * cell))
        .max(1.0);
    let lam_min_narrow = if broad > 0 {
        8.0 * broad as f64 / (4.0 * std::f64::consts::PI)
    } else {
        2.0
    }
    .min(lam_max);
    let first_narrow = d.shapes.len();
    d.start_narrow();
    let (mut amps, mut obj, mut sse) = solve_amplitudes(&d, total_sq);
    for _ in 0..options.narrow_lobes {
        // Residual luminance at the cells.
        // The mixture at the cells, summed lobe by lobe in lobe order: every cell gets the same
        // additions as `Σ_j a_j g_j(m)` in that order, without the exact zeros (cells outside a
        // lobe's support, lobes with zero amplitude).
        let mut mix = vec![DVec3::ZERO; grid.values.len()];
        for ((col, supp), a) in d.cols.iter().zip(&d.supp).zip(&amps) {
            if *a == DVec3::ZERO {
                continue;
            }
            for &m in supp {
                let m = m as usize;
                mix[m] += *a * col[m];
            }
        }
        let res: Vec<f64> = grid
            .values
            .iter()
            .zip(&mix)
            .map(|(v, x)| luminance(*v - *x))
            .collect();
        let Some((peak, &vp)) = res.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) else {
            break;
        };
        if !(vp > 0.0) {
            break;
        }
        let axis = grid.directions[peak];
        // Moment estimate of the sharpness: cap energy E ≈ 2π v_p (1 − e^{−λρ²/2})/λ.
        let rho = 4.0 * cell;
        let energy: f64 = grid
            .directions
            .iter()
            .zip(&res)
            .zip(&grid.solid_angles)
            .filter(|((dir, _), _)| (**dir - axis).length() < rho)
            .map(|((_, r), w)| r.max(0.0) * w)
            .sum();
        let mut lam = lam_max;
        if energy > 0.0 {
            lam = 2.0 * std::f64::consts::PI * vp / energy;
            for _ in 0..8 {
                lam = 2.0 * std::f64::consts::PI * vp * (1.0 - (-0.5 * lam * rho * rho).exp())
                    / energy;
            }
        }
        let lam = lam.clamp(lam_min_narrow, lam_max);
        d.push(axis, lam);
        let (a, o, s) = solve_amplitudes(&d, total_sq);
        amps = a;
        obj = o;
        sse = s;
    }
    // Coordinate sweeps over the narrow lobes' sharpness.
    for _ in 0..options.sharpness_sweeps {
        for j in first_narrow..d.shapes.len() {
            let (axis, lam0) = d.shapes[j];
            let mut best = (obj, lam0, amps.clone(), sse);
            // The best lobe state so far, restored at the end instead of recomputed.
            let mut best_state = d.snapshot(j);
            for fct in [
                0.5,
                std::f64::consts::FRAC_1_SQRT_2,
                std::f64::consts::SQRT_2,
                2.0,
            ] {
                let lam = (lam0 * fct).clamp(lam_min_narrow, lam_max);
                if lam == lam0 {
                    continue;
                }
                d.set(j, axis, lam);
                let (a, o, s) = solve_amplitudes(&d, total_sq);
                if o < best.0 {
                    best = (o, lam, a, s);
                    best_state = d.snapshot(j);
                }
            }
            debug_assert_eq!(best_state.shape, (axis, best.1));
            d.restore(j, best_state);
            obj = best.0;
            amps = best.2;
            sse = best.3;
        }
    }
    let lobes: Vec<RgbLobe> = d
        .shapes
        .iter()
        .zip(&amps)
        .filter(|(_, a)| a.max_element() > 0.0)
        .map(|(&(axis, lam), &color)| RgbLobe {
            shape: SphericalGaussian::from_normalized(axis, lam, 1.0),
            color,
        })
        .collect();
    let narrow = lobes.len().saturating_sub(
        d.shapes[..first_narrow]
            .iter()
            .zip(&amps)
            .filter(|(_, a)| a.max_element() > 0.0)
            .count(),
    );
    let mix_integral: f64 = lobes
        .iter()
        .map(|l| luminance(l.color) * sphere_integral(l.shape.sharpness()))
        .sum();
    let average = grid.average();
    let f_integral = luminance(average) * 4.0 * std::f64::consts::PI;
    Ok(EnvFit {
        mixture: SgMixture::new(lobes).expect("NNLS amplitudes are finite"),
        relative_l2: (sse / total_sq.max(1e-300)).sqrt(),
        integral_error: (mix_integral - f_integral) / f_integral.abs().max(1e-300),
        narrow_lobes: narrow,
        average,
    })
}

/// A quadrature `Q` applied to the residual `f − mix` of an SG mixture (world frame), plus the
/// exact `∫_H mix p` of the mixture rotated into the shading frame.
///
/// With a **zero-mean** [`BmcQuadrature`] as base this is BMC with the mixture as prior mean
/// (`Î = Ī + wᵀ(Y − F̄)`); with a [`QmcQuadrature`] it is QMC with the mixture as control variate
/// ([`ControlVariateQmc`]). The base must have been built for `measure` (and, for BMC, with a zero
/// prior mean, otherwise that mean is added on top of the mixture). View-dependent measures are
/// not supported: the measure is the same in every shading frame.
#[derive(Clone, Debug)]
pub struct MixtureControlVariate<Q> {
    base: Q,
    mixture: SgMixture,
    measure: SgMeasure,
}

/// QMC with an SG mixture as control variate.
pub type ControlVariateQmc = MixtureControlVariate<QmcQuadrature>;

impl<Q: Quadrature> MixtureControlVariate<Q> {
    /// Wraps `base` (built for `measure`) with the world-frame `mixture`. The mixture's integral
    /// is computed per shading frame by `measure`'s route: pass
    /// `measure.with_route(Route::Fast)` for render time (one table lookup per lobe instead of an
    /// exact quadrature; error ≤ 1e-12 of each lobe's full-sphere integral).
    #[must_use]
    pub fn new(base: Q, mixture: SgMixture, measure: SgMeasure) -> Self {
        Self {
            base,
            mixture,
            measure,
        }
    }

    /// The wrapped quadrature.
    pub fn base(&self) -> &Q {
        &self.base
    }

    /// The mixture (world frame).
    pub fn mixture(&self) -> &SgMixture {
        &self.mixture
    }

    /// The quadrature at one shading frame (computes `∫_H mix p` there once); it implements
    /// [`Quadrature`] with sample values taken in that frame.
    pub fn at(&self, frame: &Frame) -> AtFrame<'_, Q> {
        AtFrame {
            cv: self,
            frame: *frame,
            mean_integral: self.mixture.integral_in(frame, &self.measure),
        }
    }

    /// Samples `f` (world directions) at levels `1..=level` in `frame` and returns the estimate.
    ///
    /// # Errors
    /// As [`Quadrature::integrate_level`].
    pub fn integrate_level(
        &self,
        frame: &Frame,
        level: usize,
        f: impl FnMut(DVec3) -> DVec3,
    ) -> Result<Estimate<DVec3>> {
        self.at(frame).integrate_level(frame, level, f)
    }
}

/// A [`MixtureControlVariate`] bound to one shading frame (see [`MixtureControlVariate::at`]).
#[derive(Clone, Debug)]
pub struct AtFrame<'a, Q> {
    cv: &'a MixtureControlVariate<Q>,
    frame: Frame,
    mean_integral: DVec3,
}

impl<Q: Quadrature> AtFrame<'_, Q> {
    /// `∫_H mix p` in this frame.
    #[must_use]
    pub fn mean_integral(&self) -> DVec3 {
        self.mean_integral
    }

    fn residuals(&self, values: &[DVec3]) -> Vec<DVec3> {
        values
            .iter()
            .zip(self.cv.base.directions())
            .map(|(v, &d)| *v - self.cv.mixture.value(self.frame.to_world(d)))
            .collect()
    }
}

impl<Q: Quadrature> Quadrature for AtFrame<'_, Q> {
    fn directions(&self) -> &[DVec3] {
        self.cv.base.directions()
    }
    fn num_levels(&self) -> usize {
        self.cv.base.num_levels()
    }
    fn level_end(&self, level: usize) -> usize {
        self.cv.base.level_end(level)
    }
    fn estimate_rgb(&self, values: &[DVec3]) -> Result<Estimate<DVec3>> {
        let e = self.cv.base.estimate_rgb(&self.residuals(values))?;
        Ok(Estimate {
            mean: self.mean_integral + e.mean,
            ..e
        })
    }
    fn estimate(&self, values: &[f64]) -> Result<Estimate<f64>> {
        let r: Vec<f64> = values
            .iter()
            .zip(self.cv.base.directions())
            .map(|(v, &d)| v - self.cv.mixture.value(self.frame.to_world(d)).x)
            .collect();
        let e = self.cv.base.estimate(&r)?;
        Ok(Estimate {
            mean: self.mean_integral.x + e.mean,
            ..e
        })
    }
    fn scaled_std_dev(&self, values: &[DVec3]) -> Option<DVec3> {
        self.cv.base.scaled_std_dev(&self.residuals(values))
    }
    fn scale_statistics(&self, values: &[DVec3]) -> Result<crate::calibration::ScaleStatistics> {
        self.cv.base.scale_statistics(&self.residuals(values))
    }
}

/// Which prior mean [`EnvironmentPrior::from_fn`] uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum MeanKind {
    /// The map's average radiance.
    Constant,
    /// The GLS constant estimated per shading point (THEORY §2.3).
    Gls,
    /// An SG mixture fitted to the map ([`fit_sg_mixture`]).
    #[default]
    Mixture,
}

/// Options of [`EnvironmentPrior::from_fn`].
#[derive(Clone, Debug, PartialEq)]
pub struct EnvPriorOptions {
    /// The prior mean.
    pub mean: MeanKind,
    /// The SG-mixture fit (also gives the map average for [`MeanKind::Constant`]).
    pub env_fit: EnvFitOptions,
    /// The hyperparameter rule and its search (its `mean` is replaced by the one fitted here).
    pub fit: FitOptions,
    /// Number of Fibonacci training normals.
    pub training_normals: usize,
    /// Dense-QMC samples per training normal for the held-out references.
    pub reference_samples: usize,
}

impl Default for EnvPriorOptions {
    /// Mixture mean, default fit, 256 training normals, 4096 reference samples.
    fn default() -> Self {
        Self {
            mean: MeanKind::default(),
            env_fit: EnvFitOptions::default(),
            fit: FitOptions::default(),
            training_normals: 256,
            reference_samples: 4096,
        }
    }
}

/// A GP prior fitted to an environment: the prior mean (constant, GLS or SG mixture) and the
/// hyperparameters chosen by a rule on the hemispheres the integrals see.
#[derive(Clone, Debug)]
pub struct EnvironmentPrior {
    /// The fitted hyperparameters.
    pub hyper: FittedHyper,
    /// The SG-mixture fit (always computed; the mean only for [`MeanKind::Mixture`]).
    pub env_fit: EnvFit,
    /// The mean kind.
    pub mean_kind: MeanKind,
}

impl EnvironmentPrior {
    /// One call from an environment (world direction → RGB radiance) and the plan's sample
    /// directions (local frame) to a fitted prior.
    ///
    /// # Errors
    /// As [`fit_sg_mixture`], [`TrainingSet::from_fn`] and [`hyper::fit`];
    /// [`Error::InvalidParameter`] for `training_normals == 0`.
    pub fn from_fn(
        f: impl Fn(DVec3) -> DVec3,
        points: &PointSet,
        options: &EnvPriorOptions,
    ) -> Result<Self> {
        if options.training_normals == 0 {
            return Err(Error::InvalidParameter {
                name: "training_normals",
                value: 0.0,
                reason: "need at least one training normal",
            });
        }
        let env_fit = fit_sg_mixture(&f, &options.env_fit)?;
        let mean = match options.mean {
            MeanKind::Constant => MeanModel::Constant(env_fit.average),
            MeanKind::Gls => MeanModel::Gls,
            MeanKind::Mixture => MeanModel::Mixture(env_fit.mixture.clone()),
        };
        let normals = fibonacci_sphere(options.training_normals, 0.5);
        let mut training = TrainingSet::from_fn(points, &normals, &f)?;
        let mut fit = options.fit.clone();
        fit.mean = mean;
        if fit.rule.needs_references() {
            let control = match &fit.mean {
                MeanModel::Mixture(m) => Some(m),
                _ => Some(&env_fit.mixture),
            };
            training =
                training.with_references(&fit.measure, options.reference_samples, control, &f)?;
        }
        let hyper = hyper::fit(&training, &fit)?;
        Ok(Self {
            hyper,
            env_fit,
            mean_kind: options.mean,
        })
    }

    /// [`from_fn`](Self::from_fn) on the **remainder** `R = L · min(1, t/Y)` of a light split
    /// ([`crate::lights`]): the SG mixture, the training values and the held-out references all
    /// see the bounded remainder, in the split's reconstruction. The lights' part is then added
    /// exactly at render time ([`LightSplit::integrate_measure`] and friends), so the estimate of
    /// `∫ L p` is `∫ R p` (estimated) `+ ∫ S p` (exact).
    ///
    /// # Errors
    /// As [`from_fn`](Self::from_fn).
    ///
    /// # Example
    /// ```no_run
    /// use adaptive_bmc::envprior::{EnvPriorOptions, EnvironmentPrior};
    /// use adaptive_bmc::lights::{LatLongMap, LightSplit, SplitOptions};
    /// use adaptive_bmc::prelude::*;
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// # let map = LatLongMap::new(4, 2, vec![[1.0; 3]; 8])?;
    /// let split = LightSplit::new(&map, &SplitOptions::default())?;
    /// let points = Sobol::new(HemisphereMap::Uniform).generate(40)?;
    /// let prior = EnvironmentPrior::from_split(&split, &points, &EnvPriorOptions::default())?;
    /// # Ok(())
    /// # }
    /// ```
    ///
    /// [`LightSplit::integrate_measure`]: crate::lights::LightSplit::integrate_measure
    pub fn from_split(
        split: &LightSplit,
        points: &PointSet,
        options: &EnvPriorOptions,
    ) -> Result<Self> {
        Self::from_fn(|d| split.remainder_radiance(d), points, options)
    }

    /// The mixture used as prior mean: the fitted SG mixture for [`MeanKind::Mixture`], else the
    /// map average as a single constant lobe.
    #[must_use]
    pub fn mixture(&self) -> SgMixture {
        match self.mean_kind {
            MeanKind::Mixture => self.env_fit.mixture.clone(),
            _ => constant_mixture(self.env_fit.average)
                .expect("the fitted average is finite (checked by the grid sampling)"),
        }
    }

    /// The fitted prior with the mean in the **world** frame (transform it into each shading frame
    /// before using it with a plan, or use [`plan`](Self::plan)).
    ///
    /// # Errors
    /// As [`FittedHyper::prior`].
    pub fn world_prior(&self) -> Result<GpPrior<SeKernel, SgMixture>> {
        self.hyper.prior(self.mixture())
    }

    /// The fitted kernel and noise with a zero mean, for the base plan of a
    /// [`MixtureControlVariate`].
    ///
    /// # Errors
    /// As [`FittedHyper::prior`].
    pub fn zero_mean_prior(&self) -> Result<GpPrior<SeKernel, ConstantMean>> {
        self.hyper.prior(ConstantMean::ZERO)
    }

    /// A ready BMC plan over `levels` for `measure`: a zero-mean plan with the fitted kernel
    /// wrapped by the mean mixture (for [`MeanKind::Gls`] the map average is used as a fixed
    /// constant; use [`hyper::gls_weights`] for the GLS estimate).
    ///
    /// # Errors
    /// As [`BmcQuadrature::builder`]'s `build`.
    pub fn plan(
        &self,
        measure: SgMeasure,
        levels: Vec<PointSet>,
    ) -> Result<MixtureControlVariate<BmcQuadrature>> {
        let plan = BmcQuadrature::builder(self.zero_mean_prior()?, measure.clone())
            .levels(levels)
            .build()?;
        Ok(MixtureControlVariate::new(
            plan,
            self.mixture(),
            measure.with_route(Route::Fast),
        ))
    }
}

/// A constant as a one-lobe mixture (sharpness 0).
///
/// # Errors
/// [`Error::InvalidParameter`] if `c` is not finite.
pub fn constant_mixture(c: DVec3) -> Result<SgMixture> {
    SgMixture::new(vec![RgbLobe {
        shape: SphericalGaussian::from_normalized(DVec3::Z, 0.0, 1.0),
        color: c,
    }])
}

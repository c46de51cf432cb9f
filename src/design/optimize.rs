//! Minimisation of the posterior variance over directions on the hemisphere: Riemannian L-BFGS on
//! the product of unit spheres, with a projection retraction, hemisphere clamping and an Armijo
//! backtracking line search; several deterministic starts, the best result kept.

use glam::DVec3;

use super::greedy::{fibonacci_candidates, greedy_extend, DEFAULT_CANDIDATES};
use super::DesignObjective;
use crate::error::{Error, Result};
use crate::points::{Fibonacci, PointGenerator, Sobol, UniformRandom};
use crate::warp::HemisphereMap;

/// A starting configuration for [`optimize`].
#[derive(Clone, Debug, PartialEq)]
pub enum Start {
    /// Hemispherical spherical Fibonacci points.
    Fibonacci,
    /// Owen-scrambled Sobol points through the cosine map, with this scrambling seed.
    Sobol(u32),
    /// Seeded pseudo-random points through the uniform map.
    Random(u64),
    /// Greedy sequential placement over [`DEFAULT_CANDIDATES`] Fibonacci candidates (continuing
    /// the objective's fixed points).
    Greedy,
    /// Explicit directions (must have the requested count).
    Given(Vec<DVec3>),
}

impl Start {
    /// A short label (`"fibonacci"`, `"sobol:SEED"`, `"random:SEED"`, `"greedy"`, `"given"`).
    #[must_use]
    pub fn label(&self) -> String {
        match self {
            Start::Fibonacci => "fibonacci".into(),
            Start::Sobol(s) => format!("sobol:{s}"),
            Start::Random(s) => format!("random:{s}"),
            Start::Greedy => "greedy".into(),
            Start::Given(_) => "given".into(),
        }
    }

    fn directions(&self, objective: &DesignObjective, n: usize) -> Result<Vec<DVec3>> {
        Ok(match self {
            Start::Fibonacci => Fibonacci.generate(n)?.directions().to_vec(),
            Start::Sobol(seed) => Sobol::owen(HemisphereMap::Cosine, *seed)
                .generate(n)?
                .directions()
                .to_vec(),
            Start::Random(seed) => UniformRandom::new(HemisphereMap::Uniform, *seed)
                .generate(n)?
                .directions()
                .to_vec(),
            Start::Greedy => {
                greedy_extend(objective, n, &fibonacci_candidates(DEFAULT_CANDIDATES)?)?.0
            }
            Start::Given(d) => {
                if d.len() != n {
                    return Err(Error::LengthMismatch {
                        what: "given start directions",
                        expected: n,
                        found: d.len(),
                    });
                }
                d.clone()
            }
        })
    }
}

/// Options of [`optimize`].
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizeOptions {
    /// The starting configurations; each is optimised and the lowest variance kept (ties: the
    /// earliest start).
    pub starts: Vec<Start>,
    /// Maximum L-BFGS iterations per start.
    pub max_iterations: usize,
    /// L-BFGS memory (number of stored pairs).
    pub memory: usize,
    /// Stop when `ln V` decreased by less than this over the last 10 iterations.
    pub tolerance: f64,
    /// Largest angular move of one point in one step (radians).
    pub max_step: f64,
}

impl Default for OptimizeOptions {
    /// Starts `[Fibonacci, Sobol(1), Random(1), Greedy]`, 800 iterations, memory 12,
    /// tolerance 1e-9, max step 0.2 rad.
    fn default() -> Self {
        Self {
            starts: vec![
                Start::Fibonacci,
                Start::Sobol(1),
                Start::Random(1),
                Start::Greedy,
            ],
            max_iterations: 800,
            memory: 12,
            tolerance: 1e-9,
            max_step: 0.2,
        }
    }
}

/// The outcome of [`optimize`].
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizeResult {
    /// The optimised free directions (unit, `z ≥ 0`).
    pub directions: Vec<DVec3>,
    /// `V(fixed ∪ directions)`.
    pub variance: f64,
    /// The label of the winning start ([`Start::label`]).
    pub start: String,
    /// Per start: label, initial and final variance, iterations used.
    pub history: Vec<(String, f64, f64, usize)>,
}

/// Minimises `V(fixed ∪ X)` over `n` free directions `X` on the hemisphere, from each start in
/// `options`, and returns the best.
///
/// The iteration is a Riemannian L-BFGS on `ln V` (scale-free) over the product of unit spheres:
/// the two-loop recursion on tangent vectors (stored pairs are re-projected onto the current
/// tangent spaces), the retraction `x ← normalize(x + t d)`, then `z ← max(z, 0)` and
/// renormalisation (points pushed below the horizon are clamped onto it; for points on the
/// horizon the downward component of the search direction is removed), and an Armijo
/// backtracking line search (`c1 = 1e-4`, halving). The memory is reset whenever the direction is
/// not a descent direction or the line search fails. Single-threaded and deterministic: the same
/// inputs give bit-identical output on a given platform.
///
/// # Errors
/// [`Error::Empty`] if `n == 0` or `options.starts` is empty; errors of the starts and of the
/// objective.
pub fn optimize(
    objective: &DesignObjective,
    n: usize,
    options: &OptimizeOptions,
) -> Result<OptimizeResult> {
    if n == 0 {
        return Err(Error::Empty { what: "point set" });
    }
    if options.starts.is_empty() {
        return Err(Error::Empty {
            what: "optimisation starts",
        });
    }
    let mut best: Option<(Vec<DVec3>, f64, String)> = None;
    let mut history = Vec::new();
    for start in &options.starts {
        let x0 = start.directions(objective, n)?;
        let v_start = objective.variance(&x0)?;
        let (x, v, iters) = lbfgs(objective, x0, options)?;
        history.push((start.label(), v_start, v, iters));
        if best.as_ref().is_none_or(|(_, bv, _)| v < *bv) {
            best = Some((x, v, start.label()));
        }
    }
    let (directions, variance, start) = best.expect("at least one start");
    Ok(OptimizeResult {
        directions,
        variance,
        start,
        history,
    })
}

fn dot(a: &[DVec3], b: &[DVec3]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x.dot(*y)).sum()
}

fn project(x: &[DVec3], v: &mut [DVec3]) {
    for (vi, xi) in v.iter_mut().zip(x) {
        *vi -= vi.dot(*xi) * *xi;
    }
}

/// Removes the downward component of `d` at points on the horizon.
fn constrain(x: &[DVec3], d: &mut [DVec3]) {
    for (di, xi) in d.iter_mut().zip(x) {
        if xi.z <= 0.0 && di.z < 0.0 {
            di.z = 0.0;
        }
    }
}

fn retract(x: &[DVec3], d: &[DVec3], t: f64) -> Vec<DVec3> {
    x.iter()
        .zip(d)
        .map(|(xi, di)| {
            let mut y = (*xi + t * *di).normalize();
            if !(y.z >= 0.0) {
                y.z = 0.0;
                let l = y.length();
                y = if l > 0.0 { y / l } else { DVec3::X };
            }
            y
        })
        .collect()
}

/// `ln V` and its gradient (`∇V / V`).
fn log_objective(objective: &DesignObjective, x: &[DVec3]) -> Result<(f64, Vec<DVec3>)> {
    let (v, mut g) = objective.variance_and_gradient(x)?;
    if !(v > 0.0) {
        // Round-off floor: keep the raw gradient direction, value −∞-like but finite.
        return Ok((f64::MIN_POSITIVE.ln(), g));
    }
    for gi in &mut g {
        *gi /= v;
    }
    Ok((v.ln(), g))
}

fn lbfgs(
    objective: &DesignObjective,
    mut x: Vec<DVec3>,
    options: &OptimizeOptions,
) -> Result<(Vec<DVec3>, f64, usize)> {
    let (mut f, mut g) = log_objective(objective, &x)?;
    let mut s_list: Vec<Vec<DVec3>> = Vec::new();
    let mut y_list: Vec<Vec<DVec3>> = Vec::new();
    let mut f_hist = vec![f];
    let mut iters = 0;
    let mut failures = 0;
    while iters < options.max_iterations {
        iters += 1;
        // Two-loop recursion.
        let mut q: Vec<DVec3> = g.clone();
        let k = s_list.len();
        let mut alpha = vec![0.0; k];
        let mut rho = vec![0.0; k];
        for i in (0..k).rev() {
            rho[i] = 1.0 / dot(&y_list[i], &s_list[i]);
            alpha[i] = rho[i] * dot(&s_list[i], &q);
            for (qj, yj) in q.iter_mut().zip(&y_list[i]) {
                *qj -= alpha[i] * *yj;
            }
        }
        if k > 0 {
            let gamma = dot(&s_list[k - 1], &y_list[k - 1]) / dot(&y_list[k - 1], &y_list[k - 1]);
            for qj in &mut q {
                *qj *= gamma;
            }
        }
        for i in 0..k {
            let beta = rho[i] * dot(&y_list[i], &q);
            for (qj, sj) in q.iter_mut().zip(&s_list[i]) {
                *qj += (alpha[i] - beta) * *sj;
            }
        }
        let mut d: Vec<DVec3> = q.iter().map(|v| -*v).collect();
        project(&x, &mut d);
        constrain(&x, &mut d);
        let mut slope = dot(&g, &d);
        if !(slope < 0.0) {
            s_list.clear();
            y_list.clear();
            d = g.iter().map(|v| -*v).collect();
            constrain(&x, &mut d);
            slope = dot(&g, &d);
            if !(slope < 0.0) {
                break;
            }
        }
        // Initial step: 1 for quasi-Newton steps, capped so that no point moves more than
        // max_step (and to 0.02 rad for a plain gradient step).
        let dmax = d.iter().map(|v| v.length()).fold(0.0, f64::max);
        let mut t = if s_list.is_empty() { 0.02 / dmax } else { 1.0 };
        if t * dmax > options.max_step {
            t = options.max_step / dmax;
        }
        let mut accepted = None;
        for _ in 0..40 {
            let xn = retract(&x, &d, t);
            if let Ok((fnew, gnew)) = log_objective(objective, &xn) {
                if fnew <= f + 1e-4 * t * slope {
                    accepted = Some((xn, fnew, gnew));
                    break;
                }
            }
            t *= 0.5;
        }
        let Some((xn, fnew, mut gnew)) = accepted else {
            failures += 1;
            if s_list.is_empty() || failures > 2 {
                break;
            }
            s_list.clear();
            y_list.clear();
            continue;
        };
        // Curvature pair in the new tangent spaces.
        let mut s: Vec<DVec3> = xn.iter().zip(&x).map(|(a, b)| *a - *b).collect();
        project(&xn, &mut s);
        let mut gold = g.clone();
        project(&xn, &mut gold);
        project(&xn, &mut gnew);
        let y: Vec<DVec3> = gnew.iter().zip(&gold).map(|(a, b)| *a - *b).collect();
        for v in s_list.iter_mut().chain(y_list.iter_mut()) {
            project(&xn, v);
        }
        let sy = dot(&s, &y);
        if sy > 1e-12 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() {
            s_list.push(s);
            y_list.push(y);
            if s_list.len() > options.memory {
                s_list.remove(0);
                y_list.remove(0);
            }
        }
        x = xn;
        f = fnew;
        g = gnew;
        f_hist.push(f);
        if f_hist.len() > 10 && f_hist[f_hist.len() - 11] - f < options.tolerance {
            break;
        }
    }
    let v = objective.variance(&x)?;
    Ok((x, v, iters))
}

/// The rotation angle `α ∈ [0, 2π)` about the normal minimising `V(fixed ∪ R_α X)` for the
/// objective's fixed points (THEORY §6.4): a grid of `grid` angles, then golden-section refinement
/// (60 steps) around the best grid angle. Returns `(α, V)`.
///
/// # Errors
/// [`Error::InvalidParameter`] if `grid < 3`; errors of the objective.
pub fn best_rotation(objective: &DesignObjective, x: &[DVec3], grid: usize) -> Result<(f64, f64)> {
    if grid < 3 {
        return Err(Error::InvalidParameter {
            name: "grid",
            value: grid as f64,
            reason: "the rotation grid needs at least 3 angles",
        });
    }
    let rot = |a: f64| -> Vec<DVec3> {
        let (s, c) = a.sin_cos();
        x.iter()
            .map(|w| DVec3::new(c * w.x - s * w.y, s * w.x + c * w.y, w.z))
            .collect()
    };
    let eval = |a: f64| objective.variance(&rot(a));
    let step = std::f64::consts::TAU / grid as f64;
    let mut best = (0.0, eval(0.0)?);
    for k in 1..grid {
        let a = k as f64 * step;
        let v = eval(a)?;
        if v < best.1 {
            best = (a, v);
        }
    }
    let (mut lo, mut hi) = (best.0 - step, best.0 + step);
    let r = 0.5 * (5f64.sqrt() - 1.0);
    let mut a1 = hi - r * (hi - lo);
    let mut a2 = lo + r * (hi - lo);
    let mut f1 = eval(a1)?;
    let mut f2 = eval(a2)?;
    for _ in 0..60 {
        if f1 < f2 {
            hi = a2;
            a2 = a1;
            f2 = f1;
            a1 = hi - r * (hi - lo);
            f1 = eval(a1)?;
        } else {
            lo = a1;
            a1 = a2;
            f1 = f2;
            a2 = lo + r * (hi - lo);
            f2 = eval(a2)?;
        }
    }
    let (a, v) = if f1 < f2 { (a1, f1) } else { (a2, f2) };
    if v < best.1 {
        Ok((a.rem_euclid(std::f64::consts::TAU), v))
    } else {
        Ok(best)
    }
}

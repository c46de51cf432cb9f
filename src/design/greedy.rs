//! Greedy sequential placement (sequential Bayesian quadrature, Huszár & Duvenaud 2012;
//! THEORY §6.6): add, one at a time, the candidate that most reduces the posterior variance,
//! `ΔV(x) = z2(x)² / (k2(x,x) + σn²)`, with an incremental Cholesky factor (O(M·N) per added
//! point for M candidates).

use glam::DVec3;

use super::DesignObjective;
use crate::error::{Error, Result};
use crate::kernel::Kernel;
use crate::points::{Fibonacci, PointGenerator};

/// The default number of candidate directions for greedy placement (hemispherical Fibonacci).
pub const DEFAULT_CANDIDATES: usize = 4096;

/// `count` hemispherical Fibonacci directions, the default candidate set.
///
/// # Errors
/// [`Error::Empty`] if `count == 0`.
pub fn fibonacci_candidates(count: usize) -> Result<Vec<DVec3>> {
    Ok(Fibonacci.generate(count)?.directions().to_vec())
}

/// Greedily appends `n_new` directions chosen from `candidates` to the objective's fixed points
/// (none for a sequence from scratch), each maximising `ΔV` given all points before it.
///
/// Returns the new directions in order and the posterior variance after each addition
/// (`variances[k]` = `V(fixed ∪ new[..=k])`). Deterministic (ties go to the lowest candidate
/// index); a candidate is used at most once and candidates within `1e-9` of a fixed point are
/// skipped. Any prefix of the result is the greedy result for that length, so the output is a
/// nested sequence.
///
/// # Errors
/// [`Error::InvalidParameter`] `n_new` if there are fewer usable candidates than `n_new`;
/// [`Error::NotPositiveDefinite`] if the fixed points' `Q` does not factor without jitter.
pub fn greedy_extend(
    objective: &DesignObjective,
    n_new: usize,
    candidates: &[DVec3],
) -> Result<(Vec<DVec3>, Vec<f64>)> {
    let mut state = Incremental::new(objective, candidates, objective.fixed().len() + n_new);
    for &p in objective.fixed() {
        state.add_point(p, objective.embedding(p))?;
        for (c, &q) in candidates.iter().enumerate() {
            if (q - p).length() <= 1e-9 {
                state.used[c] = true;
            }
        }
    }
    let mut new_points = Vec::with_capacity(n_new);
    let mut variances = Vec::with_capacity(n_new);
    for _ in 0..n_new {
        let Some(c) = state.best_candidate() else {
            return Err(Error::InvalidParameter {
                name: "n_new",
                value: n_new as f64,
                reason: "not enough usable greedy candidates",
            });
        };
        state.add_candidate(c)?;
        new_points.push(candidates[c]);
        variances.push(state.variance);
    }
    Ok((new_points, variances))
}

/// Incremental Cholesky state of greedy placement.
struct Incremental<'a> {
    objective: &'a DesignObjective,
    candidates: &'a [DVec3],
    n_max: usize,
    prior_point_var: f64,
    cand_z: Vec<f64>,
    /// Per candidate: `v_c = L⁻¹ k(X, c)` (stride `n_max`).
    v: Vec<f64>,
    /// `r_c = z_c − v_c·ẑ`.
    r: Vec<f64>,
    /// `d_c = σf² + σn² − |v_c|²`.
    d: Vec<f64>,
    used: Vec<bool>,
    /// Rows of `L` (stride `n_max`).
    l_rows: Vec<f64>,
    zhat: Vec<f64>,
    points: Vec<DVec3>,
    variance: f64,
}

impl<'a> Incremental<'a> {
    fn new(objective: &'a DesignObjective, candidates: &'a [DVec3], n_max: usize) -> Self {
        let m = candidates.len();
        let cand_z: Vec<f64> = candidates.iter().map(|&c| objective.embedding(c)).collect();
        let prior_point_var = objective.kernel().variance() + objective.noise_variance();
        Self {
            objective,
            candidates,
            n_max,
            prior_point_var,
            r: cand_z.clone(),
            cand_z,
            v: vec![0.0; m * n_max],
            d: vec![prior_point_var; m],
            used: vec![false; m],
            l_rows: vec![0.0; n_max * n_max],
            zhat: Vec::with_capacity(n_max),
            points: Vec::with_capacity(n_max),
            variance: objective.prior_variance(),
        }
    }

    fn best_candidate(&self) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for c in 0..self.candidates.len() {
            if self.used[c] || !(self.d[c] > 0.0) {
                continue;
            }
            let gain = self.r[c] * self.r[c] / self.d[c];
            if best.is_none_or(|(_, g)| gain > g) {
                best = Some((c, gain));
            }
        }
        best.map(|(c, _)| c)
    }

    fn add_candidate(&mut self, c: usize) -> Result<()> {
        self.used[c] = true;
        let n = self.points.len();
        let vp = self.v[c * self.n_max..c * self.n_max + n].to_vec();
        self.push(self.candidates[c], self.cand_z[c], &vp)
    }

    fn add_point(&mut self, p: DVec3, zp: f64) -> Result<()> {
        let n = self.points.len();
        let kernel = self.objective.kernel();
        let mut vp = vec![0.0; n];
        for a in 0..n {
            let row = &self.l_rows[a * self.n_max..a * self.n_max + a + 1];
            let s: f64 = row[..a].iter().zip(&vp[..a]).map(|(l, y)| l * y).sum();
            vp[a] = (kernel.eval(self.points[a], p) - s) / row[a];
        }
        self.push(p, zp, &vp)
    }

    fn push(&mut self, p: DVec3, zp: f64, vp: &[f64]) -> Result<()> {
        let n = self.points.len();
        let n_max = self.n_max;
        let kernel = self.objective.kernel();
        let dp = self.prior_point_var - vp.iter().map(|a| a * a).sum::<f64>();
        if !(dp > 0.0) {
            return Err(Error::NotPositiveDefinite { jitter: 0.0 });
        }
        let lpp = dp.sqrt();
        self.l_rows[n * n_max..n * n_max + n].copy_from_slice(vp);
        self.l_rows[n * n_max + n] = lpp;
        let zh = (zp - vp.iter().zip(&self.zhat).map(|(a, b)| a * b).sum::<f64>()) / lpp;
        self.zhat.push(zh);
        for c in 0..self.candidates.len() {
            let row = &mut self.v[c * n_max..c * n_max + n + 1];
            let dotv: f64 = row[..n].iter().zip(vp).map(|(a, b)| a * b).sum();
            let e = (kernel.eval(p, self.candidates[c]) - dotv) / lpp;
            row[n] = e;
            self.r[c] -= e * zh;
            self.d[c] -= e * e;
        }
        self.points.push(p);
        self.variance -= zh * zh;
        Ok(())
    }
}

//! Shipped tables of designed sets (`data/optimized/*.txt`): a plain-text format with a tiny
//! hand-written parser, and the generation recipe ([`TableSpec`]) that reproduces them.
//!
//! Format (one record per line, `#` comments; floats in Rust's shortest round-trip form, so a
//! regeneration can be compared bit for bit):
//!
//! ```text
//! param KEY VALUE...                 generation parameters (length_scale, noise_ratio, ...)
//! set N VARIANCE START               then N lines "x y z": an optimised set of N directions
//! pair N1 N2                         a level pair; level 1 is "set N1"
//! pi VARIANCE                          V(X1 ∪ R_π X2) with X2 = "set N2"
//! rotation ANGLE VARIANCE              best rotation α of X2 and V(X1 ∪ R_α X2)
//! greedy VARIANCE                      then N2 lines: greedy level 2 given X1
//! joint VARIANCE START                 then N2 lines: jointly optimised level 2 given X1
//! ```

use std::sync::OnceLock;

use glam::DVec3;

use super::{
    best_rotation, fibonacci_candidates, greedy_extend, optimize, DesignObjective, OptimizeOptions,
    Start,
};
use crate::error::{Error, Result};
use crate::kernel::SeKernel;
use crate::measure::SgMeasure;

/// One optimised set of a [`DesignTable`].
#[derive(Clone, Debug, PartialEq)]
pub struct SetEntry {
    /// Number of directions.
    pub n: usize,
    /// Its posterior variance `V` (σf² = 1).
    pub variance: f64,
    /// The winning start.
    pub start: String,
    /// The directions (unit, `z ≥ 0`).
    pub directions: Vec<DVec3>,
}

/// One level pair of a [`DesignTable`]; level 1 is the table's set of size `n1`.
#[derive(Clone, Debug, PartialEq)]
pub struct PairEntry {
    /// Level-1 size.
    pub n1: usize,
    /// Level-2 size.
    pub n2: usize,
    /// `V(X1 ∪ R_π X2)`, `X2` the independently optimised set of size `n2` (the paper).
    pub pi_variance: f64,
    /// The best rotation angle α of `X2` about the normal.
    pub rotation_angle: f64,
    /// `V(X1 ∪ R_α X2)`.
    pub rotation_variance: f64,
    /// Greedy level 2 given `X1`.
    pub greedy: Vec<DVec3>,
    /// `V(X1 ∪ greedy)`.
    pub greedy_variance: f64,
    /// Jointly optimised level 2 given `X1`.
    pub joint: Vec<DVec3>,
    /// `V(X1 ∪ joint)`.
    pub joint_variance: f64,
    /// The winning start of the joint optimisation.
    pub joint_start: String,
}

/// A table of designed sets for one prior and measure.
#[derive(Clone, Debug, PartialEq)]
pub struct DesignTable {
    /// Kernel length scale ℓ.
    pub length_scale: f64,
    /// Noise ratio η = σn²/σf².
    pub noise_ratio: f64,
    /// Measure kind (`"diffuse"`).
    pub measure: String,
    /// All `param` records (key, value).
    pub params: Vec<(String, String)>,
    /// Optimised sets, by increasing `n`.
    pub sets: Vec<SetEntry>,
    /// Level pairs.
    pub pairs: Vec<PairEntry>,
}

/// The generation recipe of a [`DesignTable`] (diffuse measure, albedo 1, σf² = 1).
#[derive(Clone, Debug, PartialEq)]
pub struct TableSpec {
    /// Kernel length scale ℓ.
    pub length_scale: f64,
    /// Noise ratio η.
    pub noise_ratio: f64,
    /// Sizes of the single optimised sets (the pairs' sizes are added automatically).
    pub sets: Vec<usize>,
    /// Level pairs `(n1, n2)`.
    pub pairs: Vec<(usize, usize)>,
    /// Options of the single-set optimisations.
    pub options: OptimizeOptions,
    /// Options of the joint level-2 optimisations (starts: greedy, π-rotated and best-rotated
    /// independent sets are used instead of `options.starts`).
    pub joint_options: OptimizeOptions,
    /// Greedy candidates (Fibonacci).
    pub candidates: usize,
    /// Grid size of the rotation search.
    pub rotation_grid: usize,
}

/// The length scales of the shipped tables.
pub const SHIPPED_LENGTH_SCALES: [f64; 3] = [0.25, 0.35, 0.5];

impl TableSpec {
    /// The recipe of the shipped table for length scale `ℓ`: η = 1e-6
    /// ([`DEFAULT_NOISE_RATIO`](crate::prior::DEFAULT_NOISE_RATIO)), sets n ∈ {10, 20, 40, 80}
    /// (+ 30, 70 for the pairs), pairs (10,10), (10,30), (10,70), (40,40), default
    /// [`OptimizeOptions`], 4096 candidates, rotation grid 720.
    #[must_use]
    pub fn shipped(length_scale: f64) -> Self {
        let joint_options = OptimizeOptions {
            starts: Vec::new(),
            ..OptimizeOptions::default()
        };
        Self {
            length_scale,
            noise_ratio: crate::prior::DEFAULT_NOISE_RATIO,
            sets: vec![10, 20, 40, 80],
            pairs: vec![(10, 10), (10, 30), (10, 70), (40, 40)],
            options: OptimizeOptions::default(),
            joint_options,
            candidates: super::DEFAULT_CANDIDATES,
            rotation_grid: 720,
        }
    }

    /// The same recipe restricted to the given sets and pairs (for fast regeneration checks).
    #[must_use]
    pub fn restricted(mut self, sets: &[usize], pairs: &[(usize, usize)]) -> Self {
        self.sets = sets.to_vec();
        self.pairs = pairs.to_vec();
        self
    }

    /// The objective of the recipe (σf² = 1, diffuse albedo 1).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for an invalid length scale.
    pub fn objective(&self) -> Result<DesignObjective> {
        Ok(DesignObjective::from_parts(
            SeKernel::new(self.length_scale, 1.0)?,
            self.noise_ratio,
            &SgMeasure::diffuse(1.0)?,
        ))
    }

    /// Runs the recipe (single-threaded, deterministic), reporting progress lines to `log`.
    ///
    /// # Errors
    /// Errors of the objective and optimiser.
    pub fn generate(&self, mut log: impl FnMut(&str)) -> Result<DesignTable> {
        let objective = self.objective()?;
        let mut sizes: Vec<usize> = self.sets.clone();
        for &(a, b) in &self.pairs {
            sizes.push(a);
            sizes.push(b);
        }
        sizes.sort_unstable();
        sizes.dedup();
        let mut sets = Vec::new();
        for &n in &sizes {
            let r = optimize(&objective, n, &self.options)?;
            log(&format!(
                "l={} set n={n}: V={:e} (start {}; per start {:?})",
                self.length_scale, r.variance, r.start, r.history
            ));
            sets.push(SetEntry {
                n,
                variance: r.variance,
                start: r.start,
                directions: r.directions,
            });
        }
        let find = |n: usize| sets.iter().find(|s| s.n == n).expect("generated");
        let candidates = fibonacci_candidates(self.candidates)?;
        let mut pairs = Vec::new();
        for &(n1, n2) in &self.pairs {
            let x1 = &find(n1).directions;
            let x2 = &find(n2).directions;
            let obj = objective.clone().with_fixed(x1);
            let x2_pi: Vec<DVec3> = x2.iter().map(|w| DVec3::new(-w.x, -w.y, w.z)).collect();
            let pi_variance = obj.variance(&x2_pi)?;
            let (angle, rotation_variance) = best_rotation(&obj, x2, self.rotation_grid)?;
            let (s, c) = angle.sin_cos();
            let x2_rot: Vec<DVec3> = x2
                .iter()
                .map(|w| DVec3::new(c * w.x - s * w.y, s * w.x + c * w.y, w.z))
                .collect();
            let (greedy, gv) = greedy_extend(&obj, n2, &candidates)?;
            let greedy_variance = obj.variance(&greedy)?;
            debug_assert!(
                (greedy_variance - gv[n2 - 1]).abs() <= 1e-6 * objective.prior_variance()
            );
            let mut jopt = self.joint_options.clone();
            jopt.starts = vec![
                Start::Given(greedy.clone()),
                Start::Given(x2_pi),
                Start::Given(x2_rot),
            ];
            let r = optimize(&obj, n2, &jopt)?;
            let idx = r
                .history
                .iter()
                .position(|h| h.2 == r.variance)
                .unwrap_or(0);
            let joint_start = ["greedy", "pi", "rotation"][idx].to_string();
            log(&format!(
                "l={} pair {n1}+{n2}: pi {pi_variance:e}, rotation {angle:.4} {rotation_variance:e}, greedy {greedy_variance:e}, joint {:e} (from {joint_start})",
                self.length_scale, r.variance
            ));
            pairs.push(PairEntry {
                n1,
                n2,
                pi_variance,
                rotation_angle: angle,
                rotation_variance,
                greedy,
                greedy_variance,
                joint: r.directions,
                joint_variance: r.variance,
                joint_start,
            });
        }
        let o = &self.options;
        let starts: Vec<String> = o.starts.iter().map(Start::label).collect();
        let params = vec![
            ("length_scale".into(), format!("{:?}", self.length_scale)),
            ("noise_ratio".into(), format!("{:?}", self.noise_ratio)),
            ("signal_variance".into(), "1.0".into()),
            ("measure".into(), "diffuse".into()),
            ("albedo".into(), "1.0".into()),
            ("starts".into(), starts.join(" ")),
            ("max_iterations".into(), o.max_iterations.to_string()),
            ("memory".into(), o.memory.to_string()),
            ("tolerance".into(), format!("{:?}", o.tolerance)),
            ("max_step".into(), format!("{:?}", o.max_step)),
            (
                "joint".into(),
                format!(
                    "starts greedy pi rotation; max_iterations {}",
                    self.joint_options.max_iterations
                ),
            ),
            (
                "candidates".into(),
                format!("fibonacci {}", self.candidates),
            ),
            ("rotation_grid".into(), self.rotation_grid.to_string()),
        ];
        Ok(DesignTable {
            length_scale: self.length_scale,
            noise_ratio: self.noise_ratio,
            measure: "diffuse".into(),
            params,
            sets,
            pairs,
        })
    }
}

fn write_dirs(out: &mut String, dirs: &[DVec3]) {
    for w in dirs {
        out.push_str(&format!("{:?} {:?} {:?}\n", w.x, w.y, w.z));
    }
}

fn malformed(line: usize) -> Error {
    Error::InvalidParameter {
        name: "design table line",
        value: line as f64,
        reason: "malformed design table",
    }
}

impl DesignTable {
    /// The table as text (see the module docs for the format), with a header comment giving the
    /// generation command.
    #[must_use]
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        out.push_str("# adaptive-bmc BMC-optimised sample sets (posterior variance V = V0 - z^T Q^-1 z minimised)\n");
        out.push_str("# generated by: cargo run --release --example generate_sets\n");
        out.push_str("# check:        cargo run --release --example generate_sets -- --check\n");
        out.push_str("# recipe: adaptive_bmc::design::TableSpec::shipped(length_scale); directions in the local frame (z = normal)\n");
        for (k, v) in &self.params {
            out.push_str(&format!("param {k} {v}\n"));
        }
        for s in &self.sets {
            out.push_str(&format!("set {} {:?} {}\n", s.n, s.variance, s.start));
            write_dirs(&mut out, &s.directions);
        }
        for p in &self.pairs {
            out.push_str(&format!("pair {} {}\n", p.n1, p.n2));
            out.push_str(&format!("pi {:?}\n", p.pi_variance));
            out.push_str(&format!(
                "rotation {:?} {:?}\n",
                p.rotation_angle, p.rotation_variance
            ));
            out.push_str(&format!("greedy {:?}\n", p.greedy_variance));
            write_dirs(&mut out, &p.greedy);
            out.push_str(&format!("joint {:?} {}\n", p.joint_variance, p.joint_start));
            write_dirs(&mut out, &p.joint);
        }
        out
    }

    /// Parses the text format.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `"design table line"` (value = 1-based line number) for a
    /// malformed line or a missing parameter.
    pub fn parse(text: &str) -> Result<DesignTable> {
        let lines: Vec<(usize, Vec<&str>)> = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.split_whitespace().collect::<Vec<_>>()))
            .filter(|(_, t)| !t.is_empty() && !t[0].starts_with('#'))
            .collect();
        let num = |ln: usize, s: &str| s.parse::<f64>().map_err(|_| malformed(ln));
        let int = |ln: usize, s: &str| s.parse::<usize>().map_err(|_| malformed(ln));
        let mut params = Vec::new();
        let mut sets = Vec::new();
        let mut pairs: Vec<PairEntry> = Vec::new();
        let mut i = 0;
        let read_dirs = |i: &mut usize, n: usize| -> Result<Vec<DVec3>> {
            let mut d = Vec::with_capacity(n);
            for _ in 0..n {
                let (ln, t) = lines.get(*i).ok_or(malformed(0))?;
                if t.len() != 3 {
                    return Err(malformed(*ln));
                }
                d.push(DVec3::new(
                    num(*ln, t[0])?,
                    num(*ln, t[1])?,
                    num(*ln, t[2])?,
                ));
                *i += 1;
            }
            Ok(d)
        };
        while i < lines.len() {
            let (ln, t) = (&lines[i].0, &lines[i].1);
            let ln = *ln;
            i += 1;
            match t[0] {
                "param" if t.len() >= 3 => params.push((t[1].to_string(), t[2..].join(" "))),
                "set" if t.len() == 4 => {
                    let n = int(ln, t[1])?;
                    let variance = num(ln, t[2])?;
                    let start = t[3].to_string();
                    let directions = read_dirs(&mut i, n)?;
                    sets.push(SetEntry {
                        n,
                        variance,
                        start,
                        directions,
                    });
                }
                "pair" if t.len() == 3 => pairs.push(PairEntry {
                    n1: int(ln, t[1])?,
                    n2: int(ln, t[2])?,
                    pi_variance: f64::NAN,
                    rotation_angle: f64::NAN,
                    rotation_variance: f64::NAN,
                    greedy: Vec::new(),
                    greedy_variance: f64::NAN,
                    joint: Vec::new(),
                    joint_variance: f64::NAN,
                    joint_start: String::new(),
                }),
                "pi" | "rotation" | "greedy" | "joint" => {
                    let p = pairs.last_mut().ok_or(malformed(ln))?;
                    match (t[0], t.len()) {
                        ("pi", 2) => p.pi_variance = num(ln, t[1])?,
                        ("rotation", 3) => {
                            p.rotation_angle = num(ln, t[1])?;
                            p.rotation_variance = num(ln, t[2])?;
                        }
                        ("greedy", 2) => {
                            p.greedy_variance = num(ln, t[1])?;
                            p.greedy = read_dirs(&mut i, p.n2)?;
                        }
                        ("joint", 3) => {
                            p.joint_variance = num(ln, t[1])?;
                            p.joint_start = t[2].to_string();
                            p.joint = read_dirs(&mut i, p.n2)?;
                        }
                        _ => return Err(malformed(ln)),
                    }
                }
                _ => return Err(malformed(ln)),
            }
        }
        let param = |k: &str| {
            params
                .iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v.clone())
                .ok_or(malformed(0))
        };
        let length_scale = param("length_scale")?.parse().map_err(|_| malformed(0))?;
        let noise_ratio = param("noise_ratio")?.parse().map_err(|_| malformed(0))?;
        let measure = param("measure")?;
        Ok(DesignTable {
            length_scale,
            noise_ratio,
            measure,
            params,
            sets,
            pairs,
        })
    }

    /// The set of size `n`, if present.
    #[must_use]
    pub fn set(&self, n: usize) -> Option<&SetEntry> {
        self.sets.iter().find(|s| s.n == n)
    }

    /// The level pair `(n1, n2)`, if present.
    #[must_use]
    pub fn pair(&self, n1: usize, n2: usize) -> Option<&PairEntry> {
        self.pairs.iter().find(|p| p.n1 == n1 && p.n2 == n2)
    }
}

/// The text of the shipped tables, `(file name, contents)`.
pub const SHIPPED_FILES: [(&str, &str); 3] = [
    (
        "diffuse_l0.25.txt",
        include_str!("../../data/optimized/diffuse_l0.25.txt"),
    ),
    (
        "diffuse_l0.35.txt",
        include_str!("../../data/optimized/diffuse_l0.35.txt"),
    ),
    (
        "diffuse_l0.5.txt",
        include_str!("../../data/optimized/diffuse_l0.5.txt"),
    ),
];

/// The shipped tables (diffuse measure, ℓ ∈ [`SHIPPED_LENGTH_SCALES`]), parsed once on first use
/// (empty files — before the first generation — are skipped).
///
/// # Panics
/// If a shipped file is malformed (a packaging bug, caught by the test suite).
pub fn shipped_tables() -> &'static [DesignTable] {
    static TABLES: OnceLock<Vec<DesignTable>> = OnceLock::new();
    TABLES.get_or_init(|| {
        SHIPPED_FILES
            .iter()
            .filter(|(_, text)| text.lines().any(|l| l.starts_with("param")))
            .map(|(name, text)| {
                DesignTable::parse(text)
                    .unwrap_or_else(|e| panic!("shipped design table {name} is malformed: {e}"))
            })
            .collect()
    })
}

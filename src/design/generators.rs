//! [`PointGenerator`]s built on the design module: [`Optimized`] (shipped tables) and [`Greedy`]
//! (sequential placement, computed on the fly).

use super::tables::{shipped_tables, DesignTable};
use super::{fibonacci_candidates, greedy_extend, DesignObjective, DEFAULT_CANDIDATES};
use crate::error::{Error, Result};
use crate::kernel::SeKernel;
use crate::measure::SgMeasure;
use crate::points::{PointGenerator, PointSet, SampleDensity};
use crate::prior::GpPrior;

/// BMC-optimised sets loaded from the shipped tables (`data/optimized/`, diffuse measure).
///
/// Loading is instant (the tables are compiled in and parsed once). Sizes that are not shipped
/// are an error, never optimised silently: compute them with [`optimize`](super::optimize)
/// (seconds for n ≤ 80). Not nested (each size is optimised on its own); the default
/// [`PointGenerator::levels`] therefore gives the paper's scheme (independent levels, level 2
/// rotated by π). The better level-2 designs are available through [`Optimized::level_pair`].
///
/// # Example
///
/// ```
/// use adaptive_bmc::design::{Level2Method, Optimized};
/// use adaptive_bmc::points::PointGenerator;
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let opt = Optimized::diffuse(0.35)?;
/// assert_eq!(opt.generate(40)?.len(), 40);
/// assert!(opt.generate(41).is_err());
/// let [l1, l2] = opt.level_pair(10, 30, Level2Method::Joint)?;
/// assert_eq!((l1.len(), l2.len()), (10, 30));
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Optimized {
    table: &'static DesignTable,
}

/// How [`Optimized::level_pair`] builds level 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Level2Method {
    /// The independently optimised set of size `n2`, rotated by π (the paper).
    PiRotated,
    /// The independently optimised set, rotated by the angle minimising the joint variance.
    BestRotation,
    /// Greedy placement given level 1 (4096 Fibonacci candidates).
    Greedy,
    /// Joint optimisation of the level-2 points given level 1.
    Joint,
}

impl Optimized {
    /// The shipped table for the diffuse measure and kernel length scale `ℓ` (matched to 1e-9).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `length_scale` if no table is shipped for it (shipped:
    /// [`SHIPPED_LENGTH_SCALES`](super::tables::SHIPPED_LENGTH_SCALES)).
    pub fn diffuse(length_scale: f64) -> Result<Self> {
        shipped_tables()
            .iter()
            .find(|t| t.measure == "diffuse" && (t.length_scale - length_scale).abs() <= 1e-9)
            .map(|table| Self { table })
            .ok_or(Error::InvalidParameter {
                name: "length_scale",
                value: length_scale,
                reason:
                    "no shipped optimised table for this length scale (shipped: 0.25, 0.35, 0.5); \
                         use adaptive_bmc::design::optimize",
            })
    }

    /// The shipped table closest in length scale to `ℓ` (log distance).
    #[must_use]
    pub fn diffuse_nearest(length_scale: f64) -> Self {
        let table = shipped_tables()
            .iter()
            .min_by(|a, b| {
                let da = (a.length_scale / length_scale).ln().abs();
                let db = (b.length_scale / length_scale).ln().abs();
                da.total_cmp(&db)
            })
            .expect("tables are shipped");
        Self { table }
    }

    /// The underlying table.
    #[must_use]
    pub fn table(&self) -> &'static DesignTable {
        self.table
    }

    /// Shipped set sizes.
    #[must_use]
    pub fn sizes(&self) -> Vec<usize> {
        self.table.sets.iter().map(|s| s.n).collect()
    }

    /// Level 1 (the optimised set of size `n1`) and level 2 built by `method`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] `n2` if the pair is not shipped (shipped: (10,10), (10,30),
    /// (10,70), (40,40)).
    pub fn level_pair(&self, n1: usize, n2: usize, method: Level2Method) -> Result<[PointSet; 2]> {
        let pair = self.table.pair(n1, n2).ok_or(Error::InvalidParameter {
            name: "n2",
            value: n2 as f64,
            reason: "no shipped level pair of these sizes (shipped: 10+10, 10+30, 10+70, 40+40)",
        })?;
        let l1 = self.generate(n1)?;
        let l2 = match method {
            Level2Method::PiRotated => self.generate(n2)?.rotated(std::f64::consts::PI),
            Level2Method::BestRotation => self.generate(n2)?.rotated(pair.rotation_angle),
            Level2Method::Greedy => {
                PointSet::from_directions(pair.greedy.clone(), SampleDensity::Unknown)?
            }
            Level2Method::Joint => {
                PointSet::from_directions(pair.joint.clone(), SampleDensity::Unknown)?
            }
        };
        Ok([l1, l2])
    }
}

impl PointGenerator for Optimized {
    fn generate(&self, n: usize) -> Result<PointSet> {
        if n == 0 {
            return Err(Error::Empty { what: "point set" });
        }
        let set = self.table.set(n).ok_or(Error::InvalidParameter {
            name: "n",
            value: n as f64,
            reason: "no shipped optimised set of this size (shipped: 10, 20, 30, 40, 70, 80); \
                     use adaptive_bmc::design::optimize",
        })?;
        PointSet::from_directions(set.directions.clone(), SampleDensity::Unknown)
    }

    fn is_nested(&self) -> bool {
        false
    }

    fn name(&self) -> &'static str {
        "optimized"
    }
}

/// Greedy sequential BMC design (THEORY §6.6): point `k` maximises the variance reduction given
/// points `0..k`, over a Fibonacci candidate set. Nested: `generate(m)` is a prefix of
/// `generate(n)`, so [`PointGenerator::levels`] gives consecutive ranges of one sequence (each
/// level greedily continues the previous ones).
///
/// Computed on the fly (≈ 0.1 s for 80 points with 4096 candidates), deterministic.
///
/// # Example
///
/// ```
/// use adaptive_bmc::design::Greedy;
/// use adaptive_bmc::prelude::*;
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let prior = GpPrior::new(SeKernel::new(0.35, 1.0)?, ConstantMean::ZERO);
/// let g = Greedy::new(&prior, &SgMeasure::diffuse(1.0)?).with_candidates(1024);
/// let a = g.generate(8)?;
/// assert_eq!(a.directions(), &g.generate(12)?.directions()[..8]);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug)]
pub struct Greedy {
    objective: DesignObjective,
    candidates: usize,
}

impl Greedy {
    /// A greedy sequence for the prior's kernel and noise and the measure, with
    /// [`DEFAULT_CANDIDATES`] candidates.
    pub fn new<F>(prior: &GpPrior<SeKernel, F>, measure: &SgMeasure) -> Self {
        Self {
            objective: DesignObjective::new(prior, measure),
            candidates: DEFAULT_CANDIDATES,
        }
    }

    /// Sets the number of Fibonacci candidates.
    #[must_use]
    pub fn with_candidates(mut self, candidates: usize) -> Self {
        self.candidates = candidates;
        self
    }
}

impl PointGenerator for Greedy {
    fn generate(&self, n: usize) -> Result<PointSet> {
        if n == 0 {
            return Err(Error::Empty { what: "point set" });
        }
        let (dirs, _) = greedy_extend(&self.objective, n, &fibonacci_candidates(self.candidates)?)?;
        Ok(PointSet::from_directions(dirs, SampleDensity::Unknown)?.with_nested(true))
    }

    fn is_nested(&self) -> bool {
        true
    }

    fn name(&self) -> &'static str {
        "greedy"
    }
}

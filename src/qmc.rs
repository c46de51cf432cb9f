//! The quasi-Monte Carlo baseline with the same interface as BMC.
//!
//! `Î = (1/N) Σ f(x_i) p(x_i) / pdf(x_i)` over the samples of levels `1..=l`, where `pdf` is the
//! density the point set was drawn with ([`SampleDensity`]; a set of unknown density, e.g. an
//! optimised design, is refused with [`Error::UnknownDensity`] — it has no QMC weights). The weights `p(x_i)/(N pdf(x_i))` are precomputed per level, so an
//! estimate is one dot product, exactly like BMC's constant-weight path.

use glam::DVec3;

use crate::error::{Error, Result};
use crate::estimate::{find_non_finite, level_for_len, Estimate, Quadrature};
use crate::levels::LevelEnds;
use crate::measure::Measure;
use crate::points::{PointSet, SampleDensity};
use crate::warp::{cosine_hemisphere_pdf, uniform_hemisphere_pdf};

/// A QMC (or MC) quadrature plan over one or more levels of points.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let measure = SgMeasure::diffuse(1.0)?;
/// let qmc = QmcQuadrature::new(&measure, Sobol::new(HemisphereMap::Uniform).levels(&[64])?)?;
/// let est = qmc.integrate(&Frame::default(), |_| glam::DVec3::ONE)?;
/// assert!((est.mean.x - 1.0).abs() < 0.05);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct QmcQuadrature {
    directions: Vec<DVec3>,
    level_ends: LevelEnds,
    /// Per level: `p(x_i) / (N_l pdf(x_i))` for `i < N_l`.
    weights: Vec<Vec<f64>>,
}

impl QmcQuadrature {
    /// A plan for `measure` over the given levels (level `l` uses all samples of levels `1..=l`).
    ///
    /// # Errors
    /// [`Error::Missing`] if `levels` is empty; [`Error::UnknownDensity`] for a level whose
    /// density is [`SampleDensity::Unknown`]; [`Error::DuplicateDirection`] if levels overlap.
    ///
    /// ```
    /// use adaptive_bmc::prelude::*;
    /// let set = PointSet::from_directions(vec![glam::DVec3::Z], SampleDensity::Unknown)?;
    /// let r = QmcQuadrature::new(&SgMeasure::diffuse(1.0)?, vec![set]);
    /// assert!(matches!(r, Err(Error::UnknownDensity { level: 1 })));
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn new<M: Measure + ?Sized>(measure: &M, levels: Vec<PointSet>) -> Result<Self> {
        if levels.is_empty() {
            return Err(Error::Missing {
                what: "at least one level of points",
            });
        }
        let (union, level_ends) = PointSet::union_of_levels(&levels)?;
        // Per-direction p/pdf, with each direction's own level's density.
        let mut ratio = Vec::with_capacity(union.len());
        for (i, set) in levels.iter().enumerate() {
            for &d in set.directions() {
                let pdf = match set.density() {
                    SampleDensity::Cosine => cosine_hemisphere_pdf(d.z),
                    SampleDensity::Uniform => uniform_hemisphere_pdf(),
                    SampleDensity::Unknown => return Err(Error::UnknownDensity { level: i + 1 }),
                };
                let p = measure.density(d);
                ratio.push(if pdf > 0.0 { p / pdf } else { 0.0 });
            }
        }
        let weights = level_ends
            .iter()
            .map(|&n| ratio[..n].iter().map(|r| r / n as f64).collect())
            .collect();
        Ok(Self {
            directions: union.directions().to_vec(),
            level_ends: LevelEnds::new(level_ends),
            weights,
        })
    }

    /// The weights `p(x_i)/(N_l pdf(x_i))` of level `l`.
    ///
    /// # Errors
    /// [`Error::LevelOutOfRange`].
    pub fn weights(&self, level: usize) -> Result<&[f64]> {
        Ok(&self.weights[self.level_ends.check(level)?])
    }
}

impl Quadrature for QmcQuadrature {
    fn directions(&self) -> &[DVec3] {
        &self.directions
    }

    fn num_levels(&self) -> usize {
        self.level_ends.len()
    }

    fn level_end(&self, level: usize) -> usize {
        self.level_ends.end(level)
    }

    fn estimate_rgb(&self, values: &[DVec3]) -> Result<Estimate<DVec3>> {
        let l = level_for_len(&self.level_ends, values.len())? - 1;
        let w = &self.weights[l];
        let n = values.len() as f64;
        let (mut s, mut s2) = (DVec3::ZERO, DVec3::ZERO);
        for (&wi, &y) in w.iter().zip(values) {
            let g = wi * y;
            s += g;
            s2 += g * g;
        }
        if !s.is_finite() {
            return Err(find_non_finite(values.iter().copied()));
        }
        // g_i = f p / (N pdf): the sample variance of N g_i, divided by N.
        let var = if values.len() > 1 {
            ((s2 * n - s * s) / (n - 1.0)).max(DVec3::ZERO)
        } else {
            DVec3::ZERO
        };
        Ok(Estimate::new(s, var))
    }

    fn estimate(&self, values: &[f64]) -> Result<Estimate<f64>> {
        let l = level_for_len(&self.level_ends, values.len())? - 1;
        let w = &self.weights[l];
        let n = values.len() as f64;
        let (mut s, mut s2) = (0.0, 0.0);
        for (&wi, &y) in w.iter().zip(values) {
            let g = wi * y;
            s += g;
            s2 += g * g;
        }
        if !s.is_finite() {
            return Err(find_non_finite(values.iter().map(|&v| DVec3::splat(v))));
        }
        let var = if values.len() > 1 {
            ((s2 * n - s * s) / (n - 1.0)).max(0.0)
        } else {
            0.0
        };
        Ok(Estimate::new(s, var))
    }
}

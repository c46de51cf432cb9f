//! The level layout every multi-level quadrature shares: the cumulative level ends
//! `N_l = n_1 + … + n_l` of the union of levels ([`PointSet::union_of_levels`]), with the level
//! lookups and range checks of [`Quadrature`].
//!
//! [`PointSet::union_of_levels`]: crate::points::PointSet::union_of_levels
//! [`Quadrature`]: crate::estimate::Quadrature

use std::ops::Deref;

use crate::error::{Error, Result};

/// Cumulative level ends `N_1 < N_2 < …` (derefs to the slice).
#[derive(Clone, Debug, PartialEq, Eq)]
#[cfg_attr(
    feature = "serde",
    derive(serde::Serialize, serde::Deserialize),
    serde(transparent)
)]
pub(crate) struct LevelEnds(Vec<usize>);

impl LevelEnds {
    /// The layout with these cumulative ends.
    pub(crate) fn new(ends: Vec<usize>) -> Self {
        debug_assert!(ends.windows(2).all(|w| w[0] < w[1]));
        Self(ends)
    }

    /// `N_level`, the number of samples in levels `1..=level` (`end(0) = 0`).
    ///
    /// # Panics
    /// If `level` exceeds the number of levels.
    pub(crate) fn end(&self, level: usize) -> usize {
        if level == 0 {
            0
        } else {
            self.0[level - 1]
        }
    }

    /// The 0-based index of the 1-based `level`, or [`Error::LevelOutOfRange`].
    pub(crate) fn check(&self, level: usize) -> Result<usize> {
        if level == 0 || level > self.0.len() {
            Err(Error::LevelOutOfRange {
                level,
                levels: self.0.len(),
            })
        } else {
            Ok(level - 1)
        }
    }
}

impl Deref for LevelEnds {
    type Target = [usize];

    fn deref(&self) -> &[usize] {
        &self.0
    }
}

//! Sample point sets on the hemisphere and their generators.
//!
//! A [`PointSet`] is a validated list of unit directions in the local frame (z = normal, `z ≥ 0`),
//! pairwise distinct, that remembers the density it was drawn with ([`SampleDensity`]) and whether
//! its prefixes are themselves good sets ([`PointSet::is_nested`]).
//!
//! Generators ([`PointGenerator`]):
//!
//! * [`Sobol`] — the first two dimensions of the Sobol (0,2)-sequence, plain or Owen-scrambled
//!   (via `sobol_burley`), through a [`HemisphereMap`]; nested.
//! * [`Fibonacci`] — hemispherical spherical Fibonacci points (Marques et al. 2013); not nested.
//! * [`UniformRandom`] — seeded pseudo-random points; nested (prefixes of one stream).
//!
//! For adaptive (multi-level) quadrature, [`PointGenerator::levels`] builds one set per level:
//! consecutive ranges of one sequence for nested generators, independent sets rotated about the
//! normal by [`level_rotation`] for the others (the paper rotates level 2 by π);
//! [`levels_with_rotations`] takes explicit angles.

use std::collections::HashMap;
use std::f64::consts::{PI, TAU};

use glam::DVec3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::warp::{cosine_hemisphere_pdf, uniform_hemisphere_pdf, HemisphereMap};
use crate::{Error, Result};

/// The density the directions of a [`PointSet`] were drawn with.
///
/// Plain QMC/MC weights are `p(x_i) / (N pdf(x_i))`; an `Unknown` set (user-supplied or
/// optimised) has no QMC weights: [`QmcQuadrature::new`](crate::qmc::QmcQuadrature::new)
/// refuses it with [`Error::UnknownDensity`]. BMC needs no density.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SampleDensity {
    /// Uniform over the hemisphere: `pdf = 1/(2π)`.
    Uniform,
    /// Cosine-weighted: `pdf = cosθ/π`.
    Cosine,
    /// Not drawn from a known density.
    Unknown,
}

impl SampleDensity {
    /// The density at the local direction `w`, or `None` for [`SampleDensity::Unknown`].
    #[must_use]
    pub fn pdf(self, w: DVec3) -> Option<f64> {
        match self {
            SampleDensity::Uniform => Some(if w.z >= 0.0 {
                uniform_hemisphere_pdf()
            } else {
                0.0
            }),
            SampleDensity::Cosine => Some(cosine_hemisphere_pdf(w.z)),
            SampleDensity::Unknown => None,
        }
    }
}

impl From<HemisphereMap> for SampleDensity {
    fn from(map: HemisphereMap) -> Self {
        match map {
            HemisphereMap::Uniform => SampleDensity::Uniform,
            HemisphereMap::Cosine => SampleDensity::Cosine,
        }
    }
}

/// A validated set of sample directions in the local frame.
///
/// Invariants: non-empty; every direction is finite, of unit length and has `z ≥ 0`; no two
/// directions are closer than [`PointSet::DUPLICATE_TOLERANCE`] (chordal distance).
///
/// # Example
///
/// ```
/// use adaptive_bmc::points::{PointSet, SampleDensity};
/// use glam::DVec3;
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let set = PointSet::from_directions(
///     vec![DVec3::Z, DVec3::new(0.6, 0.0, 0.8), DVec3::new(0.0, -1.0, 0.0)],
///     SampleDensity::Unknown,
/// )?;
/// assert_eq!(set.len(), 3);
/// assert_eq!(set.pdf(0), None);
///
/// // Rotating by π about the normal maps (x, y, z) to (−x, −y, z) exactly.
/// let turned = set.rotated(std::f64::consts::PI);
/// assert_eq!(turned.directions()[1], DVec3::new(-0.6, 0.0, 0.8));
///
/// // Invalid input is reported with the offending index.
/// let err = PointSet::from_directions(vec![DVec3::Z, -DVec3::Z], SampleDensity::Unknown);
/// assert!(matches!(err, Err(adaptive_bmc::Error::BelowHorizon { index: 1, .. })));
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct PointSet {
    directions: Vec<DVec3>,
    density: SampleDensity,
    nested: bool,
}

impl PointSet {
    /// Two directions whose chordal distance `|a − b|` is at most this are duplicates.
    pub const DUPLICATE_TOLERANCE: f64 = 1e-9;

    /// Accepted deviation of a direction's length from 1 in
    /// [`from_directions`](Self::from_directions); accepted directions are renormalised.
    pub const UNIT_TOLERANCE: f64 = 1e-9;

    /// Directions with `−HORIZON_TOLERANCE ≤ z < 0` are clamped onto the horizon (`z = 0`, then
    /// renormalised); lower ones are rejected.
    pub const HORIZON_TOLERANCE: f64 = 1e-12;

    /// Validates `directions` (local frame) and builds a set drawn with `density`.
    ///
    /// Directions within [`UNIT_TOLERANCE`](Self::UNIT_TOLERANCE) of unit length are
    /// renormalised; `z` within [`HORIZON_TOLERANCE`](Self::HORIZON_TOLERANCE) below 0 is clamped
    /// to 0. The set is marked not nested; see [`with_nested`](Self::with_nested).
    ///
    /// Duplicate detection uses a hash grid (expected `O(N)`).
    ///
    /// # Errors
    ///
    /// Checked in this order, reporting the first offending index:
    ///
    /// * [`Error::Empty`] `"point set"` if `directions` is empty;
    /// * [`Error::NonFiniteDirection`] if a component is NaN or infinite;
    /// * [`Error::NonUnitDirection`] if `| |w| − 1 | > UNIT_TOLERANCE`;
    /// * [`Error::BelowHorizon`] if `z < −HORIZON_TOLERANCE` (after renormalisation);
    /// * [`Error::DuplicateDirection`] for the first direction (`second`) that lies within
    ///   [`DUPLICATE_TOLERANCE`](Self::DUPLICATE_TOLERANCE) of an earlier one (`first`, the
    ///   earliest such).
    pub fn from_directions(directions: Vec<DVec3>, density: SampleDensity) -> Result<PointSet> {
        let mut directions = directions;
        if directions.is_empty() {
            return Err(Error::Empty { what: "point set" });
        }
        for (index, w) in directions.iter_mut().enumerate() {
            *w = validate_direction(index, *w)?;
        }
        check_duplicates(&directions)?;
        Ok(PointSet {
            directions,
            density,
            nested: false,
        })
    }

    /// Builds a set from directions that are valid by construction (debug-checked).
    fn from_trusted(directions: Vec<DVec3>, density: SampleDensity, nested: bool) -> PointSet {
        debug_assert!(!directions.is_empty());
        debug_assert!(directions
            .iter()
            .all(|w| w.is_finite() && (w.length() - 1.0).abs() <= 1e-12 && w.z >= 0.0));
        PointSet {
            directions,
            density,
            nested,
        }
    }

    /// Builds a set from generated directions: clamps rounding-level deviations and validates.
    fn from_generated(
        directions: Vec<DVec3>,
        density: SampleDensity,
        nested: bool,
    ) -> Result<PointSet> {
        let mut set = PointSet::from_directions(directions, density)?;
        set.nested = nested;
        Ok(set)
    }

    /// Sets whether prefixes of this set are themselves good sets (e.g. for a user-supplied
    /// greedy/sequentially optimised sequence).
    #[must_use]
    pub fn with_nested(mut self, nested: bool) -> PointSet {
        self.nested = nested;
        self
    }

    /// The unit directions, in the local frame.
    #[must_use]
    pub fn directions(&self) -> &[DVec3] {
        &self.directions
    }

    /// The number of directions (at least 1).
    #[must_use]
    pub fn len(&self) -> usize {
        self.directions.len()
    }

    /// Always `false`: a point set holds at least one direction.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.directions.is_empty()
    }

    /// The density the directions were drawn with.
    #[must_use]
    pub fn density(&self) -> SampleDensity {
        self.density
    }

    /// The sampling density at direction `index`; `None` for [`SampleDensity::Unknown`] or an
    /// index out of range.
    #[must_use]
    pub fn pdf(&self, index: usize) -> Option<f64> {
        self.directions
            .get(index)
            .and_then(|&w| self.density.pdf(w))
    }

    /// Whether every prefix of the set is itself a well-distributed set (Sobol, random), as
    /// opposed to sets designed for their exact size (Fibonacci, optimised sets).
    #[must_use]
    pub fn is_nested(&self) -> bool {
        self.nested
    }

    /// The set rotated about the normal by `angle` radians: `φ → φ + angle`.
    ///
    /// Exact for `angle = 0` and `angle = π` (`(x, y, z) → (−x, −y, z)`). Density and nesting are
    /// kept (both are invariant under rotations about the normal), and so is validity, since
    /// rotations preserve distances.
    ///
    /// # Panics
    ///
    /// In debug builds, if `angle` is not finite. In release builds a non-finite angle returns an
    /// unrotated copy.
    #[must_use]
    pub fn rotated(&self, angle: f64) -> PointSet {
        debug_assert!(angle.is_finite(), "rotation angle must be finite: {angle}");
        if !angle.is_finite() || angle == 0.0 {
            return self.clone();
        }
        let directions = if angle == PI || angle == -PI {
            self.directions
                .iter()
                .map(|w| DVec3::new(-w.x, -w.y, w.z))
                .collect()
        } else {
            let (s, c) = angle.sin_cos();
            self.directions
                .iter()
                .map(|w| DVec3::new(c * w.x - s * w.y, s * w.x + c * w.y, w.z))
                .collect()
        };
        PointSet::from_trusted(directions, self.density, self.nested)
    }

    /// The first `n` directions.
    ///
    /// # Errors
    ///
    /// * [`Error::Empty`] `"point set"` if `n == 0`;
    /// * [`Error::InvalidParameter`] `n` if `n > self.len()`.
    pub fn prefix(&self, n: usize) -> Result<PointSet> {
        if n == 0 {
            return Err(Error::Empty { what: "point set" });
        }
        if n > self.len() {
            return Err(Error::InvalidParameter {
                name: "n",
                value: n as f64,
                reason: "a prefix cannot be longer than the point set",
            });
        }
        Ok(PointSet::from_trusted(
            self.directions[..n].to_vec(),
            self.density,
            self.nested,
        ))
    }

    /// The union of adaptive levels in level order, with the cumulative level ends
    /// `N_l = n_1 + … + n_l` (the layout every multi-level plan uses).
    ///
    /// # Errors
    /// [`Error::Empty`] if `levels` is empty; [`Error::DuplicateDirection`] if two levels share a
    /// direction (indices in the union).
    ///
    /// # Example
    /// ```
    /// use adaptive_bmc::points::{PointGenerator, PointSet, Sobol};
    /// use adaptive_bmc::warp::HemisphereMap;
    /// let levels = Sobol::new(HemisphereMap::Uniform).levels(&[4, 8])?;
    /// let (union, ends) = PointSet::union_of_levels(&levels)?;
    /// assert_eq!((union.len(), ends), (12, vec![4, 12]));
    /// # Ok::<(), adaptive_bmc::Error>(())
    /// ```
    pub fn union_of_levels(levels: &[PointSet]) -> Result<(PointSet, Vec<usize>)> {
        let (first, rest) = levels
            .split_first()
            .ok_or(Error::Empty { what: "levels" })?;
        let mut union = first.clone();
        let mut ends = vec![union.len()];
        for l in rest {
            union = union.concat(l)?;
            ends.push(union.len());
        }
        Ok((union, ends))
    }

    /// The directions of `self` followed by those of `other`.
    ///
    /// The density is kept if both agree, else [`SampleDensity::Unknown`]; the union is nested if
    /// both parts are.
    ///
    /// # Errors
    ///
    /// [`Error::DuplicateDirection`] if a direction of `other` coincides with one of `self`
    /// (indices in the union: `other[j]` is `self.len() + j`).
    pub fn concat(&self, other: &PointSet) -> Result<PointSet> {
        let mut directions = Vec::with_capacity(self.len() + other.len());
        directions.extend_from_slice(&self.directions);
        directions.extend_from_slice(&other.directions);
        check_duplicates(&directions)?;
        let density = if self.density == other.density {
            self.density
        } else {
            SampleDensity::Unknown
        };
        Ok(PointSet::from_trusted(
            directions,
            density,
            self.nested && other.nested,
        ))
    }
}

/// Validates and cleans one direction (see [`PointSet::from_directions`]).
fn validate_direction(index: usize, w: DVec3) -> Result<DVec3> {
    if !w.is_finite() {
        return Err(Error::NonFiniteDirection {
            index,
            value: w.to_array(),
        });
    }
    let length = w.length();
    if length.is_nan() || (length - 1.0).abs() > PointSet::UNIT_TOLERANCE {
        return Err(Error::NonUnitDirection {
            index,
            length,
            tolerance: PointSet::UNIT_TOLERANCE,
        });
    }
    let mut w = w / length;
    if w.z < -PointSet::HORIZON_TOLERANCE {
        return Err(Error::BelowHorizon { index, z: w.z });
    }
    if w.z <= 0.0 {
        // Clamp tiny negatives (and −0) onto the horizon.
        w.z = 0.0;
        let l = w.length();
        w /= l;
    }
    Ok(w)
}

/// Reports the first direction that duplicates an earlier one, with a hash grid of cell size
/// `2 · DUPLICATE_TOLERANCE` (neighbours within the tolerance lie in adjacent cells).
fn check_duplicates(directions: &[DVec3]) -> Result<()> {
    const TOL: f64 = PointSet::DUPLICATE_TOLERANCE;
    const INV_CELL: f64 = 1.0 / (2.0 * TOL);
    if directions.len() < 2 {
        return Ok(());
    }
    let cell = |w: DVec3| -> [i64; 3] {
        // |w| = 1, so the keys are bounded by 1/(2 TOL) = 5e8.
        [
            (w.x * INV_CELL).floor() as i64,
            (w.y * INV_CELL).floor() as i64,
            (w.z * INV_CELL).floor() as i64,
        ]
    };
    let mut grid: HashMap<[i64; 3], Vec<usize>> = HashMap::with_capacity(directions.len());
    for (i, &w) in directions.iter().enumerate() {
        let key = cell(w);
        let mut found: Option<(usize, f64)> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let k = [key[0] + dx, key[1] + dy, key[2] + dz];
                    if let Some(list) = grid.get(&k) {
                        for &j in list {
                            let distance = (w - directions[j]).length();
                            if distance <= TOL && found.is_none_or(|(f, _)| j < f) {
                                found = Some((j, distance));
                            }
                        }
                    }
                }
            }
        }
        if let Some((first, distance)) = found {
            return Err(Error::DuplicateDirection {
                first,
                second: i,
                distance,
                tolerance: TOL,
            });
        }
        grid.entry(key).or_default().push(i);
    }
    Ok(())
}

/// Generates point sets of any size, says whether prefixes nest, and builds the sets for
/// adaptive levels.
///
/// # Example
///
/// ```
/// use adaptive_bmc::points::{Fibonacci, PointGenerator, Sobol};
/// use adaptive_bmc::warp::HemisphereMap;
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// // Nested: level 2 continues the sequence after level 1.
/// let sobol = Sobol::new(HemisphereMap::Uniform);
/// let levels = sobol.levels(&[16, 48])?;
/// assert_eq!(levels[1].directions(), &sobol.generate(64)?.directions()[16..]);
///
/// // Not nested: each level is generated on its own, level 2 rotated by π.
/// let sf = Fibonacci;
/// let levels = sf.levels(&[10, 10])?;
/// assert_eq!(levels[1], sf.generate(10)?.rotated(std::f64::consts::PI));
/// # Ok(())
/// # }
/// ```
pub trait PointGenerator: std::fmt::Debug + Send + Sync {
    /// A set of `n` directions.
    ///
    /// # Errors
    ///
    /// [`Error::Empty`] `"point set"` if `n == 0`; [`Error::InvalidParameter`] `n` beyond the
    /// generator's capacity.
    fn generate(&self, n: usize) -> Result<PointSet>;

    /// Whether prefixes of the generated sets are good sets (`generate(m)` is a prefix of
    /// `generate(n)` for `m ≤ n`).
    fn is_nested(&self) -> bool;

    /// A short identifier: `"sobol"`, `"sobol_owen"`, `"fibonacci"`, `"random"`.
    fn name(&self) -> &'static str;

    /// Point sets for adaptive levels of the given sizes (level 1 first).
    ///
    /// Default: nested generators return consecutive ranges of one sequence (level 2 is points
    /// `n1 … n1+n2−1`); non-nested generators produce each level independently with
    /// `generate(n_l)` rotated about the normal by [`level_rotation(l)`](level_rotation).
    ///
    /// # Errors
    ///
    /// [`Error::Empty`] if `sizes` is empty (`"level sizes"`) or a size is 0 (`"level l"`);
    /// the errors of [`generate`](Self::generate); [`Error::DuplicateDirection`] if two levels
    /// share a direction (indices in the union of all levels).
    fn levels(&self, sizes: &[usize]) -> Result<Vec<PointSet>> {
        default_levels(self, sizes)
    }
}

/// Default level rotations about the normal: level 1 → 0, level 2 → π (the paper),
/// level `l ≥ 3` → `π + (l − 2)·g` with the golden angle `g = π(3 − √5)`, reduced to `[0, 2π)`.
///
/// Since `g/2π` is irrational, no two levels share an angle. Levels are 1-based; level 0 is
/// treated like level 1.
///
/// # Example
///
/// ```
/// use adaptive_bmc::points::level_rotation;
///
/// assert_eq!(level_rotation(1), 0.0);
/// assert_eq!(level_rotation(2), std::f64::consts::PI);
/// assert!(level_rotation(3) > 0.0 && level_rotation(3) < std::f64::consts::TAU);
/// ```
#[must_use]
pub fn level_rotation(level: usize) -> f64 {
    match level {
        0 | 1 => 0.0,
        2 => PI,
        l => {
            let golden = PI * (3.0 - 5f64.sqrt());
            (PI + (l - 2) as f64 * golden).rem_euclid(TAU)
        }
    }
}

/// Point sets for adaptive levels with explicit rotation angles: level `l` is
/// `generator.generate(sizes[l]).rotated(angles[l])`, each level generated independently (as for
/// non-nested generators, even if `generator` is nested).
///
/// # Errors
///
/// * [`Error::LengthMismatch`] if `angles.len() != sizes.len()`;
/// * [`Error::InvalidParameter`] `angles` if an angle is not finite;
/// * [`Error::Empty`] as in [`PointGenerator::levels`];
/// * the errors of [`PointGenerator::generate`];
/// * [`Error::DuplicateDirection`] if two levels share a direction (indices in the union).
///
/// # Example
///
/// ```
/// use adaptive_bmc::points::{levels_with_rotations, Fibonacci};
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let levels = levels_with_rotations(&Fibonacci, &[10, 30], &[0.0, 1.0])?;
/// assert_eq!(levels[1].len(), 30);
/// # Ok(())
/// # }
/// ```
pub fn levels_with_rotations(
    generator: &dyn PointGenerator,
    sizes: &[usize],
    angles: &[f64],
) -> Result<Vec<PointSet>> {
    if angles.len() != sizes.len() {
        return Err(Error::LengthMismatch {
            what: "level rotation angles",
            expected: sizes.len(),
            found: angles.len(),
        });
    }
    if let Some(&bad) = angles.iter().find(|a| !a.is_finite()) {
        return Err(Error::InvalidParameter {
            name: "angles",
            value: bad,
            reason: "rotation angles must be finite",
        });
    }
    rotated_levels(generator, sizes, |l| angles[l - 1])
}

/// Names for [`Error::Empty`] on a zero level size.
const LEVEL_NAMES: [&str; 8] = [
    "level 1", "level 2", "level 3", "level 4", "level 5", "level 6", "level 7", "level 8",
];

fn check_sizes(sizes: &[usize]) -> Result<usize> {
    if sizes.is_empty() {
        return Err(Error::Empty {
            what: "level sizes",
        });
    }
    let mut total = 0usize;
    for (l, &n) in sizes.iter().enumerate() {
        if n == 0 {
            return Err(Error::Empty {
                what: LEVEL_NAMES.get(l).copied().unwrap_or("level"),
            });
        }
        total = total.checked_add(n).ok_or(Error::InvalidParameter {
            name: "sizes",
            value: f64::INFINITY,
            reason: "the total number of points overflows usize",
        })?;
    }
    Ok(total)
}

fn default_levels<G: PointGenerator + ?Sized>(g: &G, sizes: &[usize]) -> Result<Vec<PointSet>> {
    if !g.is_nested() {
        return rotated_levels(g, sizes, level_rotation);
    }
    let total = check_sizes(sizes)?;
    let all = g.generate(total)?;
    let mut start = 0;
    Ok(sizes
        .iter()
        .map(|&n| {
            let set = PointSet::from_trusted(
                all.directions[start..start + n].to_vec(),
                all.density,
                all.nested,
            );
            start += n;
            set
        })
        .collect())
}

/// Level `l` (1-based) = `generate(sizes[l−1]).rotated(angle(l))`; validates the union.
fn rotated_levels<G: PointGenerator + ?Sized>(
    g: &G,
    sizes: &[usize],
    angle: impl Fn(usize) -> f64,
) -> Result<Vec<PointSet>> {
    let total = check_sizes(sizes)?;
    let mut levels = Vec::with_capacity(sizes.len());
    for (i, &n) in sizes.iter().enumerate() {
        levels.push(g.generate(n)?.rotated(angle(i + 1)));
    }
    if levels.len() > 1 {
        let mut union = Vec::with_capacity(total);
        for set in &levels {
            union.extend_from_slice(&set.directions);
        }
        check_duplicates(&union)?;
    }
    Ok(levels)
}

fn check_n(n: usize, max: u64, reason: &'static str) -> Result<()> {
    if n == 0 {
        return Err(Error::Empty { what: "point set" });
    }
    if n as u64 > max {
        return Err(Error::InvalidParameter {
            name: "n",
            value: n as f64,
            reason,
        });
    }
    Ok(())
}

/// The first two dimensions of the Sobol (0,2)-sequence in base 2, mapped to the hemisphere.
///
/// Unscrambled ([`Sobol::new`]): our own implementation, in the standard Gray-code order
/// (Antonov–Saleev, as in Joe & Kuo's reference generator): point `i` has coordinates
/// `⊕_k g_k v_k / 2³²` over the bits `g_k` of `g = i ⊕ (i >> 1)`, with dimension 0 the van der
/// Corput radical inverse (`v_k = 2^{32−k}`) and dimension 1 `v_1 = 2³¹`,
/// `v_k = v_{k−1} ⊕ (v_{k−1} >> 1)`. The first points are `(0,0), (½,½), (¾,¼), (¼,¾), (⅜,⅜)…`;
/// the index 0 is `(0, 0)`, which the uniform map sends to the pole. Up to 2³² points.
///
/// Owen-scrambled ([`Sobol::owen`]): `sobol_burley::sample(i, dim, seed)` (Burley 2020 hash-based
/// Owen scrambling with index shuffling), converted from `f32` to `f64`; up to 2¹⁶ points.
///
/// Both are nested: every aligned block of `2^m` points (in particular every power-of-two prefix)
/// is a (0, m, 2)-net, so level 2 can continue level 1.
///
/// # Example
///
/// ```
/// use adaptive_bmc::points::{PointGenerator, Sobol};
/// use adaptive_bmc::warp::HemisphereMap;
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let sobol = Sobol::new(HemisphereMap::Uniform);
/// assert_eq!(sobol.point_2d(2)?, [0.75, 0.25]);
/// let set = sobol.generate(64)?;
/// assert_eq!(set.directions()[0], glam::DVec3::Z);
/// assert!(set.is_nested());
///
/// let owen = Sobol::owen(HemisphereMap::Cosine, 7);
/// assert_eq!(owen.name(), "sobol_owen");
/// assert!(owen.generate(1 << 17).is_err()); // beyond sobol_burley's 2^16 points
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Sobol {
    map: HemisphereMap,
    scramble: Option<u32>,
}

impl Sobol {
    /// The largest number of Owen-scrambled points (`sobol_burley`'s limit), `2^16`.
    pub const MAX_OWEN_POINTS: usize = 1 << 16;

    /// The unscrambled sequence through `map`.
    #[must_use]
    pub const fn new(map: HemisphereMap) -> Sobol {
        Sobol {
            map,
            scramble: None,
        }
    }

    /// The Owen-scrambled sequence with the given seed (via `sobol_burley`) through `map`.
    #[must_use]
    pub const fn owen(map: HemisphereMap, seed: u32) -> Sobol {
        Sobol {
            map,
            scramble: Some(seed),
        }
    }

    /// The hemisphere map.
    #[must_use]
    pub fn map(&self) -> HemisphereMap {
        self.map
    }

    /// The Owen scrambling seed, `None` if unscrambled.
    #[must_use]
    pub fn seed(&self) -> Option<u32> {
        self.scramble
    }

    /// Point `index` of the 2D sequence in `[0,1)²` (before the hemisphere map).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidParameter`] `index` if the sequence is Owen-scrambled and
    /// `index ≥ 2^16`.
    pub fn point_2d(&self, index: u32) -> Result<[f64; 2]> {
        match self.scramble {
            None => Ok(sobol_02(index)),
            Some(seed) => {
                if index as usize >= Self::MAX_OWEN_POINTS {
                    return Err(Error::InvalidParameter {
                        name: "index",
                        value: f64::from(index),
                        reason: "Owen-scrambled Sobol sequences have at most 2^16 points",
                    });
                }
                Ok([
                    f64::from(sobol_burley::sample(index, 0, seed)),
                    f64::from(sobol_burley::sample(index, 1, seed)),
                ])
            }
        }
    }
}

/// Unscrambled 2D Sobol point `index` in Gray-code order, exact in `f64`.
fn sobol_02(index: u32) -> [f64; 2] {
    let gray = index ^ (index >> 1);
    let x = gray.reverse_bits();
    let mut y = 0u32;
    let mut v = 1u32 << 31;
    let mut bits = gray;
    while bits != 0 {
        if bits & 1 != 0 {
            y ^= v;
        }
        bits >>= 1;
        v ^= v >> 1;
    }
    const SCALE: f64 = 1.0 / 4_294_967_296.0; // 2^-32
    [f64::from(x) * SCALE, f64::from(y) * SCALE]
}

impl PointGenerator for Sobol {
    fn generate(&self, n: usize) -> Result<PointSet> {
        let (max, reason) = match self.scramble {
            None => (
                1u64 << 32,
                "the unscrambled Sobol sequence has at most 2^32 points",
            ),
            Some(_) => (
                Self::MAX_OWEN_POINTS as u64,
                "Owen-scrambled Sobol sequences have at most 2^16 points",
            ),
        };
        check_n(n, max, reason)?;
        let mut directions = Vec::with_capacity(n);
        for i in 0..n {
            // In range by check_n.
            let u = self.point_2d(i as u32)?;
            directions.push(self.map.map(u));
        }
        PointSet::from_generated(directions, self.map.into(), true)
    }

    fn is_nested(&self) -> bool {
        true
    }

    fn name(&self) -> &'static str {
        match self.scramble {
            None => "sobol",
            Some(_) => "sobol_owen",
        }
    }
}

/// The first `count` points of the `total`-point spherical Fibonacci set: `z_j = 1 − (2j+1)/total`,
/// `φ_j = 2π frac(j/Φ)` with the golden ratio `Φ` (`count = total / 2`: the upper hemisphere).
pub(crate) fn spherical_fibonacci(count: usize, total: usize) -> impl Iterator<Item = DVec3> {
    let inv_phi = 2.0 / (1.0 + 5f64.sqrt()); // 1/Φ = Φ − 1
    let total = total as f64;
    (0..count).map(move |j| {
        let jf = j as f64;
        let z = 1.0 - (2.0 * jf + 1.0) / total;
        let r = ((1.0 - z) * (1.0 + z)).max(0.0).sqrt();
        let (s, c) = (TAU * (jf * inv_phi).fract()).sin_cos();
        DVec3::new(r * c, r * s, z)
    })
}

/// Hemispherical spherical Fibonacci points (Marques et al., CGF 2013): for `j = 0 … N−1`,
/// `cosθ_j = 1 − (2j+1)/(2N)`, `φ_j = 2π frac(j/Φ)` with the golden ratio `Φ` — the first `N`
/// points of the `2N`-point spherical set. All `cosθ_j ∈ (0, 1)`.
///
/// Density [`SampleDensity::Uniform`] (equal-area strata); not nested: `SF(n1) ⊄ SF(n1 + n2)`.
///
/// # Example
///
/// ```
/// use adaptive_bmc::points::{Fibonacci, PointGenerator};
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let set = Fibonacci.generate(100)?;
/// assert!(set.directions().iter().all(|w| w.z > 0.0 && w.z < 1.0));
/// assert!(!set.is_nested());
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Fibonacci;

impl PointGenerator for Fibonacci {
    fn generate(&self, n: usize) -> Result<PointSet> {
        check_n(n, 1 << 40, "too many Fibonacci points")?;
        let directions = spherical_fibonacci(n, 2 * n).collect();
        PointSet::from_generated(directions, SampleDensity::Uniform, false)
    }

    fn is_nested(&self) -> bool {
        false
    }

    fn name(&self) -> &'static str {
        "fibonacci"
    }
}

/// Seeded pseudo-random points: `u` drawn from `StdRng::seed_from_u64(seed)` (two `f64` in
/// `[0,1)` per point), through `map`.
///
/// Deterministic for a given seed (and `rand` version); nested, since `generate(m)` is a prefix
/// of `generate(n)` for `m ≤ n`.
///
/// # Example
///
/// ```
/// use adaptive_bmc::points::{PointGenerator, UniformRandom};
/// use adaptive_bmc::warp::HemisphereMap;
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let rng = UniformRandom::new(HemisphereMap::Cosine, 42);
/// let a = rng.generate(10)?;
/// assert_eq!(a.directions(), &rng.generate(20)?.directions()[..10]);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct UniformRandom {
    map: HemisphereMap,
    seed: u64,
}

impl UniformRandom {
    /// Random points through `map`, from the stream of `seed`.
    #[must_use]
    pub const fn new(map: HemisphereMap, seed: u64) -> UniformRandom {
        UniformRandom { map, seed }
    }

    /// The hemisphere map.
    #[must_use]
    pub fn map(&self) -> HemisphereMap {
        self.map
    }

    /// The seed.
    #[must_use]
    pub fn seed(&self) -> u64 {
        self.seed
    }
}

impl PointGenerator for UniformRandom {
    fn generate(&self, n: usize) -> Result<PointSet> {
        check_n(n, 1 << 40, "too many random points")?;
        let mut rng = StdRng::seed_from_u64(self.seed);
        let directions = (0..n)
            .map(|_| {
                let u0: f64 = rng.random();
                let u1: f64 = rng.random();
                self.map.map([u0, u1])
            })
            .collect();
        PointSet::from_generated(directions, self.map.into(), true)
    }

    fn is_nested(&self) -> bool {
        true
    }

    fn name(&self) -> &'static str {
        "random"
    }
}

//! The crate's error type.
//!
//! Every fallible constructor, builder and apply call returns [`Result<T>`](crate::Result) with
//! an [`Error`] that names the offending parameter or index. Invalid parameters, directions and
//! sample values never panic; the few index accessors that take a position (e.g.
//! `Quadrature::level_end`, `Estimate::channel`) document it under `# Panics`, and hot-path
//! preconditions (unit axes in `SphericalGaussian::from_normalized`) are `debug_assert!`s.

/// Errors returned by the crate.
///
/// The enum is `#[non_exhaustive]`: new causes may be added in minor releases.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A point set, a level or a list of values that must hold at least one element is empty.
    #[error("{what} is empty")]
    Empty {
        /// What was empty (e.g. `"point set"`, `"level 2"`).
        what: &'static str,
    },
    /// A direction has a NaN or infinite component.
    #[error("direction {index} is not finite: {value:?}")]
    NonFiniteDirection {
        /// Index of the direction in the list it came from.
        index: usize,
        /// The offending components.
        value: [f64; 3],
    },
    /// A direction is not of unit length.
    #[error("direction {index} has length {length}, expected a unit vector (|length - 1| <= {tolerance:e})")]
    NonUnitDirection {
        /// Index of the direction.
        index: usize,
        /// Its Euclidean length.
        length: f64,
        /// The accepted deviation from 1.
        tolerance: f64,
    },
    /// A sample direction lies below the horizon of the local frame (z < 0).
    #[error("direction {index} lies below the horizon (z = {z})")]
    BelowHorizon {
        /// Index of the direction.
        index: usize,
        /// Its z component in the local frame.
        z: f64,
    },
    /// Two directions coincide (closer than the duplicate tolerance), so the kernel matrix would be
    /// singular without noise and the second sample adds no information.
    #[error(
        "directions {first} and {second} coincide (chordal distance {distance:e} <= {tolerance:e})"
    )]
    DuplicateDirection {
        /// Index of the earlier direction (in the union of all levels).
        first: usize,
        /// Index of the later direction.
        second: usize,
        /// Their chordal distance |a - b|.
        distance: f64,
        /// The duplicate tolerance.
        tolerance: f64,
    },
    /// A scalar parameter is zero, negative, non-finite or out of its documented range.
    #[error("parameter `{name}` = {value} is invalid: {reason}")]
    InvalidParameter {
        /// The parameter's name as in the API.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// Why it was rejected (the accepted range).
        reason: &'static str,
    },
    /// The noisy kernel matrix `Q = K + σn² I` could not be factored by Cholesky even after the
    /// jitter policy raised the diagonal to its maximum.
    #[error("the kernel matrix is not positive definite, even with a diagonal jitter of {jitter:e} (relative to the signal variance)")]
    NotPositiveDefinite {
        /// The largest relative jitter that was tried.
        jitter: f64,
    },
    /// A slice of values, directions or weights has the wrong length.
    #[error("{what}: expected {expected} values, got {found}")]
    LengthMismatch {
        /// What the values were for.
        what: &'static str,
        /// The required length.
        expected: usize,
        /// The length that was passed.
        found: usize,
    },
    /// A sample value is NaN or infinite.
    #[error("sample value {index} is not finite ({value})")]
    NonFiniteSample {
        /// Index of the sample.
        index: usize,
        /// The offending value (one channel).
        value: f64,
    },
    /// A texel of an environment map has a NaN, infinite or negative channel
    /// ([`LatLongMap::new`](crate::lights::LatLongMap::new)).
    #[error("texel {index} (row-major) is {value:?}: channels must be finite and >= 0")]
    InvalidTexel {
        /// Row-major index of the texel.
        index: usize,
        /// Its channels.
        value: [f64; 3],
    },
    /// A level index is out of range, or a level was requested before the one it refines.
    #[error("level {level} requested, but the plan has {levels} level(s)")]
    LevelOutOfRange {
        /// The requested level (1-based).
        level: usize,
        /// The number of levels in the plan.
        levels: usize,
    },
    /// A required builder input was not given.
    #[error("missing builder input: {what}")]
    Missing {
        /// The missing input.
        what: &'static str,
    },
    /// Fewer samples than a computation needs (e.g. a calibrated standard deviation needs at
    /// least 2 residual degrees of freedom: 2 samples, 3 with an estimated constant mean).
    #[error("{what} needs at least {needed} samples, got {found}")]
    TooFewSamples {
        /// What needed the samples.
        what: &'static str,
        /// The minimum number of samples.
        needed: usize,
        /// The number that was passed.
        found: usize,
    },
    /// A QMC plan was given a level whose sampling density is
    /// [`SampleDensity::Unknown`](crate::points::SampleDensity::Unknown): the QMC weights
    /// `p/(N pdf)` need the pdf the points were drawn with (BMC does not need it).
    #[error("level {level} has an unknown sampling density: QMC weights need the pdf the points were drawn with")]
    UnknownDensity {
        /// The level (1-based).
        level: usize,
    },
    /// A serialised plan does not match what it is being used for (other parameters, another crate
    /// version, or corrupted data).
    #[error("plan mismatch: {reason}")]
    PlanMismatch {
        /// What did not match.
        reason: String,
    },
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;

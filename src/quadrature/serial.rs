//! Serialisable plans (feature `serde`): [`SerializedPlan`] and the checked loader
//! [`BmcQuadrature::from_serialized`].
//!
//! Every number of the plan is stored as its IEEE-754 bit pattern (`u64`, `u32` for the f32
//! weights), so the round trip is bit-exact in any serde format (JSON parsers need not round-trip
//! decimal floats). The prior and measure are stored readably and, for the check, by their
//! bit-pattern keys ([`prior_key`], [`measure_key`]). The Cholesky factor is not stored: the
//! loader recomputes it from the expected parameters and the stored diagonal, and the checksum
//! (which covers the factor through a probe solve) confirms it is the original bit for bit.
//!
//! A plan serialises (any serde format) with its metadata — the crate version
//! (`env!("CARGO_PKG_VERSION")`), the prior (hyperparameters), the measure, a point-set
//! fingerprint — and a checksum over all numeric content computed at build
//! ([`BmcQuadrature::checksum`]). Floating-point numbers round-trip bit-exactly through formats
//! that print shortest round-trip representations (e.g. `serde_json`, bincode-like formats).
//! Loading never yields wrong numbers: the loader takes the parameters the plan is expected to
//! have and returns [`Error::PlanMismatch`] for another crate version, another prior, measure or
//! point set, inconsistent lengths, a factor that differs from the one the expected parameters
//! give (it is recomputed, `O(N³)/3`, and compared bit for bit — cheap next to the embeddings and
//! `V0`), or any other tampering (checksum).

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::{measure_key, prior_key, BmcQuadrature, LevelWeights};
use crate::error::{Error, Result};
use crate::kernel::{Kernel, SeKernel};
use crate::levels::LevelEnds;
use crate::linalg::{gram_matrix, JitterPolicy, LowerFactor};
use crate::measure::SgMeasure;
use crate::points::PointSet;
use crate::prior::{ConstantMean, GpPrior};

const FORMAT: &str = "adaptive-bmc/plan/1";

/// The serialised form of a [`BmcQuadrature`] (default kernel, measure and mean types):
/// deserialise it with any serde format, then load it with [`BmcQuadrature::from_serialized`],
/// which checks it against the expected parameters.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use adaptive_bmc::quadrature::SerializedPlan;
/// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
/// let measure = SgMeasure::diffuse(1.0)?;
/// let levels = Sobol::new(HemisphereMap::Uniform).levels(&[8, 8])?;
/// let plan = BmcQuadrature::builder(prior.clone(), measure.clone()).levels(levels.clone()).build()?;
/// let json = serde_json::to_string(&plan).unwrap();
/// let parsed: SerializedPlan = serde_json::from_str(&json).unwrap();
/// let loaded = BmcQuadrature::from_serialized(parsed, &prior, &measure, &levels)?;
/// assert_eq!(loaded.weights(2)?, plan.weights(2)?);
/// // Other parameters are a typed error, never wrong numbers.
/// let parsed: SerializedPlan = serde_json::from_str(&json).unwrap();
/// let other = SgMeasure::diffuse(0.5)?;
/// assert!(matches!(
///     BmcQuadrature::from_serialized(parsed, &prior, &other, &levels),
///     Err(Error::PlanMismatch { .. })
/// ));
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SerializedPlan {
    format: String,
    crate_version: String,
    point_set_fingerprint: u64,
    prior_key: u64,
    measure_key: u64,
    checksum: u64,
    /// Readable copies (not used by the loader, which takes the expected values).
    prior: GpPrior<SeKernel, ConstantMean>,
    measure: SgMeasure,
    level_ends: Vec<usize>,
    directions: Vec<u64>,
    jitter: u64,
    diagonal: u64,
    z: Vec<u64>,
    mean_at_points: Vec<u64>,
    mean_integral: [u64; 3],
    prior_variance: Option<u64>,
    weights: Vec<LevelBits>,
    offsets: Vec<u64>,
}

/// One level's weights as bit patterns.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct LevelBits {
    weights: Vec<u64>,
    weights_f32: Vec<u32>,
    variance: Option<u64>,
    /// Whether the variance was clamped at 0 (absent in plans saved before the flag existed).
    #[serde(default)]
    clamped: bool,
}

fn fingerprint(directions: &[DVec3], level_ends: &[usize]) -> u64 {
    let mut h = super::KeyHasher::new(0x6669_6e67);
    for &e in level_ends {
        h.write_u64(e as u64);
    }
    for &d in directions {
        h.write_dvec3(d);
    }
    h.finish()
}

fn to_bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn vec_bits(v: &[DVec3]) -> Vec<u64> {
    v.iter()
        .flat_map(|x| x.to_array().map(f64::to_bits))
        .collect()
}

fn from_vec_bits(v: &[u64]) -> Option<Vec<DVec3>> {
    v.len().is_multiple_of(3).then(|| {
        v.chunks_exact(3)
            .map(|c| {
                DVec3::new(
                    f64::from_bits(c[0]),
                    f64::from_bits(c[1]),
                    f64::from_bits(c[2]),
                )
            })
            .collect()
    })
}

impl Serialize for BmcQuadrature {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        SerializedPlan {
            format: FORMAT.to_owned(),
            crate_version: env!("CARGO_PKG_VERSION").to_owned(),
            point_set_fingerprint: fingerprint(&self.directions, &self.level_ends),
            prior_key: prior_key(&self.prior),
            measure_key: measure_key(&self.measure),
            checksum: self.checksum,
            prior: self.prior.clone(),
            measure: self.measure.clone(),
            level_ends: self.level_ends.to_vec(),
            directions: vec_bits(&self.directions),
            jitter: self.jitter.to_bits(),
            diagonal: self.diagonal.to_bits(),
            z: to_bits(&self.z),
            mean_at_points: vec_bits(&self.mean_at_points),
            mean_integral: self.mean_integral.to_array().map(f64::to_bits),
            prior_variance: self.prior_variance.map(f64::to_bits),
            weights: self
                .weights
                .iter()
                .map(|w| LevelBits {
                    weights: to_bits(&w.weights),
                    weights_f32: w.weights_f32.iter().map(|x| x.to_bits()).collect(),
                    variance: w.variance.map(f64::to_bits),
                    clamped: w.clamped,
                })
                .collect(),
            offsets: vec_bits(&self.offsets),
        }
        .serialize(s)
    }
}

fn mismatch(reason: impl Into<String>) -> Error {
    Error::PlanMismatch {
        reason: reason.into(),
    }
}

impl BmcQuadrature {
    /// Loads a serialised plan, checking it against the parameters it must have been built with:
    /// the prior (kernel hyperparameters, noise, mean), the measure and the levels' point sets.
    ///
    /// # Errors
    /// [`Error::PlanMismatch`] (with the reason) for another format or crate version, other
    /// parameters or point sets, inconsistent lengths, or a checksum that does not match the
    /// content (tampered or corrupt payload).
    pub fn from_serialized(
        plan: SerializedPlan,
        prior: &GpPrior<SeKernel, ConstantMean>,
        measure: &SgMeasure,
        levels: &[PointSet],
    ) -> Result<Self> {
        if plan.format != FORMAT {
            return Err(mismatch(format!(
                "format `{}`, expected `{FORMAT}`",
                plan.format
            )));
        }
        if plan.crate_version != env!("CARGO_PKG_VERSION") {
            return Err(mismatch(format!(
                "built by adaptive-bmc {}, this is {}",
                plan.crate_version,
                env!("CARGO_PKG_VERSION")
            )));
        }
        if plan.prior_key != prior_key(prior) {
            return Err(mismatch("the prior (hyperparameters or mean) differs"));
        }
        if plan.measure_key != measure_key(measure) {
            return Err(mismatch("the measure differs"));
        }
        let mut directions = Vec::new();
        let mut level_ends = Vec::new();
        for l in levels {
            directions.extend_from_slice(l.directions());
            level_ends.push(directions.len());
        }
        if level_ends != plan.level_ends || vec_bits(&directions) != plan.directions {
            return Err(mismatch("the point sets differ"));
        }
        if plan.point_set_fingerprint != fingerprint(&directions, &level_ends) {
            return Err(mismatch("point-set fingerprint does not match"));
        }
        let n = directions.len();
        let nl = level_ends.len();
        let lengths_ok = plan.z.len() == n
            && plan.mean_at_points.len() == 3 * n
            && plan.weights.len() == nl
            && plan.offsets.len() == 3 * nl
            && plan.weights.iter().zip(&level_ends).all(|(w, &e)| {
                w.weights.len() == e
                    && w.weights_f32.len() == e
                    && w.variance.is_some() == plan.prior_variance.is_some()
            });
        let bad = || mismatch("inconsistent lengths");
        if !lengths_ok {
            return Err(bad());
        }
        let weights: Vec<LevelWeights> = plan
            .weights
            .iter()
            .map(|w| LevelWeights {
                weights: w.weights.iter().map(|&b| f64::from_bits(b)).collect(),
                weights_f32: w.weights_f32.iter().map(|&b| f32::from_bits(b)).collect(),
                variance: w.variance.map(f64::from_bits),
                clamped: w.clamped,
            })
            .collect();
        if weights.iter().any(|w| {
            w.weights
                .iter()
                .zip(&w.weights_f32)
                .any(|(&a, &b)| (a as f32).to_bits() != b.to_bits())
        }) {
            return Err(mismatch("f32 weights do not match the f64 weights"));
        }
        // Recompute the factor from the expected parameters and the stored diagonal.
        let diagonal = f64::from_bits(plan.diagonal);
        let kernel = prior.kernel();
        let gram = gram_matrix(kernel, &directions);
        let (factor, _) =
            LowerFactor::factor(&gram, n, diagonal, kernel.variance(), &JitterPolicy::none())
                .map_err(|_| {
                    mismatch("the stored diagonal does not give a positive-definite matrix")
                })?;
        let out = BmcQuadrature {
            prior: prior.clone(),
            measure: measure.clone(),
            directions32: directions.iter().map(|d| d.as_vec3()).collect(),
            directions,
            level_ends: LevelEnds::new(level_ends),
            factor,
            jitter: f64::from_bits(plan.jitter),
            diagonal,
            z: plan.z.iter().map(|&b| f64::from_bits(b)).collect(),
            mean_at_points: from_vec_bits(&plan.mean_at_points).ok_or_else(bad)?,
            mean_integral: DVec3::from_array(plan.mean_integral.map(f64::from_bits)),
            prior_variance: plan.prior_variance.map(f64::from_bits),
            weights,
            offsets: from_vec_bits(&plan.offsets).ok_or_else(bad)?,
            checksum: plan.checksum,
        };
        if out.compute_checksum() != plan.checksum {
            return Err(mismatch("checksum mismatch (tampered or corrupt payload)"));
        }
        Ok(out)
    }
}

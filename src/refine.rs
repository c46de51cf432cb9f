//! Refinement criteria and the adaptive driver: after each level, a criterion decides from the
//! information of the levels so far whether to draw the next level's samples.
//!
//! The same driver serves BMC (ABMC) and QMC (AQMC): swap the plan, keep the criterion and the
//! samples.

use glam::DVec3;

use crate::calibration::Calibrator;
use crate::error::{Error, Result};
use crate::estimate::{Estimate, Quadrature};
use crate::frame::Frame;

/// Rec. 709 luminance weights (R, G, B).
pub const LUMINANCE: DVec3 = DVec3::new(0.2126, 0.7152, 0.0722);

/// What a criterion sees after level `level`: only information of levels `1..=level`.
#[derive(Clone, Copy, Debug)]
pub struct LevelInfo<'a> {
    /// The level just completed (1-based).
    pub level: usize,
    /// All sample values of levels `1..=level`.
    pub values: &'a [DVec3],
    /// The estimate after this level.
    pub estimate: Estimate<DVec3>,
    /// For BMC, the posterior standard deviation with σf² rescaled by its maximum-likelihood value
    /// from `values` (only filled when the criterion asks for it); `None` for QMC.
    pub scaled_std: Option<DVec3>,
}

/// Decides whether to refine an estimate with the next level.
pub trait RefinementCriterion: std::fmt::Debug + Send + Sync {
    /// `true` to draw the next level.
    fn should_refine(&self, info: &LevelInfo<'_>) -> bool;
    /// Whether [`LevelInfo::scaled_std`] is needed (it costs a triangular solve per channel).
    fn needs_scaled_std(&self) -> bool {
        false
    }
}

fn check_threshold(value: f64, lo: f64, hi: f64, reason: &'static str) -> Result<f64> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(value)
    } else {
        Err(Error::InvalidParameter {
            name: "threshold",
            value,
            reason,
        })
    }
}

/// Never refine.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Never;
impl RefinementCriterion for Never {
    fn should_refine(&self, _: &LevelInfo<'_>) -> bool {
        false
    }
}

/// Always refine (every level is drawn).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Always;
impl RefinementCriterion for Always {
    fn should_refine(&self, _: &LevelInfo<'_>) -> bool {
        true
    }
}

/// The samples' colour contrast from Shannon entropy (Rigau, Feixas & Sbert 2003), the criterion
/// of the paper. With `N ≥ 2` samples and channel values `s_{i,c}` (negatives clamped to 0):
///
/// ```text
/// p_{i,c} = s_{i,c} / Σ_j s_{j,c}     (a channel with Σ = 0 has C_c = 0)
/// H_c = −Σ_i p_{i,c} ln p_{i,c},   C_c = 1 − H_c / ln N ∈ [0, 1]
/// C = Σ_c w_c s̄_c C_c / Σ_c w_c s̄_c   (s̄_c channel mean, w = Rec. 709 luminance weights)
/// refine ⇔ C > threshold
/// ```
///
/// `C = 0` when all samples are equal, `C = 1` when one sample carries all the energy.
///
/// # Example
/// ```
/// use adaptive_bmc::refine::ColorEntropy;
/// use glam::DVec3;
/// assert!(ColorEntropy::contrast(&[DVec3::ONE; 8]) < 1e-12);
/// let mut v = vec![DVec3::ZERO; 8];
/// v[3] = DVec3::ONE;
/// assert!((ColorEntropy::contrast(&v) - 1.0).abs() < 1e-12);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorEntropy {
    threshold: f64,
}

impl ColorEntropy {
    /// A criterion that refines when the colour contrast exceeds `threshold ∈ [0, 1]`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] outside `[0, 1]` or for NaN.
    pub fn new(threshold: f64) -> Result<Self> {
        Ok(Self {
            threshold: check_threshold(threshold, 0.0, 1.0, "must be in [0, 1]")?,
        })
    }

    /// The threshold.
    #[must_use]
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// The colour contrast `C ∈ [0, 1]` of the samples (0 for fewer than 2 samples).
    #[must_use]
    pub fn contrast(values: &[DVec3]) -> f64 {
        let n = values.len();
        if n < 2 {
            return 0.0;
        }
        let sum: DVec3 = values.iter().map(|v| v.max(DVec3::ZERO)).sum();
        let ln_n = (n as f64).ln();
        let (mut num, mut den) = (0.0, 0.0);
        for c in 0..3 {
            let total = sum[c];
            if total.is_nan() || total <= 0.0 || total.is_infinite() {
                continue;
            }
            let mut h = 0.0;
            for v in values {
                let p = v[c].max(0.0) / total;
                if p > 0.0 {
                    h -= p * p.ln();
                }
            }
            let contrast = (1.0 - h / ln_n).clamp(0.0, 1.0);
            let weight = LUMINANCE[c] * total / n as f64;
            num += weight * contrast;
            den += weight;
        }
        if den > 0.0 {
            num / den
        } else {
            0.0
        }
    }
}

impl RefinementCriterion for ColorEntropy {
    fn should_refine(&self, info: &LevelInfo<'_>) -> bool {
        Self::contrast(info.values) > self.threshold
    }
}

/// Refines when the relative standard error of the samples' mean luminance,
/// `√(s²/N) / max(mean, ε)`, exceeds the threshold (Lee, Redner & Uselton 1985 style). It looks
/// only at the sample values, so it behaves identically for BMC and QMC.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampleVariance {
    threshold: f64,
}

impl SampleVariance {
    /// A criterion with a relative-standard-error threshold `> 0`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a non-finite or non-positive threshold.
    pub fn new(threshold: f64) -> Result<Self> {
        Ok(Self {
            threshold: check_threshold(threshold, f64::MIN_POSITIVE, f64::MAX, "must be > 0")?,
        })
    }

    /// The relative standard error of the mean luminance of `values` (0 for fewer than 2).
    #[must_use]
    pub fn relative_std_error(values: &[DVec3]) -> f64 {
        let n = values.len();
        if n < 2 {
            return 0.0;
        }
        let lum: Vec<f64> = values.iter().map(|v| v.dot(LUMINANCE)).collect();
        let mean = lum.iter().sum::<f64>() / n as f64;
        let var = lum.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        (var / n as f64).sqrt() / mean.abs().max(1e-12)
    }
}

impl RefinementCriterion for SampleVariance {
    fn should_refine(&self, info: &LevelInfo<'_>) -> bool {
        Self::relative_std_error(info.values) > self.threshold
    }
}

/// The BMC-native criterion: refine when the posterior standard deviation of the integral, with
/// σf² rescaled per channel by its maximum-likelihood value from the samples so far (THEORY §5.3),
/// exceeds `threshold` times the estimate (luminance-weighted):
/// `Σ_c w_c std_c > threshold · max(Σ_c w_c Î_c, ε)`.
///
/// With a QMC plan (no posterior) it uses the estimate's own standard deviation instead.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PosteriorStd {
    threshold: f64,
}

impl PosteriorStd {
    /// A criterion with a relative threshold `> 0`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for a non-finite or non-positive threshold.
    pub fn new(threshold: f64) -> Result<Self> {
        Ok(Self {
            threshold: check_threshold(threshold, f64::MIN_POSITIVE, f64::MAX, "must be > 0")?,
        })
    }
}

impl RefinementCriterion for PosteriorStd {
    fn should_refine(&self, info: &LevelInfo<'_>) -> bool {
        let std = info.scaled_std.unwrap_or_else(|| info.estimate.std_dev());
        std.dot(LUMINANCE) > self.threshold * info.estimate.mean.dot(LUMINANCE).abs().max(1e-12)
    }
    fn needs_scaled_std(&self) -> bool {
        true
    }
}

/// An error target for a calibrated standard deviation: absolute (in the integral's units) or
/// relative to the estimate's magnitude. Compared against the luminance-weighted σ,
/// `σ_Y = Σ_c w_c σ_c` (w = Rec. 709; for grey values `σ_Y = σ`), and `|Î_Y|` for the relative
/// form.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tolerance {
    /// Met when `σ_Y ≤ tol`.
    Absolute(f64),
    /// Met when `σ_Y ≤ tol · |Î_Y|`.
    Relative(f64),
}

impl Tolerance {
    /// An absolute target `> 0`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for 0, a negative value or NaN/infinity.
    pub fn absolute(tol: f64) -> Result<Self> {
        Ok(Self::Absolute(check_tolerance(tol)?))
    }

    /// A relative target `> 0`.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for 0, a negative value or NaN/infinity.
    pub fn relative(tol: f64) -> Result<Self> {
        Ok(Self::Relative(check_tolerance(tol)?))
    }

    /// Whether the calibrated `estimate` meets the target. A clamped variance never does (its σ
    /// carries no information).
    #[must_use]
    pub fn is_met(&self, estimate: &Estimate<DVec3>) -> bool {
        if estimate.variance_clamped {
            return false;
        }
        let sigma = estimate.std_dev().dot(LUMINANCE);
        match *self {
            Tolerance::Absolute(t) => sigma <= t,
            Tolerance::Relative(t) => sigma <= t * estimate.mean.dot(LUMINANCE).abs(),
        }
    }

    fn validate(&self) -> Result<()> {
        match *self {
            Tolerance::Absolute(t) | Tolerance::Relative(t) => check_tolerance(t).map(|_| ()),
        }
    }
}

fn check_tolerance(tol: f64) -> Result<f64> {
    if tol.is_finite() && tol > 0.0 {
        Ok(tol)
    } else {
        Err(Error::InvalidParameter {
            name: "tolerance",
            value: tol,
            reason: "an error target must be finite and > 0",
        })
    }
}

/// Error-targeted refinement: refine while the **calibrated** standard deviation
/// ([`Calibrator`], Student-t scale from the samples so far) is above the target. It needs a BMC
/// plan built with variances; with QMC (or without variances) it has no σ and always refines.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use adaptive_bmc::refine::{ErrorTarget, Tolerance};
/// use glam::DVec3;
/// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
/// let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
///     .levels(Sobol::new(HemisphereMap::Uniform).levels(&[16, 16, 32])?)
///     .build()?;
/// let target = ErrorTarget::new(Calibrator::default(), Tolerance::relative(1e-3)?);
/// let mut scratch = Vec::new();
/// let f = |w: DVec3| DVec3::splat(1.0 + 0.5 * w.x);
/// let r = integrate_adaptive(&plan, &Frame::default(), f, &target, &mut scratch)?;
/// assert!(r.level >= 1);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorTarget {
    calibrator: Calibrator,
    tolerance: Tolerance,
}

impl ErrorTarget {
    /// Refine while `calibrator`'s σ misses `tolerance` (validated by its constructors).
    #[must_use]
    pub fn new(calibrator: Calibrator, tolerance: Tolerance) -> Self {
        Self {
            calibrator,
            tolerance,
        }
    }

    /// The calibrated estimate a criterion sees after a level (None without a posterior).
    fn calibrated(&self, info: &LevelInfo<'_>) -> Option<Estimate<DVec3>> {
        let ml = info.scaled_std?;
        self.calibrator
            .apply_ml_std(&info.estimate, ml, info.values.len())
            .ok()
    }
}

impl RefinementCriterion for ErrorTarget {
    fn should_refine(&self, info: &LevelInfo<'_>) -> bool {
        self.calibrated(info)
            .is_none_or(|e| !self.tolerance.is_met(&e))
    }
    fn needs_scaled_std(&self) -> bool {
        true
    }
}

/// What [`integrate_to_tolerance`] returns.
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ToleranceEstimate {
    /// The calibrated estimate at the last level drawn (Student-t, see [`Calibrator`]).
    pub estimate: Estimate<DVec3>,
    /// The last level drawn.
    pub level: usize,
    /// The number of samples evaluated.
    pub evaluations: usize,
    /// `true` if the target was met; `false` if the levels ran out first.
    pub met: bool,
}

/// For numerical users: the integral to a tolerance. Draws level 1, calibrates its σ
/// ([`Calibrator::calibrate`]), and adds levels until `tolerance` is met or the plan's levels run
/// out, and says which (`met`). `f` is evaluated at world directions through `frame`; `values` is
/// scratch (cleared first).
///
/// # Errors
/// [`Error::InvalidParameter`] for an invalid tolerance (e.g. `Tolerance::Absolute(0.0)` built
/// directly); [`Error::Missing`] for a quadrature without a GP posterior (QMC) or a plan built
/// without variances; [`Error::TooFewSamples`] if level 1 has fewer than 2 samples;
/// [`Error::NonFiniteSample`] if `f` returns NaN or infinity.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use adaptive_bmc::refine::{integrate_to_tolerance, Tolerance};
/// use glam::DVec3;
/// let prior = GpPrior::new(SeKernel::new(0.5, 1.0)?, ConstantMean::grey(0.0));
/// let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0)?)
///     .levels(Sobol::new(HemisphereMap::Uniform).levels(&[16, 16, 32])?)
///     .build()?;
/// let f = |w: DVec3| DVec3::splat((2.0 * w.x).sin() + 1.5);
/// let mut scratch = Vec::new();
/// let r = integrate_to_tolerance(&plan, &Frame::default(), f, &Calibrator::default(),
///                                Tolerance::absolute(1e-2)?, &mut scratch)?;
/// let (lo, hi) = r.estimate.credible_interval(0.95)?;
/// println!("I = {} ± {} (met: {}, {} samples)", r.estimate.mean.x, r.estimate.std_dev().x,
///          r.met, r.evaluations);
/// assert!(lo.x < hi.x);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
pub fn integrate_to_tolerance<Q: Quadrature + ?Sized>(
    quadrature: &Q,
    frame: &Frame,
    mut f: impl FnMut(DVec3) -> DVec3,
    calibrator: &Calibrator,
    tolerance: Tolerance,
    values: &mut Vec<DVec3>,
) -> Result<ToleranceEstimate> {
    tolerance.validate()?;
    values.clear();
    let dirs = quadrature.directions();
    let levels = quadrature.num_levels();
    let mut level = 1;
    loop {
        let end = quadrature.level_end(level);
        let start = values.len();
        values.extend(dirs[start..end].iter().map(|&d| f(frame.to_world(d))));
        let estimate = calibrator.calibrate(quadrature, values)?;
        let met = tolerance.is_met(&estimate);
        if met || level == levels {
            return Ok(ToleranceEstimate {
                estimate,
                level,
                evaluations: end,
                met,
            });
        }
        level += 1;
    }
}

/// The result of an adaptive estimate.
#[must_use]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptiveEstimate {
    /// The estimate at the last level drawn.
    pub estimate: Estimate<DVec3>,
    /// The last level drawn (1 = not refined).
    pub level: usize,
    /// The number of samples evaluated.
    pub evaluations: usize,
}

/// Adaptive integration with any [`Quadrature`]: draws level 1, asks `criterion`, draws the next
/// level while it says so. `f` is evaluated at world-space directions (`frame.to_world` of the
/// plan's local directions); `values` is scratch reused across calls (cleared first).
///
/// # Errors
/// [`Error::NonFiniteSample`] if `f` returns NaN or infinity.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// use glam::DVec3;
/// let measure = SgMeasure::diffuse(1.0)?;
/// let levels = Sobol::new(HemisphereMap::Uniform).levels(&[8, 8])?;
/// let qmc = QmcQuadrature::new(&measure, levels)?;
/// let mut scratch = Vec::new();
/// let r = integrate_adaptive(&qmc, &Frame::default(), |_| DVec3::ONE, &ColorEntropy::new(0.1)?, &mut scratch)?;
/// assert_eq!(r.level, 1); // constant radiance: no contrast, no refinement
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
pub fn integrate_adaptive<Q: Quadrature + ?Sized>(
    quadrature: &Q,
    frame: &Frame,
    mut f: impl FnMut(DVec3) -> DVec3,
    criterion: &dyn RefinementCriterion,
    values: &mut Vec<DVec3>,
) -> Result<AdaptiveEstimate> {
    values.clear();
    let dirs = quadrature.directions();
    let levels = quadrature.num_levels();
    let mut level = 1;
    loop {
        let end = quadrature.level_end(level);
        let start = values.len();
        values.extend(dirs[start..end].iter().map(|&d| f(frame.to_world(d))));
        let estimate = quadrature.estimate_rgb(values)?;
        if level == levels {
            return Ok(AdaptiveEstimate {
                estimate,
                level,
                evaluations: end,
            });
        }
        let scaled_std = if criterion.needs_scaled_std() {
            quadrature.scaled_std_dev(values)
        } else {
            None
        };
        let info = LevelInfo {
            level,
            values,
            estimate,
            scaled_std,
        };
        if !criterion.should_refine(&info) {
            return Ok(AdaptiveEstimate {
                estimate,
                level,
                evaluations: end,
            });
        }
        level += 1;
    }
}

//! Hyperparameter fitting for the SE-kernel GP prior: length scale `ℓ`, signal variance `σf²`
//! and noise ratio `η = σn²/σf²` (THEORY §5), fitted on what the integrals see — radiance samples
//! at a plan's directions on the hemispheres around many shading normals.
//!
//! # Rules ([`Rule`])
//!
//! * [`Rule::MaximumLikelihood`] — ML-II: the profile log-likelihood summed over the training
//!   hemispheres, each hemisphere (and channel) with its own closed-form `σ̂f² = rᵀ(K̃+ηI)⁻¹r/N`
//!   (THEORY §5.2). With the generalised-least-squares constant mean ([`MeanModel::Gls`]) the
//!   restricted (REML) likelihood is used: `σ̂f² = yᵀP̃y/(N−1)`,
//!   `P̃ = Q̃⁻¹ − Q̃⁻¹11ᵀQ̃⁻¹/(1ᵀQ̃⁻¹1)`, `log p = −((N−1)/2) log σ̂f² − ½ log det Q̃ − ½ log 1ᵀQ̃⁻¹1 + c`.
//! * [`Rule::LeaveOneOut`] — the leave-one-out predictive log-likelihood in closed form from
//!   `A = Q̃⁻¹` (or `P̃` for GLS): `y_i − μ_{−i} = [A r]_i / A_ii`, `σ_{−i}² = s / A_ii`, with the
//!   per-hemisphere scale `s` at its closed-form optimum `s = (1/N) Σ_i [A r]_i² / A_ii`.
//! * [`Rule::HeldOutIntegral`] — the (ℓ, η) whose BMC integral estimates on the training
//!   hemispheres are closest (RMSE) to dense-quadrature references computed by the crate itself
//!   ([`TrainingSet::with_references`]). The samples only choose two numbers, so the training
//!   normals act as held-out shading points for the evaluation normals.
//! * [`Rule::HeldOutRelative`] (the default) — the same, scored by the relMSE of the held-out
//!   integrals on luminance instead of their RMSE, so bright hemispheres cannot buy the score
//!   with bias in the dim ones ("no shrinkage by default").
//!
//! All rules search `log ℓ` on a grid over `[ℓ_min, ℓ_max]` (default `ℓ_min` = half the median
//! nearest-neighbour chordal distance of the sample directions, `ℓ_max = 3`) times a small log grid
//! of `η`, then refine `ℓ` by golden-section search at the best `η`.
//!
//! # Prior means ([`MeanModel`])
//!
//! A fixed constant (e.g. the map's average), the GLS constant estimated per shading point
//! (THEORY §2.3; the weights become `w_GLS = w + Q⁻¹1 (P − 1ᵀw)/(1ᵀQ⁻¹1)`, see [`gls_weights`]),
//! or an SG mixture fitted to the environment ([`crate::envprior`]), in world space.

use glam::DVec3;

use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::kernel::{Kernel, SeKernel};
use crate::linalg::{JitterPolicy, LowerFactor};
use crate::measure::{KernelEmbedding, Measure, SgMeasure};
use crate::points::{spherical_fibonacci, PointGenerator, PointSet, Sobol};
use crate::prior::{GpPrior, PriorMean, SgMixture};
use crate::quadrature::BmcQuadrature;
use crate::warp::{HemisphereMap, LobeWarp};

/// Relative luminance of linear RGB (Rec. 709 primaries), the scalar the fit uses by default.
#[must_use]
#[inline]
pub fn luminance(c: DVec3) -> f64 {
    c.dot(crate::refine::LUMINANCE)
}

/// `n` deterministic, nearly uniform unit normals on the whole sphere (spherical Fibonacci,
/// `z_j = 1 − (2j+1)/n`, `φ_j = 2π frac(j/Φ)`), rotated by `twist` radians about the axis
/// `(1, 1, 1)/√3` (use different twists for training and evaluation normals).
#[must_use]
pub fn fibonacci_sphere(n: usize, twist: f64) -> Vec<DVec3> {
    let rot = glam::DQuat::from_axis_angle(DVec3::ONE.normalize(), twist);
    spherical_fibonacci(n, n)
        .map(|d| (rot * d).normalize())
        .collect()
}

/// Half the median nearest-neighbour chordal distance of `directions` (the default lower bound of
/// the length scale: a shorter `ℓ` cannot be resolved by the samples). `None` for < 2 directions.
#[must_use]
pub fn spacing_length_scale(directions: &[DVec3]) -> Option<f64> {
    if directions.len() < 2 {
        return None;
    }
    let mut nn: Vec<f64> = directions
        .iter()
        .enumerate()
        .map(|(i, a)| {
            directions
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, b)| (*a - *b).length())
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    nn.sort_by(f64::total_cmp);
    Some(0.5 * nn[nn.len() / 2])
}

/// Radiance samples at a plan's directions on the hemispheres of many shading normals.
///
/// Hemisphere `h` has the frame `Frame::from_normal(normals[h])`; its values are
/// `f(frame.to_world(x_i))` for the local directions `x_i` of the point set. Optionally it carries
/// dense-quadrature references of `∫_H f p` per hemisphere for [`Rule::HeldOutIntegral`].
#[derive(Clone, Debug)]
pub struct TrainingSet {
    points: Vec<DVec3>,
    frames: Vec<Frame>,
    /// Row-major `hemispheres × points`.
    values: Vec<DVec3>,
    references: Option<References>,
}

/// Per-hemisphere reference integrals and the measure they are for.
#[derive(Clone, Debug)]
struct References {
    measure: SgMeasure,
    values: Vec<DVec3>,
}

impl TrainingSet {
    /// Samples `f` (world direction → RGB radiance) at the directions of `points` around every
    /// normal.
    ///
    /// # Errors
    /// [`Error::Empty`] if `normals` is empty; [`Error::NonFiniteDirection`] /
    /// [`Error::NonUnitDirection`] for a bad normal; [`Error::NonFiniteSample`] if `f` returns NaN
    /// or infinity (index = hemisphere · N + point).
    pub fn from_fn(
        points: &PointSet,
        normals: &[DVec3],
        f: impl Fn(DVec3) -> DVec3,
    ) -> Result<Self> {
        let frames = frames_of(normals)?;
        let mut values = Vec::with_capacity(frames.len() * points.len());
        for fr in &frames {
            for &x in points.directions() {
                values.push(f(fr.to_world(x)));
            }
        }
        Self::from_values(points, normals, values)
    }

    /// A training set from samples already taken: `values[h · N + i]` is the radiance at
    /// direction `i` of `points` in the frame of `normals[h]`.
    ///
    /// # Errors
    /// As [`from_fn`](Self::from_fn), and [`Error::LengthMismatch`] if
    /// `values.len() != normals.len() · points.len()`.
    pub fn from_values(points: &PointSet, normals: &[DVec3], values: Vec<DVec3>) -> Result<Self> {
        let frames = frames_of(normals)?;
        let expected = frames.len() * points.len();
        if values.len() != expected {
            return Err(Error::LengthMismatch {
                what: "training values (hemispheres × points)",
                expected,
                found: values.len(),
            });
        }
        check_finite(&values)?;
        Ok(Self {
            points: points.directions().to_vec(),
            frames,
            values,
            references: None,
        })
    }

    /// Adds a dense-quadrature reference of `∫_H f p` per hemisphere: `samples` Owen-scrambled
    /// Sobol points (cosine map, at most 2^16), estimator `Σ f p/(M pdf)`. A measure that is one
    /// glossy lobe (sharpness > 1, axis above the horizon) is importance-sampled instead: the
    /// same points pushed through the folded vMF warp of the lobe ([`LobeWarp::sample_folded`],
    /// pdf [`LobeWarp::pdf_folded`]), so sharp lobes get dense references too. With a `control`
    /// mixture the reference is `∫ mix p + QMC(f − mix)` (the mixture as control variate), which
    /// is far more accurate on maps with a sun.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for `samples` outside `[16, 65536]`;
    /// [`Error::NonFiniteSample`] if `f` returns NaN/inf.
    pub fn with_references(
        mut self,
        measure: &SgMeasure,
        samples: usize,
        control: Option<&SgMixture>,
        f: impl Fn(DVec3) -> DVec3,
    ) -> Result<Self> {
        if !(16..=Sobol::MAX_OWEN_POINTS).contains(&samples) {
            return Err(Error::InvalidParameter {
                name: "samples",
                value: samples as f64,
                reason: "reference samples must be in [16, 65536]",
            });
        }
        let set = Sobol::owen(HemisphereMap::Cosine, 0x5eed_1234).generate(samples)?;
        let (dirs, pdfs): (Vec<DVec3>, Vec<f64>) = match reference_warp(measure) {
            Some(warp) => set
                .directions()
                .iter()
                .map(|&d| {
                    let w = warp.sample_folded(HemisphereMap::Cosine.invert(d));
                    (w, warp.pdf_folded(w))
                })
                .unzip(),
            None => set
                .directions()
                .iter()
                .map(|&d| (d, d.z / std::f64::consts::PI))
                .unzip(),
        };
        let w: Vec<f64> = dirs
            .iter()
            .zip(&pdfs)
            .map(|(&d, &pdf)| {
                if pdf > 0.0 {
                    measure.density(d) / (pdf * samples as f64)
                } else {
                    0.0
                }
            })
            .collect();
        let mut refs = Vec::with_capacity(self.frames.len());
        for fr in &self.frames {
            let mut acc = DVec3::ZERO;
            for (&d, &wi) in dirs.iter().zip(&w) {
                let wd = fr.to_world(d);
                let mut y = f(wd);
                if let Some(m) = control {
                    y -= m.value(wd);
                }
                acc += wi * y;
            }
            if let Some(m) = control {
                acc += m.transformed(|d| fr.to_local(d)).integral(measure);
            }
            if !acc.is_finite() {
                return Err(Error::NonFiniteSample {
                    index: refs.len(),
                    value: acc.x + acc.y + acc.z,
                });
            }
            refs.push(acc);
        }
        self.references = Some(References {
            measure: measure.clone(),
            values: refs,
        });
        Ok(self)
    }

    /// Number of hemispheres (shading normals).
    #[must_use]
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there are no hemispheres (never true for a constructed set).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The local sample directions.
    #[must_use]
    pub fn points(&self) -> &[DVec3] {
        &self.points
    }

    /// The frame of hemisphere `h`.
    ///
    /// # Panics
    /// If `h >= len()`.
    #[must_use]
    pub fn frame(&self, h: usize) -> &Frame {
        &self.frames[h]
    }

    /// The samples of hemisphere `h`.
    ///
    /// # Panics
    /// If `h >= len()`.
    #[must_use]
    pub fn values(&self, h: usize) -> &[DVec3] {
        let n = self.points.len();
        &self.values[h * n..(h + 1) * n]
    }

    /// The reference integrals, if [`with_references`](Self::with_references) was called.
    #[must_use]
    pub fn references(&self) -> Option<&[DVec3]> {
        self.references.as_ref().map(|r| r.values.as_slice())
    }
}

fn frames_of(normals: &[DVec3]) -> Result<Vec<Frame>> {
    if normals.is_empty() {
        return Err(Error::Empty {
            what: "training normals",
        });
    }
    normals
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            Frame::from_normal(n).map_err(|e| match e {
                Error::NonFiniteDirection { value, .. } => {
                    Error::NonFiniteDirection { index: i, value }
                }
                Error::NonUnitDirection {
                    length, tolerance, ..
                } => Error::NonUnitDirection {
                    index: i,
                    length,
                    tolerance,
                },
                other => other,
            })
        })
        .collect()
}

/// The folded vMF warp of a measure that is a single glossy lobe (for its references).
fn reference_warp(measure: &SgMeasure) -> Option<LobeWarp> {
    match measure.terms() {
        [t] if t.lobe.sharpness() > 1.0 && t.lobe.axis().z > 0.0 => {
            LobeWarp::vmf(t.lobe.axis(), t.lobe.sharpness()).ok()
        }
        _ => None,
    }
}

fn check_finite(values: &[DVec3]) -> Result<()> {
    for (index, v) in values.iter().enumerate() {
        for c in 0..3 {
            if !v[c].is_finite() {
                return Err(Error::NonFiniteSample { index, value: v[c] });
            }
        }
    }
    Ok(())
}

/// How the hyperparameters are scored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Rule {
    /// ML-II: profile (or, for the GLS mean, restricted) log-likelihood summed over hemispheres.
    MaximumLikelihood,
    /// Leave-one-out predictive log-likelihood (closed form), summed over hemispheres.
    LeaveOneOut,
    /// Smallest RMSE of the BMC integral on the training hemispheres against their references.
    HeldOutIntegral,
    /// Smallest relMSE of the BMC integral on the training hemispheres against their references:
    /// `mean_h (Y(Î_h) − Y(I_h))² / (Y(I_h)² + ε)` on luminance `Y`, with
    /// `ε = 1e-2 · mean_h(Y(I_h))²` (THEORY §11.1). Every hemisphere counts by its relative error,
    /// so the rule cannot buy the error of a few bright hemispheres with bias in all the others
    /// (what [`Rule::HeldOutIntegral`] does on sun and lamp maps: η = 1, every estimate shrunk
    /// towards the prior mean).
    HeldOutRelative,
    /// Smallest `relMSE × median²` of the held-out integrals, where `median` is the median over
    /// the held-out estimates of the relative error `|Y(Î_h) − Y(I_h)| / √(Y(I_h)² + ε)` (same
    /// luminance and `ε` as [`Rule::HeldOutRelative`]): the product of the two image metrics the
    /// studies report (relMSE for the tail, the median error for the typical pixel), so a
    /// candidate wins only by the larger relative gain over both — the tail cannot be bought with
    /// bias in the typical estimate (shrinkage), nor the typical estimate with a heavier tail.
    HeldOutBalanced,
}

impl Rule {
    /// Whether the rule scores against reference integrals ([`TrainingSet::with_references`]).
    #[must_use]
    pub fn needs_references(self) -> bool {
        matches!(
            self,
            Rule::HeldOutIntegral | Rule::HeldOutRelative | Rule::HeldOutBalanced
        )
    }
}

impl Default for Rule {
    /// [`Rule::HeldOutRelative`]: "no shrinkage by default". The absolute held-out rule
    /// ([`Rule::HeldOutIntegral`], the previous default) won RMSE on sun and lamp maps by picking
    /// η = 1, which left the median pixel 1.3–6× worse than QMC's; scoring the relative error
    /// keeps the held-out idea (the training normals act as held-out shading points) without
    /// that trade (measurements in `docs/hyperparameters.md`).
    fn default() -> Self {
        Rule::HeldOutRelative
    }
}

/// The prior mean the residuals are taken against.
#[derive(Clone, Debug, PartialEq)]
pub enum MeanModel {
    /// A fixed constant (e.g. the map's average radiance).
    Constant(DVec3),
    /// An unknown constant per shading point, estimated by generalised least squares (THEORY §2.3).
    Gls,
    /// A fixed function of the world direction: an SG mixture fitted to the environment.
    Mixture(SgMixture),
}

/// Which channels the likelihood rules score.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Channels {
    /// The luminance of the RGB samples (one scalar per sample).
    #[default]
    Luminance,
    /// R, G and B separately (each with its own `σ̂f²`), summed.
    Rgb,
}

/// Options of [`fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// The scoring rule.
    pub rule: Rule,
    /// The prior mean.
    pub mean: MeanModel,
    /// `(ℓ_min, ℓ_max)`; `None`: `(spacing_length_scale(points), 3)`.
    pub length_scale_bounds: Option<(f64, f64)>,
    /// Number of log-spaced `ℓ` grid points (≥ 2).
    pub length_scale_grid: usize,
    /// Candidate noise ratios `η` (each > 0).
    pub noise_ratios: Vec<f64>,
    /// Golden-section iterations refining `log ℓ` around the best grid point (0: none).
    pub refine_iterations: usize,
    /// Channels scored by the likelihood rules.
    pub channels: Channels,
    /// The measure of the held-out integrals (must match the references' measure; used by
    /// the held-out rules only).
    pub measure: SgMeasure,
    /// The cumulative level sizes of the plan the fitted prior will serve (each a prefix of the
    /// training directions, increasing, the last at most their number), e.g. `[n1, n1 + n2]`
    /// for a two-level plan built on the training set's union: the held-out rules then score
    /// every training hemisphere's estimate at every level (level ℓ's weights on its prefix,
    /// THEORY §4.4), pooled, because a renderer uses every level's weights. Empty (the
    /// default): the whole set as one level.
    pub levels: Vec<usize>,
    /// The level each training hemisphere is scored at (an index into `levels`, one entry per
    /// hemisphere of the training set), when a renderer's refinement criterion decides per
    /// pixel how many levels it takes: scoring a hemisphere only at the level the criterion
    /// would give it fits the level-1 weights to the pixels that stop at level 1 (the
    /// low-contrast ones) and the union's to those that are refined, instead of pooling every
    /// hemisphere at every level. Empty (the default): every hemisphere at every level. Used by
    /// the held-out rules only.
    pub hemisphere_levels: Vec<usize>,
}

impl Default for FitOptions {
    /// Default rule, GLS mean, spacing-bounded `ℓ ∈ [ℓ_min, 3]` on 20 points, `η ∈ {1e-8, 1e-7, …,
    /// 1}` (decades), 12 golden-section steps, luminance, diffuse measure (albedo 1).
    fn default() -> Self {
        Self {
            rule: Rule::default(),
            mean: MeanModel::Gls,
            length_scale_bounds: None,
            length_scale_grid: 20,
            noise_ratios: (0..9).map(|k| 10f64.powi(k - 8)).collect(),
            refine_iterations: 12,
            channels: Channels::Luminance,
            measure: SgMeasure::diffuse(1.0).expect("albedo 1 is valid"),
            levels: Vec::new(),
            hemisphere_levels: Vec::new(),
        }
    }
}

/// One scored candidate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScorePoint {
    /// `ℓ`.
    pub length_scale: f64,
    /// `η`.
    pub noise_ratio: f64,
    /// The rule's score (higher is better; `−RMSE` for [`Rule::HeldOutIntegral`], `−relMSE` for
    /// [`Rule::HeldOutRelative`]); `−∞` if the
    /// kernel matrix did not factor.
    pub score: f64,
}

/// The result of [`fit`].
#[derive(Clone, Debug, PartialEq)]
pub struct FittedHyper {
    /// The rule that chose the values.
    pub rule: Rule,
    /// The prior mean the residuals were taken against.
    pub mean: MeanModel,
    /// The fitted length scale `ℓ`.
    pub length_scale: f64,
    /// The fitted noise ratio `η = σn²/σf²`.
    pub noise_ratio: f64,
    /// Pooled ML signal variance per channel at the fitted `(ℓ, η)`: the mean over hemispheres
    /// of the closed-form `σ̂f²` (the ML estimate of a σf² shared by all hemispheres).
    pub signal_variance_rgb: DVec3,
    /// The same for the luminance; used by [`kernel`](Self::kernel).
    pub signal_variance: f64,
    /// The rule's score at the optimum (higher is better).
    pub score: f64,
    /// The `ℓ` search interval.
    pub length_scale_bounds: (f64, f64),
    /// Every scored candidate (grid and refinement), in evaluation order.
    pub evaluations: Vec<ScorePoint>,
}

impl FittedHyper {
    /// The fitted kernel `SeKernel(ℓ, σ̂f²)` (luminance signal variance, floored at 1e-300).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] if the values are out of [`SeKernel::new`]'s range.
    pub fn kernel(&self) -> Result<SeKernel> {
        SeKernel::new(self.length_scale, self.signal_variance.max(1e-300))
    }

    /// A prior with the fitted kernel, `σn² = η σ̂f²`, and the given mean.
    ///
    /// # Errors
    /// As [`kernel`](Self::kernel).
    pub fn prior<F>(&self, mean: F) -> Result<GpPrior<SeKernel, F>> {
        let k = self.kernel()?;
        let s = k.variance();
        GpPrior::new(k, mean).with_noise_variance(self.noise_ratio * s)
    }

    /// The same hyperparameters with the length scale multiplied by `factor` (sensitivity studies).
    #[must_use]
    pub fn scaled_length(&self, factor: f64) -> FittedHyper {
        let mut h = self.clone();
        h.length_scale *= factor;
        h
    }
}

/// The GLS (estimated-constant-mean) weights of level `level` of a plan, THEORY §2.3:
/// `w_GLS = w + Q⁻¹1 (P − 1ᵀw)/(1ᵀQ⁻¹1)`, `P = ∫ p`. They integrate constants exactly
/// (`Σ w_GLS = P`) and the estimate is `w_GLSᵀ Y` whatever the plan's prior mean.
///
/// # Errors
/// [`Error::LevelOutOfRange`].
pub fn gls_weights<F>(
    plan: &BmcQuadrature<SeKernel, SgMeasure, F>,
    level: usize,
) -> Result<Vec<f64>> {
    let w = plan.weights(level)?.to_vec();
    let g = gls_constant_weights(plan, level)?;
    Ok(gls_correct(&w, &g, plan.measure().mass()))
}

/// The weights `g = Q⁻¹1 / (1ᵀQ⁻¹1)` of the GLS estimate of the constant mean at level `level`
/// of a plan, `ĉ = gᵀY` (THEORY §2.3; `Σ g = 1`). They depend on the directions and the kernel
/// only, not on the measure, so one `g` serves every measure on the same directions: for any
/// BMC weights `w` of a measure of mass `P` on them, `w + g (P − Σ w)` are its GLS weights
/// ([`gls_correct`]; e.g. for the view-dependent weights of a
/// [`GlossyPlan`](crate::quadrature::GlossyPlan)).
///
/// # Errors
/// [`Error::LevelOutOfRange`].
pub fn gls_constant_weights<K, M, F>(
    plan: &BmcQuadrature<K, M, F>,
    level: usize,
) -> Result<Vec<f64>> {
    let n = plan.weights(level)?.len();
    let mut u = vec![1.0; n];
    plan.factor().forward_from(&mut u, 0);
    plan.factor().backward(&mut u);
    let a: f64 = u.iter().sum();
    Ok(u.iter().map(|x| x / a).collect())
}

/// GLS weights `w + g (P − Σ w)` from BMC weights `w` of a measure of mass `mass` and the
/// constant's GLS weights `g` on the same directions ([`gls_constant_weights`]): they integrate
/// constants exactly (`Σ = P`), so no estimate is shrunk towards a prior constant.
///
/// # Panics
/// If `w` and `g` differ in length.
#[must_use]
pub fn gls_correct(w: &[f64], g: &[f64], mass: f64) -> Vec<f64> {
    assert_eq!(
        w.len(),
        g.len(),
        "weights and GLS constant weights differ in length"
    );
    let c = mass - w.iter().sum::<f64>();
    w.iter().zip(g).map(|(wi, gi)| wi + c * gi).collect()
}

/// Per-hemisphere scalar residual channels prepared once per fit.
struct Prepared {
    n: usize,
    /// Channel rows, each of length n: `hemisphere × channel` rows.
    rows: Vec<Vec<f64>>,
}

fn residual_rgb(t: &TrainingSet, h: usize, mean: &MeanModel) -> Vec<DVec3> {
    let y = t.values(h);
    match mean {
        MeanModel::Constant(c) => y.iter().map(|v| *v - *c).collect(),
        MeanModel::Gls => y.to_vec(),
        MeanModel::Mixture(m) => y
            .iter()
            .zip(&t.points)
            .map(|(v, &x)| *v - m.value(t.frames[h].to_world(x)))
            .collect(),
    }
}

fn prepare(t: &TrainingSet, mean: &MeanModel, channels: Channels) -> Prepared {
    let n = t.points.len();
    let mut rows = Vec::new();
    for h in 0..t.len() {
        let r = residual_rgb(t, h, mean);
        match channels {
            Channels::Luminance => rows.push(r.iter().map(|v| luminance(*v)).collect()),
            Channels::Rgb => {
                for c in 0..3 {
                    rows.push(r.iter().map(|v| v[c]).collect());
                }
            }
        }
    }
    // Rows without variation carry no information about ℓ (and would give log 0).
    rows.retain(|r: &Vec<f64>| {
        let m = r.iter().sum::<f64>() / n as f64;
        let scale = r.iter().map(|x| x.abs()).fold(0.0, f64::max);
        r.iter().map(|x| (x - m).abs()).fold(0.0, f64::max) > 1e-12 * scale.max(1e-300)
    });
    Prepared { n, rows }
}

/// The unit-amplitude Gram matrix `K̃` (row-major) of the directions at length scale `ℓ`.
fn gram(points: &[DVec3], ell: f64) -> Vec<f64> {
    let n = points.len();
    let s = 0.5 / (ell * ell);
    let mut g = vec![0.0; n * n];
    for i in 0..n {
        g[i * n + i] = 1.0;
        for j in 0..i {
            let k = (-(points[i] - points[j]).length_squared() * s).exp();
            g[i * n + j] = k;
            g[j * n + i] = k;
        }
    }
    g
}

fn factor(points: &[DVec3], ell: f64, eta: f64) -> Option<LowerFactor> {
    let n = points.len();
    LowerFactor::factor(&gram(points, ell), n, eta, 1.0, &JitterPolicy::default())
        .ok()
        .map(|(f, _)| f)
}

/// Diagonal of `Q̃⁻¹` (columns of `L⁻¹` squared and summed: `Q⁻¹ = L⁻ᵀ L⁻¹`).
fn inverse_diagonal(l: &LowerFactor, n: usize) -> Vec<f64> {
    // (Q⁻¹)_jj = Σ_i (L⁻¹)_ij² = |L⁻¹ e_j|²; the solve of L x = e_j has x_i = 0 for i < j.
    (0..n)
        .map(|j| {
            let mut e = vec![0.0; n];
            e[j] = 1.0;
            l.forward_from(&mut e, j);
            e.iter().map(|x| x * x).sum()
        })
        .collect()
}

/// Precomputed per-(ℓ, η) quantities shared by all hemispheres.
struct Cand {
    l: LowerFactor,
    log_det: f64,
    /// `Q̃⁻¹1` and `1ᵀQ̃⁻¹1` (GLS).
    u: Vec<f64>,
    a: f64,
}

fn cand(points: &[DVec3], ell: f64, eta: f64) -> Option<Cand> {
    let n = points.len();
    let l = factor(points, ell, eta)?;
    let log_det = l.log_det(n);
    let u = l.solve(&vec![1.0; n]);
    let a: f64 = u.iter().sum();
    (log_det.is_finite() && a > 0.0).then_some(Cand { l, log_det, u, a })
}

const LN_2PI: f64 = 1.837_877_066_409_345_5;

fn score_ml(p: &Prepared, c: &Cand, gls: bool) -> f64 {
    let n = p.n as f64;
    let mut total = 0.0;
    for r in &p.rows {
        let mut alpha = r.clone();
        c.l.forward_from(&mut alpha, 0);
        let q: f64 = alpha.iter().map(|x| x * x).sum();
        if gls {
            let uy: f64 = c.u.iter().zip(r).map(|(a, b)| a * b).sum();
            let q = (q - uy * uy / c.a).max(1e-300);
            let s = q / (n - 1.0);
            total += -0.5 * (n - 1.0) * (s.ln() + 1.0 + LN_2PI) - 0.5 * c.log_det - 0.5 * c.a.ln();
        } else {
            let s = (q / n).max(1e-300);
            total += -0.5 * n * (s.ln() + 1.0 + LN_2PI) - 0.5 * c.log_det;
        }
    }
    total
}

fn score_loo(p: &Prepared, c: &Cand, gls: bool) -> f64 {
    let n = p.n;
    let mut d = inverse_diagonal(&c.l, n);
    if gls {
        for (di, ui) in d.iter_mut().zip(&c.u) {
            *di -= ui * ui / c.a;
        }
    }
    if d.iter().any(|&x| !(x > 0.0)) {
        return f64::NEG_INFINITY;
    }
    let sum_ln_d: f64 = d.iter().map(|x| x.ln()).sum();
    let nf = n as f64;
    let mut total = 0.0;
    for r in &p.rows {
        let mut beta = c.l.solve(r);
        if gls {
            let uy: f64 = c.u.iter().zip(r).map(|(a, b)| a * b).sum();
            for (bi, ui) in beta.iter_mut().zip(&c.u) {
                *bi -= ui * uy / c.a;
            }
        }
        let s = (beta.iter().zip(&d).map(|(b, di)| b * b / di).sum::<f64>() / nf).max(1e-300);
        total += -0.5 * nf * (s.ln() + 1.0 + LN_2PI) + 0.5 * sum_ln_d;
    }
    total
}

/// What the held-out rule needs per hemisphere: reference, mean integral and residual data.
struct HeldOut {
    measure: SgMeasure,
    refs: Vec<DVec3>,
    /// Ī per hemisphere (zero for GLS).
    mean_integrals: Vec<DVec3>,
    /// Residuals `Y − F̄` (raw values for GLS), row-major hemisphere × point.
    residuals: Vec<Vec<DVec3>>,
}

fn prepare_held_out(t: &TrainingSet, mean: &MeanModel, measure: &SgMeasure) -> Result<HeldOut> {
    let refs = t.references.as_ref().ok_or(Error::Missing {
        what: "reference integrals (TrainingSet::with_references) for the held-out rules",
    })?;
    if refs.measure != *measure {
        return Err(Error::PlanMismatch {
            reason: "FitOptions::measure differs from the measure of the training references"
                .to_owned(),
        });
    }
    let mass = measure.mass();
    let mut mean_integrals = Vec::with_capacity(t.len());
    let mut residuals = Vec::with_capacity(t.len());
    for h in 0..t.len() {
        mean_integrals.push(match mean {
            MeanModel::Constant(c) => *c * mass,
            MeanModel::Gls => DVec3::ZERO,
            MeanModel::Mixture(m) => m.transformed(|d| t.frames[h].to_local(d)).integral(measure),
        });
        residuals.push(residual_rgb(t, h, mean));
    }
    Ok(HeldOut {
        measure: measure.clone(),
        refs: refs.values.clone(),
        mean_integrals,
        residuals,
    })
}

/// BMC weights for unit σf² at (ℓ, η) for `measure` on the first `m` points (the leading block
/// of the factor is the factor of their kernel matrix; GLS weights if `gls`).
fn weights_for(
    points: &[DVec3],
    m: usize,
    c: &Cand,
    ell: f64,
    measure: &SgMeasure,
    gls: bool,
) -> Option<Vec<f64>> {
    let k = SeKernel::new(ell, 1.0).ok()?;
    let z: Vec<f64> = points[..m]
        .iter()
        .map(|&x| k.kernel_mean(measure, x))
        .collect();
    let mut w = c.l.solve(&z);
    if gls {
        let (u, a) = if m == points.len() {
            (c.u.clone(), c.a)
        } else {
            let u = c.l.solve(&vec![1.0; m]);
            let a: f64 = u.iter().sum();
            (u, a)
        };
        if !(a > 0.0) {
            return None;
        }
        let corr = (measure.mass() - w.iter().sum::<f64>()) / a;
        for (wi, ui) in w.iter_mut().zip(&u) {
            *wi += corr * ui;
        }
    }
    Some(w)
}

/// The estimate of held-out integral `h` with weights `w` (on the first `w.len()` points): its
/// prior-mean integral plus `wᵀ r_h`.
fn held_out_estimate(ho: &HeldOut, w: &[f64], h: usize) -> DVec3 {
    ho.mean_integrals[h]
        + w.iter()
            .zip(&ho.residuals[h])
            .map(|(wi, r)| *wi * *r)
            .sum::<DVec3>()
}

/// Every held-out estimate of the candidate — per level (prefix size in `levels`), per
/// hemisphere scored at that level (every one if `hemisphere_levels` is empty, else those whose
/// entry is the level's index) — with the reference it is scored against; `None` if a level's
/// weights fail.
fn held_out_pairs(
    points: &[DVec3],
    levels: &[usize],
    hemisphere_levels: &[usize],
    ho: &HeldOut,
    c: &Cand,
    ell: f64,
    gls: bool,
) -> Option<Vec<(DVec3, DVec3)>> {
    let mut pairs = Vec::with_capacity(levels.len() * ho.refs.len());
    for (li, &m) in levels.iter().enumerate() {
        let scored = |h: usize| hemisphere_levels.get(h).is_none_or(|&l| l == li);
        if !(0..ho.refs.len()).any(scored) {
            continue;
        }
        let w = weights_for(points, m, c, ell, &ho.measure, gls)?;
        for h in (0..ho.refs.len()).filter(|&h| scored(h)) {
            pairs.push((held_out_estimate(ho, &w, h), ho.refs[h]));
        }
    }
    Some(pairs)
}

/// Checks `FitOptions::hemisphere_levels` against the training set and the scored levels.
fn check_hemisphere_levels(
    hemisphere_levels: &[usize],
    hemispheres: usize,
    levels: usize,
) -> Result<()> {
    if hemisphere_levels.is_empty() {
        return Ok(());
    }
    if hemisphere_levels.len() != hemispheres {
        return Err(Error::LengthMismatch {
            what: "hemisphere_levels (one level index per training hemisphere)",
            expected: hemispheres,
            found: hemisphere_levels.len(),
        });
    }
    if let Some(&bad) = hemisphere_levels.iter().find(|&&l| l >= levels) {
        return Err(Error::InvalidParameter {
            name: "hemisphere_levels",
            value: bad as f64,
            reason: "a hemisphere's level index must be below the number of scored levels",
        });
    }
    Ok(())
}

/// The level prefixes a held-out rule scores: `FitOptions::levels`, or the whole set.
fn scored_levels(levels: &[usize], n: usize) -> Result<Vec<usize>> {
    if levels.is_empty() {
        return Ok(vec![n]);
    }
    let increasing = levels.windows(2).all(|p| p[0] < p[1]);
    if !increasing || levels[0] < 1 || levels[levels.len() - 1] > n {
        return Err(Error::InvalidParameter {
            name: "levels",
            value: levels[levels.len() - 1] as f64,
            reason:
                "level sizes must increase from at least 1 up to the number of training directions",
        });
    }
    Ok(levels.to_vec())
}

/// `−RMSE` (RGB) of the held-out estimates.
fn score_held_out(pairs: &[(DVec3, DVec3)]) -> f64 {
    let se: f64 = pairs
        .iter()
        .map(|(est, r)| (*est - *r).length_squared() / 3.0)
        .sum();
    -(se / pairs.len() as f64).sqrt()
}

/// The squared relative errors `(Y(Î) − Y(I))² / (Y(I)² + ε)` of the held-out estimates
/// (luminance, ε = 1e-2·mean(Y(ref))²).
fn relative_squared_errors(pairs: &[(DVec3, DVec3)]) -> Vec<f64> {
    let n = pairs.len() as f64;
    let mean_ref = pairs.iter().map(|(_, r)| luminance(*r)).sum::<f64>() / n;
    let eps = (RELMSE_EPS_FACTOR * mean_ref * mean_ref).max(f64::MIN_POSITIVE);
    pairs
        .iter()
        .map(|(est, r)| {
            let r = luminance(*r);
            let e = luminance(*est) - r;
            e * e / (r * r + eps)
        })
        .collect()
}

/// `−relMSE` of the held-out estimates ([`Rule::HeldOutRelative`]).
fn score_held_out_relative(pairs: &[(DVec3, DVec3)]) -> f64 {
    let e = relative_squared_errors(pairs);
    -(e.iter().sum::<f64>() / e.len() as f64)
}

/// `−ln(relMSE · median²)` of the held-out estimates ([`Rule::HeldOutBalanced`]; the median of
/// the squared relative errors is the squared median relative error).
fn score_held_out_balanced(pairs: &[(DVec3, DVec3)]) -> f64 {
    let mut e = relative_squared_errors(pairs);
    let relmse = e.iter().sum::<f64>() / e.len() as f64;
    e.sort_by(f64::total_cmp);
    let k = e.len() / 2;
    let median2 = if e.len() % 2 == 1 {
        e[k]
    } else {
        0.5 * (e[k - 1] + e[k])
    };
    -(relmse.max(1e-300).ln() + median2.max(1e-300).ln())
}

/// The score [`Rule::HeldOutBalanced`] gives a set of (estimate, reference) pairs,
/// `−ln(relMSE · median²)` on luminance with `ε = RELMSE_EPS_FACTOR · mean(r)²` (higher is
/// better): the same number [`fit`] maximises, for estimates of any estimator — e.g. QMC on the
/// training hemispheres, to see whether the fitted BMC weights beat the sampling's own.
///
/// # Errors
/// [`Error::Empty`] for no pairs.
pub fn balanced_score(pairs: &[(DVec3, DVec3)]) -> Result<f64> {
    if pairs.is_empty() {
        return Err(Error::Empty {
            what: "held-out (estimate, reference) pairs",
        });
    }
    Ok(score_held_out_balanced(pairs))
}

/// `ε` of the relative held-out score as a multiple of the squared mean reference luminance
/// ([`Rule::HeldOutRelative`]).
pub const RELMSE_EPS_FACTOR: f64 = 1e-2;

/// Fits `(ℓ, η)` by `options.rule` and the closed-form `σ̂f²`.
///
/// # Errors
/// * [`Error::Empty`] if the training set has fewer than 2 sample directions or no hemisphere with
///   varying residuals;
/// * [`Error::InvalidParameter`] for bad bounds, grid size, noise ratios, level sizes or a
///   hemisphere level index beyond the scored levels;
/// * [`Error::LengthMismatch`] if `hemisphere_levels` is neither empty nor one entry per
///   training hemisphere;
/// * [`Error::Missing`] for [`Rule::HeldOutIntegral`] or [`Rule::HeldOutRelative`] without
///   references;
/// * [`Error::NotPositiveDefinite`] if no candidate factors.
pub fn fit(training: &TrainingSet, options: &FitOptions) -> Result<FittedHyper> {
    let pts = &training.points;
    if pts.len() < 2 {
        return Err(Error::Empty {
            what: "training sample directions (need at least 2)",
        });
    }
    let (lo, hi) = match options.length_scale_bounds {
        Some(b) => b,
        None => (spacing_length_scale(pts).unwrap_or(0.05).max(1e-3), 3.0),
    };
    if !(lo.is_finite() && hi.is_finite() && lo >= 1e-3 && hi >= lo) {
        return Err(Error::InvalidParameter {
            name: "length_scale_bounds",
            value: lo,
            reason: "bounds must be finite with 1e-3 <= min <= max",
        });
    }
    if options.length_scale_grid < 2 {
        return Err(Error::InvalidParameter {
            name: "length_scale_grid",
            value: options.length_scale_grid as f64,
            reason: "need at least 2 grid points",
        });
    }
    if options.noise_ratios.is_empty() {
        return Err(Error::Empty {
            what: "noise ratio candidates",
        });
    }
    if let Some(&bad) = options
        .noise_ratios
        .iter()
        .find(|&&e| !(e.is_finite() && e > 0.0))
    {
        return Err(Error::InvalidParameter {
            name: "noise_ratios",
            value: bad,
            reason: "noise ratios must be finite and > 0",
        });
    }
    let gls = matches!(options.mean, MeanModel::Gls);
    let levels = scored_levels(&options.levels, pts.len())?;
    check_hemisphere_levels(&options.hemisphere_levels, training.len(), levels.len())?;
    let prepared = prepare(training, &options.mean, options.channels);
    let held_out = if options.rule.needs_references() {
        Some(prepare_held_out(training, &options.mean, &options.measure)?)
    } else {
        if prepared.rows.is_empty() {
            return Err(Error::Empty {
                what: "training hemispheres with varying residuals",
            });
        }
        None
    };
    let mut evaluations = Vec::new();
    let eval = |ell: f64, eta: f64, evals: &mut Vec<ScorePoint>| -> f64 {
        let s = match cand(pts, ell, eta) {
            None => f64::NEG_INFINITY,
            Some(c) => match options.rule {
                Rule::MaximumLikelihood => score_ml(&prepared, &c, gls),
                Rule::LeaveOneOut => score_loo(&prepared, &c, gls),
                rule => {
                    let ho = held_out.as_ref().expect("prepared");
                    match held_out_pairs(pts, &levels, &options.hemisphere_levels, ho, &c, ell, gls)
                    {
                        None => f64::NEG_INFINITY,
                        Some(pairs) => match rule {
                            Rule::HeldOutIntegral => score_held_out(&pairs),
                            Rule::HeldOutRelative => score_held_out_relative(&pairs),
                            _ => score_held_out_balanced(&pairs),
                        },
                    }
                }
            },
        };
        let s = if s.is_nan() { f64::NEG_INFINITY } else { s };
        evals.push(ScorePoint {
            length_scale: ell,
            noise_ratio: eta,
            score: s,
        });
        s
    };
    let m = options.length_scale_grid;
    let (llo, lhi) = (lo.ln(), hi.ln());
    let grid: Vec<f64> = (0..m)
        .map(|i| (llo + (lhi - llo) * i as f64 / (m - 1) as f64).exp())
        .collect();
    let mut best = (f64::NEG_INFINITY, lo, options.noise_ratios[0], 0usize);
    for &eta in &options.noise_ratios {
        for (i, &ell) in grid.iter().enumerate() {
            let s = eval(ell, eta, &mut evaluations);
            if s > best.0 {
                best = (s, ell, eta, i);
            }
        }
    }
    if best.0 == f64::NEG_INFINITY {
        return Err(Error::NotPositiveDefinite { jitter: 1e-4 });
    }
    // Golden-section refinement of log ℓ between the neighbours of the best grid point.
    let (mut s_best, mut ell_best, eta_best, i) = best;
    if options.refine_iterations > 0 && hi > lo {
        let mut a = grid[i.saturating_sub(1)].ln();
        let mut b = grid[(i + 1).min(m - 1)].ln();
        let g = (5f64.sqrt() - 1.0) / 2.0;
        let mut x1 = b - g * (b - a);
        let mut x2 = a + g * (b - a);
        let mut f1 = eval(x1.exp(), eta_best, &mut evaluations);
        let mut f2 = eval(x2.exp(), eta_best, &mut evaluations);
        for _ in 0..options.refine_iterations {
            if f1 >= f2 {
                b = x2;
                x2 = x1;
                f2 = f1;
                x1 = b - g * (b - a);
                f1 = eval(x1.exp(), eta_best, &mut evaluations);
            } else {
                a = x1;
                x1 = x2;
                f1 = f2;
                x2 = a + g * (b - a);
                f2 = eval(x2.exp(), eta_best, &mut evaluations);
            }
        }
        for (x, f) in [(x1, f1), (x2, f2)] {
            if f > s_best {
                s_best = f;
                ell_best = x.exp();
            }
        }
    }
    // Pooled closed-form σ̂f² per channel and for the luminance at the optimum.
    let c = cand(pts, ell_best, eta_best).ok_or(Error::NotPositiveDefinite { jitter: 1e-4 })?;
    let n = pts.len() as f64;
    let mut rgb = DVec3::ZERO;
    let mut lum = 0.0;
    for h in 0..training.len() {
        let r = residual_rgb(training, h, &options.mean);
        let quad = |row: Vec<f64>| -> f64 {
            let mut alpha = row.clone();
            c.l.forward_from(&mut alpha, 0);
            let q: f64 = alpha.iter().map(|x| x * x).sum();
            if gls {
                let uy: f64 = c.u.iter().zip(&row).map(|(a, b)| a * b).sum();
                (q - uy * uy / c.a).max(0.0) / (n - 1.0)
            } else {
                q / n
            }
        };
        for ch in 0..3 {
            rgb[ch] += quad(r.iter().map(|v| v[ch]).collect());
        }
        lum += quad(r.iter().map(|v| luminance(*v)).collect());
    }
    let hn = training.len() as f64;
    Ok(FittedHyper {
        rule: options.rule,
        mean: options.mean.clone(),
        length_scale: ell_best,
        noise_ratio: eta_best,
        signal_variance_rgb: rgb / hn,
        signal_variance: lum / hn,
        score: s_best,
        length_scale_bounds: (lo, hi),
        evaluations,
    })
}

/// The profile log-likelihood (fixed mean: `−(N/2) log σ̂f² − ½ log det(K̃+ηI) − (N/2)(1+log 2π)`,
/// GLS: the restricted form) of one scalar sample vector at `(ℓ, η)`, and the closed-form `σ̂f²`.
/// Exposed for tests and diagnostics.
///
/// # Errors
/// [`Error::LengthMismatch`] if `values.len() != points.len()`; [`Error::NotPositiveDefinite`].
pub fn profile_log_likelihood(
    points: &[DVec3],
    values: &[f64],
    length_scale: f64,
    noise_ratio: f64,
    gls: bool,
) -> Result<(f64, f64)> {
    if values.len() != points.len() {
        return Err(Error::LengthMismatch {
            what: "values for the profile likelihood",
            expected: points.len(),
            found: values.len(),
        });
    }
    let c = cand(points, length_scale, noise_ratio)
        .ok_or(Error::NotPositiveDefinite { jitter: 1e-4 })?;
    let p = Prepared {
        n: points.len(),
        rows: vec![values.to_vec()],
    };
    let ll = score_ml(&p, &c, gls);
    let mut alpha = values.to_vec();
    c.l.forward_from(&mut alpha, 0);
    let q: f64 = alpha.iter().map(|x| x * x).sum();
    let n = points.len() as f64;
    let s = if gls {
        let uy: f64 = c.u.iter().zip(values).map(|(a, b)| a * b).sum();
        (q - uy * uy / c.a) / (n - 1.0)
    } else {
        q / n
    };
    Ok((ll, s))
}

/// The full log-likelihood `−½ rᵀQ⁻¹r − ½ log det Q − (N/2) log 2π` with `Q = σf²(K̃ + ηI)`
/// (fixed zero mean), for checking the closed-form `σ̂f²` (tests, diagnostics).
///
/// # Errors
/// As [`profile_log_likelihood`].
pub fn log_likelihood(
    points: &[DVec3],
    values: &[f64],
    length_scale: f64,
    signal_variance: f64,
    noise_ratio: f64,
) -> Result<f64> {
    if values.len() != points.len() {
        return Err(Error::LengthMismatch {
            what: "values for the likelihood",
            expected: points.len(),
            found: values.len(),
        });
    }
    let c = cand(points, length_scale, noise_ratio)
        .ok_or(Error::NotPositiveDefinite { jitter: 1e-4 })?;
    let mut alpha = values.to_vec();
    c.l.forward_from(&mut alpha, 0);
    let q: f64 = alpha.iter().map(|x| x * x).sum();
    let n = points.len() as f64;
    Ok(
        -0.5 * q / signal_variance
            - 0.5 * (c.log_det + n * signal_variance.ln())
            - 0.5 * n * LN_2PI,
    )
}

/// The closed-form leave-one-out predictive log-likelihood of one scalar sample vector at
/// `(ℓ, η)` with the scale `s` at its closed-form optimum (see [`Rule::LeaveOneOut`]); returns
/// `(log-likelihood, s, LOO means μ_{−i}, LOO variances σ²_{−i})`. Exposed for tests.
///
/// # Errors
/// As [`profile_log_likelihood`].
pub fn leave_one_out(
    points: &[DVec3],
    values: &[f64],
    length_scale: f64,
    noise_ratio: f64,
    gls: bool,
) -> Result<(f64, f64, Vec<f64>, Vec<f64>)> {
    if values.len() != points.len() {
        return Err(Error::LengthMismatch {
            what: "values for leave-one-out",
            expected: points.len(),
            found: values.len(),
        });
    }
    let c = cand(points, length_scale, noise_ratio)
        .ok_or(Error::NotPositiveDefinite { jitter: 1e-4 })?;
    let n = points.len();
    let p = Prepared {
        n,
        rows: vec![values.to_vec()],
    };
    let ll = score_loo(&p, &c, gls);
    let mut d = inverse_diagonal(&c.l, n);
    let mut beta = c.l.solve(values);
    if gls {
        let uy: f64 = c.u.iter().zip(values).map(|(a, b)| a * b).sum();
        for i in 0..n {
            d[i] -= c.u[i] * c.u[i] / c.a;
            beta[i] -= c.u[i] * uy / c.a;
        }
    }
    let s = beta.iter().zip(&d).map(|(b, di)| b * b / di).sum::<f64>() / n as f64;
    let mu = (0..n).map(|i| values[i] - beta[i] / d[i]).collect();
    let var = d.iter().map(|di| s / di).collect();
    Ok((ll, s, mu, var))
}

//! # adaptive-bmc
//!
//! Adaptive Bayesian Monte Carlo (BMC, Bayesian quadrature) of hemispherical illumination
//! integrals `I = ∫_H f(ω) p(ω) dω`, where `f` is the unknown incident radiance (sampled) and `p`
//! the known BRDF × cosine factor.
//!
//! * A GP prior over `f` ([`prior::GpPrior`]) with the squared-exponential kernel on the sphere
//!   ([`kernel::SeKernel`]), which is a spherical Gaussian ([`sg::SphericalGaussian`]) in either
//!   argument, so every kernel integral against an SG measure ([`measure::SgMeasure`]) is in
//!   closed form ([`hemisphere`]).
//! * Sample positions are fixed in advance ([`points`]), so the builder
//!   ([`quadrature::BmcQuadratureBuilder`]) factors the kernel matrix once and precomputes the
//!   weights; an estimate is then one dot product per channel.
//! * Multi-level adaptive refinement: level `l` uses the posterior after level `l − 1` as its prior
//!   (the paper's reuse `z2 = SGI − K21 Q1⁻¹ z1`), for any number of levels, with refinement
//!   criteria ([`refine`]) and the same driver for the QMC baseline ([`qmc::QmcQuadrature`]).
//!
//! # Conventions
//!
//! Right-handed local frame with `+z` = the shading normal; radians; unit `DVec3` directions (f64
//! at build time, f32 `Vec3` on the render path); linear RGB radiance. `SgMeasure::diffuse(ρ)` is
//! `ρ cos θ/π`, so the integral is the outgoing radiance of a Lambertian surface. See
//! `docs/guide.md` in the repository.
//!
//! # Example
//!
//! ```
//! use adaptive_bmc::prelude::*;
//! use glam::DVec3;
//! // A smooth environment whose integrals are known exactly.
//! let env = SgMixture::random(1, 6, (2.0, 12.0));
//! let measure = SgMeasure::diffuse(1.0)?;
//! let prior = GpPrior::new(SeKernel::new(0.35, 1.0)?, ConstantMean::grey(0.5));
//! let levels = Sobol::new(HemisphereMap::Uniform).levels(&[40, 40])?;
//! let bmc = BmcQuadrature::builder(prior, measure.clone()).levels(levels.clone()).build()?;
//! let qmc = QmcQuadrature::new(&measure, levels)?; // same samples, same interface
//! let frame = Frame::default();
//! let exact = env.integral(&measure);
//! let b = bmc.integrate(&frame, |w| env.value(w))?;
//! let q = qmc.integrate(&frame, |w| env.value(w))?;
//! let err = |e: DVec3| ((e - exact) / exact).abs().max_element();
//! assert!(err(b.mean) < err(q.mean));
//! # Ok::<(), adaptive_bmc::Error>(())
//! ```
#![deny(unsafe_code)]
// `!(x > 0.0)` is the crate's idiom for "positive and not NaN" in input validation.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
#![deny(missing_docs)]

pub mod brdf;
pub mod cache;
pub mod calibration;
pub mod design;
pub mod distribution;
pub mod envprior;
pub mod error;
pub mod estimate;
pub mod frame;
pub mod hemisphere;
pub mod hyper;
pub mod kernel;
mod levels;
pub mod lights;
pub(crate) mod linalg;
pub mod measure;
pub mod points;
pub mod prior;
pub mod qmc;
pub mod quadrature;
pub mod refine;
pub mod sg;
pub(crate) mod special;
pub mod visibility;
pub mod warp;

pub use error::{Error, Result};
pub use linalg::JitterPolicy;

/// The types most programs need, for `use adaptive_bmc::prelude::*`.
pub mod prelude {
    pub use crate::brdf::{Brdf, Distribution};
    pub use crate::cache::{PlanCache, PlanSpec};
    pub use crate::calibration::{Calibrator, ScalePrior};
    pub use crate::design::{Greedy, Optimized};
    pub use crate::error::{Error, Result};
    pub use crate::estimate::{Estimate, Quadrature};
    pub use crate::frame::Frame;
    pub use crate::hemisphere::Route;
    pub use crate::kernel::{Kernel, SeKernel};
    pub use crate::lights::{
        Clamp, ClampRule, LatLongMap, Light, LightClusters, LightSample, LightSplit,
        Reconstruction, SplitOptions,
    };
    pub use crate::linalg::JitterPolicy;
    pub use crate::measure::{KernelEmbedding, Measure, SgMeasure};
    pub use crate::points::{
        Fibonacci, PointGenerator, PointSet, SampleDensity, Sobol, UniformRandom,
    };
    pub use crate::prior::{ConstantMean, GpPrior, PriorMean, SgMixture};
    pub use crate::qmc::QmcQuadrature;
    pub use crate::quadrature::{
        canonical_frame, rotate_frame, seeded_angle, BmcQuadrature, Decorrelation, GlossyMode,
        GlossyPlan, GlossyScratch, PhongLobe, ViewMeasure, ViewState,
    };
    pub use crate::refine::{
        integrate_adaptive, integrate_to_tolerance, AdaptiveEstimate, ColorEntropy, ErrorTarget,
        PosteriorStd, RefinementCriterion, SampleVariance, Tolerance, ToleranceEstimate,
    };
    pub use crate::sg::SphericalGaussian;
    pub use crate::warp::{HemisphereMap, LobeWarp};
}

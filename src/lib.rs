//! adaptive-bmc (crate docs are written at integration time).
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod envprior;
pub mod error;
pub mod estimate;
pub mod frame;
pub mod hemisphere;
pub mod hyper;
pub mod kernel;
pub(crate) mod linalg;
pub mod measure;
pub mod points;
pub mod prior;
pub mod qmc;
pub mod quadrature;
pub mod refine;
pub mod sg;
pub(crate) mod special;
pub mod warp;

pub use error::{Error, Result};
pub use linalg::JitterPolicy;

/// The types most programs need, for `use adaptive_bmc::prelude::*`.
pub mod prelude {
    pub use crate::error::{Error, Result};
    pub use crate::estimate::{Estimate, Quadrature};
    pub use crate::frame::Frame;
    pub use crate::hemisphere::Route;
    pub use crate::kernel::{Kernel, SeKernel};
    pub use crate::linalg::JitterPolicy;
    pub use crate::measure::{KernelEmbedding, Measure, SgMeasure};
    pub use crate::points::{
        Fibonacci, PointGenerator, PointSet, SampleDensity, Sobol, UniformRandom,
    };
    pub use crate::prior::{ConstantMean, GpPrior, PriorMean, SgMixture};
    pub use crate::qmc::QmcQuadrature;
    pub use crate::quadrature::{BmcQuadrature, ViewState};
    pub use crate::refine::{
        integrate_adaptive, AdaptiveEstimate, ColorEntropy, PosteriorStd, RefinementCriterion,
        SampleVariance,
    };
    pub use crate::sg::SphericalGaussian;
    pub use crate::warp::HemisphereMap;
}

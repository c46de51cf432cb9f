//! Pay only for what the scene uses: [`PlanCache`] builds quadrature plans on first use, once,
//! thread-safely, and shares them as `Arc`.
//!
//! * Keys ([`PlanKey`]) come from the parameters' f64 bit patterns
//!   ([`KeyHasher`]): the material ([`measure_key`] or
//!   [`ViewMeasure::key`]), the point sets ([`point_set_key`]) and the hyperparameters /
//!   settings ([`prior_key`] plus the [`PlanSpec`] flags).
//! * Each entry is an `Arc<OnceLock<…>>` handed out under a short `Mutex` lock; the build runs
//!   outside the lock, and concurrent callers of the same key wait for the one build (no double
//!   build under contention). Build errors are cached too.
//! * With [`PlanSpec::adaptive`]`(false)` only level 1 is built (no level-2 structures);
//!   variances only with [`PlanSpec::with_variance`]`(true)`; glossy tables only for glossy
//!   materials in [`GlossyMode::Tabulated`], and only the table bins the views touch.
//! * All glossy plans with the same points and prior share one factor plan.
//!
//! # Example
//! ```
//! use adaptive_bmc::prelude::*;
//! use std::sync::Arc;
//! let prior = GpPrior::new(SeKernel::new(0.4, 1.0)?, ConstantMean::grey(0.0));
//! let spec = PlanSpec::new(prior, Sobol::new(HemisphereMap::Uniform).levels(&[16, 16])?)?;
//! let cache = PlanCache::new();
//! let a = cache.quadrature(&spec, &SgMeasure::diffuse(0.8)?)?;
//! let b = cache.quadrature(&spec, &SgMeasure::diffuse(0.8)?)?;
//! assert!(Arc::ptr_eq(&a, &b));
//! let s = cache.stats();
//! assert_eq!((s.plans_built, s.glossy_tables_built), (1, 0)); // diffuse only: no glossy table
//! # Ok::<(), adaptive_bmc::Error>(())
//! ```

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use crate::error::{Error, Result};
use crate::kernel::SeKernel;
use crate::measure::SgMeasure;
use crate::points::PointSet;
use crate::prior::{ConstantMean, GpPrior};
use crate::quadrature::{
    measure_key, point_set_key, prior_key, BmcQuadrature, Decorrelation, GlossyMode, GlossyPlan,
    KeyHasher, ViewMeasure, DEFAULT_TABLE_TARGET,
};

/// The key of a cached plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PlanKey {
    /// The material (measure or [`ViewMeasure::key`]).
    pub material: u64,
    /// The point sets of the levels used.
    pub points: u64,
    /// The prior's hyperparameters and the spec's flags.
    pub hyper: u64,
}

/// What every plan of a scene shares: prior, levels and flags.
///
/// # Example
/// ```
/// use adaptive_bmc::prelude::*;
/// let prior = GpPrior::new(SeKernel::new(0.4, 1.0)?, ConstantMean::grey(0.0));
/// let spec = PlanSpec::new(prior, Sobol::new(HemisphereMap::Uniform).levels(&[16, 16])?)?
///     .adaptive(false);
/// assert_eq!(spec.levels().len(), 1);
/// # Ok::<(), adaptive_bmc::Error>(())
/// ```
#[derive(Clone, Debug)]
#[must_use]
pub struct PlanSpec {
    prior: GpPrior<SeKernel, ConstantMean>,
    levels: Vec<PointSet>,
    adaptive: bool,
    with_variance: bool,
    glossy_mode: GlossyMode,
    table_target: f64,
    decorrelation: Decorrelation,
}

impl PlanSpec {
    /// A spec with all given levels (adaptive), no variances, tabulated glossy plans with the
    /// default target and no decorrelation.
    ///
    /// # Errors
    /// [`Error::Missing`] if `levels` is empty.
    pub fn new(prior: GpPrior<SeKernel, ConstantMean>, levels: Vec<PointSet>) -> Result<Self> {
        if levels.is_empty() {
            return Err(Error::Missing {
                what: "at least one level of points",
            });
        }
        Ok(Self {
            prior,
            levels,
            adaptive: true,
            with_variance: false,
            glossy_mode: GlossyMode::Tabulated,
            table_target: DEFAULT_TABLE_TARGET,
            decorrelation: Decorrelation::None,
        })
    }

    /// Whether plans get every level (`true`, default) or level 1 only.
    pub fn adaptive(mut self, yes: bool) -> Self {
        self.adaptive = yes;
        self
    }

    /// Whether plans compute posterior variances (default `false`).
    pub fn with_variance(mut self, yes: bool) -> Self {
        self.with_variance = yes;
        self
    }

    /// The glossy apply mode (default [`GlossyMode::Tabulated`]).
    pub fn glossy_mode(mut self, mode: GlossyMode) -> Self {
        self.glossy_mode = mode;
        self
    }

    /// The glossy table target (default [`DEFAULT_TABLE_TARGET`]).
    pub fn table_target(mut self, target: f64) -> Self {
        self.table_target = target;
        self
    }

    /// The glossy decorrelation (default none).
    pub fn decorrelation(mut self, decorrelation: Decorrelation) -> Self {
        self.decorrelation = decorrelation;
        self
    }

    /// The levels plans are built with (only level 1 unless adaptive).
    #[must_use]
    pub fn levels(&self) -> &[PointSet] {
        if self.adaptive {
            &self.levels
        } else {
            &self.levels[..1]
        }
    }

    fn hyper_key(&self, glossy: bool) -> u64 {
        let mut h = KeyHasher::new(prior_key(&self.prior));
        h.write_u64(u64::from(self.with_variance));
        if glossy {
            h.write_u64(self.glossy_mode as u64);
            h.write_f64(self.table_target);
            let (tag, seed) = match self.decorrelation {
                Decorrelation::None => (0, 0),
                Decorrelation::Exact { seed } => (1, seed),
                Decorrelation::AboutLobeAxis { seed } => (2, seed),
            };
            h.write_u64(tag);
            h.write_u64(seed);
        }
        h.finish()
    }

    fn key(&self, material: u64, glossy: bool) -> PlanKey {
        PlanKey {
            material,
            points: point_set_key(self.levels()),
            hyper: self.hyper_key(glossy),
        }
    }
}

/// Counters of a [`PlanCache`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    /// [`BmcQuadrature`] builds (diffuse plans and shared glossy factors).
    pub plans_built: usize,
    /// [`GlossyPlan`]s created.
    pub glossy_plans_built: usize,
    /// Glossy tables built (calibrated) so far.
    pub glossy_tables_built: usize,
    /// Glossy table bins (view-angle nodes) filled so far.
    pub table_bins_filled: usize,
    /// Bytes held by all cached plans and tables.
    pub bytes: usize,
}

type Slot<T> = Arc<OnceLock<Result<Arc<T>>>>;

/// A thread-safe cache of quadrature plans (see the [module docs](self)).
#[derive(Debug, Default)]
pub struct PlanCache {
    quadratures: Mutex<HashMap<PlanKey, Slot<BmcQuadrature>>>,
    glossy: Mutex<HashMap<PlanKey, Slot<GlossyPlan>>>,
    plans_built: AtomicUsize,
    glossy_built: AtomicUsize,
}

const FACTOR_TAG: u64 = 0x6661_6374_6f72;

fn slot<T>(map: &Mutex<HashMap<PlanKey, Slot<T>>>, key: PlanKey) -> Slot<T> {
    let mut guard = map
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    guard.entry(key).or_default().clone()
}

impl PlanCache {
    /// An empty cache.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// The plan for a view-independent measure (e.g. diffuse), built on first use.
    ///
    /// # Errors
    /// The builder's errors (cached: the same key returns the same error).
    pub fn quadrature(&self, spec: &PlanSpec, measure: &SgMeasure) -> Result<Arc<BmcQuadrature>> {
        self.quadrature_keyed(
            spec,
            measure,
            spec.key(measure_key(measure), false),
            spec.with_variance,
        )
    }

    fn quadrature_keyed(
        &self,
        spec: &PlanSpec,
        measure: &SgMeasure,
        key: PlanKey,
        with_variance: bool,
    ) -> Result<Arc<BmcQuadrature>> {
        slot(&self.quadratures, key)
            .get_or_init(|| {
                self.plans_built.fetch_add(1, Ordering::Relaxed);
                BmcQuadrature::builder(spec.prior.clone(), measure.clone())
                    .levels(spec.levels().iter().cloned())
                    .with_variance(with_variance)
                    .build()
                    .map(Arc::new)
            })
            .clone()
    }

    /// The glossy plan of a material, created on first use; its table is built only when a
    /// tabulated estimate first needs it, and only the touched bins are filled.
    ///
    /// # Errors
    /// The builder's errors (cached).
    pub fn glossy(
        &self,
        spec: &PlanSpec,
        material: Arc<dyn ViewMeasure>,
    ) -> Result<Arc<GlossyPlan>> {
        let key = spec.key(material.key(), true);
        slot(&self.glossy, key)
            .get_or_init(|| {
                let factor_key = PlanKey {
                    material: FACTOR_TAG,
                    ..spec.key(FACTOR_TAG, false)
                };
                let base = self.quadrature_keyed(spec, &SgMeasure::uniform(), factor_key, false)?;
                self.glossy_built.fetch_add(1, Ordering::Relaxed);
                GlossyPlan::builder(base, material)
                    .mode(spec.glossy_mode)
                    .table_target(spec.table_target)
                    .with_variance(spec.with_variance)
                    .decorrelation(spec.decorrelation)
                    .build()
                    .map(Arc::new)
            })
            .clone()
    }

    /// The counters.
    #[must_use]
    pub fn stats(&self) -> CacheStats {
        let mut s = CacheStats {
            plans_built: self.plans_built.load(Ordering::Relaxed),
            glossy_plans_built: self.glossy_built.load(Ordering::Relaxed),
            ..CacheStats::default()
        };
        let q: Vec<Slot<BmcQuadrature>> = self
            .quadratures
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .values()
            .cloned()
            .collect();
        for p in q
            .iter()
            .filter_map(|s| s.get().and_then(|r| r.as_ref().ok()))
        {
            s.bytes += p.bytes();
        }
        let g: Vec<Slot<GlossyPlan>> = self
            .glossy
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .values()
            .cloned()
            .collect();
        for p in g
            .iter()
            .filter_map(|s| s.get().and_then(|r| r.as_ref().ok()))
        {
            s.bytes += p.bytes();
            if let Some(t) = p.table_stats() {
                s.glossy_tables_built += 1;
                s.table_bins_filled += t.bins_filled;
            }
        }
        s
    }
}

#[allow(dead_code)]
fn _assert_send_sync() {
    fn is<T: Send + Sync>() {}
    is::<PlanCache>();
    is::<PlanSpec>();
}

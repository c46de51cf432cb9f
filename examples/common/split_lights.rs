//! The compact lights split out of the environment, as the renderer uses them: the library's
//! [`LightSplit`] for the lights' radiance (camera rays that see them) and one
//! [`LightClusters`] cut per material for the lights' integral at a shading point, with the
//! cluster radius set by the library's documented rule for the material's lobe sharpness
//! ([`cluster_radius`]). The exact texel quadrature ([`LightSplit::integrate`], hundreds of µs
//! per point) stays available for measuring what the clusters cost in accuracy
//! ([`SceneLights::exact_integral`]).

use adaptive_bmc::lights::{cluster_radius, vmf_cone, LightClusters, LightSplit};
use glam::DVec3;

use super::scene::{MaterialKind, Scene, Shading};

/// The relative error the cluster radius is chosen for (the library's rule
/// [`cluster_radius`]); the error actually added is measured per map by `paper_fig1`. The rule:
/// the relMSE the clusters add must stay at least 100× below the lowest relMSE any compared row
/// reaches on the shared maps (≈ 4e-3). At 1e-2 (since the seventh session; 1e-3 before) it adds
/// 1.5e-6 / 4.3e-6 / 1.9e-5 on st_fagans / studio / hotel (1e-3 added ≤ 6.1e-8) at about half
/// the time per point (docs/reproduction.md, "Time per pass, seventh session").
pub const CLUSTER_TOLERANCE: f64 = 1e-2;

/// The horizon rule's tolerance (`LightClusters::integrate_budgeted`): a cluster the shading
/// point's horizon crosses is no longer split down to single nodes once the sum of the bounds on
/// the error of the ones kept whole is within this fraction of the light integral. The rule: the
/// bound holds per pixel, so the relMSE it can add is at most its square (1e-6 at 1e-3), ≥ 100×
/// below the lowest relMSE of any compared row (≈ 4e-3) even at the bound; the error actually
/// added is measured per map by `paper_fig1` (docs/reproduction.md, "Time per pass, eighth
/// session").
pub const HORIZON_TOLERANCE: f64 = 1e-3;

/// A glossy lobe's clusters are visited only inside the cone where the vMF lobe is above this
/// fraction of its peak ([`vmf_cone`]); the measured effect is in `paper_fig1`'s log.
pub const CONE_DELTA: f64 = 1e-9;

/// The split's lights with a render-time integral per material.
pub struct SceneLights {
    split: LightSplit,
    /// One cut per material index of the scene.
    clusters: Vec<LightClusters>,
    /// Per material: the cosine of the cone its lobe lives in (−1 for diffuse: everywhere).
    cones: Vec<f64>,
    /// The horizon rule's tolerance ([`HORIZON_TOLERANCE`] unless set).
    horizon_tolerance: f64,
}

impl SceneLights {
    /// The lights of `split` prepared for `scene`'s materials: diffuse lobes as sharpness 0,
    /// glossy vMF lobes by their concentration.
    ///
    /// # Errors
    /// The library's errors for the cluster radius (none for finite materials).
    pub fn new(split: LightSplit, scene: &Scene) -> adaptive_bmc::Result<Self> {
        let cones = scene
            .materials
            .iter()
            .map(|m| match *m {
                MaterialKind::Diffuse { .. } => Ok(-1.0),
                MaterialKind::Glossy { sharpness, .. } => vmf_cone(sharpness, CONE_DELTA),
            })
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        let clusters = scene
            .materials
            .iter()
            .map(|m| {
                let sharpness = match *m {
                    MaterialKind::Diffuse { .. } => 0.0,
                    MaterialKind::Glossy { sharpness, .. } => sharpness,
                };
                split.clusters(cluster_radius(sharpness, CLUSTER_TOLERANCE)?)
            })
            .collect::<adaptive_bmc::Result<Vec<_>>>()?;
        Ok(Self {
            split,
            clusters,
            cones,
            horizon_tolerance: HORIZON_TOLERANCE,
        })
    }

    /// The same lights with another horizon tolerance (0: clusters the horizon crosses are
    /// split down to single nodes, the rule before the eighth session).
    pub fn with_horizon_tolerance(mut self, tolerance: f64) -> Self {
        self.horizon_tolerance = tolerance;
        self
    }

    /// The split itself.
    pub fn split(&self) -> &LightSplit {
        &self.split
    }

    /// Whether there are no lights.
    pub fn is_empty(&self) -> bool {
        self.split.is_empty()
    }

    /// The clusters of material `index`.
    pub fn clusters(&self, index: usize) -> &LightClusters {
        &self.clusters[index]
    }

    /// The lights' radiance seen along `dir`.
    pub fn radiance(&self, dir: DVec3) -> DVec3 {
        self.split.light_radiance(dir)
    }

    /// [`radiance`](Self::radiance) given `uv = direction_to_uv(dir)` (the same value).
    pub fn radiance_uv(&self, dir: DVec3, uv: (f64, f64)) -> DVec3 {
        self.split.light_radiance_uv(dir, uv)
    }

    /// `∫ S p` of the lights against the material at `s`, by the material's cluster cut (the
    /// render-time rule), glossy lobes only inside their cone.
    pub fn integral(&self, scene: &Scene, s: &Shading) -> DVec3 {
        if self.is_empty() {
            return DVec3::ZERO;
        }
        let r = s.mirror();
        let m = scene.material(s).at(s.normal, r);
        let c = &self.clusters[s.material_index];
        let cone = match self.cones[s.material_index] {
            cone if cone > -1.0 => Some((r, cone)),
            _ => None,
        };
        c.integrate_budgeted(
            s.normal,
            cone,
            self.horizon_tolerance,
            |w| m.density(w),
            |w, radius| m.sup_in_ball(w, radius),
        )
        .expect("a finite horizon tolerance")
    }

    /// The same integral by the exact texel quadrature (for measuring the clusters' error).
    pub fn exact_integral(&self, scene: &Scene, s: &Shading) -> DVec3 {
        if self.is_empty() {
            return DVec3::ZERO;
        }
        let m = scene.material(s).at(s.normal, s.mirror());
        self.split.integrate(|w| m.density(w))
    }
}

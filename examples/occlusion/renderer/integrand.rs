//! The unknown part of the integrand at a shading point: what one direction's rays return.
//!
//! * direct: one shadow ray → visibility `V`;
//! * one bounce: one closest-hit ray; on a miss `V = 1`, on a hit `V = 0` and the radiance
//!   reflected by the hit surface is estimated with one further BRDF-sampled shadow ray there
//!   (so the indirect value is noisy).
//!
//! The full radiance is `f(ω) = L(ω)·V + indirect`; estimators combine `V` and `indirect` with
//! whatever part of `L` they integrate.

use adaptive_bmc::brdf::Brdf;
use glam::DVec3;

use super::bsdf;
use super::lighting::Lighting;
use super::scene::{Scene, ShadingPoint};

/// Which integrand is rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Config {
    /// `f = L·V`.
    Direct,
    /// `f = L·V + radiance reflected by the first hit`.
    OneBounce,
}

impl Config {
    /// The name in `results.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Config::Direct => "direct",
            Config::OneBounce => "one_bounce",
        }
    }
}

/// What the rays along one direction returned.
#[derive(Clone, Copy, Debug, Default)]
pub struct RaySample {
    /// Visibility of the environment (0 or 1).
    pub vis: f64,
    /// Reflected radiance from the first hit (one bounce; 0 in the direct configuration).
    pub indirect: DVec3,
    /// Rays cast.
    pub rays: u32,
}

/// The scene, its lighting and the configuration.
pub struct Integrand<'a> {
    /// The scene.
    pub scene: &'a Scene,
    /// The environment.
    pub light: &'a Lighting,
    /// Direct or one bounce.
    pub config: Config,
}

impl Integrand<'_> {
    /// The material of a shading point.
    pub fn brdf(&self, sp: &ShadingPoint) -> &Brdf {
        &self.scene.materials[sp.material].brdf
    }

    /// The ray origin of a shading point (offset along the geometric normal).
    pub fn origin(&self, sp: &ShadingPoint) -> DVec3 {
        sp.point + sp.ng * self.scene.epsilon()
    }

    /// Traces direction `dir` (world, unit) from `sp`; `u` drives the bounce's BRDF sample.
    pub fn trace(&self, sp: &ShadingPoint, dir: DVec3, u: [f64; 2]) -> RaySample {
        let o = self.origin(sp);
        match self.config {
            Config::Direct => RaySample {
                vis: if self.scene.accel.occluded(o, dir, 0.0) {
                    0.0
                } else {
                    1.0
                },
                indirect: DVec3::ZERO,
                rays: 1,
            },
            Config::OneBounce => match self.scene.accel.closest(o, dir, 0.0) {
                None => RaySample {
                    vis: 1.0,
                    indirect: DVec3::ZERO,
                    rays: 1,
                },
                Some(h) => {
                    let hp = ShadingPoint::from_hit(h.point, h.ng, h.ns, dir, h.material);
                    let brdf = &self.scene.materials[h.material].brdf;
                    let wi = bsdf::sample(brdf, hp.wo, u);
                    let pdf = bsdf::pdf(brdf, hp.wo, wi);
                    let rho = brdf.eval_cos(hp.wo, wi);
                    if !(rho > 0.0 && pdf > 0.0) {
                        return RaySample {
                            vis: 0.0,
                            indirect: DVec3::ZERO,
                            rays: 1,
                        };
                    }
                    let wi_world = hp.frame.to_world(wi);
                    let o2 = hp.point + hp.ng * self.scene.epsilon();
                    let lit = !self.scene.accel.occluded(o2, wi_world, 0.0);
                    let indirect = if lit {
                        self.light.radiance(wi_world) * (rho / pdf)
                    } else {
                        DVec3::ZERO
                    };
                    RaySample {
                        vis: 0.0,
                        indirect,
                        rays: 2,
                    }
                }
            },
        }
    }
}

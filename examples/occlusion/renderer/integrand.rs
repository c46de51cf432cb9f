//! The unknown part of the integrand at a shading point: what one direction's rays return.
//!
//! * direct: one shadow ray → visibility `V`;
//! * one bounce: one closest-hit ray; on a miss `V = 1`, on a hit `V = 0` and the radiance
//!   reflected by the hit surface is estimated with one further shadow ray there, drawn by
//!   one-sample MIS from the map's compensated density and the hit's BRDF (so the indirect value
//!   is noisy, but not heavy-tailed: [`Integrand::trace`]).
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

    /// The direction of the bounce's one shadow ray at the hit `hp`, by one-sample MIS over
    /// the full map's compensated density ([`Lighting::mis_env`]) and the hit material's BRDF
    /// sampling, each picked with probability ½ (`u[0]` chooses and is reused, rescaled, as the
    /// strategy's first coordinate), with its weight `ρ / (½ q_env + ½ q_brdf)` (the balance
    /// heuristic of one-sample MIS: the mixture density). `None` where `ρ = 0` (no ray).
    ///
    /// BRDF sampling alone gives the bounce the heavy tail a path tracer without next-event
    /// estimation has: a compact bright texel caught by a hit point's BRDF sample is worth
    /// `L ρ / q_brdf`, hundreds of times the pixel's value (`docs/occlusion.md`). With the
    /// environment in the mixture, `L ρ / q ≤ 2 L ρ / q_env`, bounded where the map is bright.
    pub fn bounce_direction(&self, hp: &ShadingPoint, u: [f64; 2]) -> Option<(DVec3, f64)> {
        let brdf = &self.scene.materials[hp.material].brdf;
        let env = &self.light.mis_env;
        let (wi, wi_world) = if u[0] < 0.5 {
            let (w, _) = env.sample([2.0 * u[0], u[1]]);
            (hp.frame.to_local(w), w)
        } else {
            let l = bsdf::sample(brdf, hp.wo, [(2.0 * u[0] - 1.0).min(1.0 - 1e-12), u[1]]);
            (l, hp.frame.to_world(l))
        };
        let rho = brdf.eval_cos(hp.wo, wi);
        let q = 0.5 * env.pdf(wi_world) + 0.5 * bsdf::pdf(brdf, hp.wo, wi);
        (rho > 0.0 && q > 0.0).then(|| (wi_world, rho / q))
    }

    /// Traces direction `dir` (world, unit) from `sp`; `u` drives the bounce's shadow ray
    /// ([`Integrand::bounce_direction`]).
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
                    let o2 = hp.point + hp.ng * self.scene.epsilon();
                    let Some((wi_world, weight)) = self.bounce_direction(&hp, u) else {
                        return RaySample {
                            vis: 0.0,
                            indirect: DVec3::ZERO,
                            rays: 1,
                        };
                    };
                    let lit = !self.scene.accel.occluded(o2, wi_world, 0.0);
                    let indirect = if lit {
                        self.light.radiance(wi_world) * weight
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

//! BRDF importance sampling for the crate's [`Brdf`] (local frame, `n = +z`): cosine for
//! Lambert, the `cos^m` lobe about the mirror direction for Phong, the NDF (`D(h) n·h`) for
//! GGX / Beckmann, and a one-sample mixture for sums (component chosen by its reflectance).
//! Each sampler's pdf is per solid angle of the incident direction; a direction below the
//! horizon is returned with its pdf and a zero BRDF, so the caller spends no ray on it.

use adaptive_bmc::brdf::{reflect, Brdf, Distribution};
use glam::DVec3;
use std::f64::consts::{PI, TAU};

fn onb(r: DVec3) -> (DVec3, DVec3) {
    let s = if r.z >= 0.0 { 1.0 } else { -1.0 };
    let a = -1.0 / (s + r.z);
    let b = r.x * r.y * a;
    (
        DVec3::new(1.0 + s * r.x * r.x * a, s * b, -s * r.x),
        DVec3::new(b, s + r.y * r.y * a, -r.y),
    )
}

fn around(axis: DVec3, cos_t: f64, phi: f64) -> DVec3 {
    let (t, b) = onb(axis);
    let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
    (t * (sin_t * phi.cos()) + b * (sin_t * phi.sin()) + axis * cos_t).normalize()
}

/// Sampling weight of a mixture component (its reflectance scale).
fn component_weight(b: &Brdf) -> f64 {
    match b {
        Brdf::Lambert { albedo } => *albedo,
        Brdf::Phong { specular, .. } => *specular,
        Brdf::Microfacet { f0, .. } => f0.max(0.04),
        Brdf::SgSum(_) => 1.0,
        Brdf::Sum(parts) => parts.iter().map(component_weight).sum(),
    }
    .max(1e-6)
}

/// Draws an incident direction for the view `wo` (local) from two uniforms.
pub fn sample(b: &Brdf, wo: DVec3, u: [f64; 2]) -> DVec3 {
    match b {
        Brdf::Lambert { .. } | Brdf::SgSum(_) => {
            let r = u[0].sqrt();
            let phi = TAU * u[1];
            DVec3::new(r * phi.cos(), r * phi.sin(), (1.0 - u[0]).max(0.0).sqrt())
        }
        Brdf::Phong { exponent, .. } => {
            let cos_t = (1.0 - u[0]).powf(1.0 / (exponent + 1.0));
            around(reflect(wo), cos_t, TAU * u[1])
        }
        Brdf::Microfacet {
            distribution,
            roughness,
            ..
        } => {
            let a2 = roughness * roughness;
            let t2 = match distribution {
                Distribution::Ggx => a2 * u[0] / (1.0 - u[0]).max(1e-300),
                Distribution::Beckmann => -a2 * (1.0 - u[0]).max(1e-300).ln(),
            };
            let cos_h = 1.0 / (1.0 + t2).sqrt();
            let h = around(DVec3::Z, cos_h, TAU * u[1]);
            (2.0 * wo.dot(h) * h - wo).normalize()
        }
        Brdf::Sum(parts) => {
            let total: f64 = parts.iter().map(component_weight).sum();
            let mut x = u[0] * total;
            for (k, p) in parts.iter().enumerate() {
                let w = component_weight(p);
                if x < w || k + 1 == parts.len() {
                    let u0 = (x / w).clamp(0.0, 1.0 - f64::EPSILON);
                    return sample(p, wo, [u0, u[1]]);
                }
                x -= w;
            }
            DVec3::Z
        }
    }
}

/// The pdf per solid angle of [`sample`] at `wi`.
pub fn pdf(b: &Brdf, wo: DVec3, wi: DVec3) -> f64 {
    match b {
        Brdf::Lambert { .. } | Brdf::SgSum(_) => wi.z.max(0.0) / PI,
        Brdf::Phong { exponent, .. } => {
            let c = reflect(wo).dot(wi);
            if c <= 0.0 {
                0.0
            } else {
                (exponent + 1.0) / TAU * c.min(1.0).powf(*exponent)
            }
        }
        Brdf::Microfacet {
            distribution,
            roughness,
            ..
        } => {
            let h = wo + wi;
            if h.length_squared() < 1e-24 {
                return 0.0;
            }
            let h = h.normalize();
            let oh = wo.dot(h);
            if oh <= 0.0 || h.z <= 0.0 {
                return 0.0;
            }
            distribution.ndf(h.z, *roughness) * h.z / (4.0 * oh)
        }
        Brdf::Sum(parts) => {
            let total: f64 = parts.iter().map(component_weight).sum();
            parts
                .iter()
                .map(|p| component_weight(p) / total * pdf(p, wo, wi))
                .sum()
        }
    }
}

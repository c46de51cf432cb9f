//! Ray queries through a compressed-wide BVH (`obvhs`, pure Rust): closest hit and any hit
//! (shadow rays). Geometry is stored in f32 for traversal; hit points are rebuilt in f64 from the
//! triangle's own vertices. Every query increments a ray counter so the renderer can report rays
//! per pixel and rays per second.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use glam::{DVec3, Vec3A};
use obvhs::cwbvh::builder::build_cwbvh_from_tris;
use obvhs::cwbvh::CwBvh;
use obvhs::ray::{Ray, RayHit};
use obvhs::triangle::Triangle as BvhTriangle;
use obvhs::BvhBuildParams;

use super::mesh::{Mesh, MeshError, Triangle};

/// A closest-hit result.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter (distance for a unit direction).
    pub t: f64,
    /// Hit point.
    pub point: DVec3,
    /// Unit geometric normal (as stored, not flipped).
    pub ng: DVec3,
    /// Unit interpolated shading normal (not flipped).
    pub ns: DVec3,
    /// Material index.
    pub material: usize,
}

/// The acceleration structure over every mesh of a scene.
pub struct Accel {
    bvh: CwBvh,
    tris32: Vec<BvhTriangle>,
    tris: Vec<Triangle>,
    material: Vec<u32>,
    rays: AtomicU64,
}

fn v3(p: DVec3) -> Vec3A {
    Vec3A::new(p.x as f32, p.y as f32, p.z as f32)
}

impl Accel {
    /// Builds the BVH; [`MeshError::Empty`] for a scene without triangles.
    pub fn build(meshes: &[Mesh]) -> Result<Accel, MeshError> {
        let mut tris = Vec::new();
        let mut material = Vec::new();
        for m in meshes {
            for t in &m.triangles {
                tris.push(*t);
                material.push(m.material as u32);
            }
        }
        if tris.is_empty() {
            return Err(MeshError::Empty {
                name: "scene".to_owned(),
            });
        }
        let tris32: Vec<BvhTriangle> = tris
            .iter()
            .map(|t| BvhTriangle {
                v0: v3(t.p[0]),
                v1: v3(t.p[1]),
                v2: v3(t.p[2]),
            })
            .collect();
        let bvh = build_cwbvh_from_tris(
            &tris32,
            BvhBuildParams::medium_build(),
            &mut Duration::default(),
        );
        Ok(Accel {
            bvh,
            tris32,
            tris,
            material,
            rays: AtomicU64::new(0),
        })
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// Rays traced so far (both kinds).
    pub fn rays(&self) -> u64 {
        self.rays.load(Ordering::Relaxed)
    }

    /// The closest hit along `origin + t·dir`, `t ∈ (tmin, ∞)`.
    pub fn closest(&self, origin: DVec3, dir: DVec3, tmin: f64) -> Option<Hit> {
        self.rays.fetch_add(1, Ordering::Relaxed);
        let ray = Ray::new(v3(origin), v3(dir), tmin as f32, f32::INFINITY);
        let mut hit = RayHit::none();
        let found = self.bvh.ray_traverse(ray, &mut hit, |r, id| {
            self.tris32[self.bvh.primitive_indices[id] as usize].intersect(r)
        });
        if !found {
            return None;
        }
        let k = self.bvh.primitive_indices[hit.primitive_id as usize] as usize;
        let tri = &self.tris[k];
        // Barycentrics in f64 from the hit point on the triangle's plane.
        let t = f64::from(hit.t);
        let approx = origin + dir * t;
        let denom = tri.ng.dot(dir);
        let t = if denom.abs() > 1e-12 {
            tri.ng.dot(tri.p[0] - origin) / denom
        } else {
            t
        };
        let point = if t.is_finite() {
            origin + dir * t
        } else {
            approx
        };
        let (e1, e2, d) = (tri.p[1] - tri.p[0], tri.p[2] - tri.p[0], point - tri.p[0]);
        let (d11, d12, d22) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
        let (d1, d2) = (d.dot(e1), d.dot(e2));
        let det = d11 * d22 - d12 * d12;
        let (b1, b2) = if det > 0.0 {
            (
                ((d22 * d1 - d12 * d2) / det).clamp(0.0, 1.0),
                ((d11 * d2 - d12 * d1) / det).clamp(0.0, 1.0),
            )
        } else {
            (1.0 / 3.0, 1.0 / 3.0)
        };
        let b0 = (1.0 - b1 - b2).max(0.0);
        let ns = tri.n[0] * b0 + tri.n[1] * b1 + tri.n[2] * b2;
        let ns = if ns.length_squared() > 1e-20 {
            ns.normalize()
        } else {
            tri.ng
        };
        Some(Hit {
            t,
            point,
            ng: tri.ng,
            ns,
            material: self.material[k] as usize,
        })
    }

    /// Whether anything blocks `origin + t·dir` for `t ∈ (tmin, ∞)` (a shadow ray).
    pub fn occluded(&self, origin: DVec3, dir: DVec3, tmin: f64) -> bool {
        self.rays.fetch_add(1, Ordering::Relaxed);
        let ray = Ray::new(v3(origin), v3(dir), tmin as f32, f32::INFINITY);
        !self.bvh.ray_traverse_miss(ray, |r, id| {
            self.tris32[self.bvh.primitive_indices[id] as usize].intersect(r)
        })
    }
}

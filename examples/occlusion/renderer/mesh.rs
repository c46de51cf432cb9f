//! Triangle meshes: OBJ loading (`tobj`), validation, and the procedural shapes of the bundled
//! scenes.
//!
//! Stated behaviour on bad input (tested in `tests/occlusion.rs`):
//! * a missing or unparsable file → [`MeshError::Load`] naming the file;
//! * a non-finite vertex position or normal → [`MeshError::NonFinite`] (the whole mesh is
//!   rejected: a NaN vertex would poison the BVH bounds);
//! * degenerate triangles (zero area, or an index out of range) are dropped and counted in
//!   [`Mesh::dropped`]; a mesh left with no triangle → [`MeshError::Empty`];
//! * no vertex normals (or a zero-length one) → the geometric (flat) normal is used.

use std::fmt;
use std::path::Path;

use glam::DVec3;

/// Why a mesh could not be built.
#[derive(Debug)]
pub enum MeshError {
    /// The file is missing or not valid OBJ.
    Load {
        /// The file.
        path: String,
        /// The loader's message.
        message: String,
    },
    /// A vertex position or normal is NaN or infinite.
    NonFinite {
        /// Which mesh.
        name: String,
        /// The vertex index.
        vertex: usize,
    },
    /// No usable triangle.
    Empty {
        /// Which mesh (or "scene").
        name: String,
    },
}

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MeshError::Load { path, message } => write!(f, "cannot load mesh {path}: {message}"),
            MeshError::NonFinite { name, vertex } => {
                write!(f, "mesh {name}: vertex {vertex} is not finite (NaN or inf)")
            }
            MeshError::Empty { name } => write!(f, "{name}: no non-degenerate triangle"),
        }
    }
}

impl std::error::Error for MeshError {}

/// One triangle with per-vertex shading normals (unit, or the geometric normal).
#[derive(Clone, Copy, Debug)]
pub struct Triangle {
    /// Vertices.
    pub p: [DVec3; 3],
    /// Shading normals at the vertices.
    pub n: [DVec3; 3],
    /// Unit geometric normal (p1 − p0) × (p2 − p0).
    pub ng: DVec3,
}

/// A validated triangle soup with one material.
#[derive(Clone, Debug)]
pub struct Mesh {
    /// Name (file stem or shape).
    pub name: String,
    /// The triangles.
    pub triangles: Vec<Triangle>,
    /// Index into the scene's materials.
    pub material: usize,
    /// Degenerate triangles dropped while building.
    pub dropped: usize,
}

/// Twice the area below which a triangle counts as degenerate, relative to its longest edge².
const DEGENERATE_RATIO: f64 = 1e-12;

impl Mesh {
    /// Builds a mesh from positions, optional per-vertex normals (empty = flat shading) and
    /// index triples, validating as the module docs state.
    pub fn from_indexed(
        name: &str,
        positions: &[DVec3],
        normals: &[DVec3],
        indices: &[[usize; 3]],
        material: usize,
    ) -> Result<Mesh, MeshError> {
        for (i, p) in positions.iter().enumerate() {
            if !p.is_finite() {
                return Err(MeshError::NonFinite {
                    name: name.to_owned(),
                    vertex: i,
                });
            }
        }
        for (i, n) in normals.iter().enumerate() {
            if !n.is_finite() {
                return Err(MeshError::NonFinite {
                    name: name.to_owned(),
                    vertex: i,
                });
            }
        }
        let use_normals = normals.len() == positions.len();
        let mut triangles = Vec::with_capacity(indices.len());
        let mut dropped = 0;
        for tri in indices {
            if tri.iter().any(|&i| i >= positions.len()) {
                dropped += 1;
                continue;
            }
            let p = tri.map(|i| positions[i]);
            let cross = (p[1] - p[0]).cross(p[2] - p[0]);
            let longest = (p[1] - p[0])
                .length_squared()
                .max((p[2] - p[1]).length_squared())
                .max((p[0] - p[2]).length_squared());
            if cross.length().is_nan() || cross.length() <= DEGENERATE_RATIO * longest {
                dropped += 1;
                continue;
            }
            let ng = cross.normalize();
            let n = tri.map(|i| {
                let v = if use_normals { normals[i] } else { ng };
                if v.length_squared() > 1e-20 {
                    v.normalize()
                } else {
                    ng
                }
            });
            triangles.push(Triangle { p, n, ng });
        }
        if triangles.is_empty() {
            return Err(MeshError::Empty {
                name: name.to_owned(),
            });
        }
        Ok(Mesh {
            name: name.to_owned(),
            triangles,
            material,
            dropped,
        })
    }

    /// Loads every model of an OBJ file (triangulated) as one mesh with `material`.
    pub fn load_obj(path: &Path, material: usize) -> Result<Mesh, MeshError> {
        let name = path
            .file_stem()
            .map_or_else(|| "mesh".to_owned(), |s| s.to_string_lossy().into_owned());
        let opts = tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..tobj::LoadOptions::default()
        };
        let (models, _materials) = tobj::load_obj(path, &opts).map_err(|e| MeshError::Load {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let mut positions = Vec::new();
        let mut normals = Vec::new();
        let mut indices = Vec::new();
        let mut all_have_normals = true;
        for m in &models {
            let base = positions.len();
            let mesh = &m.mesh;
            let nv = mesh.positions.len() / 3;
            positions.extend((0..nv).map(|i| {
                DVec3::new(
                    f64::from(mesh.positions[3 * i]),
                    f64::from(mesh.positions[3 * i + 1]),
                    f64::from(mesh.positions[3 * i + 2]),
                )
            }));
            if mesh.normals.len() == mesh.positions.len() {
                normals.extend((0..nv).map(|i| {
                    DVec3::new(
                        f64::from(mesh.normals[3 * i]),
                        f64::from(mesh.normals[3 * i + 1]),
                        f64::from(mesh.normals[3 * i + 2]),
                    )
                }));
            } else {
                all_have_normals = false;
                normals.extend(std::iter::repeat_n(DVec3::ZERO, nv));
            }
            indices.extend(mesh.indices.chunks_exact(3).map(|t| {
                [
                    base + t[0] as usize,
                    base + t[1] as usize,
                    base + t[2] as usize,
                ]
            }));
        }
        if !all_have_normals && normals.iter().all(|n| *n == DVec3::ZERO) {
            normals.clear();
        }
        Mesh::from_indexed(&name, &positions, &normals, &indices, material)
    }

    /// Writes the mesh as OBJ text (positions, normals, faces), e.g. to bundle a procedural shape.
    pub fn to_obj(&self) -> String {
        use std::fmt::Write;
        let mut s = format!("# {} (generated by examples/occlusion, CC0)\n", self.name);
        for t in &self.triangles {
            for p in t.p {
                let _ = writeln!(s, "v {:.6} {:.6} {:.6}", p.x, p.y, p.z);
            }
        }
        for t in &self.triangles {
            for n in t.n {
                let _ = writeln!(s, "vn {:.6} {:.6} {:.6}", n.x, n.y, n.z);
            }
        }
        for k in 0..self.triangles.len() {
            let (a, b, c) = (3 * k + 1, 3 * k + 2, 3 * k + 3);
            let _ = writeln!(s, "f {a}//{a} {b}//{b} {c}//{c}");
        }
        s
    }
}

/// Procedural shapes (all counter-clockwise seen from outside, z up).
pub mod shapes {
    use super::{Mesh, MeshError};
    use glam::DVec3;
    use std::f64::consts::{PI, TAU};

    /// An axis-aligned rectangle at height `z`, normal +z, centred at `(cx, cy)`.
    pub fn quad(
        name: &str,
        c: DVec3,
        half: (f64, f64),
        material: usize,
    ) -> Result<Mesh, MeshError> {
        let p = [
            c + DVec3::new(-half.0, -half.1, 0.0),
            c + DVec3::new(half.0, -half.1, 0.0),
            c + DVec3::new(half.0, half.1, 0.0),
            c + DVec3::new(-half.0, half.1, 0.0),
        ];
        Mesh::from_indexed(name, &p, &[], &[[0, 1, 2], [0, 2, 3]], material)
    }

    /// A UV sphere with smooth normals.
    pub fn sphere(
        name: &str,
        c: DVec3,
        r: f64,
        rings: usize,
        segments: usize,
        material: usize,
    ) -> Result<Mesh, MeshError> {
        let mut pos = Vec::new();
        let mut nor = Vec::new();
        for i in 0..=rings {
            let th = PI * i as f64 / rings as f64;
            for j in 0..=segments {
                let ph = TAU * j as f64 / segments as f64;
                let d = DVec3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
                pos.push(c + r * d);
                nor.push(d);
            }
        }
        let mut idx = Vec::new();
        let row = segments + 1;
        for i in 0..rings {
            for j in 0..segments {
                let (a, b) = (i * row + j, (i + 1) * row + j);
                idx.push([a, b, b + 1]);
                idx.push([a, b + 1, a + 1]);
            }
        }
        // Pole triangles are degenerate and get dropped by validation.
        Mesh::from_indexed(name, &pos, &nor, &idx, material)
    }

    /// A torus around the z axis with smooth normals.
    pub fn torus(
        name: &str,
        c: DVec3,
        major: f64,
        minor: f64,
        segments: (usize, usize),
        material: usize,
    ) -> Result<Mesh, MeshError> {
        let (nu, nv) = segments;
        let mut pos = Vec::new();
        let mut nor = Vec::new();
        for i in 0..nu {
            let u = TAU * i as f64 / nu as f64;
            for j in 0..nv {
                let v = TAU * j as f64 / nv as f64;
                let ring = DVec3::new(u.cos(), u.sin(), 0.0);
                let n = ring * v.cos() + DVec3::Z * v.sin();
                pos.push(c + ring * major + n * minor);
                nor.push(n);
            }
        }
        let mut idx = Vec::new();
        for i in 0..nu {
            for j in 0..nv {
                let a = i * nv + j;
                let b = ((i + 1) % nu) * nv + j;
                let a1 = i * nv + (j + 1) % nv;
                let b1 = ((i + 1) % nu) * nv + (j + 1) % nv;
                idx.push([a, b, b1]);
                idx.push([a, b1, a1]);
            }
        }
        Mesh::from_indexed(name, &pos, &nor, &idx, material)
    }

    /// An axis-aligned box (flat faces), from `lo` to `hi`.
    pub fn cuboid(name: &str, lo: DVec3, hi: DVec3, material: usize) -> Result<Mesh, MeshError> {
        let v = |x: bool, y: bool, z: bool| {
            DVec3::new(
                if x { hi.x } else { lo.x },
                if y { hi.y } else { lo.y },
                if z { hi.z } else { lo.z },
            )
        };
        let p: Vec<DVec3> = (0..8)
            .map(|i| v(i & 1 != 0, i & 2 != 0, i & 4 != 0))
            .collect();
        // Faces as quads (outward, counter-clockwise).
        let quads = [
            [0, 2, 3, 1], // z-
            [4, 5, 7, 6], // z+
            [0, 1, 5, 4], // y-
            [2, 6, 7, 3], // y+
            [0, 4, 6, 2], // x-
            [1, 3, 7, 5], // x+
        ];
        let idx: Vec<[usize; 3]> = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        Mesh::from_indexed(name, &p, &[], &idx, material)
    }
}

//! Scenes: meshes + materials (the crate's [`Brdf`]) + a camera, the BVH over them, the bundled
//! scenes, and the primary pass that turns pixels into shading points.
//!
//! Stated behaviour: a scene without triangles is an error; a camera whose primary rays mostly
//! hit back faces (it sits inside a closed object) is an error ([`SceneError::CameraInside`]);
//! back faces seen from outside (a thin plane seen from below) are shaded with the normal
//! flipped towards the viewer.

use std::fmt;
use std::path::{Path, PathBuf};

use adaptive_bmc::brdf::{Brdf, Distribution};
use adaptive_bmc::frame::Frame;
use glam::DVec3;

use super::bvh::Accel;
use super::camera::Camera;
use super::mesh::{shapes, Mesh, MeshError};

/// Why a scene could not be set up.
#[derive(Debug)]
pub enum SceneError {
    /// A mesh problem.
    Mesh(MeshError),
    /// Most primary rays hit back faces.
    CameraInside {
        /// Share of primary hits on back faces.
        back_facing: f64,
    },
    /// An unknown bundled scene name.
    Unknown(String),
    /// A material parameter the crate rejected.
    Material(adaptive_bmc::Error),
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SceneError::Mesh(e) => write!(f, "{e}"),
            SceneError::CameraInside { back_facing } => write!(
                f,
                "the camera appears to be inside geometry: {:.0} % of primary hits are back faces",
                100.0 * back_facing
            ),
            SceneError::Unknown(s) => write!(
                f,
                "unknown scene {s:?}; bundled: {}",
                BUNDLED_SCENES.join(", ")
            ),
            SceneError::Material(e) => write!(f, "material: {e}"),
        }
    }
}

impl std::error::Error for SceneError {}

impl From<MeshError> for SceneError {
    fn from(e: MeshError) -> Self {
        SceneError::Mesh(e)
    }
}

impl From<adaptive_bmc::Error> for SceneError {
    fn from(e: adaptive_bmc::Error) -> Self {
        SceneError::Material(e)
    }
}

/// A named material.
#[derive(Clone, Debug)]
pub struct Material {
    /// Name for tables.
    pub name: String,
    /// The BRDF.
    pub brdf: Brdf,
}

/// The names accepted by [`Scene::bundled`].
pub const BUNDLED_SCENES: [&str; 2] = ["courtyard", "roofed_plane"];

/// A renderable scene.
pub struct Scene {
    /// Name for tables.
    pub name: String,
    /// The meshes.
    pub meshes: Vec<Mesh>,
    /// The materials (indexed by `Mesh::material`).
    pub materials: Vec<Material>,
    /// The camera.
    pub camera: Camera,
    /// The BVH.
    pub accel: Accel,
    /// Scale of the scene (bounding-box diagonal), for ray offsets.
    pub extent: f64,
}

/// One camera-visible surface point.
#[derive(Clone, Copy, Debug)]
pub struct ShadingPoint {
    /// Hit point.
    pub point: DVec3,
    /// Geometric normal, on the viewer's side.
    pub ng: DVec3,
    /// Shading frame (normal on the viewer's side).
    pub frame: Frame,
    /// Direction towards the viewer, local frame (`z > 0`).
    pub wo: DVec3,
    /// Material index.
    pub material: usize,
}

/// A pixel of the primary pass.
#[derive(Clone, Copy, Debug)]
pub enum Pixel {
    /// The camera sees the environment in this direction.
    Background(DVec3),
    /// A surface point.
    Surface(ShadingPoint),
}

/// The primary pass: one [`Pixel`] per image pixel, row-major.
pub struct Primary {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// The pixels.
    pub pixels: Vec<Pixel>,
}

impl Primary {
    /// Which pixels are surface points.
    pub fn surface_mask(&self) -> Vec<bool> {
        self.pixels
            .iter()
            .map(|p| matches!(p, Pixel::Surface(_)))
            .collect()
    }
}

impl ShadingPoint {
    /// Builds the shading point of a hit seen along `dir` (ray direction, towards the surface).
    pub fn from_hit(point: DVec3, ng: DVec3, ns: DVec3, dir: DVec3, material: usize) -> Self {
        let ng = if ng.dot(dir) > 0.0 { -ng } else { ng };
        let mut ns = if ns.dot(ng) < 0.0 { -ns } else { ns };
        let view = -dir;
        // The view must be above the shading hemisphere: bend the normal towards ng if not.
        if ns.dot(view) <= 1e-4 {
            ns = ng;
        }
        let frame = Frame::from_normal(ns).unwrap_or_else(|_| Frame::default());
        let mut wo = frame.to_local(view);
        if wo.z <= 1e-4 {
            wo.z = 1e-4;
            wo = wo.normalize();
        }
        ShadingPoint {
            point,
            ng,
            frame,
            wo,
            material,
        }
    }
}

impl Scene {
    /// Assembles a scene and builds its BVH.
    pub fn new(
        name: &str,
        meshes: Vec<Mesh>,
        materials: Vec<Material>,
        camera: Camera,
    ) -> Result<Scene, SceneError> {
        for m in &meshes {
            if m.material >= materials.len() {
                return Err(SceneError::Unknown(format!(
                    "material {} of mesh {}",
                    m.material, m.name
                )));
            }
        }
        let accel = Accel::build(&meshes)?;
        let (mut lo, mut hi) = (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN));
        for t in meshes.iter().flat_map(|m| &m.triangles) {
            for p in t.p {
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        Ok(Scene {
            name: name.to_owned(),
            meshes,
            materials,
            camera,
            accel,
            extent: (hi - lo).length().max(1e-6),
        })
    }

    /// The ray-origin offset along the geometric normal.
    pub fn epsilon(&self) -> f64 {
        1e-5 * self.extent
    }

    /// A bundled scene by name (see [`BUNDLED_SCENES`]) at `width × height`.
    pub fn bundled(name: &str, width: usize, height: usize) -> Result<Scene, SceneError> {
        match name {
            "courtyard" => courtyard(width, height),
            "roofed_plane" => roofed_plane(width, height, 1.0, 0.5),
            _ => Err(SceneError::Unknown(name.to_owned())),
        }
    }

    /// One OBJ file on a diffuse ground plane, framed by the camera.
    pub fn from_obj(path: &Path, width: usize, height: usize) -> Result<Scene, SceneError> {
        let mut mesh = Mesh::load_obj(path, 1)?;
        let (mut lo, mut hi) = (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN));
        for t in &mesh.triangles {
            for p in t.p {
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        let size = (hi - lo).max_element().max(1e-6);
        // Normalise to unit size standing on z = 0.
        let c = DVec3::new(0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y), lo.z);
        for t in &mut mesh.triangles {
            for p in &mut t.p {
                *p = (*p - c) / size;
            }
        }
        let ground = shapes::quad("ground", DVec3::ZERO, (4.0, 4.0), 0)?;
        let materials = vec![
            Material {
                name: "ground".into(),
                brdf: Brdf::lambert(0.5)?,
            },
            Material {
                name: "object".into(),
                brdf: Brdf::lambert(0.7)?.plus(Brdf::microfacet(Distribution::Ggx, 0.3, 0.04)?),
            },
        ];
        let camera = Camera::look_at(
            DVec3::new(1.6, -2.2, 1.3),
            DVec3::new(0.0, 0.0, 0.35),
            40.0,
            width,
            height,
        );
        Scene::new(&mesh.name.clone(), vec![ground, mesh], materials, camera)
    }

    /// Traces the primary rays (not counted as shading rays) and checks the camera.
    pub fn primary(&self) -> Result<Primary, SceneError> {
        let cam = &self.camera;
        let mut back = 0usize;
        let mut hits = 0usize;
        let mut out = Vec::with_capacity(cam.width * cam.height);
        for y in 0..cam.height {
            for x in 0..cam.width {
                let d = cam.ray_dir(x, y);
                match self.accel.closest(cam.eye, d, 0.0) {
                    None => out.push(Pixel::Background(d)),
                    Some(h) => {
                        hits += 1;
                        if h.ng.dot(d) > 0.0 {
                            back += 1;
                        }
                        out.push(Pixel::Surface(ShadingPoint::from_hit(
                            h.point, h.ng, h.ns, d, h.material,
                        )));
                    }
                }
            }
        }
        if hits > 0 && back * 2 > hits && hits * 2 > out.len() {
            return Err(SceneError::CameraInside {
                back_facing: back as f64 / hits as f64,
            });
        }
        Ok(Primary {
            width: cam.width,
            height: cam.height,
            pixels: out,
        })
    }

    /// Writes every mesh as OBJ into `dir` (to bundle procedural geometry).
    pub fn write_objs(&self, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir)?;
        let mut files = Vec::new();
        for m in &self.meshes {
            let p = dir.join(format!("{}.obj", m.name));
            std::fs::write(&p, m.to_obj())?;
            files.push(p);
        }
        Ok(files)
    }
}

/// The default scene: a courtyard (two walls blocking part of the sky) with a glossy metal
/// sphere, a plastic torus (Lambert + Phong) and a diffuse box on a diffuse ground: contact
/// shadows, self-occlusion (torus) and interreflection.
fn courtyard(width: usize, height: usize) -> Result<Scene, SceneError> {
    let materials = vec![
        Material {
            name: "ground (Lambert 0.5)".into(),
            brdf: Brdf::lambert(0.5)?,
        },
        Material {
            name: "walls (Lambert 0.7)".into(),
            brdf: Brdf::lambert(0.7)?,
        },
        Material {
            name: "sphere (GGX α 0.25, f0 0.8)".into(),
            brdf: Brdf::microfacet(Distribution::Ggx, 0.25, 0.8)?,
        },
        Material {
            name: "torus (Lambert 0.4 + Phong 40)".into(),
            brdf: Brdf::lambert(0.4)?.plus(Brdf::phong(40.0, 0.4)?),
        },
    ];
    let meshes = vec![
        shapes::quad("ground", DVec3::ZERO, (6.0, 6.0), 0)?,
        shapes::cuboid(
            "wall_back",
            DVec3::new(-2.5, 1.2, 0.0),
            DVec3::new(2.5, 1.5, 1.6),
            1,
        )?,
        shapes::cuboid(
            "wall_side",
            DVec3::new(-2.5, -2.0, 0.0),
            DVec3::new(-2.2, 1.2, 1.6),
            1,
        )?,
        shapes::cuboid(
            "box",
            DVec3::new(-1.6, 0.1, 0.0),
            DVec3::new(-0.9, 0.8, 0.7),
            1,
        )?,
        shapes::sphere("sphere", DVec3::new(0.0, 0.2, 0.5), 0.5, 24, 48, 2)?,
        shapes::torus(
            "torus",
            DVec3::new(1.15, -0.4, 0.16),
            0.42,
            0.16,
            (48, 16),
            3,
        )?,
    ];
    let camera = Camera::look_at(
        DVec3::new(1.2, -4.2, 2.1),
        DVec3::new(-0.2, 0.2, 0.35),
        42.0,
        width,
        height,
    );
    Scene::new("courtyard", meshes, materials, camera)
}

/// The closed-form test scene: a Lambertian plane (albedo `albedo`) under a black square roof of
/// half-width `half` at height `h`, seen from above one edge.
pub fn roofed_plane(width: usize, height: usize, half: f64, h: f64) -> Result<Scene, SceneError> {
    let materials = vec![
        Material {
            name: "plane".into(),
            brdf: Brdf::lambert(0.8)?,
        },
        Material {
            name: "roof (black)".into(),
            brdf: Brdf::lambert(0.0)?,
        },
    ];
    let meshes = vec![
        shapes::quad("plane", DVec3::ZERO, (3.0, 3.0), 0)?,
        shapes::quad("roof", DVec3::new(0.0, 0.0, h), (half, half), 1)?,
    ];
    let camera = Camera::look_at(
        DVec3::new(0.0, -2.6, 0.35 * h),
        DVec3::new(0.0, 0.0, 0.0),
        50.0,
        width,
        height,
    );
    Scene::new("roofed_plane", meshes, materials, camera)
}

//! The test scene: a pinhole camera looking at a row of spheres lit only by
//! the environment map (no occlusion, no interreflection — the integrand of
//! every shading point is `L(ω) · p(ω)` over the sphere of directions, with
//! p = BRDF × clamped cosine vanishing below the surface).
//!
//! Default scene ([`Scene::default_scene`]), left to right on screen:
//!
//! | sphere | material |
//! |---|---|
//! | 0 | diffuse, albedo 0.8 |
//! | 1 | glossy, λ = 20, albedo 0.8 |
//! | 2 | glossy, λ = 150, albedo 0.8 |
//! | 3 | glossy, λ = 1000, albedo 0.8 |
//!
//! Glossy p(ω) = albedo · λ/(2π(1−e^{−2λ})) · exp(λ(ω·r − 1)) · max(0, n·ω)
//! (a normalised vMF lobe about the mirror direction r of the view, times the
//! clamped cosine); diffuse p(ω) = albedo/π · max(0, n·ω).

use glam::DVec3;
use std::f64::consts::{FRAC_1_PI, PI, TAU};

/// Bump when the default scene changes (part of the reference cache key).
pub const SCENE_VERSION: u32 = 1;

/// Default image size (width × height).
pub const DEFAULT_WIDTH: usize = 320;
/// Default image height.
pub const DEFAULT_HEIGHT: usize = 160;

/// Glossy sharpnesses (vMF concentration λ) of the default scene's spheres 1–3.
pub const DEFAULT_SHARPNESSES: [f64; 3] = [20.0, 150.0, 1000.0];
/// Albedo of every default-scene material.
pub const DEFAULT_ALBEDO: f64 = 0.8;
/// Azimuth φ (degrees, world frame) the default camera looks toward.
pub const DEFAULT_VIEW_AZIMUTH_DEG: f64 = 225.0;

/// Orthonormal tangents (t, b) with (t, b, n) right-handed, for unit `n`
/// (Duff et al. 2017, branchless).
pub fn onb(n: DVec3) -> (DVec3, DVec3) {
    let sign = 1f64.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        DVec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        DVec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// Mirror of `v` (pointing away from the surface) about unit normal `n`.
pub fn reflect(v: DVec3, n: DVec3) -> DVec3 {
    2.0 * n.dot(v) * n - v
}

/// Normalisation λ/(2π(1 − e^{−2λ})) of the vMF lobe exp(λ(ω·r − 1)).
pub fn vmf_normalization(lambda: f64) -> f64 {
    normalization_from(lambda, (-2.0 * lambda).exp_m1())
}

/// [`vmf_normalization`] with `expm1(−2λ)` given.
fn normalization_from(lambda: f64, expm1: f64) -> f64 {
    if lambda < 1e-8 {
        return 1.0 / (4.0 * PI);
    }
    lambda / (TAU * -expm1)
}

/// Normalised vMF density about unit `r` with concentration λ (∫ = 1 over S²).
pub fn vmf_pdf(r: DVec3, lambda: f64, w: DVec3) -> f64 {
    vmf_normalization(lambda) * (lambda * (w.dot(r) - 1.0)).exp()
}

/// Exact vMF sampling about unit `r`: 1 − ω·r = −ln(u₀ + (1 − u₀)e^{−2λ})/λ,
/// evaluated as −ln_1p((1 − u₀)·expm1(−2λ))/λ (stable for large λ), azimuth
/// 2πu₁. Returns (ω, pdf w.r.t. solid angle).
pub fn sample_lobe(r: DVec3, lambda: f64, u: [f64; 2]) -> (DVec3, f64) {
    assert!(lambda > 0.0, "vMF sharpness must be > 0");
    let expm1 = (-2.0 * lambda).exp_m1();
    sample_vmf(r, lambda, expm1, normalization_from(lambda, expm1), u)
}

/// [`sample_lobe`] with `expm1(−2λ)` and the normalisation given.
fn sample_vmf(r: DVec3, lambda: f64, expm1: f64, norm: f64, u: [f64; 2]) -> (DVec3, f64) {
    let t = (-((1.0 - u[0]) * expm1).ln_1p() / lambda).clamp(0.0, 2.0);
    let cos = 1.0 - t;
    let sin = (t * (2.0 - t)).max(0.0).sqrt();
    let (t1, t2) = onb(r);
    let (sp, cp) = (TAU * u[1]).sin_cos();
    let w = (t1 * cp + t2 * sp) * sin + r * cos;
    (w, norm * (-lambda * t).exp())
}

/// Cosine-weighted hemisphere sampling about unit `n`: (ω, cos θ/π).
pub fn sample_cosine(n: DVec3, u: [f64; 2]) -> (DVec3, f64) {
    let r = u[0].sqrt();
    let z = (1.0 - u[0]).max(0.0).sqrt();
    let (sp, cp) = (TAU * u[1]).sin_cos();
    let (t1, t2) = onb(n);
    let w = t1 * (r * cp) + t2 * (r * sp) + n * z;
    (w, z * FRAC_1_PI)
}

/// Density of [`sample_cosine`]: max(0, n·ω)/π.
pub fn cosine_pdf(n: DVec3, w: DVec3) -> f64 {
    n.dot(w).max(0.0) * FRAC_1_PI
}

/// A material: the known factor p(ω) = BRDF × clamped cosine of the
/// illumination integral ∫ L(ω) p(ω) dω.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MaterialKind {
    /// Lambertian: p(ω) = albedo/π · max(0, n·ω).
    Diffuse {
        /// Reflectance in [0, 1].
        albedo: f64,
    },
    /// vMF/SG lobe about the mirror direction r:
    /// p(ω) = albedo · vmf(ω; r, λ) · max(0, n·ω).
    Glossy {
        /// vMF concentration λ (lobe width ≈ 1/√λ rad).
        sharpness: f64,
        /// Scale of the normalised lobe.
        albedo: f64,
    },
}

impl MaterialKind {
    /// The material at one shading point (unit normal `n`, mirror direction `r`), with the
    /// constants of p and of its sampling density computed once: what a renderer evaluates per
    /// sample.
    pub fn at(&self, n: DVec3, r: DVec3) -> PointMaterial {
        let lobe = match *self {
            Self::Diffuse { albedo } => PointLobe::Cosine {
                scale: albedo * FRAC_1_PI,
            },
            Self::Glossy { sharpness, albedo } => {
                let expm1 = (-2.0 * sharpness).exp_m1();
                PointLobe::Vmf {
                    sharpness,
                    expm1,
                    norm: normalization_from(sharpness, expm1),
                    albedo,
                }
            }
        };
        PointMaterial { n, r, lobe }
    }

    /// p(ω) for unit normal `n`, mirror direction `r` and incident `w`
    /// ([`PointMaterial::density`]).
    pub fn density(&self, n: DVec3, r: DVec3, w: DVec3) -> f64 {
        self.at(n, r).density(w)
    }

    /// Draws ω from the material's sampling strategy ([`PointMaterial::sample`]).
    pub fn sample(&self, n: DVec3, r: DVec3, u: [f64; 2]) -> (DVec3, f64) {
        self.at(n, r).sample(u)
    }

    /// Density of [`Self::sample`] at ω ([`PointMaterial::sample_pdf`]).
    pub fn sample_pdf(&self, n: DVec3, r: DVec3, w: DVec3) -> f64 {
        self.at(n, r).sample_pdf(w)
    }

    /// Albedo parameter.
    pub fn albedo(&self) -> f64 {
        match *self {
            Self::Diffuse { albedo } | Self::Glossy { albedo, .. } => albedo,
        }
    }

    /// vMF sharpness λ, `None` for diffuse.
    pub fn sharpness(&self) -> Option<f64> {
        match *self {
            Self::Diffuse { .. } => None,
            Self::Glossy { sharpness, .. } => Some(sharpness),
        }
    }

    /// Short label, e.g. `diffuse` or `glossy_l150`.
    pub fn label(&self) -> String {
        match *self {
            Self::Diffuse { .. } => "diffuse".to_owned(),
            Self::Glossy { sharpness, .. } => format!("glossy_l{sharpness}"),
        }
    }
}

/// A material at one shading point ([`MaterialKind::at`]): p(ω), its sampling strategy and the
/// strategy's pdf, with the lobe's normalisation computed once instead of per evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointMaterial {
    n: DVec3,
    r: DVec3,
    lobe: PointLobe,
}

/// The lobe of a [`PointMaterial`].
#[derive(Clone, Copy, Debug, PartialEq)]
enum PointLobe {
    /// p = scale · max(0, n·ω) (scale = albedo/π).
    Cosine { scale: f64 },
    /// p = albedo · norm · exp(λ(ω·r − 1)) · max(0, n·ω) (norm: the vMF's normalisation).
    Vmf {
        sharpness: f64,
        expm1: f64,
        norm: f64,
        albedo: f64,
    },
}

impl PointMaterial {
    /// p(ω) = BRDF × clamped cosine at incident unit `w` (0 below the surface).
    #[inline]
    pub fn density(&self, w: DVec3) -> f64 {
        let cos = self.n.dot(w);
        if cos <= 0.0 {
            return 0.0;
        }
        match self.lobe {
            PointLobe::Cosine { scale } => scale * cos,
            PointLobe::Vmf {
                sharpness,
                norm,
                albedo,
                ..
            } => albedo * (norm * (sharpness * (w.dot(self.r) - 1.0)).exp()) * cos,
        }
    }

    /// An upper bound of [`density`](Self::density) on the ball `{ω : |ω − c| ≤ r}` of unit
    /// directions (`|u·ω − u·c| ≤ r` for every unit `u`): `max(0, n·c + r)` times the lobe at
    /// `min(1, r_mirror·c + r)` (for `LightClusters::integrate_budgeted`).
    #[inline]
    pub fn sup_in_ball(&self, c: DVec3, r: f64) -> f64 {
        let cos = self.n.dot(c) + r;
        if cos <= 0.0 {
            return 0.0;
        }
        match self.lobe {
            PointLobe::Cosine { scale } => scale * cos.min(1.0),
            PointLobe::Vmf {
                sharpness,
                norm,
                albedo,
                ..
            } => {
                let t = (c.dot(self.r) + r).min(1.0);
                albedo * (norm * (sharpness * (t - 1.0)).exp()) * cos.min(1.0)
            }
        }
    }

    /// Draws ω from the material's sampling strategy (cosine for diffuse, the vMF lobe about r
    /// for glossy); returns (ω, strategy pdf). Glossy samples may fall below the surface, where
    /// [`density`](Self::density) is 0.
    pub fn sample(&self, u: [f64; 2]) -> (DVec3, f64) {
        match self.lobe {
            PointLobe::Cosine { .. } => sample_cosine(self.n, u),
            PointLobe::Vmf {
                sharpness,
                expm1,
                norm,
                ..
            } => {
                assert!(sharpness > 0.0, "vMF sharpness must be > 0");
                sample_vmf(self.r, sharpness, expm1, norm, u)
            }
        }
    }

    /// Density of [`sample`](Self::sample) at ω.
    #[inline]
    pub fn sample_pdf(&self, w: DVec3) -> f64 {
        match self.lobe {
            PointLobe::Cosine { .. } => cosine_pdf(self.n, w),
            PointLobe::Vmf {
                sharpness, norm, ..
            } => norm * (sharpness * (w.dot(self.r) - 1.0)).exp(),
        }
    }
}

/// Pinhole camera; pixel (x, y) with y = 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Eye position.
    pub position: DVec3,
    /// Point the optical axis passes through.
    pub look_at: DVec3,
    /// Approximate up vector (world +z by default).
    pub up: DVec3,
    /// Vertical field of view in degrees.
    pub vfov_deg: f64,
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

impl Camera {
    /// Unit ray direction through image position (px, py) ∈ [0, W) × [0, H)
    /// (pixel centres are at +0.5).
    pub fn ray_dir(&self, px: f64, py: f64) -> DVec3 {
        let forward = (self.look_at - self.position).normalize();
        let right = forward.cross(self.up).normalize();
        let up = right.cross(forward);
        let tan_half = (0.5 * self.vfov_deg.to_radians()).tan();
        let aspect = self.width as f64 / self.height as f64;
        let sx = (2.0 * px / self.width as f64 - 1.0) * tan_half * aspect;
        let sy = (1.0 - 2.0 * py / self.height as f64) * tan_half;
        (forward + right * sx + up * sy).normalize()
    }
}

/// A sphere referencing a material by index.
#[derive(Clone, Debug, PartialEq)]
pub struct Sphere {
    /// Centre.
    pub center: DVec3,
    /// Radius (> 0).
    pub radius: f64,
    /// Index into [`Scene::materials`].
    pub material: usize,
}

impl Sphere {
    /// Nearest hit distance t > `t_min` along the ray o + t·d (unit d).
    pub fn intersect(&self, origin: DVec3, dir: DVec3, t_min: f64) -> Option<f64> {
        let oc = origin - self.center;
        let b = oc.dot(dir);
        let c = oc.length_squared() - self.radius * self.radius;
        let disc = b * b - c;
        if disc < 0.0 {
            return None;
        }
        let s = disc.sqrt();
        [-b - s, -b + s].into_iter().find(|&t| t > t_min)
    }
}

/// Everything the illumination integral of one pixel needs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    /// Hit point (world).
    pub position: DVec3,
    /// Unit outward surface normal.
    pub normal: DVec3,
    /// Unit direction from the hit point toward the camera.
    pub view: DVec3,
    /// Index into [`Scene::materials`].
    pub material_index: usize,
}

impl Shading {
    /// Mirror direction r of the view about the normal (axis of glossy lobes).
    pub fn mirror(&self) -> DVec3 {
        reflect(self.view, self.normal)
    }
}

/// What a camera ray sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pixel {
    /// The ray escapes; radiance is the map in direction `dir`.
    Background {
        /// Unit ray direction.
        dir: DVec3,
    },
    /// The ray hits a sphere.
    Surface(Shading),
}

/// The traced primary hits of an image, row-major, y = 0 at the top.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// `width * height` entries.
    pub pixels: Vec<Pixel>,
}

impl Frame {
    /// `true` where the pixel is a surface hit.
    pub fn surface_mask(&self) -> Vec<bool> {
        self.pixels
            .iter()
            .map(|p| matches!(p, Pixel::Surface(_)))
            .collect()
    }

    /// Number of surface pixels.
    pub fn surface_count(&self) -> usize {
        self.surface_mask().iter().filter(|&&b| b).count()
    }

    /// Shading record of pixel (x, y), if it is a surface hit.
    pub fn shading(&self, x: usize, y: usize) -> Option<&Shading> {
        match &self.pixels[y * self.width + x] {
            Pixel::Surface(s) => Some(s),
            Pixel::Background { .. } => None,
        }
    }
}

/// Camera + spheres + materials.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The camera (its width/height define the image size).
    pub camera: Camera,
    /// The spheres.
    pub spheres: Vec<Sphere>,
    /// Materials referenced by the spheres.
    pub materials: Vec<MaterialKind>,
}

impl Scene {
    /// Four unit spheres in a row (diffuse, then glossy λ = 20, 150, 1000, all
    /// albedo 0.8; centres 2.1 apart, on z = 0), seen from 11 units away and
    /// 1.2 up, 24° vertical fov; the camera looks horizontally toward world
    /// azimuth [`DEFAULT_VIEW_AZIMUTH_DEG`] (225°, toward the tall buildings of
    /// the default map). Sphere 0 is leftmost on screen.
    pub fn default_scene(width: usize, height: usize) -> Self {
        Self::row_of_spheres(width, height, DEFAULT_VIEW_AZIMUTH_DEG)
    }

    /// The default layout looking toward world azimuth `view_azimuth_deg`.
    pub fn row_of_spheres(width: usize, height: usize, view_azimuth_deg: f64) -> Self {
        let psi = view_azimuth_deg.to_radians();
        let forward = DVec3::new(psi.cos(), psi.sin(), 0.0);
        let right = DVec3::new(psi.sin(), -psi.cos(), 0.0);
        let mut materials = vec![MaterialKind::Diffuse {
            albedo: DEFAULT_ALBEDO,
        }];
        materials.extend(DEFAULT_SHARPNESSES.iter().map(|&s| MaterialKind::Glossy {
            sharpness: s,
            albedo: DEFAULT_ALBEDO,
        }));
        let spheres = [-3.15, -1.05, 1.05, 3.15]
            .iter()
            .enumerate()
            .map(|(k, &x)| Sphere {
                center: right * x,
                radius: 1.0,
                material: k,
            })
            .collect();
        Self {
            camera: Camera {
                position: -11.0 * forward + DVec3::new(0.0, 0.0, 1.2),
                look_at: DVec3::new(0.0, 0.0, 0.2),
                up: DVec3::Z,
                vfov_deg: 24.0,
                width,
                height,
            },
            spheres,
            materials,
        }
    }

    /// Nearest sphere hit: (t, sphere index).
    pub fn intersect(&self, origin: DVec3, dir: DVec3) -> Option<(f64, usize)> {
        self.spheres
            .iter()
            .enumerate()
            .filter_map(|(k, s)| s.intersect(origin, dir, 1e-9).map(|t| (t, k)))
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// Traces one primary ray through each pixel centre.
    pub fn trace(&self) -> Frame {
        let cam = &self.camera;
        let mut pixels = Vec::with_capacity(cam.width * cam.height);
        for y in 0..cam.height {
            for x in 0..cam.width {
                let dir = cam.ray_dir(x as f64 + 0.5, y as f64 + 0.5);
                pixels.push(match self.intersect(cam.position, dir) {
                    None => Pixel::Background { dir },
                    Some((t, k)) => {
                        let s = &self.spheres[k];
                        let position = cam.position + dir * t;
                        Pixel::Surface(Shading {
                            position,
                            normal: ((position - s.center) / s.radius).normalize(),
                            view: -dir,
                            material_index: s.material,
                        })
                    }
                });
            }
        }
        Frame {
            width: cam.width,
            height: cam.height,
            pixels,
        }
    }

    /// Material of a shading record.
    pub fn material(&self, s: &Shading) -> &MaterialKind {
        &self.materials[s.material_index]
    }

    /// 64-bit hash of the full scene description and [`SCENE_VERSION`].
    pub fn fingerprint(&self) -> u64 {
        super::rng::fnv1a64(format!("v{SCENE_VERSION}|{self:?}").as_bytes())
    }
}

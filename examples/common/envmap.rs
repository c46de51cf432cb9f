//! Equirectangular (lat-long) HDR environment maps.
//!
//! Layout (see `SOURCES.md`): row 0 is the zenith, pixel (i, j) has its centre
//! at θ = (i + ½)π/H, φ = (j + ½)2π/W. World frame is z-up:
//! `dir = (sinθ cosφ, sinθ sinφ, cosθ)`, i.e. φ = atan2(y, x) wrapped to
//! [0, 2π) and φ = 0 is the +x axis. Texture coordinates are u = φ/2π
//! (column) and v = θ/π (row), both in [0, 1].

use glam::DVec3;
use std::f64::consts::{PI, TAU};
use std::io;
use std::path::{Path, PathBuf};

/// File name of the map used when none is given.
pub const DEFAULT_MAP_FILE: &str = "potsdamer_platz_1k.hdr";

/// Environment variable naming an extra directory searched by [`resolve_map`].
pub const MAP_DIR_ENV: &str = "ADAPTIVE_BMC_ENVMAP_DIR";

/// Relative luminance of linear RGB (Rec. 709 / sRGB primaries).
pub fn luminance(c: DVec3) -> f64 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

/// (θ, φ) of a (not necessarily unit) direction; θ ∈ [0, π], φ ∈ [0, 2π).
pub fn dir_to_theta_phi(dir: DVec3) -> (f64, f64) {
    let rho = dir.x.hypot(dir.y);
    let theta = rho.atan2(dir.z);
    let mut phi = dir.y.atan2(dir.x);
    if phi < 0.0 {
        phi += TAU;
    }
    if phi >= TAU {
        phi = 0.0;
    }
    (theta, phi)
}

/// Unit direction of polar angle θ (from +z) and azimuth φ (from +x toward +y).
pub fn theta_phi_to_dir(theta: f64, phi: f64) -> DVec3 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    DVec3::new(st * cp, st * sp, ct)
}

/// Texture coordinates (u = φ/2π ∈ [0, 1), v = θ/π ∈ [0, 1]) of a direction.
pub fn dir_to_uv(dir: DVec3) -> (f64, f64) {
    let (theta, phi) = dir_to_theta_phi(dir);
    ((phi / TAU).min(1.0 - f64::EPSILON / 2.0), theta / PI)
}

/// Unit direction of texture coordinates (u, v); inverse of [`dir_to_uv`].
pub fn uv_to_dir(u: f64, v: f64) -> DVec3 {
    theta_phi_to_dir(v * PI, u * TAU)
}

/// An equirectangular RGB radiance map, row-major, row 0 = zenith.
#[derive(Clone, Debug)]
pub struct EnvMap {
    /// Short name used in tables and cache keys (the file stem for loaded maps).
    pub name: String,
    /// Number of columns (azimuth samples).
    pub width: usize,
    /// Number of rows (polar samples).
    pub height: usize,
    /// `width * height` linear RGB texels, all channels ≥ 0.
    pub texels: Vec<[f32; 3]>,
}

impl EnvMap {
    /// Loads a `.hdr` or `.exr` map with `image`; negative channel values (DWAB
    /// ringing) are clamped to 0 and non-finite ones replaced by 0.
    pub fn load(path: impl AsRef<Path>) -> io::Result<Self> {
        let path = path.as_ref();
        let img = image::open(path)
            .map_err(|e| io::Error::other(format!("cannot read {}: {e}", path.display())))?
            .into_rgb32f();
        let (width, height) = (img.width() as usize, img.height() as usize);
        let texels = img
            .pixels()
            .map(|p| p.0.map(|c| if c.is_finite() { c.max(0.0) } else { 0.0 }))
            .collect();
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "envmap".to_owned());
        Ok(Self {
            name,
            width,
            height,
            texels,
        })
    }

    /// A synthetic map with texel `f(row, col)` (negative values clamped to 0).
    pub fn from_fn(
        width: usize,
        height: usize,
        mut f: impl FnMut(usize, usize) -> [f32; 3],
    ) -> Self {
        assert!(width > 0 && height > 0, "empty environment map");
        let mut texels = Vec::with_capacity(width * height);
        for i in 0..height {
            for j in 0..width {
                texels.push(f(i, j).map(|c| c.max(0.0)));
            }
        }
        Self {
            name: format!("synthetic_{width}x{height}"),
            width,
            height,
            texels,
        }
    }

    /// A synthetic map whose texels are `f(direction of the pixel centre)`.
    pub fn from_dir_fn(width: usize, height: usize, mut f: impl FnMut(DVec3) -> DVec3) -> Self {
        let mut m = Self::from_fn(width, height, |_, _| [0.0; 3]);
        for i in 0..height {
            for j in 0..width {
                let c = f(m.pixel_center_dir(i, j));
                m.texels[i * width + j] = [c.x as f32, c.y as f32, c.z as f32].map(|c| c.max(0.0));
            }
        }
        m
    }

    /// A map of constant radiance `c` everywhere.
    pub fn constant(width: usize, height: usize, c: DVec3) -> Self {
        let mut m = Self::from_fn(width, height, |_, _| [c.x as f32, c.y as f32, c.z as f32]);
        m.name = format!("constant_{width}x{height}");
        m
    }

    /// Texel at row `i` (0 = zenith), column `j`.
    pub fn texel(&self, i: usize, j: usize) -> DVec3 {
        let t = self.texels[i * self.width + j];
        DVec3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]))
    }

    /// Direction of the centre of pixel (row `i`, column `j`).
    pub fn pixel_center_dir(&self, i: usize, j: usize) -> DVec3 {
        theta_phi_to_dir(
            (i as f64 + 0.5) * PI / self.height as f64,
            (j as f64 + 0.5) * TAU / self.width as f64,
        )
    }

    /// (row, column) of the pixel containing `dir`.
    pub fn pixel_of_dir(&self, dir: DVec3) -> (usize, usize) {
        let (u, v) = dir_to_uv(dir);
        self.pixel_of_uv(u, v)
    }

    /// (row, column) of the pixel containing texture coordinates (u, v).
    pub fn pixel_of_uv(&self, u: f64, v: f64) -> (usize, usize) {
        let i = ((v * self.height as f64) as usize).min(self.height - 1);
        let j = ((u * self.width as f64) as usize).min(self.width - 1);
        (i, j)
    }

    /// Radiance of the pixel containing `dir` (piecewise-constant map).
    pub fn lookup_nearest(&self, dir: DVec3) -> DVec3 {
        let (i, j) = self.pixel_of_dir(dir);
        self.texel(i, j)
    }

    /// Bilinearly interpolated radiance in direction `dir` (wraps in φ, clamps
    /// in θ). Returns the texel exactly at pixel centres.
    pub fn lookup(&self, dir: DVec3) -> DVec3 {
        let (u, v) = dir_to_uv(dir);
        self.lookup_uv(u, v)
    }

    /// Bilinear lookup at texture coordinates (u, v) ∈ [0, 1]².
    pub fn lookup_uv(&self, u: f64, v: f64) -> DVec3 {
        let (w, h) = (self.width as i64, self.height as i64);
        let x = u * w as f64 - 0.5;
        let y = v * h as f64 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let j0 = (x0 as i64).rem_euclid(w) as usize;
        let j1 = (x0 as i64 + 1).rem_euclid(w) as usize;
        let i0 = (y0 as i64).clamp(0, h - 1) as usize;
        let i1 = (y0 as i64 + 1).clamp(0, h - 1) as usize;
        let top = self.texel(i0, j0) * (1.0 - fx) + self.texel(i0, j1) * fx;
        let bottom = self.texel(i1, j0) * (1.0 - fx) + self.texel(i1, j1) * fx;
        top * (1.0 - fy) + bottom * fy
    }

    /// Exact solid angle of one pixel of row `i`: (2π/W)(cos θ₀ − cos θ₁).
    pub fn pixel_solid_angle(&self, i: usize) -> f64 {
        let h = self.height as f64;
        let c0 = (i as f64 * PI / h).cos();
        let c1 = ((i + 1) as f64 * PI / h).cos();
        TAU / self.width as f64 * (c0 - c1)
    }

    /// (1/4π)∫L dω of the piecewise-constant map (exact cell integration).
    pub fn mean_radiance(&self) -> DVec3 {
        let mut sum = DVec3::ZERO;
        for i in 0..self.height {
            let mut row = DVec3::ZERO;
            for j in 0..self.width {
                row += self.texel(i, j);
            }
            sum += row * self.pixel_solid_angle(i);
        }
        sum / (4.0 * PI)
    }

    /// Largest texel luminance.
    pub fn max_luminance(&self) -> f64 {
        (0..self.height)
            .flat_map(|i| (0..self.width).map(move |j| (i, j)))
            .map(|(i, j)| luminance(self.texel(i, j)))
            .fold(0.0, f64::max)
    }

    /// Box-filtered copy, `factor` × `factor` texels per output texel, each
    /// weighted by its solid angle (so ∫L dω is preserved). The dimensions must
    /// be divisible by `factor`. The name gets a `_dsN` suffix.
    pub fn downsample(&self, factor: usize) -> Self {
        assert!(factor >= 1, "downsample factor must be ≥ 1");
        assert!(
            self.width.is_multiple_of(factor) && self.height.is_multiple_of(factor),
            "map size {}×{} not divisible by {factor}",
            self.width,
            self.height
        );
        if factor == 1 {
            return self.clone();
        }
        let (w, h) = (self.width / factor, self.height / factor);
        let mut texels = Vec::with_capacity(w * h);
        for i in 0..h {
            for j in 0..w {
                let mut sum = DVec3::ZERO;
                let mut wsum = 0.0;
                for di in 0..factor {
                    let row = i * factor + di;
                    let weight = self.pixel_solid_angle(row);
                    for dj in 0..factor {
                        sum += self.texel(row, j * factor + dj) * weight;
                    }
                    wsum += weight * factor as f64;
                }
                let c = sum / wsum;
                texels.push([c.x as f32, c.y as f32, c.z as f32]);
            }
        }
        Self {
            name: format!("{}_ds{factor}", self.name),
            width: w,
            height: h,
            texels,
        }
    }

    /// A 64-bit content hash (dimensions + texel bits), for cache keys.
    pub fn content_hash(&self) -> u64 {
        let mut bytes = Vec::with_capacity(16 + self.texels.len() * 12);
        bytes.extend_from_slice(&(self.width as u64).to_le_bytes());
        bytes.extend_from_slice(&(self.height as u64).to_le_bytes());
        for t in &self.texels {
            for c in t {
                bytes.extend_from_slice(&c.to_le_bytes());
            }
        }
        super::rng::fnv1a64(&bytes)
    }
}

/// Directory of the maps bundled with the crate (`assets/envmaps`).
pub fn bundled_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("assets")
        .join("envmaps")
}

/// Finds a map given a path or a bare file name: tries the path as given,
/// then `$ADAPTIVE_BMC_ENVMAP_DIR/<name>`, then `assets/envmaps/<name>`.
/// A name without extension also tries `.hdr` and `.exr`.
pub fn resolve_map(name_or_path: &str) -> Option<PathBuf> {
    let given = PathBuf::from(name_or_path);
    if given.is_file() {
        return Some(given);
    }
    let mut dirs = Vec::new();
    if let Some(d) = std::env::var_os(MAP_DIR_ENV) {
        dirs.push(PathBuf::from(d));
    }
    dirs.push(bundled_dir());
    let names = if given.extension().is_some() {
        vec![name_or_path.to_owned()]
    } else {
        vec![
            name_or_path.to_owned(),
            format!("{name_or_path}.hdr"),
            format!("{name_or_path}.exr"),
        ]
    };
    dirs.iter()
        .flat_map(|d| names.iter().map(move |n| d.join(n)))
        .find(|p| p.is_file())
}

/// Loads a map by path or name (see [`resolve_map`]).
pub fn load_map(name_or_path: &str) -> io::Result<EnvMap> {
    let path = resolve_map(name_or_path).ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::NotFound,
            format!(
                "environment map {name_or_path:?} not found (tried as a path, in ${MAP_DIR_ENV} and in {})",
                bundled_dir().display()
            ),
        )
    })?;
    EnvMap::load(path)
}

/// The bundled default map, `assets/envmaps/potsdamer_platz_1k.hdr`.
pub fn default_map() -> io::Result<EnvMap> {
    EnvMap::load(bundled_dir().join(DEFAULT_MAP_FILE))
}

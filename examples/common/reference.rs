//! Reference renders by multiple importance sampling (MIS).
//!
//! Per surface pixel, `spp` directions are drawn in `replicates` independent
//! replicates (default 8 × 512). Within a replicate, half the samples come
//! from the environment-map sampler ([`EnvSampler`]: bilinear-mean luminance,
//! 10% uniform floor) and half from the material (cosine for diffuse, vMF lobe
//! for glossy), each set jittered-stratified in its [0, 1)² sample domain.
//! They are combined with the power heuristic (β = 2) in the multi-sample MIS
//! estimator F = Σ_k (1/n_k) Σ_i w_k(x_ki) f(x_ki) p(x_ki) / pdf_k(x_ki), with
//! f = bilinear map radiance and p = [`MaterialKind::density`] — unbiased for
//! ∫ f p dω, since every stratified sample is marginally distributed as its
//! strategy. The pixel value is the mean of the replicates and its standard
//! error the replicates' standard deviation / √R, per channel: an honest
//! (unbiased-variance) error estimate that still credits the stratification.
//!
//! Randomness is `rand_xoshiro`'s SplitMix64 seeded per pixel, so renders are deterministic.
//! Background pixels are the map lookup in the ray direction (error 0).

use super::envmap::{dir_to_uv, EnvMap};
use super::envsampling::EnvSampler;
use super::hdrimage::HdrImage;
use super::metrics::in_mask;
use super::render::par_pixels;
use super::rng::{fnv1a64, pixel_rng, PixelRng};
use super::scene::{Frame, MaterialKind, Pixel, Scene, Shading};
use glam::DVec3;
use rand::Rng;
use std::io;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Bump when the estimator or the cache layout changes.
pub const REFERENCE_FORMAT_VERSION: u32 = 4;
/// Default samples per surface pixel.
pub const DEFAULT_REFERENCE_SPP: usize = 4096;
/// Default number of independent replicates per pixel.
pub const DEFAULT_REPLICATES: usize = 8;
const MAGIC: &[u8; 8] = b"ABMCREF\0";

/// Parameters of a reference render (all part of the cache key).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReferenceParams {
    /// Samples per surface pixel (split evenly between the two strategies).
    pub spp: usize,
    /// Independent replicates the samples are split into (≥ 2 for the
    /// replicate-based standard error; `spp / 2` = plain i.i.d. sampling).
    pub replicates: usize,
    /// Base seed; pixel k uses `hash_seed(seed, k)`.
    pub seed: u64,
    /// Uniform-sphere mixture weight of the env-map sampler.
    pub uniform_fraction: f64,
}

impl Default for ReferenceParams {
    fn default() -> Self {
        Self {
            spp: DEFAULT_REFERENCE_SPP,
            replicates: DEFAULT_REPLICATES,
            seed: 0x0AB3_C5EE_D000_0001,
            uniform_fraction: super::envsampling::DEFAULT_UNIFORM_FRACTION,
        }
    }
}

/// A reference image with its per-pixel standard error.
#[derive(Clone, Debug)]
pub struct Reference {
    /// MIS estimate per pixel (background pixels: the map lookup).
    pub radiance: HdrImage,
    /// Estimated standard error per pixel and channel (0 on background).
    pub stderr: HdrImage,
    /// Samples per surface pixel.
    pub spp: usize,
    /// Wall-clock seconds of the render (as stored when loaded from cache).
    pub seconds: f64,
    /// Whether this was read from the cache file.
    pub from_cache: bool,
}

impl Reference {
    /// RMS over pixels (and channels) of the per-pixel standard error,
    /// restricted to `mask` if given — compare with the RMSE of the methods.
    pub fn rms_stderr(&self, mask: Option<&[bool]>) -> f64 {
        let mut sum = 0.0;
        let mut count = 0usize;
        for (k, se) in self.stderr.pixels.iter().enumerate() {
            if in_mask(mask, k) {
                sum += se.length_squared();
                count += 3;
            }
        }
        if count == 0 {
            0.0
        } else {
            (sum / count as f64).sqrt()
        }
    }
}

/// One pixel's MIS estimate and its standard error (per channel).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MisEstimate {
    /// Estimate of ∫ L(ω) p(ω) dω.
    pub mean: DVec3,
    /// Estimated standard error of `mean`.
    pub stderr: DVec3,
}

/// Grid (gx, gy) with gx·gy = n and gy the largest divisor of n ≤ √n.
pub fn grid_dims(n: usize) -> (usize, usize) {
    let mut gy = (n as f64).sqrt() as usize;
    while gy > 1 && !n.is_multiple_of(gy) {
        gy -= 1;
    }
    let gy = gy.max(1);
    (n / gy, gy)
}

/// `n` jittered-stratified points in [0, 1)² (one uniform point in each cell
/// of a [`grid_dims`] grid).
pub fn jittered_points(n: usize, rng: &mut PixelRng) -> Vec<[f64; 2]> {
    let (gx, gy) = grid_dims(n.max(1));
    let mut pts = Vec::with_capacity(n);
    for a in 0..gx {
        for b in 0..gy {
            pts.push([
                (a as f64 + rng.random::<f64>()) / gx as f64,
                (b as f64 + rng.random::<f64>()) / gy as f64,
            ]);
        }
    }
    pts.truncate(n);
    pts
}

/// One MIS estimate (power heuristic, β = 2) from `n_env` env-map and `n_mat`
/// material samples, each set jittered-stratified in its [0, 1)² domain.
/// Returns the estimate and its variance as if the samples were i.i.d.
/// (Σ_k Var[g_k]/n_k; an overestimate under stratification).
#[allow(clippy::too_many_arguments)]
pub fn mis_replicate(
    shading: &Shading,
    material: &MaterialKind,
    map: &EnvMap,
    sampler: &EnvSampler,
    n_env: usize,
    n_mat: usize,
    rng: &mut PixelRng,
) -> (DVec3, DVec3) {
    let m = material.at(shading.normal, shading.mirror());
    let (ne, nm) = (n_env as f64, n_mat as f64);
    let (mut sum_e, mut sq_e) = (DVec3::ZERO, DVec3::ZERO);
    if n_env > 0 {
        for u in jittered_points(n_env, rng) {
            let (w, pe, (tu, tv)) = sampler.sample_with_uv(u);
            let p = m.density(w);
            if p > 0.0 && pe > 0.0 {
                let ratio = nm * m.sample_pdf(w) / (ne * pe);
                let g = map.lookup_uv(tu, tv) * (p / pe / (1.0 + ratio * ratio));
                sum_e += g;
                sq_e += g * g;
            }
        }
    }
    let (mut sum_m, mut sq_m) = (DVec3::ZERO, DVec3::ZERO);
    if n_mat > 0 {
        for u in jittered_points(n_mat, rng) {
            let (w, pm) = m.sample(u);
            let p = m.density(w);
            if p > 0.0 && pm > 0.0 {
                let (tu, tv) = dir_to_uv(w);
                let ratio = ne * sampler.pdf_uv(tu, tv) / (nm * pm);
                let g = map.lookup_uv(tu, tv) * (p / pm / (1.0 + ratio * ratio));
                sum_m += g;
                sq_m += g * g;
            }
        }
    }
    let (mean_e, var_e) = mean_var(sum_e, sq_e, n_env);
    let (mean_m, var_m) = mean_var(sum_m, sq_m, n_mat);
    let mut var = DVec3::ZERO;
    if n_env > 0 {
        var += var_e / ne;
    }
    if n_mat > 0 {
        var += var_m / nm;
    }
    (mean_e + mean_m, var)
}

/// MIS estimate of ∫ L p dω at one shading point from `replicates`
/// independent replicates of `spp / replicates` samples each (split
/// ⌈½⌉ env-map / ⌊½⌋ material, jittered-stratified). The result is the mean
/// of the replicates; its standard error is the replicates' sample standard
/// deviation / √R (unbiased, valid despite the stratification). With one
/// replicate the i.i.d. formula of [`mis_replicate`] is used instead.
pub fn mis_estimate(
    shading: &Shading,
    material: &MaterialKind,
    map: &EnvMap,
    sampler: &EnvSampler,
    spp: usize,
    replicates: usize,
    rng: &mut PixelRng,
) -> MisEstimate {
    assert!(spp >= 1 && replicates >= 1, "need at least one sample");
    let per = (spp / replicates).max(1);
    let (n_env, n_mat) = (per - per / 2, per / 2);
    let mut values = Vec::with_capacity(replicates);
    let mut iid_var = DVec3::ZERO;
    for _ in 0..replicates {
        let (v, var) = mis_replicate(shading, material, map, sampler, n_env, n_mat, rng);
        values.push(v);
        iid_var = var;
    }
    let rf = replicates as f64;
    let mean = values.iter().copied().sum::<DVec3>() / rf;
    let var_of_mean = if replicates >= 2 {
        values
            .iter()
            .map(|v| (*v - mean) * (*v - mean))
            .sum::<DVec3>()
            / (rf * (rf - 1.0))
    } else {
        iid_var
    };
    let var_of_mean = var_of_mean.max(DVec3::ZERO);
    MisEstimate {
        mean,
        stderr: DVec3::new(
            var_of_mean.x.sqrt(),
            var_of_mean.y.sqrt(),
            var_of_mean.z.sqrt(),
        ),
    }
}

/// (mean, unbiased sample variance) from sums; zeros for n = 0.
fn mean_var(sum: DVec3, sq: DVec3, n: usize) -> (DVec3, DVec3) {
    if n == 0 {
        return (DVec3::ZERO, DVec3::ZERO);
    }
    let nf = n as f64;
    let mean = sum / nf;
    if n == 1 {
        return (mean, DVec3::ZERO);
    }
    let var = (sq / nf - mean * mean).max(DVec3::ZERO) * (nf / (nf - 1.0));
    (mean, var)
}

/// Renders the MIS reference of `frame` (traced from `scene`), in parallel
/// over rows; `label` names the progress bar (`None` = none).
pub fn render_reference(
    scene: &Scene,
    frame: &Frame,
    map: &EnvMap,
    params: &ReferenceParams,
    label: Option<&str>,
) -> Reference {
    let start = Instant::now();
    let sampler = EnvSampler::with_uniform_fraction(map, params.uniform_fraction);
    let values = par_pixels(frame.width, frame.height, label, |x, y| {
        let k = y * frame.width + x;
        match &frame.pixels[k] {
            Pixel::Background { dir } => (map.lookup(*dir), DVec3::ZERO),
            Pixel::Surface(s) => {
                let mut rng = pixel_rng(params.seed, k as u64);
                let e = mis_estimate(
                    s,
                    scene.material(s),
                    map,
                    &sampler,
                    params.spp,
                    params.replicates,
                    &mut rng,
                );
                (e.mean, e.stderr)
            }
        }
    });
    let (radiance, stderr): (Vec<DVec3>, Vec<DVec3>) = values.into_iter().unzip();
    Reference {
        radiance: HdrImage::from_pixels(frame.width, frame.height, radiance),
        stderr: HdrImage::from_pixels(frame.width, frame.height, stderr),
        spp: params.spp,
        seconds: start.elapsed().as_secs_f64(),
        from_cache: false,
    }
}

/// Cache key: hash of format version, scene fingerprint, map content, map
/// name and parameters.
pub fn cache_key(scene: &Scene, map: &EnvMap, params: &ReferenceParams) -> u64 {
    fnv1a64(
        format!(
            "{REFERENCE_FORMAT_VERSION}|{:016x}|{:016x}|{}|{params:?}",
            scene.fingerprint(),
            map.content_hash(),
            map.name
        )
        .as_bytes(),
    )
}

/// Cache file name, e.g.
/// `reference_potsdamer_platz_1k_320x160_4096spp_s1_<key>.bin`.
pub fn cache_file_name(scene: &Scene, map: &EnvMap, params: &ReferenceParams) -> String {
    format!(
        "reference_{}_{}x{}_{}spp_s{}_{:016x}.bin",
        map.name,
        scene.camera.width,
        scene.camera.height,
        params.spp,
        super::scene::SCENE_VERSION,
        cache_key(scene, map, params)
    )
}

/// Loads the reference from `out_dir` if a matching cache file exists,
/// otherwise renders it (with a progress bar) and writes the cache file.
/// Returns the reference and the cache file path.
pub fn load_or_render(
    out_dir: &Path,
    scene: &Scene,
    frame: &Frame,
    map: &EnvMap,
    params: &ReferenceParams,
) -> io::Result<(Reference, PathBuf)> {
    let path = out_dir.join(cache_file_name(scene, map, params));
    let key = cache_key(scene, map, params);
    if let Ok(Some(r)) = read_cache(&path, key, frame.width, frame.height, params.spp) {
        return Ok((r, path));
    }
    let mut r = render_reference(scene, frame, map, params, Some("reference"));
    // The run uses the reference as the cache stores it (f32), so a run that renders it and a
    // run that reads it back compute the same metrics to the last digit.
    for img in [&mut r.radiance, &mut r.stderr] {
        for p in &mut img.pixels {
            *p = p.as_vec3().as_dvec3();
        }
    }
    std::fs::create_dir_all(out_dir)?;
    write_cache(&path, key, &r)?;
    Ok((r, path))
}

/// Writes a reference cache file (atomically: temp file + rename).
pub fn write_cache(path: &Path, key: u64, r: &Reference) -> io::Result<()> {
    let (w, h) = (r.radiance.width, r.radiance.height);
    let mut bytes = Vec::with_capacity(48 + w * h * 24);
    bytes.extend_from_slice(MAGIC);
    for v in [REFERENCE_FORMAT_VERSION, w as u32, h as u32, r.spp as u32] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    bytes.extend_from_slice(&key.to_le_bytes());
    bytes.extend_from_slice(&r.seconds.to_le_bytes());
    for img in [&r.radiance, &r.stderr] {
        for p in &img.pixels {
            for c in p.to_array() {
                bytes.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
    }
    let tmp = path.with_extension("bin.tmp");
    std::fs::write(&tmp, &bytes)?;
    std::fs::rename(&tmp, path)
}

/// Reads a cache file; `Ok(None)` if it is missing or does not match.
pub fn read_cache(
    path: &Path,
    key: u64,
    width: usize,
    height: usize,
    spp: usize,
) -> io::Result<Option<Reference>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e),
    };
    let n = width * height;
    if bytes.len() != 40 + n * 24 || &bytes[..8] != MAGIC {
        return Ok(None);
    }
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
    let u64_at = |o: usize| u64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
    let header = [u32_at(8), u32_at(12), u32_at(16), u32_at(20)];
    if header
        != [
            REFERENCE_FORMAT_VERSION,
            width as u32,
            height as u32,
            spp as u32,
        ]
        || u64_at(24) != key
    {
        return Ok(None);
    }
    let seconds = f64::from_bits(u64_at(32));
    let f32_at = |o: usize| f64::from(f32::from_le_bytes(bytes[o..o + 4].try_into().expect("4")));
    let image_at = |base: usize| {
        let pixels = (0..n)
            .map(|k| {
                let o = base + k * 12;
                DVec3::new(f32_at(o), f32_at(o + 4), f32_at(o + 8))
            })
            .collect();
        HdrImage::from_pixels(width, height, pixels)
    };
    Ok(Some(Reference {
        radiance: image_at(40),
        stderr: image_at(40 + n * 12),
        spp,
        seconds,
        from_cache: true,
    }))
}

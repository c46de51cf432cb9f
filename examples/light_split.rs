//! The light split per map: the clamp level the crate's rule picks, the lights, the share of the
//! sphere and of the energy they take, and how bounded the remainder is.
//!
//! ```text
//! cargo run --release --example light_split                      # the two bundled maps
//! cargo run --release --example light_split -- /work/shared/data/envmaps/*   # any maps
//! cargo run --release --example light_split -- --rule 0.01,1,0 MAP...        # another rule
//! ```
//!
//! `--rule SHARE,CONTRAST,MIN_ENERGY` (repeatable) replaces the default rule
//! (`ClampRule::default()`: 0.01, 8, 0.005). Columns: `map, rule, w, h, clamp,
//! clamp_over_mean, lights, texels, sphere_share, energy_share, remainder_max_over_mean,
//! brightest_light_share` (the brightest light's share of the light part's power), then the
//! cost of the light integral at one shading point: `nodes` (the exact rule's quadrature nodes),
//! `us_exact_diffuse` (µs per `integrate_measure` with a Lambertian measure, mean over 64
//! normals), `clusters` (`clusters(0.06)`, the radius the docs give for a diffuse lobe),
//! `us_clusters_diffuse` and `clusters_rel_error` (the largest relative error over those
//! normals where the exact value is above 1 % of its maximum).
//! Maps are read with `image`; NaN/inf/negative channels are set to 0
//! ([`LatLongMap::sanitized`]).

use adaptive_bmc::hyper::luminance;
use adaptive_bmc::lights::{
    Clamp, ClampRule, LatLongMap, LightSplit, Reconstruction, SplitOptions,
};
use std::path::{Path, PathBuf};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn load(path: &Path) -> Res<LatLongMap> {
    let img = image::open(path)?.into_rgb32f();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let texels = img.pixels().map(|p| p.0).collect();
    let (map, changed) = LatLongMap::sanitized(w, h, texels)?;
    if changed > 0 {
        eprintln!(
            "{}: {changed} texels with NaN/inf/negative channels set to 0",
            path.display()
        );
    }
    Ok(map)
}

fn parse_rule(s: &str) -> Res<ClampRule> {
    let v: Vec<f64> = s.split(',').map(str::parse).collect::<Result<_, _>>()?;
    if v.len() != 3 {
        return Err(format!("--rule takes SHARE,CONTRAST,MIN_ENERGY, got {s:?}").into());
    }
    Ok(ClampRule {
        sphere_share: v[0],
        min_contrast: v[1],
        min_energy_share: v[2],
    })
}

/// µs per exact diffuse light integral; the cluster count, µs per clustered integral and its
/// worst relative error.
fn integral_cost(split: &LightSplit) -> Res<(f64, usize, f64, f64)> {
    use adaptive_bmc::frame::Frame;
    use adaptive_bmc::measure::SgMeasure;
    let frames: Vec<Frame> = adaptive_bmc::hyper::fibonacci_sphere(64, 0.5)
        .into_iter()
        .map(Frame::from_normal)
        .collect::<Result<_, _>>()?;
    let diffuse = SgMeasure::diffuse(1.0)?;
    let clusters = split.clusters(0.06)?;
    let start = std::time::Instant::now();
    let exact: Vec<f64> = frames
        .iter()
        .map(|f| luminance(split.integrate_measure(f, &diffuse)))
        .collect();
    let us = start.elapsed().as_secs_f64() * 1e6 / frames.len() as f64;
    let reps = 100;
    let start = std::time::Instant::now();
    let mut fast = Vec::new();
    for _ in 0..reps {
        fast = frames
            .iter()
            .map(|f| luminance(clusters.integrate_measure(f, &diffuse)))
            .collect();
    }
    let us_cl = start.elapsed().as_secs_f64() * 1e6 / (reps * frames.len()) as f64;
    let scale = exact.iter().copied().fold(0.0, f64::max);
    let worst = exact
        .iter()
        .zip(&fast)
        .filter(|(e, _)| **e > 0.01 * scale)
        .map(|(e, v)| (v - e).abs() / e)
        .fold(0.0, f64::max);
    Ok((us, clusters.len(), us_cl, worst))
}

fn main() -> Res<()> {
    let mut paths = Vec::new();
    let mut rules = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--rule" {
            rules.push(parse_rule(&args.next().ok_or("--rule needs a value")?)?);
        } else {
            paths.push(PathBuf::from(a));
        }
    }
    if rules.is_empty() {
        rules.push(ClampRule::default());
    }
    if paths.is_empty() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/envmaps");
        paths = vec![
            dir.join("potsdamer_platz_1k.hdr"),
            dir.join("hotel_room_1k_dwab.exr"),
        ];
    }
    paths.retain(|p| p.extension().is_some_and(|e| e == "hdr" || e == "exr"));
    println!("map,rule,w,h,clamp,clamp_over_mean,lights,texels,sphere_share,energy_share,remainder_max_over_mean,brightest_light_share,nodes,us_exact_diffuse,clusters,us_clusters_diffuse,clusters_rel_error");
    for path in &paths {
        let map = load(path)?;
        let r = Reconstruction::Bilinear;
        let mean = luminance(map.mean_radiance(r));
        for rule in &rules {
            let options = SplitOptions {
                clamp: Clamp::Rule(rule.clone()),
                ..SplitOptions::default()
            };
            let split = LightSplit::new(&map, &options)?;
            let rem = split.remainder();
            let rem_mean = luminance(rem.mean_radiance(r));
            let rem_max = rem
                .texels()
                .iter()
                .map(|t| luminance(glam::Vec3::from(*t).as_dvec3()))
                .fold(0.0, f64::max);
            let brightest = split
                .lights()
                .first()
                .map_or(0.0, |l| l.power / split.power());
            let name = path.file_stem().unwrap_or_default().to_string_lossy();
            let (us, clustered, us_cl, cl_err) = integral_cost(&split)?;
            println!(
                "{name},{}/{}/{},{},{},{:.5},{:.3},{},{},{:.6},{:.4},{:.3},{:.3},{},{us:.1},{clustered},{us_cl:.2},{cl_err:.1e}",
                rule.sphere_share,
                rule.min_contrast,
                rule.min_energy_share,
                map.width(),
                map.height(),
                split.clamp_level(),
                split.clamp_level() / mean.max(1e-300),
                split.lights().len(),
                split.texels().len(),
                split.sphere_share(),
                split.energy_share(),
                rem_max / rem_mean.max(1e-300),
                brightest,
                split.nodes().len(),
            );
        }
    }
    Ok(())
}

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
//! (`ClampRule::default()`: 0.002, 8, 0.005). Columns: `map, rule, w, h, clamp,
//! clamp_over_mean, lights, texels, sphere_share, energy_share, remainder_max_over_mean,
//! brightest_light_share` (the brightest light's share of the light part's power). Maps are read
//! with `image`; NaN/inf/negative channels are set to 0 ([`LatLongMap::sanitized`]).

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
    println!("map,rule,w,h,clamp,clamp_over_mean,lights,texels,sphere_share,energy_share,remainder_max_over_mean,brightest_light_share");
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
            println!(
                "{name},{}/{}/{},{},{},{:.5},{:.3},{},{},{:.6},{:.4},{:.3},{:.3}",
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
            );
        }
    }
    Ok(())
}

//! Occluded environment lighting: a triangle-mesh renderer (BVH, visibility, one indirect
//! bounce) comparing the crate's estimators with QMC and MIS at equal rays per pixel
//! (issue 11, `docs/occlusion.md`).
//!
//! ```text
//! cargo run --release --example occlusion            # default scene and map, 16/40/80 rays
//! cargo run --release --example occlusion -- --quick # small image, 16 and 40 rays (< 2 min)
//! cargo run --release --example occlusion -- --all-maps /work/shared/data/envmaps
//! ```
//!
//! Writes to `--out` (default `out/occlusion`): `results.csv`, per method and case an EXR, a PNG
//! and a relative-error heat map, `bq_visibility`'s σ map beside its true error map and
//! `coverage.csv`, `relmse_vs_rays_*.png`, `relmse_vs_time_*.png`, and the
//! reference cache in `cache/`.

#[path = "../common/mod.rs"]
mod common;
mod renderer;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use adaptive_bmc::lights::ClampRule;
use clap::Parser;
use glam::DVec3;

use common::envmap::luminance;
use common::envmap::{load_map, EnvMap, DEFAULT_MAP_FILE};
use common::hdrimage::HdrImage;
use common::heatmap::{write_heat_map, HeatScale};
use common::image_out::{exposure_for_mean, write_exr, write_png, write_rgb8_png};
use common::plot::{write_plot, LineStyle, Marker, PlotSpec, Series, PALETTE};
use renderer::fixed::FixedPlans;
use renderer::integrand::{Config, Integrand};
use renderer::lighting::{LightBudget, Lighting};
use renderer::lobe::LobePlans;
use renderer::metrics::{coverage, errors, heat_map, reference_relmse, relative_map, Errors};
use renderer::render::{self, Method, Reference};
use renderer::scene::{Primary, Scene};

type AnyResult<T> = Result<T, Box<dyn std::error::Error>>;

/// Command line.
#[derive(Parser, Debug)]
#[command(
    about = "Occluded environment lighting: BQ over the visibility vs QMC and MIS at equal rays"
)]
struct Args {
    /// Environment map (.hdr or .exr); default: the bundled potsdamer_platz_1k.hdr.
    #[arg(long)]
    env: Option<String>,
    /// Run every .hdr/.exr map in this folder instead of --env.
    #[arg(long)]
    all_maps: Option<PathBuf>,
    /// Bundled scene name (courtyard, roofed_plane) or an OBJ file (placed on a ground plane).
    #[arg(long, default_value = "courtyard")]
    scene: String,
    /// Image width (height = 3/4 width).
    #[arg(long, default_value_t = 96)]
    width: usize,
    /// Sample budgets per pixel (comma separated).
    #[arg(long, default_value = "16,40,80", value_delimiter = ',')]
    rays: Vec<usize>,
    /// Configurations (direct, one_bounce).
    #[arg(long, default_value = "direct,one_bounce", value_delimiter = ',')]
    configs: Vec<String>,
    /// Methods (default: all).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Samples per pixel of the MIS reference's first batch; it is doubled until its own
    /// estimated error is at most 1/10 of the best method's (RMSE-equivalent), up to
    /// --ref-max-spp.
    #[arg(long, default_value_t = 4096)]
    ref_spp: usize,
    /// Cap of the reference's samples per pixel.
    #[arg(long, default_value_t = 32768)]
    ref_max_spp: usize,
    /// Small image, 16 and 40 rays, bundled map, direct and one bounce: a CI-sized run.
    #[arg(long)]
    quick: bool,
    /// Output folder.
    #[arg(long, default_value = "out/occlusion")]
    out: PathBuf,
    /// NEE rays of the split estimators (`mis_split`, `abmc_env`): `energy` (the lights' share of
    /// the map's energy, at least 1, at most n/4) or `quarter` (n/4).
    #[arg(long, default_value = "energy")]
    light_budget: String,
    /// Rotate the lobe rows' Lambertian direction sets per pixel about the normal (`false`:
    /// every pixel of a bin casts the same local directions, as the first study's row did; a
    /// diagnostic, docs/occlusion.md).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    lobe_rotate: bool,
    /// Seed of the fixed-direction rotations.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The light split's sphere share (`lights::ClampRule::sphere_share`, at most 0.01);
    /// default: the crate's `ClampRule::default()`, the rule `paper_fig1` uses.
    #[arg(long)]
    split_share: Option<f64>,
}

/// One row of `results.csv`.
struct Row {
    scene: String,
    map: String,
    config: &'static str,
    method: &'static str,
    samples: usize,
    rays_per_pixel: f64,
    e: Errors,
    seconds: f64,
    /// Shading rays per second of the pass, millions.
    mrays_per_s: f64,
}

const HEADER: &str = "scene,map,config,method,rays_per_pixel,rmse,relmse,median_rel,p99_rel,seconds,mrays_per_s,samples_per_pixel";

impl Row {
    fn csv(&self) -> String {
        format!(
            "{},{},{},{},{:.2},{:.6e},{:.6e},{:.6e},{:.6e},{:.3},{:.3},{}",
            self.scene,
            self.map,
            self.config,
            self.method,
            self.rays_per_pixel,
            self.e.rmse,
            self.e.relmse,
            self.e.median_rel,
            self.e.p99_rel,
            self.seconds,
            self.mrays_per_s,
            self.samples
        )
    }
}

fn main() -> AnyResult<()> {
    let mut args = Args::parse();
    if args.quick {
        args.width = args.width.min(48);
        args.rays = vec![16, 40];
        args.ref_spp = args.ref_spp.min(1024);
        args.ref_max_spp = args.ref_max_spp.min(4096);
        args.all_maps = None;
    }
    let maps: Vec<String> = match &args.all_maps {
        Some(dir) => {
            let mut v: Vec<String> = std::fs::read_dir(dir)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "hdr" || x == "exr"))
                .map(|p| p.to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }
        None => vec![args
            .env
            .clone()
            .unwrap_or_else(|| DEFAULT_MAP_FILE.to_owned())],
    };
    let methods: Vec<Method> = if args.methods.is_empty() {
        Method::ALL.to_vec()
    } else {
        args.methods
            .iter()
            .map(|m| Method::parse(m).ok_or_else(|| format!("unknown method {m}")))
            .collect::<Result<_, _>>()?
    };
    let configs: Vec<Config> = args
        .configs
        .iter()
        .map(|c| match c.as_str() {
            "direct" => Ok(Config::Direct),
            "one_bounce" => Ok(Config::OneBounce),
            _ => Err(format!("unknown config {c} (direct, one_bounce)")),
        })
        .collect::<Result<_, _>>()?;
    std::fs::create_dir_all(&args.out)?;
    let height = (args.width * 3 / 4).max(2);
    let scene = if args.scene.ends_with(".obj") {
        Scene::from_obj(Path::new(&args.scene), args.width, height)?
    } else {
        Scene::bundled(&args.scene, args.width, height)?
    };
    let t = Instant::now();
    let primary = scene.primary()?;
    let mask = primary.surface_mask();
    let surface = mask.iter().filter(|&&m| m).count();
    let dropped: usize = scene.meshes.iter().map(|m| m.dropped).sum();
    eprintln!(
        "scene {}: {} triangles ({dropped} degenerate dropped), BVH + primary {:.2} s, {}×{} pixels, {surface} on surfaces",
        scene.name,
        scene.accel.len(),
        t.elapsed().as_secs_f64(),
        args.width,
        height
    );
    let mut rows: Vec<Row> = Vec::new();
    let mut coverage_rows: Vec<String> = Vec::new();
    let mut ref_rows: Vec<String> = Vec::new();
    for map_path in &maps {
        let map = load_map(map_path)?;
        let name = Path::new(map_path)
            .file_stem()
            .map_or_else(|| map_path.clone(), |s| s.to_string_lossy().into_owned());
        let t = Instant::now();
        let hash = map.content_hash();
        let mut rule = ClampRule::default();
        if let Some(share) = args.split_share {
            rule.sphere_share = share;
        }
        let mut light = Lighting::with_rule(&name, map, rule)?;
        light.budget = match args.light_budget.as_str() {
            "energy" => LightBudget::Energy,
            "quarter" => LightBudget::Quarter,
            other => return Err(format!("unknown --light-budget {other} (energy, quarter)").into()),
        };
        eprintln!(
            "{name}: split clamp {:.3} ({:.2} % of the sphere, {:.1} % of the energy, {} lights); SG fit of the remainder: {} lobes, rel. L2 {:.3}; {:.1} s",
            light.split.clamp_level(),
            100.0 * light.split.sphere_share(),
            100.0 * light.split.energy_share(),
            light.split.lights().len(),
            light.mixture.lobes().len(),
            light.fit_relative_l2,
            t.elapsed().as_secs_f64()
        );
        for &config in &configs {
            let ig = Integrand {
                scene: &scene,
                light: &light,
                config,
            };
            let case = format!("{}_{}_{}", scene.name, name, config.name());
            let dir = args.out.join(&case);
            std::fs::create_dir_all(&dir)?;
            let mut reference = load_or_render_reference(&args, &ig, &primary, &name, hash)?;
            // Every method's image first, then the reference grown until its own error meets
            // the bound against the best of them, then the metrics.
            let mut rendered: Vec<(usize, HashMap<Method, render::Rendered>)> = Vec::new();
            for &n in &args.rays {
                let mut images: HashMap<Method, render::Rendered> = HashMap::new();
                if methods.iter().any(|m| m.is_fixed()) {
                    let t = Instant::now();
                    let plans = FixedPlans::new(&ig, n, args.seed)?;
                    let lobe =
                        LobePlans::new(&ig, n, &plans.prior, args.seed)?.rotated(args.lobe_rotate);
                    eprintln!(
                        "  {case} n={n}: fixed plans (ℓ {:.3}, η {:.0e}) and lobe plans {:.1} s",
                        plans.hyper.0,
                        plans.hyper.1,
                        t.elapsed().as_secs_f64()
                    );
                    let (q, b) = render::render_fixed(&ig, &primary, &plans);
                    images.insert(Method::Aqmc, q);
                    images.insert(Method::Abmc, b);
                    let (q, b) = render::render_lobe(&ig, &primary, &lobe);
                    images.insert(Method::AqmcLobe, q);
                    images.insert(Method::AbmcLobe, b);
                }
                for &m in &methods {
                    if m.is_fixed() {
                        continue;
                    }
                    let label = format!("{} {n}", m.name());
                    let r = render::render(&ig, &primary, m, n, 0, Some(&label));
                    images.insert(m, r);
                }
                rendered.push((n, images));
            }
            let best_measured = |reference: &Reference| {
                rendered
                    .iter()
                    .flat_map(|(_, images)| images.values())
                    .map(|r| errors(&r.image.pixels, &reference.image.pixels, &mask).relmse)
                    .fold(f64::INFINITY, f64::min)
            };
            // The reference's own relMSE adds to every method's measured one (independent
            // errors), so the best method's own is the measured minus the reference's.
            let ratio = |reference: &Reference| {
                let own = reference_relmse(&reference.image.pixels, &reference.stderr, &mask);
                let best = (best_measured(reference) - own).max(1e-300);
                ((own / best).sqrt(), own, best)
            };
            let grown = reference.spp;
            while ratio(&reference).0 > REFERENCE_RATIO && reference.spp * 2 <= args.ref_max_spp {
                let t = Instant::now();
                reference = render::extend_reference(&ig, &primary, &reference);
                eprintln!(
                    "  reference grown to {} spp ({:.1} s): its error {:.3}× the best method's",
                    reference.spp,
                    t.elapsed().as_secs_f64(),
                    ratio(&reference).0
                );
            }
            if reference.spp > grown {
                save_reference(&args, &ig, &primary, &name, hash, &reference)?;
            }
            let (ref_ratio, ref_rel, best) = ratio(&reference);
            let exposure = exposure_for_mean(&reference.image, Some(&mask), 0.18);
            write_exr(dir.join("reference.exr"), &reference.image)?;
            write_png(dir.join("reference.png"), &reference.image, exposure)?;
            let mut case_rows = Vec::new();
            for (n, images) in &rendered {
                let n = *n;
                for &m in &methods {
                    let r = &images[&m];
                    let e = errors(&r.image.pixels, &reference.image.pixels, &mask);
                    if r.non_finite > 0 {
                        eprintln!(
                            "  warning: {} non-finite estimates of {} set to 0",
                            r.non_finite,
                            m.name()
                        );
                    }
                    let stem = format!("{}_{n}", m.name());
                    write_exr(dir.join(format!("{stem}.exr")), &r.image)?;
                    write_png(dir.join(format!("{stem}.png")), &r.image, exposure)?;
                    write_rgb8_png(
                        dir.join(format!("{stem}_relerr.png")),
                        &heat_map(&r.image, &reference.image, &mask),
                    )?;
                    case_rows.push(Row {
                        scene: scene.name.clone(),
                        map: name.clone(),
                        config: config.name(),
                        method: m.name(),
                        samples: n,
                        rays_per_pixel: r.rays as f64 / surface.max(1) as f64,
                        e,
                        seconds: r.seconds,
                        mrays_per_s: r.rays as f64 / r.seconds.max(1e-9) / 1e6,
                    });
                }
            }
            // The error bars of the BQ rows: σ map next to the true error, coverage.
            let bq_rows = [Method::BqVisibility, Method::AbmcEnv];
            for method in bq_rows.into_iter().filter(|m| methods.contains(m)) {
                let mname = method.name();
                for &n in &args.rays {
                    let (r, sigma) = render::render_bq_std(&ig, &primary, method, n);
                    let (c1, c2) =
                        coverage(&r.image.pixels, &reference.image.pixels, &sigma, &mask);
                    eprintln!(
                        "  {case} {mname} n={n}: σ coverage {:.3} within 1σ, {:.3} within 2σ (calibrated: 0.683, 0.954)",
                        c1, c2
                    );
                    let err: Vec<f64> = r
                        .image
                        .pixels
                        .iter()
                        .zip(&reference.image.pixels)
                        .map(|(a, b)| (luminance(*a) - luminance(*b)).abs())
                        .collect();
                    let (w, h) = (primary.width, primary.height);
                    let scale = HeatScale::default();
                    write_heat_map(
                        dir.join(format!("{mname}_{n}_sigma.png")),
                        w,
                        h,
                        &relative_map(&sigma, &reference.image.pixels, &mask),
                        scale,
                        "sigma",
                    )?;
                    write_heat_map(
                        dir.join(format!("{mname}_{n}_error.png")),
                        w,
                        h,
                        &relative_map(&err, &reference.image.pixels, &mask),
                        scale,
                        "error",
                    )?;
                    coverage_rows.push(format!(
                        "{},{},{},{mname},{n},{c1:.4},{c2:.4}",
                        scene.name,
                        name,
                        config.name()
                    ));
                }
                write_lines(
                    &args.out.join("coverage.csv"),
                    "scene,map,config,method,samples_per_pixel,within_1sigma,within_2sigma",
                    &coverage_rows,
                )?;
            }
            eprintln!(
                "  {case}: reference {} spp, its own relMSE {:.2e} = {:.3}× (RMSE-equivalent) the best method's {:.2e} (net of the reference's){}",
                reference.spp,
                ref_rel,
                ref_ratio,
                best,
                if ref_ratio <= REFERENCE_RATIO { "" } else { "  (above the 1/10 target: --ref-max-spp reached)" }
            );
            ref_rows.push(format!(
                "{},{},{},{},{ref_rel:.6e},{best:.6e},{ref_ratio:.4}",
                scene.name,
                name,
                config.name(),
                reference.spp
            ));
            write_lines(
                &args.out.join("reference.csv"),
                "scene,map,config,reference_spp,reference_relmse,best_relmse,ratio_rmse_equivalent",
                &ref_rows,
            )?;
            print_table(&case_rows);
            plots(&args.out, &case, &case_rows)?;
            rows.extend(case_rows);
            write_csv(&args.out.join("results.csv"), &rows)?;
        }
    }
    write_csv(&args.out.join("results.csv"), &rows)?;
    eprintln!("wrote {}", args.out.join("results.csv").display());
    Ok(())
}

fn write_csv(path: &Path, rows: &[Row]) -> std::io::Result<()> {
    let lines: Vec<String> = rows.iter().map(Row::csv).collect();
    write_lines(path, HEADER, &lines)
}

/// Writes a CSV file from its header and already formatted lines (no quoting needed: the
/// fields are names and numbers).
fn write_lines(path: &Path, header: &str, lines: &[String]) -> std::io::Result<()> {
    let mut s =
        String::with_capacity(header.len() + 1 + lines.iter().map(|l| l.len() + 1).sum::<usize>());
    s.push_str(header);
    s.push('\n');
    for l in lines {
        s.push_str(l);
        s.push('\n');
    }
    std::fs::write(path, s)
}

fn print_table(rows: &[Row]) {
    println!(
        "{:<24} {:>5} {:>7} {:>11} {:>11} {:>10} {:>10} {:>8} {:>6} {:>6}",
        "case", "n", "rays/px", "relMSE", "RMSE", "median", "p99", "s", "top1%", "mean"
    );
    for r in rows {
        println!(
            "{:<24} {:>5} {:>7.1} {:>11.4e} {:>11.4e} {:>10.4} {:>10.4} {:>8.2} {:>6.3} {:>6.3}",
            format!("{}/{}", r.config, r.method),
            r.samples,
            r.rays_per_pixel,
            r.e.relmse,
            r.e.rmse,
            r.e.median_rel,
            r.e.p99_rel,
            r.seconds,
            r.e.top1_share,
            r.e.mean_ratio
        );
    }
}

fn plots(out: &Path, case: &str, rows: &[Row]) -> std::io::Result<()> {
    let mut names: Vec<&str> = rows.iter().map(|r| r.method).collect();
    names.dedup();
    names.sort();
    names.dedup();
    for (kind, xl) in [("rays", "rays per pixel"), ("time", "seconds per frame")] {
        let series: Vec<Series> = names
            .iter()
            .enumerate()
            .map(|(i, m)| {
                let pts = rows
                    .iter()
                    .filter(|r| r.method == *m)
                    .map(|r| {
                        (
                            if kind == "rays" {
                                r.rays_per_pixel
                            } else {
                                r.seconds
                            },
                            r.e.relmse,
                        )
                    })
                    .collect();
                Series::new(*m, pts)
                    .color(PALETTE[i % PALETTE.len()])
                    .line(if i < PALETTE.len() {
                        LineStyle::Solid
                    } else {
                        LineStyle::Dashed
                    })
                    .marker(Marker::Circle)
            })
            .collect();
        let spec = PlotSpec {
            title: format!("relMSE vs {kind}: {case}"),
            x_label: xl.to_owned(),
            y_label: "relMSE".to_owned(),
            log_y: true,
            ..PlotSpec::default()
        };
        write_plot(
            out.join(format!("relmse_vs_{kind}_{case}.png")),
            &spec,
            &series,
        )?;
    }
    Ok(())
}

/// The reference's own error bound: at most this fraction of the best method's error
/// (RMSE-equivalent, `√(relMSE_ref / relMSE_best)`).
const REFERENCE_RATIO: f64 = 0.1;

/// The cache key of a case's reference without its sample count (scene, map content, config,
/// size).
fn reference_key(ig: &Integrand, primary: &Primary, map_name: &str, map_hash: u64) -> String {
    format!(
        "ref_v2_{}_{}_{:016x}_{}_{}x{}_",
        ig.scene.name,
        map_name,
        map_hash,
        ig.config.name(),
        primary.width,
        primary.height
    )
}

/// The reference with the most samples in `out/cache` (it is grown from there), or a first
/// batch of `--ref-spp` rendered and cached.
fn load_or_render_reference(
    args: &Args,
    ig: &Integrand,
    primary: &Primary,
    map_name: &str,
    map_hash: u64,
) -> AnyResult<Reference> {
    let cache = args.out.join("cache");
    std::fs::create_dir_all(&cache)?;
    let key = reference_key(ig, primary, map_name, map_hash);
    let cached = std::fs::read_dir(&cache)?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let spp = name.strip_prefix(&key)?.strip_suffix(".exr")?;
            spp.parse::<usize>().ok()
        })
        .filter(|&spp| spp <= args.ref_max_spp.max(args.ref_spp))
        .max();
    if let Some(spp) = cached {
        let img_path = cache.join(format!("{key}{spp}.exr"));
        let err_path = cache.join(format!("{key}{spp}_stderr.exr"));
        if let (Ok(a), Ok(b)) = (EnvMap::load(&img_path), EnvMap::load(&err_path)) {
            if a.width == primary.width && a.height == primary.height {
                let px = |m: &EnvMap, k: usize| m.texel(k / m.width, k % m.width);
                let image = HdrImage::from_pixels(
                    a.width,
                    a.height,
                    (0..a.width * a.height).map(|k| px(&a, k)).collect(),
                );
                let stderr = (0..b.width * b.height).map(|k| px(&b, k).x).collect();
                eprintln!("  reference from cache {}", img_path.display());
                return Ok(Reference { image, stderr, spp });
            }
        }
    }
    let t = Instant::now();
    let r = render::reference_batch(ig, primary, args.ref_spp, 1000);
    eprintln!(
        "  reference {} spp rendered in {:.1} s",
        r.spp,
        t.elapsed().as_secs_f64()
    );
    save_reference(args, ig, primary, map_name, map_hash, &r)?;
    Ok(r)
}

/// Writes `r` to the cache under its sample count.
fn save_reference(
    args: &Args,
    ig: &Integrand,
    primary: &Primary,
    map_name: &str,
    map_hash: u64,
    r: &Reference,
) -> AnyResult<()> {
    let cache = args.out.join("cache");
    let key = reference_key(ig, primary, map_name, map_hash);
    write_exr(cache.join(format!("{key}{}.exr", r.spp)), &r.image)?;
    let e = HdrImage::from_pixels(
        primary.width,
        primary.height,
        r.stderr.iter().map(|&s| DVec3::splat(s)).collect(),
    );
    write_exr(cache.join(format!("{key}{}_stderr.exr", r.spp)), &e)?;
    Ok(())
}

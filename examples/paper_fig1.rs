//! Reproduces Fig. 1 of the adaptive-BMC paper: a few spheres (one diffuse, glossy ones of
//! increasing sharpness) lit by an HDR environment map, rendered with adaptive BMC (ABMC) and
//! adaptive QMC (AQMC) on the same samples with the same colour-entropy refinement, against an
//! importance-sampled (MIS) reference. Writes the images, the RMSE plot and `results.csv`, and
//! prints the table.
//!
//! ```text
//! cargo run --release --example paper_fig1                      # bundled map, default settings
//! cargo run --release --example paper_fig1 -- --env my.hdr     # any .hdr / .exr
//! cargo run --release --example paper_fig1 -- --all-maps DIR   # every map in a folder
//! ```
//!
//! Everything is layered on the public API: the library provides the point sets, the fitted
//! priors (`envprior`, `hyper`), the BMC plans (constant weights for the diffuse sphere, tabulated
//! view-dependent `GlossyPlan`s for the glossy ones), the QMC baseline and the colour-entropy
//! criterion; the example only traces rays, looks up the map and writes files.

mod common;

use std::path::{Path, PathBuf};
use std::time::Instant;

use adaptive_bmc::envprior::{fit_sg_mixture, EnvFit, EnvFitOptions};
use adaptive_bmc::hyper::luminance;
use adaptive_bmc::hyper::{
    self, fibonacci_sphere, FitOptions, FittedHyper, MeanModel, TrainingSet,
};
use adaptive_bmc::lights::{Clamp, ClampRule, LatLongMap, LightSplit, SplitOptions};
use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::LevelInfo;
use clap::Parser;
use common::abmc::{
    auto_threshold_on, render_mis, render_mis_pbrt, render_with, Gls, Method, Plans, Scenario,
    VmfMaterial,
};
use common::csvout::{print_table, write_csv, ResultRow};
use common::envmap::{load_map, EnvMap};
use common::envsampling::EnvSampler;
use common::hdrimage::{HdrImage, Rect};
use common::heatmap::{write_heat_map, HeatScale};
use common::image_out::{
    exposure_for_mean, sampling_map, side_by_side, write_exr, write_png, write_rgb8_png,
};
use common::metrics::{percent_higher, relative_error_map, ErrorStats};
use common::plot::{write_plot, LineStyle, Marker, PlotSpec, Series};
use common::reference::{load_or_render, ReferenceParams};
use common::scene::{MaterialKind, Scene};
use common::split_lights::SceneLights;
use glam::DVec3;
use rayon::prelude::*;

type AnyResult<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Command line.
#[derive(Parser, Debug)]
#[command(about = "Adaptive BMC vs adaptive QMC on an environment-lit scene (paper Fig. 1)")]
struct Args {
    /// Environment map (.hdr or .exr); default: the bundled potsdamer_platz_1k.hdr.
    #[arg(long)]
    env: Option<String>,
    /// Run every .hdr/.exr map in this folder instead of --env.
    #[arg(long)]
    all_maps: Option<PathBuf>,
    /// Image width in pixels (height = width / 2).
    #[arg(long, default_value_t = 320)]
    width: usize,
    /// Render size factor: the image is `scale × width` pixels wide (a larger render makes each
    /// pass long enough for the per-pass time ratios against `mis` that the summary prints).
    #[arg(long, default_value_t = 1.0)]
    scale: f64,
    /// Level-1 samples of the image comparison (Fig. 1(b)).
    #[arg(long, default_value_t = 40)]
    n1: usize,
    /// Level-2 samples of the image comparison.
    #[arg(long, default_value_t = 40)]
    n2: usize,
    /// Colour-entropy threshold in [0, 1]; default: the rule of `--oversample` (below).
    #[arg(long)]
    threshold: Option<f64>,
    /// Without --threshold, the threshold is the (1 − f) quantile of the level-1 colour contrast
    /// over the surface pixels, so a fraction f of them is oversampled (one threshold for both
    /// methods, per map, point set and n1).
    #[arg(long, default_value_t = 0.4)]
    oversample: f64,
    /// Output folder.
    #[arg(long, default_value = "out/paper_fig1")]
    out: PathBuf,
    /// Seed of the per-pixel rotation of the diffuse sample set (exact decorrelation; the same
    /// rotation is used by both methods) and of the MIS rows.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Samples per pixel of the MIS reference.
    #[arg(long, default_value_t = 4096)]
    ref_spp: usize,
    /// Fit the hyperparameters per material, with the held-out integrals of each material's own
    /// measure (glossy: view 45° off the normal), instead of once with the diffuse measure and
    /// shared by all spheres (see docs/reproduction.md for how the two compare).
    #[arg(long)]
    fit_per_material: bool,
    /// The constant prior mean of the constant-mean BMC rows (`abmc`, `abmc_lobe`,
    /// `abmc_split`): `gls` estimates the constant per pixel from its own samples by generalised
    /// least squares (THEORY §2.3; the weights then integrate constants exactly, so no pixel is
    /// shrunk towards a map-wide value; the default), `average` uses the map's (or remainder's)
    /// average radiance as a fixed constant (the paper's model). The hyperparameter rule scores
    /// the same mean model.
    #[arg(long, value_enum, default_value_t = PriorMeanArg::Gls)]
    prior_mean: PriorMeanArg,
    /// The hyperparameters of the lobe-adapted rows (`abmc_lobe`, `abmc_split`, `abmc_env`):
    /// `warped` (the default) fits them per glossy material on the lobe-warped directions those
    /// rows sample, with the material's own measure; `shared` uses the diffuse fit on the
    /// paper's directions (shared by every sphere).
    #[arg(long, value_enum, default_value_t = LobeFitArg::Warped)]
    lobe_fit: LobeFitArg,
    /// The held-out score of the hyperparameter rule: `balanced` (the default,
    /// `hyper::Rule::HeldOutBalanced`: relMSE × median² of the held-out integrals) or
    /// `relative` (`hyper::Rule::HeldOutRelative`: relMSE alone, the previous default).
    #[arg(long, value_enum, default_value_t = FitScoreArg::Balanced)]
    fit_score: FitScoreArg,
    /// The levels the hyperparameter rule scores: `every` (the default: each training
    /// hemisphere's estimate at level 1 and at both levels, as the renderer uses them) or
    /// `union` (both levels only, the previous rule).
    #[arg(long, value_enum, default_value_t = FitLevelsArg::Every)]
    fit_levels: FitLevelsArg,
    /// `--fit-score` of the SG-mixture-mean fits (the rows `abmc_sgprior`, `abmc_env`,
    /// `abmc_env_hybrid`); default `relative`, the crate's `hyper::Rule::default()`: on the six
    /// shared maps it gave `abmc_env` a lower relMSE than `balanced` on 4 of 6 at 40 + 40
    /// (docs/reproduction.md).
    #[arg(long, value_enum, default_value_t = FitScoreArg::Relative)]
    mixture_fit_score: FitScoreArg,
    /// `--fit-levels` of the SG-mixture-mean fits; default `union`, the crate's
    /// `FitOptions::default()`.
    #[arg(long, value_enum, default_value_t = FitLevelsArg::Union)]
    mixture_fit_levels: FitLevelsArg,
    /// Lobes of the SG-mixture prior mean fitted to the map and to the split's remainder
    /// (`envprior::EnvFitOptions::lobes`; the fit drops lobes it gives no weight).
    #[arg(long, default_value_t = 48)]
    prior_lobes: usize,
    /// How many of them are narrow lobes placed at the residual's peaks
    /// (`envprior::EnvFitOptions::narrow_lobes`).
    #[arg(long, default_value_t = 24)]
    prior_narrow_lobes: usize,
    /// Only these point sets (comma-separated: sobol, fibonacci, optimized); default all.
    #[arg(long, value_delimiter = ',')]
    point_sets: Option<Vec<String>>,
    /// Also render `abmc_env` with error-targeted refinement (calibrated σ above a relative or
    /// absolute target) at the colour-entropy row's total samples: rows `abmc_env_sigma_rel`,
    /// `abmc_env_sigma_abs` of the main configuration (docs/calibration.md); implies
    /// `--error-map`.
    #[arg(long)]
    error_target: bool,
    /// Write `abmc_env_errormap.png` (calibrated σ next to the true error) for the main
    /// configuration. Off by default: the σ plans of the glossy lobes need their prior
    /// variances, one double integral per view bin (minutes per map on a loaded 2-core machine).
    #[arg(long)]
    error_map: bool,
    /// The excess rule of the constant-mean BMC rows `abmc` and `abmc_lobe`: `qmc` (the
    /// default) splits each sample at the light split's clamp level like the map (colour kept),
    /// BMC integrates the clamped values with hyperparameters fitted on the split's remainder
    /// and the excess is integrated with the QMC weights of the same samples, so a sample that
    /// hits a sun or a lamp weighs what it weighs in `aqmc`; `none` is the paper's estimator on
    /// the values as they are. No effect on a map with an empty split.
    #[arg(long, value_enum, default_value_t = ExcessArg::Qmc)]
    excess: ExcessArg,
    /// The light split's sphere share (`lights::ClampRule::sphere_share`, at most
    /// `lights::MAX_SPHERE_SHARE` = 0.01); default: the crate's `ClampRule::default()`.
    #[arg(long)]
    split_share: Option<f64>,
}

/// `--excess`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum ExcessArg {
    /// The excess above the clamp level by the QMC weights, BMC on the rest.
    Qmc,
    /// BMC on the values as they are.
    None,
}

/// `--prior-mean`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum PriorMeanArg {
    /// The map's average radiance, fixed.
    Average,
    /// Estimated per pixel by GLS.
    Gls,
}

/// `--fit-score`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FitScoreArg {
    /// relMSE × median² of the held-out integrals.
    Balanced,
    /// relMSE of the held-out integrals.
    Relative,
}

/// `--fit-levels`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum FitLevelsArg {
    /// Every level's estimate.
    Every,
    /// The union of the levels only.
    Union,
    /// Each training hemisphere at the level the colour-entropy criterion gives it (level 1
    /// for those below the threshold, the union for the others), as the renderer uses them.
    Criterion,
}

/// `--lobe-fit`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum LobeFitArg {
    /// Per glossy material on its lobe-warped directions and measure.
    Warped,
    /// The diffuse fit on the paper's directions, shared.
    Shared,
}

impl Args {
    /// The options of the SG-mixture prior fits (`--prior-lobes`, `--prior-narrow-lobes`).
    fn prior_fit(&self) -> EnvFitOptions {
        EnvFitOptions {
            lobes: self.prior_lobes,
            narrow_lobes: self.prior_narrow_lobes,
            ..EnvFitOptions::default()
        }
    }

    /// The rendered width, `scale × width`.
    fn render_width(&self) -> AnyResult<usize> {
        let w = (self.width as f64 * self.scale).round();
        if !(2.0..=1e5).contains(&w) {
            return Err(format!(
                "--width {} × --scale {} gives no usable image width (2 to 100 000 pixels)",
                self.width, self.scale
            )
            .into());
        }
        Ok(w as usize)
    }
}

/// One point-set configuration of the study.
struct Config {
    point_set: &'static str,
    n1: usize,
    n2: usize,
    levels: Vec<PointSet>,
}

impl Config {
    /// The cumulative level sizes `[n1, n1 + n2]` (prefixes of the levels' union).
    fn level_sizes(&self) -> Vec<usize> {
        self.levels
            .iter()
            .scan(0, |n, l| {
                *n += l.len();
                Some(*n)
            })
            .collect()
    }
}

/// Per map: the map, the scene and its traced pixels, the reference and the SG-mixture fit.
struct MapContext {
    name: String,
    map: EnvMap,
    sampler: EnvSampler,
    light: EnvSampler,
    scene: Scene,
    frame: common::scene::Frame,
    surface: Vec<bool>,
    reference: HdrImage,
    env_fit: EnvFit,
    average: DVec3,
    split: SplitContext,
}

/// The map split into compact lights and a bounded remainder (`adaptive_bmc::lights`, the
/// crate's default clamp rule), with the remainder's samplers and SG-mixture fit.
struct SplitContext {
    split: SceneLights,
    remainder: EnvMap,
    sampler: EnvSampler,
    light: EnvSampler,
    residual_light: EnvSampler,
    env_fit: EnvFit,
}

fn main() -> AnyResult<()> {
    let args = Args::parse();
    let maps: Vec<String> = match &args.all_maps {
        Some(dir) => {
            let mut v: Vec<String> = std::fs::read_dir(dir)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| matches!(p.extension().and_then(|e| e.to_str()), Some("hdr" | "exr")))
                .map(|p| p.to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        }
        None => vec![args
            .env
            .clone()
            .unwrap_or_else(|| "potsdamer_platz_1k.hdr".to_owned())],
    };
    std::fs::create_dir_all(&args.out)?;
    let load_start = load_average();
    let mut rows = Vec::new();
    let mut plot_series = Vec::new();
    for m in &maps {
        let (t0, c0) = (Instant::now(), cpu_seconds());
        let (map_rows, series) = run_map(&args, m)?;
        eprintln!(
            "{m}: {:.1} s wall, {:.1} s CPU",
            t0.elapsed().as_secs_f64(),
            cpu_seconds() - c0
        );
        rows.extend(map_rows);
        plot_series = series;
    }
    write_csv(args.out.join("results.csv"), &rows)?;
    print_table(&rows);
    if maps.len() == 1 {
        write_plot(
            args.out.join("rmse.png"),
            &PlotSpec {
                title: format!("RMSE in the oversampled zone, n1 = 10 ({})", rows[0].map),
                x_label: "total samples in oversampled pixels (n1 + n2)".into(),
                y_label: "RMSE".into(),
                log_y: true,
                width: 900,
                height: 560,
            },
            &plot_series,
        )?;
    }
    summarise(&rows);
    println!(
        "load average at the start: {load_start}; at the end: {}",
        load_average()
    );
    println!("wrote {}", args.out.display());
    Ok(())
}

/// The process's CPU time so far (user + system, all threads; `/proc/self/stat`, 0 where there
/// is none): phase timings print it next to the wall time, whose ratio is the parallelism the
/// phase got.
fn cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            // Fields after the parenthesised command name: utime and stime are the 12th and 13th.
            let rest = &s[s.rfind(')')? + 2..];
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
            Some(ticks / 100.0)
        })
        .unwrap_or(0.0)
}

/// The 1/5/15-minute load averages (`/proc/loadavg`; "n/a" where there is none), printed next to
/// the time ratios.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "n/a".to_owned())
}

fn run_map(args: &Args, map_name: &str) -> AnyResult<(Vec<ResultRow>, Vec<Series>)> {
    let ctx = load_context(args, map_name)?;
    let name = ctx.name.clone();
    let out = if args.all_maps.is_some() {
        args.out.join(&name)
    } else {
        args.out.clone()
    };
    std::fs::create_dir_all(&out)?;

    let mut configs = Vec::new();
    let pairs = [(args.n1, args.n2), (10, 10), (10, 30), (10, 70)];
    for (point_set, gen) in generators() {
        if let Some(only) = &args.point_sets {
            if !only.iter().any(|p| p == point_set) {
                continue;
            }
        }
        for &(n1, n2) in &pairs {
            if configs
                .iter()
                .any(|c: &Config| c.point_set == point_set && c.n1 == n1 && c.n2 == n2)
            {
                continue;
            }
            match gen.levels(&[n1, n2]) {
                Ok(levels) => configs.push(Config {
                    point_set,
                    n1,
                    n2,
                    levels,
                }),
                Err(e) => eprintln!("skipping {point_set} {n1}+{n2}: {e}"),
            }
        }
    }

    let mut rows = Vec::new();
    let mut curves: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    // Every configuration's fits and plans depend on the map only, not on the renders: build
    // them all side by side (the fits are single-threaded inside the crate; many small jobs keep
    // both cores busy), then render configuration by configuration.
    let (t, c) = (Instant::now(), cpu_seconds());
    let all_plans: Vec<std::result::Result<_, String>> = configs
        .par_iter()
        .map(|cfg| build_plans(args, &ctx, cfg).map_err(|e| e.to_string()))
        .collect();
    eprintln!(
        "{}: fits and plans of {} configurations: {:.1} s wall, {:.1} s CPU",
        ctx.name,
        configs.len(),
        t.elapsed().as_secs_f64(),
        cpu_seconds() - c
    );
    // The fast route's table cells up front (≈ 1–2 s once per process), as the plans are: else
    // the first pass that needs a cell pays for it (abmc_env's glossy SG products do).
    adaptive_bmc::hemisphere::prepare_fast_route();
    let (t_render, c_render) = (Instant::now(), cpu_seconds());
    for (cfg, built) in configs.iter().zip(all_plans) {
        let (plans, split_plans) = built?;
        let split_plans = split_plans.as_ref().unwrap_or(&plans);
        let mut mask = vec![false; ctx.surface.len()];
        let mut images = Vec::new();
        for method in [
            Method::Abmc,
            Method::Aqmc,
            Method::AbmcSgPrior,
            Method::AqmcSgCv,
            Method::AbmcLobe,
            Method::AqmcLobe,
        ] {
            // The lobe-adapted rows sample other directions: they take the paper rows' sample
            // allocation (as the MIS rows do), so every row has the same samples per pixel.
            let allocation = method.lobe_adapted().then_some(mask.as_slice());
            // The excess rule: the constant-mean BMC rows on the split's remainder plans.
            let excess = args.excess == ExcessArg::Qmc
                && matches!(method, Method::Abmc | Method::AbmcLobe)
                && !ctx.split.split.split().is_empty();
            let (sc, method_plans) = match excess {
                true => (ctx.excess_scenario(args.seed), split_plans),
                false => (ctx.scenario(args.seed), &plans),
            };
            let t = Instant::now();
            let (img, refined) = render_with(&sc, method_plans, method, allocation);
            let seconds = t.elapsed().as_secs_f64();
            if method == Method::Abmc {
                mask = refined;
            } else {
                debug_assert_eq!(mask, refined, "same samples, same criterion");
            }
            rows.push(row(&ctx, method.name(), cfg, &img, &mask, seconds));
            images.push((method.name(), img));
        }
        // MIS at the same sample counts per pixel (n1, or n1 + n2 where ABMC/AQMC refined):
        // pbrt-grade (`mis`) and today's random MIS with a uniform floor (`mis_basic`).
        let (lo, hi) = (cfg.n1, cfg.n1 + cfg.n2);
        let sc = ctx.scenario(args.seed);
        let mis_rows: [(&str, &dyn Fn() -> HdrImage); 2] = [
            ("mis", &|| render_mis_pbrt(&sc, &mask, lo, hi)),
            ("mis_basic", &|| render_mis(&sc, &mask, lo, hi)),
        ];
        // The split rows: the lights' exact integral (no samples: no visibility here) plus an
        // estimator of the remainder at the same samples per pixel.
        let ss = ctx.split_scenario(args.seed);
        for method in [Method::AbmcEnv, Method::AbmcEnvHybrid, Method::AbmcLobe] {
            let t = Instant::now();
            let (img, _) = render_with(&ss, split_plans, method, Some(&mask));
            let name = match method {
                Method::AbmcLobe => "abmc_split",
                m => m.name(),
            };
            rows.push(row(&ctx, name, cfg, &img, &mask, t.elapsed().as_secs_f64()));
            images.push((name, img));
        }
        let t = Instant::now();
        let img = render_mis_pbrt(&ss, &mask, lo, hi);
        rows.push(row(
            &ctx,
            "mis_split",
            cfg,
            &img,
            &mask,
            t.elapsed().as_secs_f64(),
        ));
        images.push(("mis_split", img));
        for (name, draw) in mis_rows {
            let t = Instant::now();
            let img = draw();
            rows.push(row(&ctx, name, cfg, &img, &mask, t.elapsed().as_secs_f64()));
            images.push((name, img));
        }

        if cfg.point_set == "sobol" && cfg.n1 == args.n1 && cfg.n2 == args.n2 {
            write_images(&out, &ctx, &images, &mask)?;
            // The calibrated error bars of abmc_env (examples/common/errormap.rs).
            if args.error_map || args.error_target {
                let env = &images
                    .iter()
                    .find(|(n, _)| *n == "abmc_env")
                    .expect("rendered");
                for t in common::errormap::run(
                    &out,
                    &ctx.name,
                    &ss,
                    split_plans,
                    &mask,
                    &env.1,
                    &ctx.reference,
                    args.error_target,
                )? {
                    rows.push(row(&ctx, t.name, cfg, &t.image, &t.mask, t.seconds));
                }
            }
        }
        report_per_material(&ctx, cfg, &images, &mask);
        if cfg.n1 == 10 {
            for r in rows.iter().rev().take(images.len()) {
                let key = format!("{} {}", r.method, r.point_set);
                let pt = ((r.n1 + r.n2) as f64, r.rmse_oversampled);
                match curves.iter_mut().find(|(k, _)| *k == key) {
                    Some((_, v)) => v.push(pt),
                    None => curves.push((key, vec![pt])),
                }
            }
        }
    }
    eprintln!(
        "{}: render passes, metrics and images of {} configurations: {:.1} s wall, {:.1} s CPU",
        ctx.name,
        configs.len(),
        t_render.elapsed().as_secs_f64(),
        cpu_seconds() - c_render
    );
    let series = curves
        .into_iter()
        .filter(|(k, _)| !k.starts_with("mis") || k.ends_with("sobol"))
        .map(|(k, mut pts)| {
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let line = if k.contains("aqmc") || k.starts_with("mis") {
                LineStyle::Dashed
            } else {
                LineStyle::Solid
            };
            let marker = if k.contains("fibonacci") {
                Marker::Square
            } else if k.contains("optimized") {
                Marker::Triangle
            } else {
                Marker::Circle
            };
            Series::new(k, pts).line(line).marker(marker)
        })
        .collect();
    Ok((rows, series))
}

/// The kernel length scale the shipped optimised sets were optimised for (the optimised sets are
/// chosen before the map is known; `adaptive_bmc::design` ships 0.25, 0.35 and 0.5).
const OPTIMIZED_LENGTH_SCALE: f64 = 0.35;

/// The point-set generators of the study: Sobol (cosine map, hierarchical: level 2 continues the
/// sequence), spherical Fibonacci (level 2 rotated by π), BMC-optimised sets shipped with the
/// crate (independently optimised per level, level 2 rotated by π, as in the paper).
fn generators() -> Vec<(&'static str, Box<dyn PointGenerator>)> {
    let mut g: Vec<(&'static str, Box<dyn PointGenerator>)> = vec![
        ("sobol", Box::new(Sobol::new(HemisphereMap::Cosine))),
        ("fibonacci", Box::new(Fibonacci)),
    ];
    match Optimized::diffuse(OPTIMIZED_LENGTH_SCALE) {
        Ok(o) => g.push(("optimized", Box::new(o))),
        Err(e) => eprintln!("no optimised sets: {e}"),
    }
    g
}

fn load_context(args: &Args, map_name: &str) -> AnyResult<MapContext> {
    let map = load_map(map_name)?;
    let name = Path::new(map_name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| map_name.to_owned());
    let width = args.render_width()?;
    let scene = Scene::default_scene(width, (width / 2).max(2));
    let frame = scene.trace();
    let surface = frame.surface_mask();
    let params = ReferenceParams {
        spp: args.ref_spp,
        ..ReferenceParams::default()
    };
    // The reference render and the SG-mixture fits (map, split remainder) are independent: run
    // them side by side (the fits are single-threaded, the render fills the other core).
    let (t, c) = (Instant::now(), cpu_seconds());
    let (reference, fits) = rayon::join(
        || {
            let t = Instant::now();
            load_or_render(&args.out.join("cache"), &scene, &frame, &map, &params)
                .map(|(r, _cache_file)| (r, t.elapsed().as_secs_f64()))
                .map_err(|e| e.to_string())
        },
        || fit_map_and_split(args, &name, &map, &scene).map_err(|e| e.to_string()),
    );
    let ((reference, ref_seconds), (env_fit, split)) = (reference?, fits?);
    eprintln!(
        "{name}: reference {} spp ({}, {ref_seconds:.1} s), estimated RMS error {:.3e} on the spheres",
        reference.spp,
        if reference.from_cache {
            "cached"
        } else {
            "rendered"
        },
        reference.rms_stderr(Some(&surface)),
    );
    eprintln!(
        "{name}: SG-mixture prior mean fitted ({} lobes, relative L2 {:.3}, sphere-integral error {:.1e}); reference and fits {:.1} s wall, {:.1} s CPU",
        env_fit.mixture.lobes().len(),
        env_fit.relative_l2,
        env_fit.integral_error,
        t.elapsed().as_secs_f64(),
        cpu_seconds() - c
    );
    let average = env_fit.average;
    report_light_error(&name, &split.split, &scene, &frame, &reference.radiance);
    Ok(MapContext {
        split,
        sampler: EnvSampler::new(&map),
        light: EnvSampler::compensated(&map),
        reference: reference.radiance,
        name,
        map,
        scene,
        frame,
        surface,
        env_fit,
        average,
    })
}

/// The SG-mixture prior fit of the map and the light split with its remainder's fit, the two
/// fits side by side; an empty split's remainder is the map texel for texel, and its fit is the
/// map's (the fit is deterministic).
fn fit_map_and_split(
    args: &Args,
    name: &str,
    map: &EnvMap,
    scene: &Scene,
) -> AnyResult<(EnvFit, SplitContext)> {
    let t = Instant::now();
    let ll = LatLongMap::new(map.width, map.height, map.texels.clone())?;
    let mut rule = ClampRule::default();
    if let Some(share) = args.split_share {
        rule.sphere_share = share;
    }
    let split = LightSplit::new(
        &ll,
        &SplitOptions {
            clamp: Clamp::Rule(rule),
            ..SplitOptions::default()
        },
    )?;
    let remainder = EnvMap {
        name: format!("{}_remainder", map.name),
        width: map.width,
        height: map.height,
        texels: split.remainder().texels().to_vec(),
    };
    let (env_fit, remainder_fit) = if remainder.texels == map.texels {
        let fit = fit_sg_mixture(|d| map.lookup(d), &args.prior_fit())?;
        (fit.clone(), fit)
    } else {
        let (a, b) = rayon::join(
            || fit_sg_mixture(|d| map.lookup(d), &args.prior_fit()),
            || fit_sg_mixture(|d| remainder.lookup(d), &args.prior_fit()),
        );
        (a?, b?)
    };
    eprintln!(
        "{name}: light split: {} lights, {:.3} % of the sphere, {:.1} % of the energy (clamp {:.3e}); remainder SG mixture {} lobes, relative L2 {:.3}{} ({:.1} s)",
        split.lights().len(),
        100.0 * split.sphere_share(),
        100.0 * split.energy_share(),
        split.clamp_level(),
        remainder_fit.mixture.lobes().len(),
        remainder_fit.relative_l2,
        if remainder.texels == map.texels {
            ", the map's fit (the remainder is the map)"
        } else {
            ""
        },
        t.elapsed().as_secs_f64()
    );
    Ok((
        env_fit,
        SplitContext {
            residual_light: EnvSampler::residual(&remainder, |d| remainder_fit.mixture.value(d)),
            sampler: EnvSampler::new(&remainder),
            light: EnvSampler::compensated(&remainder),
            remainder,
            split: SceneLights::new(split, scene)?,
            env_fit: remainder_fit,
        },
    ))
}

/// What the render-time light integral (one cluster cut per material) costs in accuracy and
/// time against the exact texel quadrature, on every 8th surface pixel: µs per point of each,
/// the relMSE the clusters alone add against the reference (ε as in `ErrorStats`; compare with
/// the rows' relMSE) and the worst relative error of the light integral itself where it is
/// above 1 % of the pixel's reference.
fn report_light_error(
    name: &str,
    lights: &SceneLights,
    scene: &Scene,
    frame: &common::scene::Frame,
    reference: &HdrImage,
) {
    use common::scene::Pixel;
    if lights.is_empty() {
        eprintln!("{name}: light clusters: empty split");
        return;
    }
    let points: Vec<(usize, &common::scene::Shading)> = frame
        .pixels
        .iter()
        .enumerate()
        .filter_map(|(k, p)| match p {
            Pixel::Surface(s) => Some((k, s)),
            Pixel::Background { .. } => None,
        })
        .step_by(8)
        .collect();
    let t = Instant::now();
    let exact: Vec<DVec3> = points
        .iter()
        .map(|(_, s)| lights.exact_integral(scene, s))
        .collect();
    let us_exact = 1e6 * t.elapsed().as_secs_f64() / points.len() as f64;
    let t = Instant::now();
    let fast: Vec<DVec3> = points
        .iter()
        .map(|(_, s)| lights.integral(scene, s))
        .collect();
    let us_fast = 1e6 * t.elapsed().as_secs_f64() / points.len() as f64;
    let reference: Vec<DVec3> = points.iter().map(|&(k, _)| reference.pixels[k]).collect();
    // The clustered image against the exact one, each pixel carrying the same reference rest.
    let with = |v: &[DVec3]| -> Vec<DVec3> {
        v.iter()
            .zip(&exact)
            .zip(&reference)
            .map(|((a, e), r)| *r - *e + *a)
            .collect()
    };
    let stats = ErrorStats::of(&with(&fast), &reference, None);
    let worst = fast
        .iter()
        .zip(&exact)
        .zip(&reference)
        .filter(|((_, e), r)| luminance(**e) > 0.01 * luminance(**r))
        .map(|((a, e), _)| ((luminance(*a) - luminance(*e)) / luminance(*e)).abs())
        .fold(0.0f64, f64::max);
    let counts: Vec<String> = (0..scene.materials.len())
        .map(|m| lights.clusters(m).len().to_string())
        .collect();
    // The cut's cost per material (its points only).
    let per_material: Vec<String> = (0..scene.materials.len())
        .map(|m| {
            let mine: Vec<_> = points
                .iter()
                .filter(|(_, s)| s.material_index == m)
                .collect();
            let t = Instant::now();
            let sum: DVec3 = mine.iter().map(|(_, s)| lights.integral(scene, s)).sum();
            std::hint::black_box(sum);
            format!(
                "{:.1}",
                1e6 * t.elapsed().as_secs_f64() / mine.len().max(1) as f64
            )
        })
        .collect();
    eprintln!(
        "{name}: light clusters per material {} of {} nodes: {us_fast:.1} µs per point ({} by material) vs {us_exact:.1} µs exact; relMSE added {:.1e}, worst relative error of the light integral {worst:.1e} ({} points)",
        counts.join("/"),
        lights.split().nodes().len(),
        per_material.join("/"),
        stats.relmse,
        points.len()
    );
}

impl MapContext {
    fn scenario(&self, seed: u64) -> Scenario<'_> {
        Scenario {
            map: &self.map,
            sampler: &self.sampler,
            light: &self.light,
            scene: &self.scene,
            pixels: &self.frame,
            mixture: &self.env_fit.mixture,
            residual_light: None,
            seed,
            lights: None,
            clamp: None,
        }
    }

    /// [`MapContext::scenario`] with the excess rule of the constant-mean rows at the light
    /// split's clamp level (`--excess qmc`; `None` for an empty split).
    fn excess_scenario(&self, seed: u64) -> Scenario<'_> {
        let split = self.split.split.split();
        Scenario {
            clamp: (!split.is_empty()).then(|| split.clamp_level()),
            ..self.scenario(seed)
        }
    }

    /// The split scenario: the remainder as the environment, the lights added exactly.
    fn split_scenario(&self, seed: u64) -> Scenario<'_> {
        Scenario {
            map: &self.split.remainder,
            sampler: &self.split.sampler,
            light: &self.split.light,
            scene: &self.scene,
            pixels: &self.frame,
            mixture: &self.split.env_fit.mixture,
            residual_light: Some(&self.split.residual_light),
            seed,
            lights: Some(&self.split.split),
            clamp: None,
        }
    }
}

/// Fits the hyperparameters by the held-out rule (held-out integrals on Fibonacci training
/// normals, `docs/hyperparameters.md`) for a mean model, on the union of the levels: the GLS and
/// constant means by `--fit-score` and `--fit-levels` (scoring the estimate at every level of
/// `levels`, or at the union only), the SG-mixture mean by `--mixture-fit-score` and
/// `--mixture-fit-levels`.
fn fit(
    args: &Args,
    levels: &[usize],
    hemisphere_levels: &[usize],
    training: &TrainingSet,
    measure: &SgMeasure,
    mean: MeanModel,
) -> adaptive_bmc::Result<FittedHyper> {
    let (score, scored) = match mean {
        MeanModel::Mixture(_) => (args.mixture_fit_score, args.mixture_fit_levels),
        _ => (args.fit_score, args.fit_levels),
    };
    hyper::fit(
        training,
        &FitOptions {
            rule: match score {
                FitScoreArg::Balanced => hyper::Rule::HeldOutBalanced,
                FitScoreArg::Relative => hyper::Rule::HeldOutRelative,
            },
            mean,
            measure: measure.clone(),
            levels: match scored {
                FitLevelsArg::Every | FitLevelsArg::Criterion => levels.to_vec(),
                FitLevelsArg::Union => Vec::new(),
            },
            hemisphere_levels: match scored {
                FitLevelsArg::Criterion => hemisphere_levels.to_vec(),
                _ => Vec::new(),
            },
            ..FitOptions::default()
        },
    )
}

/// The environment a set of plans models: the whole map, or the remainder of the light split.
struct Environment<'a> {
    map: &'a EnvMap,
    mixture: &'a SgMixture,
    average: DVec3,
}

/// Fits one prior pair per material (constant mean, SG-mixture residual) by the crate's default
/// rule on the levels' union, for radiance `env`; also returns a description of the fit.
fn fit_priors(
    args: &Args,
    ctx: &MapContext,
    cfg: &Config,
    env: &Environment,
    hemisphere_levels: &[usize],
) -> AnyResult<(Vec<common::abmc::PriorPair>, String)> {
    let union = cfg.levels[0].concat(&cfg.levels[1])?;
    let f = |d: DVec3| env.map.lookup(d);
    let normals = training_normals();
    // The held-out rule scores integrals of a measure: by default the diffuse one, and the
    // fitted prior is shared by every sphere (the GP models the radiance, not the BRDF); with
    // --fit-per-material each material is fitted with its own measure (a glossy lobe 45° off
    // the normal for the glossy spheres).
    let samples = TrainingSet::from_fn(&union, &normals, f)?;
    let mut priors: Vec<common::abmc::PriorPair> = Vec::new();
    let mut fitted = Vec::new();
    for m in &ctx.scene.materials {
        let measure = match *m {
            MaterialKind::Glossy { sharpness, albedo } if args.fit_per_material => {
                VmfMaterial { sharpness, albedo }.measure(std::f64::consts::FRAC_1_SQRT_2)?
            }
            _ => SgMeasure::diffuse(1.0)?,
        };
        if !args.fit_per_material {
            if let Some(first) = priors.first().cloned() {
                priors.push(first);
                continue;
            }
        }
        let (pair, text) = fit_pair(
            args,
            &cfg.level_sizes(),
            hemisphere_levels,
            samples.clone(),
            &measure,
            env,
            None,
        )?;
        priors.push(pair);
        fitted.push(format!(
            "{} {text}",
            if args.fit_per_material {
                m.label()
            } else {
                "all materials".to_owned()
            },
        ));
    }
    Ok((priors, fitted.join(", ")))
}

/// Fits one (constant-mean, SG-mixture residual) prior pair on `samples` with the held-out
/// integrals of `measure`; also returns `ℓ a/b η a/b`.
fn fit_pair(
    args: &Args,
    levels: &[usize],
    hemisphere_levels: &[usize],
    samples: TrainingSet,
    measure: &SgMeasure,
    env: &Environment,
    qmc_ratios: Option<&[f64]>,
) -> AnyResult<(common::abmc::PriorPair, String)> {
    let f = |d: DVec3| env.map.lookup(d);
    let training = samples.with_references(measure, 4096, Some(env.mixture), f)?;
    // QMC's held-out score on the same training hemispheres and levels, beside the fit's.
    let qmc_score = qmc_ratios
        .map(|r| qmc_held_out_score(&training, levels, r))
        .transpose()?;
    let const_mean = match args.prior_mean {
        PriorMeanArg::Average => MeanModel::Constant(env.average),
        PriorMeanArg::Gls => MeanModel::Gls,
    };
    let (h_const, h_mix) = rayon::join(
        || {
            fit(
                args,
                levels,
                hemisphere_levels,
                &training,
                measure,
                const_mean,
            )
        },
        || {
            fit(
                args,
                levels,
                hemisphere_levels,
                &training,
                measure,
                MeanModel::Mixture(env.mixture.clone()),
            )
        },
    );
    let (h_const, h_mix) = (h_const?, h_mix?);
    Ok((
        (
            h_const.prior(ConstantMean(env.average))?,
            h_mix.prior(ConstantMean::ZERO)?,
        ),
        format!(
            "ℓ {:.3}/{:.3} η {:.0e}/{:.0e}{}",
            h_const.length_scale,
            h_mix.length_scale,
            h_const.noise_ratio,
            h_mix.noise_ratio,
            qmc_score.map_or_else(String::new, |q| format!(
                " (held-out score {:.2}, QMC {q:.2})",
                h_const.score
            ))
        ),
    ))
}

/// The balanced held-out score ([`hyper::balanced_score`]) of QMC on the training hemispheres,
/// at every level of `levels` (prefix sizes): `(1/m) Σ_{i<m} r_i y_i` with `r_i = p(x_i) /
/// pdf(x_i)` of the training directions (the same in every hemisphere's local frame).
fn qmc_held_out_score(training: &TrainingSet, levels: &[usize], ratios: &[f64]) -> AnyResult<f64> {
    let refs = training
        .references()
        .expect("the training set was given references");
    let mut pairs = Vec::with_capacity(levels.len() * refs.len());
    for &m in levels {
        for (h, r) in refs.iter().enumerate() {
            let sum: DVec3 = training.values(h)[..m]
                .iter()
                .zip(ratios)
                .map(|(y, q)| *y * *q)
                .sum();
            pairs.push((sum / m as f64, *r));
        }
    }
    Ok(hyper::balanced_score(&pairs)?)
}

/// The priors of the lobe-adapted rows (`--lobe-fit warped`, the default): per glossy material,
/// the same rule as [`fit_priors`] run on the directions those rows sample — the levels' union
/// pushed through the material's vMF warp at a view 45° off the normal (the middle of the view
/// bins) — with that material's own measure at that view as the held-out integral (references
/// importance-sampled from the lobe). The diffuse material's lobe rows sample the paper's
/// cosine directions and keep `shared`. `--lobe-fit shared`: every lobe row uses `shared`.
fn fit_lobe_priors(
    args: &Args,
    ctx: &MapContext,
    cfg: &Config,
    env: &Environment,
    shared: &[common::abmc::PriorPair],
    hemisphere_levels: &[usize],
) -> AnyResult<(Vec<common::abmc::PriorPair>, String)> {
    if args.lobe_fit == LobeFitArg::Shared {
        return Ok((shared.to_vec(), "as above".to_owned()));
    }
    let normals = training_normals();
    // One independent fit per glossy material, in parallel; results in material order.
    let per_material: Vec<std::result::Result<_, String>> = ctx
        .scene
        .materials
        .par_iter()
        .zip(shared)
        .map(|(m, shared_pair)| {
            let MaterialKind::Glossy { sharpness, albedo } = *m else {
                return Ok((shared_pair.clone(), None));
            };
            lobe_pair(
                args,
                cfg,
                env,
                &normals,
                hemisphere_levels,
                sharpness,
                albedo,
            )
            .map(|(pair, text)| (pair, Some(format!("{} {text}", m.label()))))
            .map_err(|e| e.to_string())
        })
        .collect();
    let mut priors = Vec::new();
    let mut fitted = Vec::new();
    for r in per_material {
        let (pair, text) = r?;
        priors.push(pair);
        fitted.extend(text);
    }
    Ok((priors, fitted.join(", ")))
}

/// [`fit_lobe_priors`] for one glossy material: its vMF warp and measure at a view 45° off the
/// normal.
fn lobe_pair(
    args: &Args,
    cfg: &Config,
    env: &Environment,
    normals: &[DVec3],
    hemisphere_levels: &[usize],
    sharpness: f64,
    albedo: f64,
) -> AnyResult<(common::abmc::PriorPair, String)> {
    let f = |d: DVec3| env.map.lookup(d);
    let cos = std::f64::consts::FRAC_1_SQRT_2;
    let mirror = DVec3::new((1.0 - cos * cos).sqrt(), 0.0, cos);
    let warp = adaptive_bmc::warp::LobeWarp::vmf(mirror, sharpness)?;
    let mut dirs = Vec::new();
    let mut ratios = Vec::new();
    for level in &cfg.levels {
        let (set, pdf) = warp.warp_set(level, common::lobe::base_map(level))?;
        dirs.extend_from_slice(set.directions());
        // p / pdf of each direction (QMC's weights up to 1/N), p = albedo · vMF · cos.
        ratios.extend(set.directions().iter().zip(&pdf).map(|(w, q)| {
            albedo * common::scene::vmf_pdf(mirror, sharpness, *w) * w.z.max(0.0) / q
        }));
    }
    let union = PointSet::from_directions(dirs, SampleDensity::Unknown)?;
    let measure = VmfMaterial { sharpness, albedo }.measure(cos)?;
    let samples = TrainingSet::from_fn(&union, normals, f)?;
    fit_pair(
        args,
        &cfg.level_sizes(),
        hemisphere_levels,
        samples,
        &measure,
        env,
        Some(&ratios),
    )
}

/// The training normals of every hyperparameter fit.
fn training_normals() -> Vec<DVec3> {
    fibonacci_sphere(256, 0.5)
}

/// The level index (0: level 1 only, 1: both levels) the colour-entropy criterion at
/// `threshold` gives each training hemisphere: from the whole map's values at the paper's
/// level-1 directions about its normal, as the renderer decides per pixel (the lobe rows take
/// the paper rows' allocation, and the split rows too).
fn criterion_levels(ctx: &MapContext, cfg: &Config, threshold: f64) -> AnyResult<Vec<usize>> {
    let criterion = ColorEntropy::new(threshold)?;
    let level1 = TrainingSet::from_fn(&cfg.levels[0], &training_normals(), |d| ctx.map.lookup(d))?;
    Ok((0..level1.len())
        .map(|h| {
            let refine = criterion.should_refine(&LevelInfo {
                level: 1,
                values: level1.values(h),
                estimate: Estimate::new(DVec3::ZERO, DVec3::ZERO),
                scaled_std: None,
            });
            usize::from(refine)
        })
        .collect())
}

/// The plans of one configuration: on the whole map (the paper's rows) and on the remainder of
/// the light split (the split rows; `None` for an empty split, whose remainder is the map: the
/// split rows then use the whole-map plans), with one colour-entropy threshold.
fn build_plans(args: &Args, ctx: &MapContext, cfg: &Config) -> AnyResult<(Plans, Option<Plans>)> {
    let t = Instant::now();
    let whole = Environment {
        map: &ctx.map,
        mixture: &ctx.env_fit.mixture,
        average: ctx.average,
    };
    let rest = Environment {
        map: &ctx.split.remainder,
        mixture: &ctx.split.env_fit.mixture,
        average: ctx.split.env_fit.average,
    };
    // The colour-entropy threshold does not depend on the hyperparameters (the contrast of the
    // level-1 values): it comes first, so the rule can score each training hemisphere at the
    // level the criterion gives it (`--fit-levels criterion`).
    let threshold = match args.threshold {
        Some(t) => ColorEntropy::new(t)?.threshold(),
        None => auto_threshold_on(
            &ctx.scenario(args.seed),
            cfg.levels[0].directions(),
            args.oversample,
        ),
    };
    // Only `--fit-levels criterion` (or `--mixture-fit-levels criterion`) reads them.
    let hemisphere_levels =
        if [args.fit_levels, args.mixture_fit_levels].contains(&FitLevelsArg::Criterion) {
            criterion_levels(ctx, cfg, threshold)?
        } else {
            Vec::new()
        };
    // The fits on the whole map and on the remainder are independent (the defaults' run time
    // is mostly these fits, which are single-threaded inside the crate): run them side by side.
    let fit_env = |env: &Environment| -> std::result::Result<_, String> {
        let (priors, fitted) =
            fit_priors(args, ctx, cfg, env, &hemisphere_levels).map_err(|e| e.to_string())?;
        let (lobe_priors, lobe_fitted) =
            fit_lobe_priors(args, ctx, cfg, env, &priors, &hemisphere_levels)
                .map_err(|e| e.to_string())?;
        Ok((priors, fitted, lobe_priors, lobe_fitted))
    };
    let (whole_fit, split) = rayon::join(
        || fit_env(&whole),
        || {
            (!ctx.split.split.is_empty())
                .then(|| fit_env(&rest))
                .transpose()
        },
    );
    let (priors, fitted, lobe_priors, lobe_fitted) = whole_fit?;
    let split = split?.map(
        |(split_priors, split_fitted, split_lobe_priors, split_lobe_fitted)| {
            (
                split_priors,
                split_lobe_priors,
                format!("{split_fitted}; lobe rows on the remainder: {split_lobe_fitted}"),
            )
        },
    );
    let fit_seconds = t.elapsed().as_secs_f64();
    let mut plans = Plans::with_lobe_priors(&ctx.scene, &cfg.levels, &priors, &lobe_priors)?;
    plans.threshold = threshold;
    if args.prior_mean == PriorMeanArg::Gls {
        plans.gls = Some(Gls::new(&plans, cfg.levels.len())?);
    }
    let split_text = split
        .as_ref()
        .map_or_else(|| "empty split, as above".to_owned(), |s| s.2.clone());
    let split_plans = match split {
        Some((split_priors, split_lobe_priors, _)) => {
            let mut p = Plans::with_lobe_priors(
                &ctx.scene,
                &cfg.levels,
                &split_priors,
                &split_lobe_priors,
            )?;
            p.threshold = plans.threshold;
            if args.prior_mean == PriorMeanArg::Gls {
                p.gls = Some(Gls::new(&p, cfg.levels.len())?);
            }
            Some(p)
        }
        None => None,
    };
    eprintln!(
        "{}: {} {}+{}: constant/SG-mixture mean: {fitted}; lobe rows: {lobe_fitted}; on the remainder: {split_text}; threshold {:.4}; fit {:.1} s, plans {:.1} s",
        ctx.name,
        cfg.point_set,
        cfg.n1,
        cfg.n2,
        plans.threshold,
        fit_seconds,
        t.elapsed().as_secs_f64() - fit_seconds
    );
    Ok((plans, split_plans))
}

fn row(
    ctx: &MapContext,
    method: &str,
    cfg: &Config,
    img: &HdrImage,
    mask: &[bool],
    seconds: f64,
) -> ResultRow {
    let over = ctx.oversampled(mask);
    let o = ErrorStats::of(&img.pixels, &ctx.reference.pixels, Some(&over));
    let a = ErrorStats::of(&img.pixels, &ctx.reference.pixels, Some(&ctx.surface));
    ResultRow {
        map: ctx.name.clone(),
        method: method.to_owned(),
        point_set: cfg.point_set.to_owned(),
        n1: cfg.n1,
        n2: cfg.n2,
        rmse_oversampled: o.rmse,
        rmse_all: a.rmse,
        oversampled_fraction: over.iter().filter(|&&b| b).count() as f64
            / ctx.surface.iter().filter(|&&b| b).count().max(1) as f64,
        seconds,
        relmse_oversampled: o.relmse,
        relmse_all: a.relmse,
        median_rel_oversampled: o.median_rel,
        median_rel_all: a.median_rel,
        p99_rel_all: a.p99_rel,
    }
}

/// Per sphere (material): relMSE and median relative error of the paper's and the lobe rows,
/// all surface pixels of that sphere, then the lobe rows on the pixels with level 1 only and on
/// the refined ones (stderr).
fn report_per_material(
    ctx: &MapContext,
    cfg: &Config,
    images: &[(&str, HdrImage)],
    refined: &[bool],
) {
    use common::scene::Pixel;
    let mut line = format!(
        "{}: {} {}+{} per sphere (relMSE/median):",
        ctx.name, cfg.point_set, cfg.n1, cfg.n2
    );
    let mut by_level = format!(
        "{}: {} {}+{} per sphere and level (relMSE/median, level 1 only | refined):",
        ctx.name, cfg.point_set, cfg.n1, cfg.n2
    );
    for (mi, m) in ctx.scene.materials.iter().enumerate() {
        let mask: Vec<bool> = ctx
            .frame
            .pixels
            .iter()
            .map(|p| matches!(p, Pixel::Surface(s) if s.material_index == mi))
            .collect();
        line += &format!(" [{}]", m.label());
        for name in ["abmc", "aqmc", "abmc_lobe", "aqmc_lobe", "abmc_env", "mis"] {
            if let Some((_, img)) = images.iter().find(|(n, _)| *n == name) {
                let e = ErrorStats::of(&img.pixels, &ctx.reference.pixels, Some(&mask));
                line += &format!(" {name} {:.2e}/{:.2e}", e.relmse, e.median_rel);
            }
        }
        by_level += &format!(" [{}]", m.label());
        for name in [
            "abmc_lobe",
            "aqmc_lobe",
            "abmc_env",
            "abmc_env_hybrid",
            "mis",
            "mis_split",
        ] {
            if let Some((_, img)) = images.iter().find(|(n, _)| *n == name) {
                let part = |want: bool| -> Vec<bool> {
                    mask.iter()
                        .zip(refined)
                        .map(|(&a, &r)| a && r == want)
                        .collect()
                };
                let e1 = ErrorStats::of(&img.pixels, &ctx.reference.pixels, Some(&part(false)));
                let e2 = ErrorStats::of(&img.pixels, &ctx.reference.pixels, Some(&part(true)));
                by_level += &format!(
                    " {name} {:.2e}/{:.2e} | {:.2e}/{:.2e}",
                    e1.relmse, e1.median_rel, e2.relmse, e2.median_rel
                );
            }
        }
    }
    eprintln!("{line}");
    eprintln!("{by_level}");
    report_contributions(ctx, cfg, images, refined);
}

/// Which pixels carry the all-pixel relMSE: per sphere, level (1 only / refined) and tercile
/// of the reference luminance (over that sphere), each cell's share of the all-surface relMSE
/// (ε of the all-surface mean), for `abmc_env` and `mis`.
fn report_contributions(
    ctx: &MapContext,
    cfg: &Config,
    images: &[(&str, HdrImage)],
    refined: &[bool],
) {
    use common::scene::Pixel;
    let lum = |c: DVec3| luminance(c);
    let surf: Vec<usize> = (0..ctx.surface.len()).filter(|&k| ctx.surface[k]).collect();
    let mean_r = surf
        .iter()
        .map(|&k| lum(ctx.reference.pixels[k]))
        .sum::<f64>()
        / surf.len() as f64;
    let eps = common::metrics::RELMSE_EPS_FACTOR * mean_r * mean_r;
    let mut line = format!(
        "{}: {} {}+{} relMSE contributions (sphere, L1|refined, dim/mid/bright terciles of the sphere's reference):",
        ctx.name, cfg.point_set, cfg.n1, cfg.n2
    );
    let mut worst = format!(
        "{}: {} {}+{} share of relMSE (all pixels) held by the 10 worst pixels (the worst one at x,y):",
        ctx.name, cfg.point_set, cfg.n1, cfg.n2
    );
    for name in ["abmc_env", "mis", "mis_split"] {
        let Some((_, img)) = images.iter().find(|(n, _)| *n == name) else {
            continue;
        };
        let mut terms: Vec<(f64, usize)> = surf
            .iter()
            .map(|&k| {
                let (r, x) = (lum(ctx.reference.pixels[k]), lum(img.pixels[k]));
                ((x - r) * (x - r) / (r * r + eps), k)
            })
            .collect();
        terms.sort_by(|a, b| b.0.total_cmp(&a.0));
        let total: f64 = terms.iter().map(|t| t.0).sum();
        let top: f64 = terms.iter().take(10).map(|t| t.0).sum();
        if let Some(&(first, k)) = terms.first().filter(|_| total > 0.0) {
            let w = ctx.frame.width;
            worst += &format!(
                " {name} {:.0} % ({},{}: {:.0} %)",
                100.0 * top / total,
                k % w,
                k / w,
                100.0 * first / total
            );
        }
        line += &format!(" {name}");
        for (mi, m) in ctx.scene.materials.iter().enumerate() {
            let ks: Vec<usize> = surf
                .iter()
                .copied()
                .filter(|&k| matches!(&ctx.frame.pixels[k], Pixel::Surface(s) if s.material_index == mi))
                .collect();
            let mut ys: Vec<f64> = ks.iter().map(|&k| lum(ctx.reference.pixels[k])).collect();
            ys.sort_by(f64::total_cmp);
            let t1 = ys[ys.len() / 3];
            let t2 = ys[2 * ys.len() / 3];
            let mut cells = [0.0f64; 6];
            for &k in &ks {
                let r = lum(ctx.reference.pixels[k]);
                let x = lum(img.pixels[k]);
                let e = (x - r) * (x - r) / (r * r + eps) / surf.len() as f64;
                let t = if r < t1 {
                    0
                } else if r < t2 {
                    1
                } else {
                    2
                };
                cells[t + if refined[k] { 3 } else { 0 }] += e;
            }
            line += &format!(
                " [{}] {:.1e}/{:.1e}/{:.1e}|{:.1e}/{:.1e}/{:.1e}",
                m.label(),
                cells[0],
                cells[1],
                cells[2],
                cells[3],
                cells[4],
                cells[5]
            );
        }
    }
    eprintln!("{line}");
    eprintln!("{worst}");
}

impl MapContext {
    /// The oversampled surface pixels.
    fn oversampled(&self, mask: &[bool]) -> Vec<bool> {
        mask.iter()
            .zip(&self.surface)
            .map(|(a, b)| *a && *b)
            .collect()
    }
}

/// Fig. 1(a)–(c): reference, every method's image with its relative-error heat map (one colour
/// scale for all), the sampling map, close-ups of the most oversampled zone.
fn write_images(
    out: &Path,
    ctx: &MapContext,
    images: &[(&str, HdrImage)],
    mask: &[bool],
) -> AnyResult<()> {
    let exposure = exposure_for_mean(&ctx.reference, Some(&ctx.surface), 0.18);
    write_png(out.join("reference.png"), &ctx.reference, exposure)?;
    write_exr(out.join("reference.exr"), &ctx.reference)?;
    let (w, h) = (ctx.frame.width, ctx.frame.height);
    for (name, img) in images {
        write_png(out.join(format!("{name}.png")), img, exposure)?;
        write_exr(out.join(format!("{name}.exr")), img)?;
        let errors = relative_error_map(&img.pixels, &ctx.reference.pixels, Some(&ctx.surface));
        write_heat_map(
            out.join(format!("{name}_relerr.png")),
            w,
            h,
            &errors,
            HeatScale::default(),
            &format!("{name}: |Y - Yref| / Yref"),
        )?;
    }
    write_rgb8_png(
        out.join("sampling_map.png"),
        &sampling_map(w, h, mask, Some(&ctx.surface)),
    )?;
    // The window (a quarter of the height, 3:2) with the most oversampled pixels.
    let ch = (h / 4).max(4).min(h);
    let cw = (ch * 3 / 2).min(w);
    let mut best = (0, 0, 0usize);
    for y in (0..=h - ch).step_by(2) {
        for x in (0..=w - cw).step_by(2) {
            let c = (y..y + ch)
                .flat_map(|yy| (x..x + cw).map(move |xx| yy * w + xx))
                .filter(|&k| mask[k] && ctx.surface[k])
                .count();
            if c > best.2 {
                best = (x, y, c);
            }
        }
    }
    let crop = Rect {
        x: best.0,
        y: best.1,
        width: cw,
        height: ch,
    };
    let get = |m: Method| {
        &images
            .iter()
            .find(|(name, _)| *name == m.name())
            .expect("rendered")
            .1
    };
    let side = side_by_side(
        &[&ctx.reference, get(Method::Abmc), get(Method::Aqmc)],
        Some(crop),
        4,
        4,
        DVec3::ONE,
    );
    write_png(out.join("closeup_reference_abmc_aqmc.png"), &side, exposure)?;
    Ok(())
}

/// The paper's headline comparisons next to ours.
fn summarise(rows: &[ResultRow]) {
    let find = |map: &str, m: &str, ps: &str, n1: usize, n2: usize| {
        rows.iter().find(|r| {
            r.map == map && r.method == m && r.point_set == ps && r.n1 == n1 && r.n2 == n2
        })
    };
    let mut maps: Vec<&str> = rows.iter().map(|r| r.map.as_str()).collect();
    maps.dedup();
    println!();
    println!("time per render pass relative to `mis` (same run, same samples per pixel)");
    for map in &maps {
        let mut configs: Vec<(&str, usize, usize)> = rows
            .iter()
            .filter(|r| r.map == *map)
            .map(|r| (r.point_set.as_str(), r.n1, r.n2))
            .collect();
        configs.dedup();
        for (ps, n1, n2) in configs {
            let Some(mis) = find(map, "mis", ps, n1, n2) else {
                continue;
            };
            let ratios: Vec<String> = rows
                .iter()
                .filter(|r| r.map == *map && r.point_set == ps && r.n1 == n1 && r.n2 == n2)
                .filter(|r| r.method != "mis")
                .map(|r| format!("{} {:.2}", r.method, r.seconds / mis.seconds.max(1e-9)))
                .collect();
            println!(
                "{map}: {ps} {n1}+{n2}: mis {:.3} s; {}",
                mis.seconds,
                ratios.join(", ")
            );
        }
    }
    println!();
    println!("paper vs this run (oversampled zone; positive = QMC's RMSE above BMC's)");
    for map in maps {
        if let (Some(b), Some(q)) = (
            find(map, "abmc", "sobol", 40, 40),
            find(map, "aqmc", "sobol", 40, 40),
        ) {
            println!(
                "{map}: 40+40 Sobol: AQMC RMSE {:+.2}% vs ABMC (paper +6.83%); render time ABMC/AQMC {:.2} (paper 6.6 s / 6.6 s)",
                percent_higher(q.rmse_oversampled, b.rmse_oversampled),
                b.seconds / q.seconds.max(1e-9)
            );
        }
        for n2 in [10, 30, 70] {
            if let (Some(b), Some(q)) = (
                find(map, "abmc", "sobol", 10, n2),
                find(map, "aqmc", "sobol", 10, n2),
            ) {
                println!(
                    "{map}: 10+{n2} Sobol: ABMC RMSE {:+.2}% vs AQMC (paper ≈ −5%); time ratio {:.2}",
                    percent_higher(b.rmse_oversampled, q.rmse_oversampled),
                    b.seconds / q.seconds.max(1e-9)
                );
            }
        }
    }
}

//! Renderer building blocks for the paper-reproduction example (§4 of the
//! adaptive-BMC paper): environment map loading and importance sampling, a
//! small sphere scene, a multiple-importance-sampled reference render, image
//! output, error metrics, plots and CSV tables.
//!
//! `abmc.rs` (the estimators of the paper example), `study.rs` (references for the map
//! studies), `split_lights.rs` (the light split at render time) and `envsampling.rs` (its 1D
//! distributions are the library's `distribution::PiecewiseConstant1D`) use the
//! `adaptive_bmc` library; everything else shares only `glam` types. Each example that does
//! `mod common;` compiles all of this, hence the `dead_code` allowance.
//!
//! World frame: right-handed, **z up**. A direction's polar angle θ is measured
//! from +z and its azimuth is φ = atan2(y, x) ∈ [0, 2π), so φ = 0 is +x and
//! φ = π/2 is +y. Map pixel (row i, column j) has its centre at
//! θ = (i + ½)π/H, φ = (j + ½)2π/W (row 0 = zenith).
//!
//! Wiring an estimator in (per surface pixel: f = `map.lookup(ω)`, known
//! factor p = `scene.material(s).density(s.normal, s.mirror(), ω)`):
//!
//! ```ignore
//! let map = envmap::default_map()?;
//! let scene = scene::Scene::default_scene(scene::DEFAULT_WIDTH, scene::DEFAULT_HEIGHT);
//! let frame = scene.trace();
//! let surface = frame.surface_mask();
//! let (reference, _) = reference::load_or_render(out, &scene, &frame, &map, &Default::default())?;
//! let img = render::render_par(&frame, &map, Some("ABMC"), |_k, s| estimate(s, scene.material(s)));
//! let e = metrics::rmse(&img.pixels, &reference.radiance.pixels, Some(&oversampled_mask));
//! ```
#![allow(dead_code)]

pub mod abmc;
pub mod csvout;
pub mod envmap;
pub mod envsampling;
pub mod errormap;
pub mod hdrimage;
pub mod heatmap;
pub mod hybrid;
pub mod image_out;
pub mod lobe;
pub mod metrics;
pub mod mis;
pub mod mixture;
pub mod plot;
pub mod reference;
pub mod render;
pub mod rng;
pub mod scene;
pub mod split_lights;
pub mod study;
pub mod text;

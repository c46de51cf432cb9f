//! The per-pixel cost of BQ over the visibility ([`adaptive_bmc::visibility`]), as the occlusion
//! renderer's `abmc_env` / `bq_visibility` rows pay it: a known radiance of 64 × 32 cells (the
//! renderer's `KNOWN_CELLS`) of a fixed SG-mixture map, 256 shading points with 40 visibility
//! samples each (a fixed spiral rotated per point, occluded below a tilted wall), `(ℓ, η)` fixed
//! as after the renderer's pooled rule, one `integrate` per point. Each path is its own
//! `#[inline(never)]` function over all 256 points, after a warm-up pass. Run under callgrind:
//!
//! ```text
//! cargo bench --bench visibility --no-run
//! valgrind --tool=callgrind --toggle-collect=visibility::run_diffuse \
//!     --toggle-collect=visibility::run_glossy --toggle-collect=visibility::run_factor \
//!     target/release/deps/visibility-<hash> 40
//! callgrind_annotate --inclusive=yes callgrind.out.<pid> | grep 'visibility::run_'
//! ```
//!
//! Each `run_*` inclusive count / 512 is the instructions per pixel (the warm-up and the timed
//! pass both run inside it; `run_factor`: one `(ℓ, η)` fixed rule over a single-value grid,
//! i.e. the factorisation, kernel matrix and solves without the known radiance, measured
//! through a radiance of one point light). The
//! argument is the sample count (default 40). Without valgrind it runs once and prints the
//! wall-clock time per pixel of each path (a smoke test; use callgrind counts for decisions).

use std::hint::black_box;
use std::time::Instant;

use adaptive_bmc::prelude::*;
use adaptive_bmc::visibility::{KnownRadiance, LengthScale, PointLight, VisibilityQuadrature};
use glam::DVec3;

mod support;

/// The length scale and noise ratio the renderer's pooled rule picks most often
/// (`docs/occlusion.md`).
const ELL: f64 = 0.5;
const ETA: f64 = 0.03;

struct Pixel {
    frame: Frame,
    diffuse: SgMeasure,
    glossy: SgMeasure,
    dirs: Vec<DVec3>,
    vis: Vec<f64>,
}

struct Setup {
    known: KnownRadiance,
    point: KnownRadiance,
    rule: VisibilityQuadrature,
    pixels: Vec<Pixel>,
}

/// A fixed SG mixture as `cols × cols/2` cells: each cell's power (8 × 8 sub-samples) at its
/// luminance-weighted centroid, as the renderer's `map_cells`.
fn cells(cols: usize) -> Vec<PointLight> {
    let env = SgMixture::random(42, 12, (2.0, 60.0));
    let rows = cols / 2;
    let sub = 8;
    let mut out = Vec::new();
    for i in 0..rows {
        for j in 0..cols {
            let (mut power, mut dir) = (DVec3::ZERO, DVec3::ZERO);
            for a in 0..sub {
                let (t0, t1) = (
                    (i * sub + a) as f64 / (rows * sub) as f64 * std::f64::consts::PI,
                    (i * sub + a + 1) as f64 / (rows * sub) as f64 * std::f64::consts::PI,
                );
                let om = (t0.cos() - t1.cos()) * std::f64::consts::TAU / (cols * sub) as f64;
                let theta = 0.5 * (t0 + t1);
                for b in 0..sub {
                    let phi =
                        ((j * sub + b) as f64 + 0.5) / (cols * sub) as f64 * std::f64::consts::TAU;
                    let d = DVec3::new(
                        theta.sin() * phi.cos(),
                        theta.sin() * phi.sin(),
                        theta.cos(),
                    );
                    let l = env.value(d);
                    power += l * om;
                    dir += d * (l.element_sum() * om);
                }
            }
            out.push(PointLight {
                direction: dir.normalize(),
                power,
            });
        }
    }
    out
}

fn setup(n: usize) -> Setup {
    let known = KnownRadiance::new(None, cells(64)).unwrap();
    let point = KnownRadiance::new(
        None,
        vec![PointLight {
            direction: DVec3::Z,
            power: DVec3::ONE,
        }],
    )
    .unwrap();
    let rule = VisibilityQuadrature::new(LengthScale::Fixed(ELL), ETA).unwrap();
    let ggx = Brdf::microfacet(Distribution::Ggx, 0.25, 0.8).unwrap();
    let wall = DVec3::new(0.6, 0.2, 0.77).normalize();
    let pixels = support::shading_points()
        .into_iter()
        .enumerate()
        .map(|(k, (normal, view))| {
            let frame = Frame::from_normal(normal).unwrap();
            let wo = frame.to_local(view);
            // A Fibonacci spiral with cosine-like density, rotated per pixel.
            let rot = k as f64 * 0.618_034 * std::f64::consts::TAU;
            let dirs: Vec<DVec3> = (0..n)
                .map(|i| {
                    let z = (1.0 - (i as f64 + 0.5) / n as f64).sqrt();
                    let r = (1.0 - z * z).sqrt();
                    let phi = i as f64 * 2.399_963_229_728_653 + rot;
                    DVec3::new(r * phi.cos(), r * phi.sin(), z)
                })
                .collect();
            // Occluded on one side of a tilted wall (world frame).
            let vis = dirs
                .iter()
                .map(|d| f64::from(frame.to_world(*d).dot(wall) > 0.1))
                .collect();
            Pixel {
                frame,
                diffuse: SgMeasure::diffuse(0.5).unwrap(),
                glossy: ggx.to_measure(wo).unwrap(),
                dirs,
                vis,
            }
        })
        .collect();
    Setup {
        known,
        point,
        rule,
        pixels,
    }
}

#[inline(never)]
fn run_diffuse(s: &Setup) -> DVec3 {
    let mut t = DVec3::ZERO;
    for p in &s.pixels {
        let e = s
            .rule
            .integrate(&p.frame, &p.diffuse, &s.known, &p.dirs, &p.vis);
        t += black_box(e.unwrap().mean);
    }
    t
}

#[inline(never)]
fn run_glossy(s: &Setup) -> DVec3 {
    let mut t = DVec3::ZERO;
    for p in &s.pixels {
        let e = s
            .rule
            .integrate(&p.frame, &p.glossy, &s.known, &p.dirs, &p.vis);
        t += black_box(e.unwrap().mean);
    }
    t
}

#[inline(never)]
fn run_factor(s: &Setup) -> DVec3 {
    let mut t = DVec3::ZERO;
    for p in &s.pixels {
        let e = s
            .rule
            .integrate(&p.frame, &p.diffuse, &s.point, &p.dirs, &p.vis);
        t += black_box(e.unwrap().mean);
    }
    t
}

/// One measured path.
type Path = fn(&Setup) -> DVec3;

fn main() {
    let n: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(40);
    let s = setup(n);
    let paths: [(&str, Path); 3] = [
        ("diffuse", run_diffuse),
        ("glossy", run_glossy),
        ("factor", run_factor),
    ];
    for (_, f) in &paths {
        black_box(f(&s));
    }
    for (name, f) in &paths {
        let t = Instant::now();
        black_box(f(&s));
        let us = t.elapsed().as_secs_f64() * 1e6 / s.pixels.len() as f64;
        println!("visibility/{name}, n = {n}: {us:.1} µs per pixel");
    }
}

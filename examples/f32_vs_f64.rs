//! The f32 render path against the f64 path on the same plans, on the bundled environment maps:
//! the relative difference of the estimates over many shading normals, for the diffuse plan
//! (`estimate_rgb_f32` vs `estimate_rgb`) and a tabulated glossy plan (`render_f32` vs
//! `render`), 40 + 40 cosine-Sobol samples, both levels drawn.
//!
//! Run: `cargo run --release --example f32_vs_f64`

mod common;

use std::sync::Arc;

use adaptive_bmc::hyper::fibonacci_sphere;
use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::Always;
use common::envmap::load_map;
use glam::{DVec3, Vec3};

fn main() -> Result<()> {
    let levels = Sobol::new(HemisphereMap::Cosine).levels(&[40, 40])?;
    let normals = fibonacci_sphere(2048, 0.5);
    println!(
        "{:<28} {:>22} {:>22}",
        "map", "diffuse max rel. diff", "glossy max rel. diff"
    );
    for name in ["potsdamer_platz_1k.hdr", "hotel_room_1k_dwab.exr"] {
        let map = load_map(name).map_err(|_| Error::Missing {
            what: "bundled map",
        })?;
        let mean = ConstantMean(map.mean_radiance());
        let prior = GpPrior::new(SeKernel::new(0.3, 1.0)?, mean);
        let plan = Arc::new(
            BmcQuadrature::builder(prior, SgMeasure::diffuse(0.8)?)
                .levels(levels.clone())
                .build()?,
        );
        let glossy =
            GlossyPlan::builder(plan.clone(), Arc::new(PhongLobe::new(100.0, 0.8)?)).build()?;
        let (mut worst_d, mut worst_g) = (0.0f64, 0.0f64);
        let mut scratch = GlossyScratch::new();
        for (k, &n) in normals.iter().enumerate() {
            let frame = Frame::from_normal(n)?;
            let y64: Vec<DVec3> = plan
                .directions()
                .iter()
                .map(|&d| map.lookup(frame.to_world(d)))
                .collect();
            let y32: Vec<Vec3> = y64.iter().map(|v| v.as_vec3()).collect();
            let a = plan.estimate_rgb(&y64)?.mean;
            let b = plan.estimate_rgb_f32(&y32)?.mean.as_dvec3();
            worst_d = worst_d.max(((a - b).abs() / a.abs().max(DVec3::splat(1e-6))).max_element());
            // A view 0..80° off the normal, in the plane of a tangent.
            let t = frame.tangent();
            let ang = (k % 9) as f64 * 10f64.to_radians();
            let wo = (n * ang.cos() + t * ang.sin()).normalize();
            let g64 = glossy
                .render(n, wo, |d| map.lookup(d), &Always, &mut scratch)?
                .estimate
                .mean;
            let g32 = glossy
                .render_f32(
                    n.as_vec3(),
                    wo.as_vec3(),
                    |d| map.lookup(d.as_dvec3()).as_vec3(),
                    &Always,
                    &mut scratch,
                )?
                .estimate
                .mean
                .as_dvec3();
            worst_g =
                worst_g.max(((g64 - g32).abs() / g64.abs().max(DVec3::splat(1e-6))).max_element());
        }
        println!("{name:<28} {worst_d:>22.2e} {worst_g:>22.2e}");
    }
    Ok(())
}

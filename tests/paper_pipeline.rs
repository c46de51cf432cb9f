//! End to end: the paper renderer's estimators on a tiny image lit by an SG-mixture environment
//! whose exact radiance is known in closed form at every pixel.

#[path = "../examples/common/mod.rs"]
mod common;

use adaptive_bmc::prelude::*;
use common::abmc::{
    auto_threshold, pixel_frame, render, Method, PixelFrame, Plans, Scenario, VmfMaterial,
};
use common::envmap::EnvMap;
use common::envsampling::EnvSampler;
use common::scene::{MaterialKind, Pixel, Scene};
use glam::DVec3;

fn setup() -> (EnvMap, Scene, SgMixture) {
    // Smooth lobes (sharpness 1..6), sampled finely enough that the bilinear map equals the
    // mixture to ~1e-3.
    let mix = SgMixture::random(42, 6, (1.0, 6.0));
    let map = EnvMap::from_dir_fn(512, 256, |d| mix.value(d));
    let mut scene = Scene::default_scene(32, 16);
    scene.materials = vec![
        MaterialKind::Diffuse { albedo: 0.8 },
        MaterialKind::Glossy {
            sharpness: 10.0,
            albedo: 0.8,
        },
        MaterialKind::Glossy {
            sharpness: 30.0,
            albedo: 0.8,
        },
        MaterialKind::Glossy {
            sharpness: 60.0,
            albedo: 0.8,
        },
    ];
    (map, scene, mix)
}

/// The exact pixel radiance: the mixture moved into the pixel's frame, integrated in closed form.
fn exact(scene: &Scene, pixels: &common::scene::Frame, mix: &SgMixture) -> Vec<Option<DVec3>> {
    pixels
        .pixels
        .iter()
        .enumerate()
        .map(|(k, p)| match p {
            Pixel::Background { .. } => None,
            Pixel::Surface(s) => Some(match pixel_frame(scene, s, k, 3) {
                PixelFrame::Diffuse(f, albedo) => mix
                    .transformed(|d| f.to_local(d))
                    .integral(&SgMeasure::diffuse(albedo).unwrap()),
                PixelFrame::Glossy(f, cos, mi) => {
                    let MaterialKind::Glossy { sharpness, albedo } = scene.materials[mi] else {
                        unreachable!()
                    };
                    let m = VmfMaterial { sharpness, albedo }.measure(cos).unwrap();
                    mix.transformed(|d| f.to_local(d)).integral(&m)
                }
            }),
        })
        .collect()
}

#[test]
fn abmc_and_aqmc_land_near_the_exact_radiance() {
    let (map, scene, mix) = setup();
    let pixels = scene.trace();
    let sampler = EnvSampler::new(&map);
    let light = EnvSampler::compensated(&map);
    let sc = Scenario {
        map: &map,
        sampler: &sampler,
        light: &light,
        scene: &scene,
        pixels: &pixels,
        mixture: &mix,
        seed: 3,
    };
    let levels = Sobol::new(HemisphereMap::Cosine).levels(&[20, 20]).unwrap();
    let prior = |mean: ConstantMean| GpPrior::new(SeKernel::new(0.35, 1.0).unwrap(), mean);
    let pair = (prior(ConstantMean::grey(0.5)), prior(ConstantMean::ZERO));
    let priors = vec![pair; scene.materials.len()];
    let mut plans = Plans::new(&scene, &levels, &priors).unwrap();
    // The renderer's documented rule: oversample the half of the pixels with the most contrast.
    plans.threshold = auto_threshold(&sc, &plans, 0.5);
    let want = exact(&scene, &pixels, &mix);
    let rel_rmse = |img: &common::hdrimage::HdrImage| {
        let (mut e2, mut r2) = (0.0, 0.0);
        for (k, w) in want.iter().enumerate() {
            if let Some(w) = w {
                e2 += (img.pixels[k] - *w).length_squared();
                r2 += w.length_squared();
            }
        }
        (e2 / r2).sqrt()
    };
    let (abmc, mask_b) = render(&sc, &plans, Method::Abmc);
    let (aqmc, mask_q) = render(&sc, &plans, Method::Aqmc);
    let (sgp, mask_s) = render(&sc, &plans, Method::AbmcSgPrior);
    assert_eq!(
        mask_b, mask_q,
        "same samples and criterion must refine the same pixels"
    );
    assert_eq!(mask_b, mask_s);
    let refined = mask_b.iter().filter(|&&b| b).count();
    let surface = pixels.surface_count();
    assert!(
        refined * 3 > surface && refined * 3 < 2 * surface,
        "refined {refined} of {surface}"
    );
    let (eb, eq, es) = (rel_rmse(&abmc), rel_rmse(&aqmc), rel_rmse(&sgp));
    println!("relative RMSE vs exact: ABMC {eb:.3e}, AQMC {eq:.3e}, ABMC+SG prior {es:.3e}; refined {refined}");
    // Measured: ABMC 0.106, AQMC 0.41, SG prior 1.6e-5 (20 + 20 cosine-Sobol samples, glossy
    // lobes up to λ = 60 resolved by 20–40 samples); the bounds leave a factor ~2.
    assert!(eb < 0.2, "ABMC relative RMSE {eb}");
    assert!(eq < 0.8, "AQMC relative RMSE {eq}");
    // The SG-mixture prior mean is the environment itself (up to the map's discretisation).
    assert!(es < 1e-3, "ABMC with the SG prior relative RMSE {es}");
    assert!(
        eb < eq,
        "ABMC {eb} should beat AQMC {eq} on a smooth environment"
    );
}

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

/// A map with its two samplers (the `mis_basic` and the compensated `mis` densities).
struct Lit {
    map: EnvMap,
    sampler: EnvSampler,
    light: EnvSampler,
}

impl Lit {
    fn new(map: EnvMap) -> Lit {
        let (sampler, light) = (EnvSampler::new(&map), EnvSampler::compensated(&map));
        Lit {
            map,
            sampler,
            light,
        }
    }

    /// The whole-map scenario (no split, no excess rule).
    fn scenario<'a>(
        &'a self,
        scene: &'a Scene,
        pixels: &'a common::scene::Frame,
        mixture: &'a SgMixture,
        seed: u64,
    ) -> Scenario<'a> {
        Scenario {
            map: &self.map,
            sampler: &self.sampler,
            light: &self.light,
            scene,
            pixels,
            mixture,
            residual_light: None,
            seed,
            lights: None,
            clamp: None,
        }
    }
}

/// Plans on cosine-Sobol levels of `sizes`, every material with the prior pair
/// (SE kernel of length `ell`, constant mean `c`; zero mean).
fn constant_plans(scene: &Scene, sizes: &[usize], ell: f64, c: f64) -> Plans {
    let levels = Sobol::new(HemisphereMap::Cosine).levels(sizes).unwrap();
    let prior = |mean: ConstantMean| GpPrior::new(SeKernel::new(ell, 1.0).unwrap(), mean);
    let pair = (prior(ConstantMean::grey(c)), prior(ConstantMean::ZERO));
    Plans::new(scene, &levels, &vec![pair; scene.materials.len()]).unwrap()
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
    let lit = Lit::new(map);
    let sc = lit.scenario(&scene, &pixels, &mix, 3);
    let mut plans = constant_plans(&scene, &[20, 20], 0.35, 0.5);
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
    // Lobe-adapted rows on the paper rows' allocation: same sample counts, far better QMC and BMC
    // on the glossy spheres (with this fixed, untuned ℓ = 0.35 the two are on a par: measured
    // 0.043 and 0.041).
    let (bl, mask_bl) = common::abmc::render_with(&sc, &plans, Method::AbmcLobe, Some(&mask_b));
    let (ql, mask_ql) = common::abmc::render_with(&sc, &plans, Method::AqmcLobe, Some(&mask_b));
    assert_eq!(mask_bl, mask_b);
    assert_eq!(mask_ql, mask_b);
    let (ebl, eql) = (rel_rmse(&bl), rel_rmse(&ql));
    println!("lobe-adapted: ABMC {ebl:.3e}, AQMC {eql:.3e}");
    assert!(
        eql < 0.5 * eq,
        "AQMC on lobe directions {eql} vs cosine {eq}"
    );
    assert!(
        ebl < 0.5 * eb,
        "ABMC on lobe directions {ebl} vs cosine {eb}"
    );
    // The pbrt-grade MIS at the same allocation lands near the exact radiance too.
    let mis = common::abmc::render_mis_pbrt(&sc, &mask_b, 20, 40);
    let em = rel_rmse(&mis);
    println!("pbrt-grade MIS {em:.3e}");
    assert!(em < 0.2, "MIS relative RMSE {em}");
}

/// The lobe bins' QMC weights are exact: the warped set's estimate of ∫ p (the lobe's mass)
/// matches the closed form at every bin centre.
#[test]
fn lobe_bins_integrate_the_lobe_mass() {
    use common::lobe::LobePlans;
    let levels = Sobol::new(HemisphereMap::Cosine)
        .levels(&[2048, 2048])
        .unwrap();
    let prior = GpPrior::new(SeKernel::new(0.35, 1.0).unwrap(), ConstantMean::ZERO);
    for lambda in [20.0, 1000.0] {
        let m = VmfMaterial {
            sharpness: lambda,
            albedo: 1.0,
        };
        // Small plans are enough for the weights' check: use the first 8 + 8 points for BMC.
        let small = Sobol::new(HemisphereMap::Cosine).levels(&[8, 8]).unwrap();
        let plans = LobePlans::new(&m, &small, &(prior.clone(), prior.clone())).unwrap();
        assert_eq!(plans.bins.len(), common::lobe::bin_count(lambda));
        for b in [0, plans.bins.len() / 2, plans.bins.len() - 1] {
            let th = 0.5 * (plans.bins[b].theta[0] + plans.bins[b].theta[1]);
            let r = DVec3::new(th.sin(), 0.0, th.cos());
            let warp = adaptive_bmc::warp::LobeWarp::vmf(r, lambda).unwrap();
            let p = |w: DVec3| common::scene::vmf_pdf(r, lambda, w) * w.z.max(0.0);
            let mut est = 0.0;
            let mut count = 0;
            for level in &levels {
                let (set, pdf) = warp.warp_set(level, common::lobe::base_map(level)).unwrap();
                for (w, q) in set.directions().iter().zip(&pdf) {
                    est += p(*w) / q;
                    count += 1;
                }
            }
            est /= count as f64;
            let exact = m.measure(th.cos()).unwrap().mass();
            assert!(
                (est - exact).abs() < 3e-3 * exact,
                "λ {lambda}, θ {th}: {est} vs {exact}"
            );
        }
    }
}

/// The split plumbing: a smooth sky plus a small, very bright sun. MIS on the remainder plus the
/// lights' exact integral (`mis_split`) and `abmc_env` land on the same radiance as a
/// high-sample MIS of the whole map, and `abmc_env` beats the whole-map MIS at equal samples.
#[test]
fn split_rows_agree_with_the_whole_map() {
    use adaptive_bmc::lights::{LatLongMap, LightSplit, SplitOptions};
    let (_, scene, mix) = setup();
    let sun = DVec3::new(0.4, -0.3, 0.85).normalize();
    let map = EnvMap::from_dir_fn(512, 256, |d| {
        mix.value(d)
            + if d.dot(sun) > 0.9995 {
                DVec3::splat(2e3)
            } else {
                DVec3::ZERO
            }
    });
    let pixels = scene.trace();
    let ll = LatLongMap::new(map.width, map.height, map.texels.clone()).unwrap();
    let split = LightSplit::new(&ll, &SplitOptions::default()).unwrap();
    assert_eq!(split.lights().len(), 1);
    let rest = EnvMap {
        name: "rest".into(),
        width: map.width,
        height: map.height,
        texels: split.remainder().texels().to_vec(),
    };
    let lights = common::split_lights::SceneLights::new(split, &scene).unwrap();
    let (lit, rest) = (Lit::new(map), Lit::new(rest));
    let whole = lit.scenario(&scene, &pixels, &mix, 9);
    let sc = Scenario {
        lights: Some(&lights),
        ..rest.scenario(&scene, &pixels, &mix, 9)
    };
    let all = vec![true; pixels.pixels.len()];
    let reference = common::abmc::render_mis_pbrt(&whole, &all, 4096, 4096);
    let surface = pixels.surface_mask();
    let rel = |img: &common::hdrimage::HdrImage| {
        common::metrics::ErrorStats::of(&img.pixels, &reference.pixels, Some(&surface)).relmse
    };
    let mis = rel(&common::abmc::render_mis_pbrt(&whole, &all, 40, 40));
    let mis_split = rel(&common::abmc::render_mis_pbrt(&sc, &all, 40, 40));
    let plans = constant_plans(&scene, &[20, 20], 0.35, 0.5);
    let (env, _) = common::abmc::render_with(&sc, &plans, Method::AbmcEnv, Some(&all));
    let abmc_env = rel(&env);
    println!(
        "relMSE vs 4096-spp MIS: mis {mis:.3e}, mis_split {mis_split:.3e}, abmc_env {abmc_env:.3e}"
    );
    // Measured: mis 1.24e-3, mis_split 1.23e-3 (the compensated density already finds this
    // sun), abmc_env 1.7e-4.
    assert!(abmc_env < 0.5 * mis, "{abmc_env} vs {mis}");
    assert!(abmc_env < 1e-2, "{abmc_env}");
    assert!(mis_split < 1e-2, "{mis_split}");
}

/// The GLS constant mean (`Plans::gls`) integrates constants exactly: on a constant map the
/// `abmc` row (diffuse constant weights and tabulated glossy plans) returns `c · P` at every
/// pixel to rounding, whatever the prior's constant; the lobe row to its view interpolation
/// between bin edges. Without GLS the prior constant (here ≠ c) leaks into every estimate.
#[test]
fn gls_rows_integrate_constants_exactly() {
    let (_, scene, mix) = setup();
    let c = DVec3::new(0.3, 0.5, 0.7);
    let map = EnvMap::from_dir_fn(64, 32, |_| c);
    let pixels = scene.trace();
    let lit = Lit::new(map);
    let sc = lit.scenario(&scene, &pixels, &mix, 5);
    let mut plans = constant_plans(&scene, &[12, 12], 0.4, 2.0);
    let all = vec![true; pixels.pixels.len()];
    let worst = |plans: &Plans, method: Method| {
        let (img, _) = common::abmc::render_with(&sc, plans, method, Some(&all));
        let mut worst = 0.0f64;
        for (k, p) in pixels.pixels.iter().enumerate() {
            let Pixel::Surface(s) = p else { continue };
            let mass = match pixel_frame(&scene, s, k, 5) {
                PixelFrame::Diffuse(_, albedo) => albedo,
                PixelFrame::Glossy(_, cos, mi) => {
                    let MaterialKind::Glossy { sharpness, albedo } = scene.materials[mi] else {
                        unreachable!()
                    };
                    VmfMaterial { sharpness, albedo }
                        .measure(cos)
                        .unwrap()
                        .mass()
                }
            };
            worst = worst.max(
                ((img.pixels[k] - c * mass) / (c * mass))
                    .abs()
                    .max_element(),
            );
        }
        worst
    };
    let fixed = worst(&plans, Method::Abmc);
    plans.gls = Some(common::abmc::Gls::new(&plans, 2).unwrap());
    let gls = worst(&plans, Method::Abmc);
    let gls_lobe = worst(&plans, Method::AbmcLobe);
    println!("constant map, worst relative error: fixed constant {fixed:.2e}, GLS {gls:.2e}, GLS lobe rows {gls_lobe:.2e}");
    assert!(gls < 1e-6, "{gls}");
    assert!(gls_lobe < 1e-6, "{gls_lobe}");
    assert!(fixed > 100.0 * gls, "{fixed} vs {gls}");
}

/// The excess rule ([`Scenario::clamp`]) is a split of each sample between two linear
/// estimators of the same samples, so its limits are the two rows: at a clamp level of 0 every
/// sample is excess and `abmc` / `abmc_lobe` equal `aqmc` / `aqmc_lobe` (to rounding); at a level
/// above every sample's luminance nothing is excess and they equal the plain BMC rows bit for
/// bit.
#[test]
fn the_excess_rule_interpolates_between_bmc_and_qmc() {
    let (map, scene, mix) = setup();
    let pixels = scene.trace();
    let lit = Lit::new(map);
    let plain = lit.scenario(&scene, &pixels, &mix, 7);
    let mut plans = constant_plans(&scene, &[12, 12], 0.35, 0.5);
    plans.threshold = auto_threshold(&plain, &plans, 0.5);
    plans.gls = Some(common::abmc::Gls::new(&plans, 2).unwrap());
    let (_, mask) = render(&plain, &plans, Method::Abmc);
    let run = |sc: &Scenario, method: Method| {
        common::abmc::render_with(sc, &plans, method, Some(&mask)).0
    };
    let max_rel = |a: &common::hdrimage::HdrImage, b: &common::hdrimage::HdrImage| {
        a.pixels
            .iter()
            .zip(&b.pixels)
            .map(|(x, y)| ((*x - *y).abs() / y.abs().max(DVec3::splat(1e-12))).max_element())
            .fold(0.0f64, f64::max)
    };
    let all_excess = Scenario {
        clamp: Some(0.0),
        ..plain
    };
    let none_excess = Scenario {
        clamp: Some(1e30),
        ..plain
    };
    for (bmc, qmc) in [
        (Method::Abmc, Method::Aqmc),
        (Method::AbmcLobe, Method::AqmcLobe),
    ] {
        let q = run(&plain, qmc);
        let b = run(&plain, bmc);
        let at_zero = max_rel(&run(&all_excess, bmc), &q);
        assert!(
            at_zero < 1e-12,
            "{bmc:?} at clamp 0 vs {qmc:?}: {at_zero:e}"
        );
        assert!(
            max_rel(&b, &q) > 1e-3,
            "{bmc:?} and {qmc:?} must differ here"
        );
        assert_eq!(
            run(&none_excess, bmc).pixels,
            b.pixels,
            "{bmc:?} above every sample: the plain row"
        );
        // The QMC rows ignore the clamp.
        assert_eq!(run(&all_excess, qmc).pixels, q.pixels);
    }
}

//! End to end: the occlusion renderer on a Lambertian plane under a black square roof and a
//! uniform sky, whose radiance is known in closed form at every pixel (one minus the form factor
//! of the roof), for every estimator, direct and one bounce (the roof is black, so the bounce
//! adds nothing); and the renderer's stated behaviour on bad input.

#[path = "../examples/common/mod.rs"]
mod common;
#[path = "../examples/occlusion/renderer/mod.rs"]
mod renderer;

use std::f64::consts::PI;

use adaptive_bmc::brdf::Brdf;
use common::envmap::{luminance, EnvMap};
use glam::DVec3;
use renderer::camera::Camera;
use renderer::fixed::FixedPlans;
use renderer::integrand::{Config, Integrand};
use renderer::lighting::Lighting;
use renderer::lobe::LobePlans;
use renderer::mesh::{shapes, Mesh, MeshError};
use renderer::render::{self, Method};
use renderer::scene::{roofed_plane, Material, Pixel, Scene, SceneError, ShadingPoint};

const HALF: f64 = 1.0;
const HEIGHT: f64 = 0.5;
const ALBEDO: f64 = 0.8;

/// Form factor from a point (normal +z) to the rectangle [0, x] × [0, y] at height h, signed by
/// the corner's quadrant.
fn corner(x: f64, y: f64, h: f64) -> f64 {
    let (a, b) = (x.abs() / h, y.abs() / h);
    let (sa, sb) = ((1.0 + a * a).sqrt(), (1.0 + b * b).sqrt());
    let f = (a / sa * (b / sa).atan() + b / sb * (a / sb).atan()) / (2.0 * PI);
    f * x.signum() * y.signum()
}

/// The closed-form radiance of the plane at (px, py): ρ L (1 − F_roof).
fn exact(p: DVec3) -> f64 {
    if p.z > 1e-6 {
        return 0.0; // the black roof
    }
    let (x0, x1, y0, y1) = (-HALF - p.x, HALF - p.x, -HALF - p.y, HALF - p.y);
    let f = corner(x1, y1, HEIGHT) - corner(x0, y1, HEIGHT) - corner(x1, y0, HEIGHT)
        + corner(x0, y0, HEIGHT);
    ALBEDO * (1.0 - f)
}

#[test]
fn form_factor_sanity() {
    // Directly below the centre of a huge roof: F → 1; far away: F → 0.
    let big = corner(1e6, 1e6, 1.0) * 4.0;
    assert!((big - 1.0).abs() < 1e-5);
    assert!(exact(DVec3::new(100.0, 0.0, 0.0)) > ALBEDO * 0.9999);
}

#[test]
fn every_estimator_matches_the_closed_form() {
    let scene = roofed_plane(20, 15, HALF, HEIGHT).unwrap();
    let primary = scene.primary().unwrap();
    let mask = primary.surface_mask();
    let light = Lighting::new("uniform", EnvMap::constant(64, 32, DVec3::ONE)).unwrap();
    assert!(!light.has_lights(), "a uniform sky has no compact light");
    let exact_px: Vec<f64> = primary
        .pixels
        .iter()
        .map(|p| match p {
            Pixel::Surface(sp) => exact(sp.point),
            Pixel::Background(_) => 0.0,
        })
        .collect();
    let plane_pixels = exact_px.iter().filter(|&&v| v > 0.0).count();
    assert!(plane_pixels > 100, "the camera sees the plane");
    for config in [Config::Direct, Config::OneBounce] {
        let ig = Integrand {
            scene: &scene,
            light: &light,
            config,
        };
        let n = 40;
        let plans = FixedPlans::new(&ig, n, 1).unwrap();
        let (q, b) = render::render_fixed(&ig, &primary, &plans);
        let lobe = LobePlans::new(&ig, n, &plans.prior, 1).unwrap();
        let (ql, bl) = render::render_lobe(&ig, &primary, &lobe);
        for m in Method::ALL {
            let r = match m {
                Method::Aqmc => &q,
                Method::Abmc => &b,
                Method::AqmcLobe => &ql,
                Method::AbmcLobe => &bl,
                _ => &render::render(&ig, &primary, m, n, 0, None),
            };
            assert_eq!(r.non_finite, 0);
            let (mut se, mut sx, mut sr, mut c) = (0.0, 0.0, 0.0, 0);
            for (k, &on) in mask.iter().enumerate() {
                let x = r.image.pixels[k];
                assert!(x.is_finite(), "{} pixel {k}", m.name());
                if !on || exact_px[k] == 0.0 {
                    continue;
                }
                let (y, e) = (luminance(x), exact_px[k]);
                se += ((y - e) / e).powi(2);
                sx += y;
                sr += e;
                c += 1;
            }
            let relmse = se / c as f64;
            let bias = sx / sr - 1.0;
            eprintln!(
                "{:?} {:<14} relMSE {relmse:.2e} bias {bias:+.4}",
                config,
                m.name()
            );
            // Unbiased estimators: relMSE < 0.02 and |bias| < 2 % at 40 samples. The fixed
            // directions have a deterministic error on this step-shaped visibility (measured
            // −3.5 % for aqmc). The paper's abmc is stated, not required, to be accurate here:
            // its prior is fitted to the unoccluded (constant) sky, so it shrinks every pixel
            // towards "unoccluded" (measured relMSE 0.37, bias +9 %; docs/occlusion.md), and so is
            // `abmc_lobe` with the same prior on the lobe directions (cosine here; measured 0.50,
            // +10 %).
            let (max_rel, max_bias) = match m {
                Method::Abmc => (0.5, 0.15),
                Method::AbmcLobe => (0.65, 0.15),
                Method::Aqmc | Method::AqmcLobe => (0.02, 0.05),
                _ => (0.02, 0.02),
            };
            assert!(
                relmse < max_rel,
                "{:?} {}: relMSE {relmse}",
                config,
                m.name()
            );
            assert!(
                bias.abs() < max_bias,
                "{:?} {}: bias {bias}",
                config,
                m.name()
            );
            // Every ray counted: at most the budget (+ level 2 / bounce rays) per pixel.
            let per_px = r.rays as f64 / mask.iter().filter(|&&m| m).count() as f64;
            let cap = if config == Config::OneBounce {
                2.0
            } else {
                1.0
            } * 1.5
                * n as f64;
            assert!(
                per_px > 0.3 * n as f64 && per_px <= cap,
                "{} rays {per_px}",
                m.name()
            );
        }
    }
}

fn camera() -> Camera {
    Camera::look_at(DVec3::new(0.0, -3.0, 1.0), DVec3::ZERO, 40.0, 8, 6)
}

fn materials() -> Vec<Material> {
    vec![Material {
        name: "grey".into(),
        brdf: adaptive_bmc::brdf::Brdf::lambert(0.5).unwrap(),
    }]
}

#[test]
fn bad_meshes_give_clear_errors() {
    let dir = std::env::temp_dir().join(format!("occlusion_test_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Missing file.
    let e = Mesh::load_obj(&dir.join("missing.obj"), 0).unwrap_err();
    assert!(matches!(e, MeshError::Load { .. }) && e.to_string().contains("missing.obj"));
    // Malformed file.
    let p = dir.join("broken.obj");
    std::fs::write(&p, "v 0 0 0\nv 1 0 0\nf 1 2 x\n").unwrap();
    assert!(Mesh::load_obj(&p, 0).is_err());
    // NaN vertex.
    let p = dir.join("nan.obj");
    std::fs::write(&p, "v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n").unwrap();
    let e = Mesh::load_obj(&p, 0).unwrap_err();
    assert!(matches!(e, MeshError::NonFinite { vertex: 1, .. }), "{e}");
    // Only degenerate triangles.
    let p = dir.join("degenerate.obj");
    std::fs::write(&p, "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n").unwrap();
    assert!(matches!(
        Mesh::load_obj(&p, 0).unwrap_err(),
        MeshError::Empty { .. }
    ));
    // A degenerate triangle among good ones is dropped; no normals → flat normals.
    let p = dir.join("mixed.obj");
    std::fs::write(&p, "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n").unwrap();
    let m = Mesh::load_obj(&p, 0).unwrap();
    assert_eq!((m.triangles.len(), m.dropped), (1, 1));
    assert_eq!(m.triangles[0].n[0], DVec3::Z);
    // A round trip through the OBJ writer.
    let s = shapes::sphere("ball", DVec3::ZERO, 1.0, 6, 12, 0).unwrap();
    let p = dir.join("ball.obj");
    std::fs::write(&p, s.to_obj()).unwrap();
    assert_eq!(
        Mesh::load_obj(&p, 0).unwrap().triangles.len(),
        s.triangles.len()
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn empty_scene_and_camera_inside_are_errors() {
    let e = Scene::new("empty", Vec::new(), materials(), camera())
        .err()
        .unwrap();
    assert!(
        matches!(e, SceneError::Mesh(MeshError::Empty { .. })),
        "{e}"
    );
    // A camera inside a closed box.
    let b = shapes::cuboid("box", DVec3::splat(-5.0), DVec3::splat(5.0), 0).unwrap();
    let s = Scene::new("boxed", vec![b], materials(), camera()).unwrap();
    let e = s.primary().err().unwrap();
    assert!(matches!(e, SceneError::CameraInside { .. }));
    assert!(e.to_string().contains("inside"));
    // An unknown bundled scene names the bundled ones.
    let e = Scene::bundled("nope", 8, 6).err().unwrap();
    assert!(e.to_string().contains("courtyard"));
}

#[test]
fn a_map_with_bad_texels_renders_finite_pixels() {
    let mut map = EnvMap::constant(32, 16, DVec3::ONE);
    map.texels[5] = [f32::NAN, 1.0, 1.0];
    map.texels[40] = [f32::INFINITY, -3.0, 1.0];
    map.texels[41] = [1e6, 1e6, 1e6]; // one very bright texel: a compact light
    let light = Lighting::new("bad", map).unwrap();
    assert!(light.has_lights());
    let scene = roofed_plane(8, 6, HALF, HEIGHT).unwrap();
    let primary = scene.primary().unwrap();
    let ig = Integrand {
        scene: &scene,
        light: &light,
        config: Config::Direct,
    };
    for m in [
        Method::Mis,
        Method::MisSplit,
        Method::BqVisibility,
        Method::AbmcEnv,
    ] {
        let r = render::render(&ig, &primary, m, 8, 0, None);
        assert!(r.image.pixels.iter().all(|p| p.is_finite()), "{}", m.name());
    }
}

/// A grey map (0.5) with a bright 3 × 3-texel patch, which the split takes as a light.
fn patch_map() -> EnvMap {
    let mut map = EnvMap::constant(64, 32, DVec3::splat(0.5));
    for i in 4..7 {
        for j in 10..13 {
            map.texels[i * 64 + j] = [200.0, 150.0, 100.0];
        }
    }
    map
}

/// `∫ Y(L) ρ` at `sp` by the midpoint rule on `sub × sub` sub-directions per texel (exact up to
/// the rule's error on ρ: the map is piecewise constant).
fn texel_sum(map: &EnvMap, light: &Lighting, brdf: &Brdf, sp: &ShadingPoint, sub: usize) -> f64 {
    let mut exact = 0.0;
    for i in 0..map.height * sub {
        for j in 0..map.width * sub {
            let (u, v) = (
                (j as f64 + 0.5) / (map.width * sub) as f64,
                (i as f64 + 0.5) / (map.height * sub) as f64,
            );
            let d = common::envmap::uv_to_dir(u, v);
            let omega = map.pixel_solid_angle(i / sub) / (sub * sub) as f64;
            exact +=
                luminance(light.radiance(d)) * brdf.eval_cos(sp.wo, sp.frame.to_local(d)) * omega;
        }
    }
    exact
}

/// The bounce's one shadow ray (one-sample MIS over the map's compensated density and the BRDF,
/// `Integrand::bounce_direction`) is unbiased: `E[L(ω) w(ω)] = ∫ L ρ` at an unoccluded hit
/// point, for a Lambertian and a GGX material (courtyard materials 0 and 2) under a map with a
/// bright patch (so both strategies carry weight). The reference is a fine midpoint sum over the
/// map's texels (nearest-texel map: piecewise constant), 16 sub-directions per texel.
#[test]
fn the_bounce_estimate_is_unbiased() {
    let map = patch_map();
    let light = Lighting::new("patch", map.clone()).unwrap();
    let scene = Scene::bundled("courtyard", 8, 6).unwrap();
    let ig = Integrand {
        scene: &scene,
        light: &light,
        config: Config::OneBounce,
    };
    for (material, view) in [
        (0, DVec3::new(0.3, 0.2, -1.0)),
        (2, DVec3::new(0.6, 0.0, -0.8)),
    ] {
        let hp =
            ShadingPoint::from_hit(DVec3::ZERO, DVec3::Z, DVec3::Z, view.normalize(), material);
        let exact = texel_sum(&map, &light, &scene.materials[material].brdf, &hp, 4);
        let n = 1 << 16;
        let mut sum = 0.0;
        for k in 0..n {
            let u = [
                f64::from(sobol_burley::sample(k, 0, 7)),
                f64::from(sobol_burley::sample(k, 1, 7)),
            ];
            if let Some((w, weight)) = ig.bounce_direction(&hp, u) {
                assert!(weight.is_finite() && weight >= 0.0);
                sum += luminance(light.radiance(w)) * weight;
            }
        }
        let mc = sum / f64::from(n);
        assert!(
            (mc / exact - 1.0).abs() < 0.01,
            "material {material}: one-sample MIS {mc} vs exact {exact}"
        );
    }
}

/// A one-bounce radiance estimate at `sp` independent of every renderer estimator: a path
/// tracer without next-event estimation (BRDF sampling at the shading point and at the hit,
/// one shadow ray there), `n` paths on a 4-d Owen-scrambled Sobol sequence. Mean and standard
/// error (`n / 2^16` independent scrambles of 2^16 paths each, the sequence's maximum length) of
/// the luminance of the bounce part
/// alone (the radiance reflected by the surfaces the first rays hit).
fn path_traced_bounce(scene: &Scene, light: &Lighting, sp: &ShadingPoint, n: u32) -> (f64, f64) {
    use renderer::bsdf;
    let eps = scene.epsilon();
    let brdf = &scene.materials[sp.material].brdf;
    let per = 1 << 16;
    let groups = (n / per).max(2);
    let mut means = Vec::new();
    for g in 0..groups {
        let seed = 0x9e37 + g;
        let mut sum = 0.0;
        for k in 0..per {
            let u = |d: u32| f64::from(sobol_burley::sample(k, d, seed));
            let wi = bsdf::sample(brdf, sp.wo, [u(0), u(1)]);
            let (pdf, rho) = (bsdf::pdf(brdf, sp.wo, wi), brdf.eval_cos(sp.wo, wi));
            if !(pdf > 0.0 && rho > 0.0) {
                continue;
            }
            let dir = sp.frame.to_world(wi);
            let Some(h) = scene.accel.closest(sp.point + sp.ng * eps, dir, 0.0) else {
                continue;
            };
            let hp = ShadingPoint::from_hit(h.point, h.ng, h.ns, dir, h.material);
            let b = &scene.materials[h.material].brdf;
            let w2 = bsdf::sample(b, hp.wo, [u(2), u(3)]);
            let (pdf2, rho2) = (bsdf::pdf(b, hp.wo, w2), b.eval_cos(hp.wo, w2));
            let d2 = hp.frame.to_world(w2);
            if pdf2 > 0.0 && rho2 > 0.0 && !scene.accel.occluded(hp.point + hp.ng * eps, d2, 0.0) {
                sum += luminance(light.radiance(d2)) * rho2 / pdf2 * rho / pdf;
            }
        }
        means.push(sum / f64::from(per));
    }
    mean_and_error(&means)
}

/// Mean and standard error of independent replicates.
fn mean_and_error(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// The one-bounce term of the renderer's pixel estimates against an independent path tracer.
/// The courtyard under a map with a compact bright patch (split off as a light); a partly
/// occluded ground pixel (Lambert) and a sphere pixel (GGX). Per replicate (2048 independent
/// Sobol scrambles) the `mis`, `bq_visibility` and `abmc_env` estimates at 40 samples are
/// computed in the one-bounce and the direct configuration on the same stream (the same
/// directions and visibilities), and their difference is the estimate of the bounce term;
/// its mean is compared with [`path_traced_bounce`] (2^21 paths). `mis` is unbiased: within
/// 4 combined standard errors. `bq_visibility` and `abmc_env` are consistent, not unbiased
/// (the bounce term's ratio `Ĵ = Σ w J / Σ w` has an O(1/n) bias): within 4 combined standard
/// errors plus 5 % of the bounce term (measured: −12 % and −16 % of the ground pixel's small
/// bounce term, 3.5 % of its radiance, 3.0σ and 4.1σ; +0.6 % and +0.2 % on the sphere, where the
/// bounce is half the radiance; `docs/occlusion.md`). The bounce term is a few per cent of these pixels'
/// radiance and noisy (standard errors below 5 % of it), so this test catches gross errors of
/// the bounce term (a lost factor, a missing share: a bounce weight off by ½ fails it); the
/// one-sample MIS itself is checked to 1 % by [`the_bounce_estimate_is_unbiased`] (a pdf 10 %
/// off in its BRDF strategy fails that test).
#[test]
fn one_bounce_term_matches_a_path_tracer() {
    use renderer::estimators::{self, Stream, VisibilitySamples};
    let mut map = EnvMap::constant(64, 32, DVec3::splat(0.5));
    for i in 5..7 {
        for j in 10..12 {
            map.texels[i * 64 + j] = [400.0, 300.0, 200.0];
        }
    }
    let light = Lighting::new("patch", map).unwrap();
    assert!(light.has_lights(), "the patch is split off as a light");
    let scene = Scene::bundled("courtyard", 32, 24).unwrap();
    let primary = scene.primary().unwrap();
    let [ob, direct] = [Config::OneBounce, Config::Direct].map(|config| Integrand {
        scene: &scene,
        light: &light,
        config,
    });
    let occluded_share = |sp: &ShadingPoint| {
        let hits = (0..256)
            .filter(|&k| {
                let u = [
                    f64::from(sobol_burley::sample(k, 0, 3)),
                    f64::from(sobol_burley::sample(k, 1, 3)),
                ];
                let wi = renderer::bsdf::sample(&scene.materials[0].brdf, DVec3::Z, u);
                scene
                    .accel
                    .occluded(ob.origin(sp), sp.frame.to_world(wi), 0.0)
            })
            .count();
        hits as f64 / 256.0
    };
    let bq = estimators::visibility_rule();
    for material in [0, 2] {
        // The pixel of this material whose occluded share is closest to 0.5.
        let (k, sp) = primary
            .pixels
            .iter()
            .enumerate()
            .filter_map(|(k, p)| match p {
                Pixel::Surface(sp) if sp.material == material => Some((k, *sp)),
                _ => None,
            })
            .min_by(|a, b| {
                let d = |sp: &ShadingPoint| (occluded_share(sp) - 0.5).abs();
                d(&a.1).total_cmp(&d(&b.1))
            })
            .unwrap();
        let share = occluded_share(&sp);
        assert!((0.2..0.8).contains(&share), "material {material}: {share}");
        let (reference, ref_err) = path_traced_bounce(&scene, &light, &sp, 1 << 21);
        let n = 40;
        let replicates = 2048;
        let estimate = |ig: &Integrand, row: usize, r: u64| {
            let mut s = Stream::sobol(k, 0x0b0c + row as u64, r);
            luminance(match row {
                0 => estimators::mis(ig, &sp, n, &mut s).value,
                1 => {
                    VisibilitySamples::full(ig, &sp, n, &mut s)
                        .estimate(ig, &sp, &bq, false)
                        .0
                        .value
                }
                _ => {
                    VisibilitySamples::split(ig, &sp, n, &mut s)
                        .estimate(ig, &sp, &bq, false)
                        .0
                        .value
                }
            })
        };
        for (row, name) in ["mis", "bq_visibility", "abmc_env"].iter().enumerate() {
            let bounce: Vec<f64> = (0..replicates)
                .map(|r| estimate(&ob, row, r) - estimate(&direct, row, r))
                .collect();
            let (mean, err) = mean_and_error(&bounce);
            let tol = 4.0 * (err * err + ref_err * ref_err).sqrt()
                + if row == 0 { 0.0 } else { 0.05 * reference };
            eprintln!(
                "material {material} pixel {k} (occluded {share:.2}): {name} bounce {mean:.5} ± \
                 {err:.5}, path tracer {reference:.5} ± {ref_err:.5}, tolerance {tol:.5}"
            );
            assert!(err < 0.05 * reference && ref_err < 0.05 * reference);
            assert!(
                (mean - reference).abs() < tol,
                "material {material}: {name} bounce {mean} vs path tracer {reference} (tolerance {tol})"
            );
        }
    }
}

/// Where nothing is occluded, the rows with the known radiance in the measure are exact or
/// nearly so, split lights included. On an unoccluded Lambertian point (ρ's SG form is exact)
/// under a map with a compact light, against the exact texel sum: `mis_cv` returns `∫ μ`, the
/// cell sum of the whole map, whatever the stream (to the cells' first-order error); the BQ rows
/// return the remainder's `∫ μ` exactly and weigh the lights' GP estimate (exact here) against
/// Monte Carlo's by their variances, so they are consistent (the mean over streams matches) and
/// their spread is below plain MIS's.
#[test]
fn unoccluded_points_are_exact_with_the_lights_in_the_measure() {
    use renderer::estimators::{self, Stream, VisibilitySamples};
    let map = patch_map();
    let light = Lighting::new("patch", map.clone()).unwrap();
    assert!(light.has_lights(), "the patch is split off as a light");
    let scene = roofed_plane(8, 6, HALF, HEIGHT).unwrap();
    let ig = Integrand {
        scene: &scene,
        light: &light,
        config: Config::Direct,
    };
    // The top of the roof, with the plane's Lambertian material: the whole hemisphere is sky.
    let sp = ShadingPoint::from_hit(
        DVec3::new(0.1, -0.2, HEIGHT),
        DVec3::Z,
        DVec3::Z,
        DVec3::new(0.3, 0.2, -1.0).normalize(),
        0,
    );
    let exact = texel_sum(&map, &light, &scene.materials[0].brdf, &sp, 8);
    let bq = estimators::visibility_rule();
    let replicates = 64;
    let spread = |values: &[f64]| {
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let var =
            values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (values.len() - 1) as f64;
        (mean, var.sqrt())
    };
    let run = |row: usize| -> Vec<f64> {
        (0..replicates)
            .map(|r| {
                let mut s = Stream::sobol(0, 0x51de, r);
                luminance(match row {
                    0 => estimators::mis(&ig, &sp, 40, &mut s).value,
                    1 => estimators::mis_cv(&ig, &sp, 40, &mut s).value,
                    2 => {
                        VisibilitySamples::full(&ig, &sp, 40, &mut s)
                            .estimate(&ig, &sp, &bq, false)
                            .0
                            .value
                    }
                    _ => {
                        let v = VisibilitySamples::split(&ig, &sp, 40, &mut s);
                        assert!(!v.nee_samples.is_empty(), "abmc_env casts NEE rays");
                        v.estimate(&ig, &sp, &bq, false).0.value
                    }
                })
            })
            .collect()
    };
    let (mis_mean, mis_sd) = spread(&run(0));
    assert!((mis_mean / exact - 1.0).abs() < 4.0 * mis_sd / exact / (replicates as f64).sqrt());
    let cv = run(1);
    for v in &cv {
        assert!((v / cv[0] - 1.0).abs() < 1e-9, "mis_cv: {cv:?}");
    }
    // One cell per texel here: the centroid rule's error on the cosine.
    assert!(
        (cv[0] / exact - 1.0).abs() < 2e-3,
        "mis_cv: {} vs exact {exact}",
        cv[0]
    );
    for (name, row) in [("bq_visibility", 2), ("abmc_env", 3)] {
        let (mean, sd) = spread(&run(row));
        eprintln!("{name}: mean {mean} sd {sd} (mis sd {mis_sd}), exact {exact}");
        assert!(
            (mean / exact - 1.0).abs() < 2e-3 + 4.0 * sd / exact / (replicates as f64).sqrt(),
            "{name}: mean {mean} vs exact {exact} (sd {sd})"
        );
        // Measured: 0.17× (bq_visibility) and 0.56× (abmc_env, whose lights' share rests on
        // 10 NEE rays) of plain MIS's spread.
        assert!(sd < 0.75 * mis_sd, "{name}: sd {sd} vs mis {mis_sd}");
    }
}

#[test]
fn student_t_sigma_widens_few_sample_variances_only() {
    use adaptive_bmc::calibration::{normal_cdf, student_t_quantile};
    use renderer::estimators::student_t_sigma;
    let p = normal_cdf(1.0);
    // A model's floor (ν = ∞) is a normal: σ itself.
    assert!((student_t_sigma(&[(4.0, f64::INFINITY)]) - 2.0).abs() < 1e-12);
    // One part from 3 degrees of freedom: σ · t₃⁻¹(0.8413) (≈ 1.20 σ).
    let t3 = student_t_quantile(p, 3.0);
    assert!(t3 > 1.15 && t3 < 1.25, "{t3}");
    assert!((student_t_sigma(&[(4.0, 3.0)]) - 2.0 * t3).abs() < 1e-12);
    // Two equal parts of 3 each: Welch–Satterthwaite gives ν = 6.
    let s = student_t_sigma(&[(1.0, 3.0), (1.0, 3.0)]);
    assert!((s - 2f64.sqrt() * student_t_quantile(p, 6.0)).abs() < 1e-12);
    // Between integers (ν = 1.5² / (1/9) = 20.25): between the two neighbours' quantiles.
    let s = student_t_sigma(&[(1.0, 9.0), (0.5, f64::INFINITY)]) / 1.5f64.sqrt();
    let (lo, hi) = (student_t_quantile(p, 21.0), student_t_quantile(p, 20.0));
    assert!(s > lo && s < hi, "{s}");
    // Nothing: 0; parts below one degree of freedom count as one.
    assert_eq!(student_t_sigma(&[]), 0.0);
    let one = student_t_quantile(p, 1.0);
    assert!((student_t_sigma(&[(1.0, 0.0)]) - one).abs() < 1e-12);
}

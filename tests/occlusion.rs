//! End to end: the occlusion renderer on a Lambertian plane under a black square roof and a
//! uniform sky, whose radiance is known in closed form at every pixel (one minus the form factor
//! of the roof), for every estimator, direct and one bounce (the roof is black, so the bounce
//! adds nothing); and the renderer's stated behaviour on bad input.

#[path = "../examples/common/mod.rs"]
mod common;
#[path = "../examples/occlusion/renderer/mod.rs"]
mod renderer;

use std::f64::consts::PI;

use common::envmap::{luminance, EnvMap};
use glam::DVec3;
use renderer::camera::Camera;
use renderer::fixed::FixedPlans;
use renderer::integrand::{Config, Integrand};
use renderer::lighting::Lighting;
use renderer::lobe::LobePlans;
use renderer::mesh::{shapes, Mesh, MeshError};
use renderer::render::{self, Method};
use renderer::scene::{roofed_plane, Material, Pixel, Scene, SceneError};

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

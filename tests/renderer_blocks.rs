//! Tests of the renderer building blocks in `examples/common/` (environment
//! maps, importance sampling, scene, MIS reference, metrics, output).

#[path = "../examples/common/mod.rs"]
mod common;

use common::envmap::{self, dir_to_uv, theta_phi_to_dir, uv_to_dir, EnvMap};
use common::envsampling::EnvSampler;
use common::hdrimage::{HdrImage, Rect};
use common::reference::{self, ReferenceParams};
use common::rng::PixelRng;
use common::scene::{self, MaterialKind, Scene, Shading, Sphere};
use common::{csvout, image_out, metrics, plot, text};
use glam::DVec3;
use rand::{Rng, SeedableRng};
use std::f64::consts::{PI, TAU};
use std::path::PathBuf;

fn random_dir(rng: &mut PixelRng) -> DVec3 {
    let z = 1.0 - 2.0 * rng.random::<f64>();
    let phi = TAU * rng.random::<f64>();
    let r = (1.0 - z * z).sqrt();
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
    (a - b).abs().max_element() <= tol
}

/// A fresh, empty temporary directory for one test.
fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("renderer_blocks_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Map with a bright spot, a gradient and black rows (zero-luminance rows and
/// columns must be handled by the sampler).
fn structured_map(w: usize, h: usize, spot: f32) -> EnvMap {
    EnvMap::from_fn(w, h, |i, j| {
        if i >= h - 2 {
            return [0.0; 3];
        }
        let spot = if i == h / 4 && j == w / 3 { spot } else { 0.0 };
        let g = (j as f32 / w as f32) * 2.0 + 0.05;
        [g + spot, 0.5 * g + spot, 0.1 + spot]
    })
}

// ---------------------------------------------------------------- envmap

#[test]
fn synthetic_lookup_returns_texels_at_pixel_centres() {
    let (w, h) = (16, 8);
    let map = EnvMap::from_fn(w, h, |i, j| [i as f32, j as f32, (i * w + j) as f32 + 0.5]);
    for i in 0..h {
        for j in 0..w {
            let d = map.pixel_center_dir(i, j);
            let want = DVec3::new(i as f64, j as f64, (i * w + j) as f64 + 0.5);
            assert!(
                close(map.lookup(d), want, 1e-9),
                "({i},{j}): {}",
                map.lookup(d)
            );
            assert_eq!(map.lookup_nearest(d), want);
            assert_eq!(map.pixel_of_dir(d), (i, j));
        }
    }
    // bilinear: on the φ = 0 seam between column W−1 and column 0
    let theta = (2.0 + 0.5) * PI / h as f64;
    let v = map.lookup(theta_phi_to_dir(theta, 0.0));
    assert!(
        close(v, DVec3::new(2.0, 7.5, (2 * w) as f64 + 8.0), 1e-9),
        "{v}"
    );
    // between two rows at a column centre
    let phi = (5.0 + 0.5) * TAU / w as f64;
    let v = map.lookup(theta_phi_to_dir(3.0 * PI / h as f64, phi));
    assert!(
        close(v, DVec3::new(2.5, 5.0, 2.5 * w as f64 + 5.5), 1e-9),
        "{v}"
    );
    // clamped in θ at the zenith: row 0 only
    let v = map.lookup(DVec3::Z);
    assert!((v.x - 0.0).abs() < 1e-12, "{v}");
}

#[test]
fn bundled_maps_match_an_independent_decode() {
    let path = envmap::bundled_dir().join("potsdamer_platz_1k.hdr");
    let map = envmap::default_map().unwrap();
    assert_eq!(map.name, "potsdamer_platz_1k");
    let raw = image::open(&path).unwrap().into_rgb32f();
    assert_eq!((map.width, map.height), (1024, 512));
    assert_eq!((raw.width(), raw.height()), (1024, 512));
    // brightest texel, found independently
    let (mut bi, mut bj, mut by) = (0, 0, -1.0f32);
    for (x, y, p) in raw.enumerate_pixels() {
        let l = 0.2126 * p.0[0] + 0.7152 * p.0[1] + 0.0722 * p.0[2];
        if l > by {
            (bi, bj, by) = (y as usize, x as usize, l);
        }
    }
    for (i, j) in [
        (0, 0),
        (100, 200),
        (511, 1023),
        (256, 512),
        (37, 901),
        (bi, bj),
    ] {
        let p = raw.get_pixel(j as u32, i as u32).0;
        let want = DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let got = map.lookup(map.pixel_center_dir(i, j));
        assert!(
            close(got, want, 1e-5 * (1.0 + want.max_element())),
            "({i},{j}): {got} vs {want}"
        );
    }

    // DWAB EXR: negative texels are clamped to 0, the rest unchanged
    let path = envmap::bundled_dir().join("hotel_room_1k_dwab.exr");
    let map = EnvMap::load(&path).unwrap();
    let raw = image::open(&path).unwrap().into_rgb32f();
    let mut negatives = 0;
    for (x, y, p) in raw.enumerate_pixels() {
        let t = map.texels[y as usize * map.width + x as usize];
        for (&clamped, &decoded) in t.iter().zip(&p.0) {
            if decoded < 0.0 {
                negatives += 1;
                assert_eq!(clamped, 0.0);
            } else {
                assert_eq!(clamped, decoded);
            }
        }
    }
    assert!(
        negatives > 1000,
        "expected DWAB ringing, got {negatives} negatives"
    );
}

#[test]
fn row_zero_is_the_zenith_sources_md_diffuse_integrals() {
    // SOURCES.md: exact cell quadrature of (1/π)∫ L max(0, n·ω) dω.
    let map = envmap::default_map().unwrap();
    let (w, h) = (map.width, map.height);
    let dphi = TAU / w as f64;
    let (mut up, mut down) = (DVec3::ZERO, DVec3::ZERO);
    for i in 0..h {
        let (s0, s1) = (
            (i as f64 * PI / h as f64).sin(),
            ((i + 1) as f64 * PI / h as f64).sin(),
        );
        let weight = dphi * (s1 * s1 - s0 * s0).abs() / 2.0 / PI;
        let row: DVec3 = (0..w).map(|j| map.texel(i, j)).sum();
        if i < h / 2 {
            up += row * weight;
        } else {
            down += row * weight;
        }
    }
    assert!(
        close(up, DVec3::new(1.29852, 1.33121, 1.57901), 2e-5),
        "{up}"
    );
    assert!(
        close(down, DVec3::new(0.14437, 0.08852, 0.08586), 2e-5),
        "{down}"
    );
    let mean = map.mean_radiance();
    assert!(
        close(mean, DVec3::new(0.56051, 0.54958, 0.63872), 2e-5),
        "{mean}"
    );
}

#[test]
fn direction_uv_round_trip() {
    let mut rng = PixelRng::seed_from_u64(1);
    for _ in 0..10_000 {
        let d = random_dir(&mut rng);
        let (u, v) = dir_to_uv(d);
        assert!((0.0..1.0).contains(&u) && (0.0..=1.0).contains(&v));
        assert!(close(uv_to_dir(u, v), d, 1e-12), "{d}");
    }
    let uv = |d: DVec3| dir_to_uv(d);
    assert_eq!(uv(DVec3::X), (0.0, 0.5));
    assert!((uv(DVec3::Y).0 - 0.25).abs() < 1e-15);
    assert!((uv(-DVec3::X).0 - 0.5).abs() < 1e-15);
    assert!((uv(-DVec3::Y).0 - 0.75).abs() < 1e-15);
    assert_eq!(uv(DVec3::Z).1, 0.0);
    assert_eq!(uv(-DVec3::Z).1, 1.0);
    // just below φ = 2π wraps into [0, 1)
    assert!(uv(DVec3::new(1.0, -1e-300, 0.0)).0 < 1.0);
    let map = EnvMap::constant(64, 32, DVec3::ONE);
    let (u, v) = dir_to_uv(map.pixel_center_dir(0, 0));
    assert!((u - 0.5 / 64.0).abs() < 1e-15 && (v - 0.5 / 32.0).abs() < 1e-15);
}

#[test]
fn downsample_preserves_the_sphere_integral() {
    let map = envmap::default_map().unwrap();
    let small = map.downsample(8);
    assert_eq!((small.width, small.height), (128, 64));
    let (a, b) = (map.mean_radiance(), small.mean_radiance());
    assert!(close(a, b, 1e-5 * a.max_element()), "{a} vs {b}");
}

// ---------------------------------------------------------------- env sampling

#[test]
fn env_pdf_integrates_to_one() {
    // (a very bright single texel would make the unaligned midpoint grid's
    // edge error dominate, so the spot is moderate here)
    let maps = [
        structured_map(64, 32, 20.0),
        envmap::default_map().unwrap().downsample(8),
    ];
    for map in &maps {
        for frac in [0.0, 0.1] {
            let s = EnvSampler::with_uniform_fraction(map, frac);
            // equal-area midpoint grid in (cos θ, φ), not aligned with the pixels
            let (nz, nphi) = (1500, 1700);
            let mut sum = 0.0;
            for a in 0..nz {
                let z = 1.0 - 2.0 * (a as f64 + 0.5) / nz as f64;
                let r = (1.0 - z * z).sqrt();
                for b in 0..nphi {
                    let phi = TAU * (b as f64 + 0.5) / nphi as f64;
                    sum += s.pdf(DVec3::new(r * phi.cos(), r * phi.sin(), z));
                }
            }
            let integral = sum * 4.0 * PI / (nz * nphi) as f64;
            assert!(
                (integral - 1.0).abs() < 3e-3,
                "{}: ∫pdf = {integral}",
                map.name
            );
        }
    }
}

#[test]
fn env_samples_follow_their_pdf() {
    let map = structured_map(16, 8, 500.0);
    let s = EnvSampler::new(&map);
    let mut rng = PixelRng::seed_from_u64(7);
    let n = 400_000;
    let g = |d: DVec3| (1.0 + d.x).powi(2) + 3.0 * d.z.max(0.0).powi(3);
    let exact = 4.0 * PI + 4.0 * PI / 3.0 + 1.5 * PI;
    // sub-pixel histogram: 4 × 4 equal-solid-angle cells per map pixel
    let (sub, w, h) = (4, map.width, map.height);
    let mut hist = vec![0usize; w * h * sub * sub];
    let (mut sum, mut sq) = (0.0, 0.0);
    let mut pdf_mismatch = 0;
    for _ in 0..n {
        let (d, pdf) = s.sample(rng.random::<[f64; 2]>());
        assert!((d.length() - 1.0).abs() < 1e-12);
        if (pdf - s.pdf(d)).abs() > 1e-9 * pdf {
            pdf_mismatch += 1;
        }
        let x = g(d) / pdf;
        sum += x;
        sq += x * x;
        let (u, v) = dir_to_uv(d);
        let (i, j) = map.pixel_of_uv(u, v);
        let c0 = (i as f64 * PI / h as f64).cos();
        let c1 = ((i + 1) as f64 * PI / h as f64).cos();
        let si = (((c0 - d.z) / (c0 - c1) * sub as f64) as usize).min(sub - 1);
        let sj = (((u * w as f64 - j as f64) * sub as f64) as usize).min(sub - 1);
        hist[((i * w + j) * sub + si) * sub + sj] += 1;
    }
    assert!(pdf_mismatch < n / 1000, "{pdf_mismatch} pdf mismatches");
    for _ in 0..10_000 {
        let (d, pdf, (tu, tv)) = s.sample_with_uv(rng.random::<[f64; 2]>());
        let (u, v) = dir_to_uv(d);
        assert!((tu - u).abs() < 1e-9 && (tv - v).abs() < 1e-9, "{d}");
        assert!(pdf > 0.0);
    }
    let mean = sum / n as f64;
    let se = ((sq / n as f64 - mean * mean) / n as f64).sqrt();
    assert!(
        (mean - exact).abs() < 4.0 * se,
        "E[g/pdf] = {mean} ± {se}, ∫g = {exact}"
    );
    assert!(se < 0.01 * exact);

    let (mut chi2, mut dof) = (0.0, 0usize);
    for i in 0..h {
        for j in 0..w {
            let p = s.pixel_probability(i, j, map.pixel_solid_angle(i)) / (sub * sub) as f64;
            for k in 0..sub * sub {
                let expected = p * n as f64;
                let observed = hist[(i * w + j) * sub * sub + k] as f64;
                if expected >= 5.0 {
                    chi2 += (observed - expected).powi(2) / expected;
                    dof += 1;
                } else {
                    assert!(observed < expected + 6.0 * expected.sqrt() + 6.0);
                }
            }
        }
    }
    let z = (chi2 - dof as f64) / (2.0 * dof as f64).sqrt();
    assert!(
        dof > 1000 && z.abs() < 5.0,
        "χ² = {chi2} for {dof} bins (z = {z})"
    );
}

// ---------------------------------------------------------------- material sampling

/// Kolmogorov–Smirnov distance of samples from a CDF.
fn ks(mut xs: Vec<f64>, cdf: impl Fn(f64) -> f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len() as f64;
    xs.iter()
        .enumerate()
        .map(|(k, &x)| {
            let f = cdf(x);
            (f - k as f64 / n).abs().max((f - (k + 1) as f64 / n).abs())
        })
        .fold(0.0, f64::max)
}

#[test]
fn vmf_sampling_matches_its_pdf() {
    let mut rng = PixelRng::seed_from_u64(3);
    let n = 50_000;
    for lambda in [0.5, 20.0, 150.0, 1000.0, 1e5] {
        let r = random_dir(&mut rng);
        let (t1, t2) = scene::onb(r);
        let mut ts = Vec::with_capacity(n);
        let mut az = Vec::with_capacity(n);
        for _ in 0..n {
            let (w, pdf) = scene::sample_lobe(r, lambda, rng.random::<[f64; 2]>());
            assert!((w.length() - 1.0).abs() < 1e-12);
            let want = scene::vmf_pdf(r, lambda, w);
            assert!(
                (pdf - want).abs() <= 1e-6 * want + 1e-300,
                "λ={lambda}: {pdf} vs {want}"
            );
            ts.push(1.0 - w.dot(r));
            az.push(w.dot(t2).atan2(w.dot(t1)).rem_euclid(TAU));
        }
        let denom = -(-2.0 * lambda).exp_m1();
        let d = ks(ts, |t| -(-lambda * t).exp_m1() / denom);
        assert!(d * (n as f64).sqrt() < 1.95, "λ={lambda}: KS(1−cos) = {d}");
        let d = ks(az, |a| a / TAU);
        assert!(
            d * (n as f64).sqrt() < 1.95,
            "λ={lambda}: KS(azimuth) = {d}"
        );
        // normalisation: 2π c ∫_0^2 exp(−λt) dt = 2π c (1 − e^{−2λ})/λ = 1
        let c = scene::vmf_normalization(lambda);
        let integral = TAU * c * -(-2.0 * lambda).exp_m1() / lambda;
        assert!(
            (integral - 1.0).abs() < 1e-12,
            "λ={lambda}: ∫vmf = {integral}"
        );
    }
}

#[test]
fn cosine_sampling_matches_its_pdf() {
    let mut rng = PixelRng::seed_from_u64(5);
    let nrm = random_dir(&mut rng);
    let n = 50_000;
    let mut c2 = Vec::with_capacity(n);
    for _ in 0..n {
        let (w, pdf) = scene::sample_cosine(nrm, rng.random::<[f64; 2]>());
        assert!((w.length() - 1.0).abs() < 1e-12);
        assert!((pdf - scene::cosine_pdf(nrm, w)).abs() < 1e-12);
        c2.push(nrm.dot(w).powi(2));
    }
    let d = ks(c2, |x| x.clamp(0.0, 1.0));
    assert!(d * (n as f64).sqrt() < 1.95, "KS(cos²) = {d}");
}

// ---------------------------------------------------------------- MIS estimator

/// Brute-force ∫ p(ω) dω over the sphere, in a frame about the lobe axis r
/// (polar grid concentrated near r: α = π s²).
fn brute_force_albedo(m: &MaterialKind, n: DVec3, r: DVec3) -> f64 {
    let (t1, t2) = scene::onb(r);
    let (na, nphi) = (4000, 720);
    let mut sum = 0.0;
    for a in 0..na {
        let s = (a as f64 + 0.5) / na as f64;
        let alpha = PI * s * s;
        let dalpha = 2.0 * PI * s / na as f64;
        let (sa, ca) = alpha.sin_cos();
        for b in 0..nphi {
            let phi = TAU * (b as f64 + 0.5) / nphi as f64;
            let w = (t1 * phi.cos() + t2 * phi.sin()) * sa + r * ca;
            sum += m.density(n, r, w) * sa * dalpha * TAU / nphi as f64;
        }
    }
    sum
}

fn shading_with_view_angle(normal: DVec3, degrees: f64) -> Shading {
    let (t, _) = scene::onb(normal);
    let a = degrees.to_radians();
    Shading {
        position: DVec3::ZERO,
        normal,
        view: normal * a.cos() + t * a.sin(),
        material_index: 0,
    }
}

#[test]
fn mis_converges_on_a_constant_map() {
    let map = EnvMap::constant(32, 16, DVec3::ONE);
    let sampler = EnvSampler::new(&map);
    let mut rng = PixelRng::seed_from_u64(11);
    let nrm = DVec3::new(0.3, -0.5, 0.8).normalize();
    let diffuse = MaterialKind::Diffuse { albedo: 1.0 };
    let sh = shading_with_view_angle(nrm, 30.0);
    let mut prev_se = f64::INFINITY;
    for spp in [256, 1024, 4096, 16384] {
        let e = reference::mis_estimate(&sh, &diffuse, &map, &sampler, spp, 8, &mut rng);
        let (err, se) = (
            (e.mean - DVec3::ONE).abs().max_element(),
            e.stderr.max_element(),
        );
        assert!(err < 4.0 * se + 1e-12, "spp {spp}: {} ± {se}", e.mean);
        assert!(se < prev_se, "standard error must shrink");
        prev_se = se;
    }
    assert!(prev_se < 2e-3, "{prev_se}");

    for (lambda, view_deg) in [(20.0, 0.0), (20.0, 70.0), (150.0, 60.0), (1000.0, 85.0)] {
        let m = MaterialKind::Glossy {
            sharpness: lambda,
            albedo: 0.8,
        };
        let sh = shading_with_view_angle(nrm, view_deg);
        let r = sh.mirror();
        assert!((r.length() - 1.0).abs() < 1e-12);
        assert!((r.dot(nrm) - sh.view.dot(nrm)).abs() < 1e-12);
        let exact = brute_force_albedo(&m, nrm, r);
        // sanity of the quadrature against the closed form for n = r:
        // ∫ vmf (ω·r)⁺ dω = 2πc (1/λ − 1/λ² + e^{−λ}/λ²)
        let unit = MaterialKind::Glossy {
            sharpness: lambda,
            albedo: 1.0,
        };
        let quad = brute_force_albedo(&unit, r, r);
        let closed = TAU
            * scene::vmf_normalization(lambda)
            * (1.0 / lambda - 1.0 / (lambda * lambda) + (-lambda).exp() / (lambda * lambda));
        assert!(
            (quad - closed).abs() < 1e-5,
            "λ={lambda}: {quad} vs {closed}"
        );
        let e = reference::mis_estimate(&sh, &m, &map, &sampler, 8192, 8, &mut rng);
        let se = e.stderr.max_element();
        assert!(
            (e.mean.x - exact).abs() < 4.0 * se + 1e-4,
            "λ={lambda}, view {view_deg}°: {} ± {se} vs {exact}",
            e.mean.x
        );
        assert!(exact > 0.0 && exact < 0.8);
    }
}

#[test]
fn mis_on_the_default_map_matches_sources_md() {
    let map = envmap::default_map().unwrap();
    let sampler = EnvSampler::new(&map);
    let mut rng = PixelRng::seed_from_u64(13);
    let m = MaterialKind::Diffuse { albedo: 1.0 };
    let sh = shading_with_view_angle(DVec3::Z, 20.0);
    let e = reference::mis_estimate(&sh, &m, &map, &sampler, 16384, 8, &mut rng);
    // SOURCES.md (nearest-pixel quadrature); bilinear differs slightly
    let want = DVec3::new(1.29852, 1.33121, 1.57901);
    for c in 0..3 {
        let tol = 4.0 * e.stderr[c] + 3e-3 * want[c];
        assert!(
            (e.mean[c] - want[c]).abs() < tol,
            "{} ± {} vs {want}",
            e.mean,
            e.stderr
        );
    }
}

// ---------------------------------------------------------------- scene

#[test]
fn scene_geometry() {
    let s = Sphere {
        center: DVec3::ZERO,
        radius: 1.0,
        material: 0,
    };
    assert_eq!(
        s.intersect(DVec3::new(0.0, 0.0, -5.0), DVec3::Z, 1e-9),
        Some(4.0)
    );
    assert_eq!(s.intersect(DVec3::ZERO, DVec3::Z, 1e-9), Some(1.0));
    assert_eq!(
        s.intersect(DVec3::new(0.0, 2.0, -5.0), DVec3::Z, 1e-9),
        None
    );

    let scene = Scene::default_scene(64, 32);
    assert_eq!(scene.materials.len(), 4);
    assert_eq!(scene.materials[0], MaterialKind::Diffuse { albedo: 0.8 });
    let cam = &scene.camera;
    let centre = cam.ray_dir(32.0, 16.0);
    assert!(close(
        centre,
        (cam.look_at - cam.position).normalize(),
        1e-12
    ));
    let frame = scene.trace();
    assert_eq!(frame.pixels.len(), 64 * 32);
    let count = frame.surface_count();
    assert!(
        count > 64 * 32 / 5 && count < 64 * 32 / 2,
        "{count} surface pixels"
    );
    // spheres appear left to right in material order
    let row = 16;
    let mut order = Vec::new();
    for x in 0..64 {
        if let Some(s) = frame.shading(x, row) {
            if order.last() != Some(&s.material_index) {
                order.push(s.material_index);
            }
            assert!((s.normal.length() - 1.0).abs() < 1e-12);
            assert!(s.normal.dot(s.view) > 0.0);
            let to_cam = (cam.position - s.position).normalize();
            assert!(close(to_cam, s.view, 1e-9));
        }
    }
    assert_eq!(order, vec![0, 1, 2, 3]);
    assert_eq!(
        scene.fingerprint(),
        Scene::default_scene(64, 32).fingerprint()
    );
    assert_ne!(
        scene.fingerprint(),
        Scene::default_scene(64, 33).fingerprint()
    );
}

// ---------------------------------------------------------------- reference

#[test]
fn tiny_reference_render_runs_is_deterministic_and_caches() {
    let map = envmap::default_map().unwrap().downsample(4);
    let scene = Scene::default_scene(16, 16);
    let frame = scene.trace();
    let params = ReferenceParams {
        spp: 64,
        replicates: 4,
        ..Default::default()
    };
    let a = reference::render_reference(&scene, &frame, &map, &params, None);
    let b = reference::render_reference(&scene, &frame, &map, &params, None);
    assert_eq!(a.radiance, b.radiance);
    let mask = frame.surface_mask();
    assert!(mask.iter().any(|&m| m));
    for (k, px) in frame.pixels.iter().enumerate() {
        let (v, se) = (a.radiance.pixels[k], a.stderr.pixels[k]);
        assert!(v.is_finite() && se.is_finite() && v.min_element() >= 0.0);
        match px {
            scene::Pixel::Background { dir } => {
                assert_eq!(v, map.lookup(*dir));
                assert_eq!(se, DVec3::ZERO);
            }
            scene::Pixel::Surface(_) => assert!(se.max_element() > 0.0),
        }
    }
    assert!(a.rms_stderr(Some(&mask)) > 0.0);

    let dir = temp_dir("cache");
    let (r1, p1) = reference::load_or_render(&dir, &scene, &frame, &map, &params).unwrap();
    let (r2, p2) = reference::load_or_render(&dir, &scene, &frame, &map, &params).unwrap();
    assert_eq!(p1, p2);
    assert!(!r1.from_cache && r2.from_cache);
    let name = p1.file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("reference_potsdamer_platz_1k_ds4_16x16_64spp_s"),
        "{name}"
    );
    // The rendered reference is the one the cache holds (f32), so a run that renders it and a
    // run that reads it back compute the same metrics to the last digit.
    assert_eq!(r1.radiance.pixels, r2.radiance.pixels);
    assert_eq!(r1.stderr.pixels, r2.stderr.pixels);
    // a different spp is a different cache entry
    let p3 = ReferenceParams { spp: 32, ..params };
    let (r3, _) = reference::load_or_render(&dir, &scene, &frame, &map, &p3).unwrap();
    assert!(!r3.from_cache);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reference_standard_error_is_honest() {
    // the spread between two independent renders matches the estimated error
    let map = envmap::default_map().unwrap().downsample(4);
    let scene = Scene::default_scene(48, 24);
    let frame = scene.trace();
    let mask = frame.surface_mask();
    let pa = ReferenceParams {
        spp: 128,
        replicates: 8,
        ..Default::default()
    };
    let pb = ReferenceParams { seed: 99, ..pa };
    let a = reference::render_reference(&scene, &frame, &map, &pa, None);
    let b = reference::render_reference(&scene, &frame, &map, &pb, None);
    let spread = metrics::rmse(&a.radiance.pixels, &b.radiance.pixels, Some(&mask)) / 2f64.sqrt();
    let se = ((a.rms_stderr(Some(&mask)).powi(2) + b.rms_stderr(Some(&mask)).powi(2)) / 2.0).sqrt();
    let ratio = spread / se;
    assert!(
        (0.75..1.33).contains(&ratio),
        "spread {spread} vs stderr {se}"
    );
}

// ---------------------------------------------------------------- metrics

#[test]
fn metrics_on_hand_values() {
    let a = [DVec3::new(1.0, 2.0, 3.0), DVec3::ZERO];
    let b = [DVec3::new(1.0, 2.0, 5.0), DVec3::ONE];
    assert!((metrics::rmse(&a, &b, None) - (7.0f64 / 6.0).sqrt()).abs() < 1e-15);
    assert!((metrics::rmse(&a, &b, Some(&[true, false])) - (4.0f64 / 3.0).sqrt()).abs() < 1e-15);
    assert_eq!(metrics::rmse(&a, &b, Some(&[false, false])), 0.0);
    assert_eq!(metrics::rmse(&a, &a, None), 0.0);
    // |diffs| = 0, 0, 2, 1, 1, 1 → median 1
    assert_eq!(metrics::median_abs_error(&a, &b, None), 1.0);
    assert_eq!(metrics::median_abs_error(&a, &b, Some(&[true, false])), 0.0);
    // rms(b) = sqrt((1 + 4 + 25 + 3)/6)
    let rel = metrics::relative_rmse(&a, &b, None);
    assert!((rel - (7.0f64 / 33.0).sqrt()).abs() < 1e-15);
    assert_eq!(metrics::mask_fraction(&[true, false, false, true]), 0.5);
    assert!((metrics::percent_higher(1.0683, 1.0) - 6.83).abs() < 1e-9);
}

// ---------------------------------------------------------------- output

#[test]
fn text_is_drawn_inside_its_box() {
    let (w, h) = (80, 80);
    let (x, y, size) = (5i64, 7i64, 16.0);
    let (tw, th) = (text::text_width("E x", size), text::text_height(size));
    assert!(
        tw > text::text_width("E", size) && (16..=20).contains(&th),
        "{tw} × {th}"
    );
    assert_eq!(text::text_width("", size), 0);
    // (changed pixels, pixels at least 3/4 covered, changed pixels outside the w_box × h_box box)
    let census = |buf: &[u8], w_box: usize, h_box: usize| {
        let (mut changed, mut full, mut outside) = (0, 0, 0);
        for (k, p) in buf.chunks(3).enumerate() {
            let (px, py) = ((k % w) as i64, (k / w) as i64);
            if p != [0, 0, 0] {
                changed += 1;
                let inside =
                    (x..x + w_box as i64).contains(&px) && (y..y + h_box as i64).contains(&py);
                outside += usize::from(!inside);
            }
            full += usize::from(p[0] >= 150);
        }
        (changed, full, outside)
    };
    let mut buf = vec![0u8; w * h * 3];
    text::draw_text(&mut buf, w, h, x, y, "E x", size, [200, 100, 50], false);
    let (changed, full, outside) = census(&buf, tw, th);
    assert!(
        full > 20 && changed > full,
        "{changed} changed, {full} mostly covered"
    );
    assert_eq!(outside, 0);
    let mut vbuf = vec![0u8; w * h * 3];
    text::draw_text(&mut vbuf, w, h, x, y, "E x", size, [200, 100, 50], true);
    let (vchanged, vfull, voutside) = census(&vbuf, th, tw);
    assert_eq!(
        (vchanged, vfull, voutside),
        (changed, full, 0),
        "rotation keeps every pixel"
    );
    // clipped, not out of bounds
    text::draw_text(&mut buf, w, h, -10, 75, "clipped é", size, [1, 2, 3], true);
}

#[test]
fn images_plots_and_tables_are_written() {
    let dir = temp_dir("output");
    let mut img = HdrImage::new(8, 4);
    img.set(1, 2, DVec3::new(0.18, 1.0, 4.0));
    img.set(0, 0, DVec3::splat(0.5));
    image_out::write_exr(dir.join("a.exr"), &img).unwrap();
    let back = image::open(dir.join("a.exr")).unwrap().into_rgb32f();
    assert_eq!(back.get_pixel(1, 2).0, [0.18f32, 1.0, 4.0]);
    image_out::write_png(dir.join("a.png"), &img, 0.0).unwrap();
    let png = image::open(dir.join("a.png")).unwrap().into_rgb8();
    assert_eq!(png.get_pixel(1, 2).0, [118, 255, 255]);
    assert_eq!(png.get_pixel(0, 0).0, [188, 188, 188]);
    let png = image_out::tonemap(&img, 1.0);
    assert_eq!(png.get_pixel(0, 0).0, [255, 255, 255]);

    let pair = image_out::side_by_side(
        &[&img, &img],
        Some(Rect {
            x: 1,
            y: 1,
            width: 3,
            height: 2,
        }),
        4,
        2,
        DVec3::ONE,
    );
    assert_eq!((pair.width, pair.height), (2 * 12 + 2, 8));
    assert_eq!(pair.get(2, 5), DVec3::new(0.18, 1.0, 4.0));
    assert_eq!(pair.get(12, 0), DVec3::ONE);
    assert_eq!(pair.get(14 + 2, 5), DVec3::new(0.18, 1.0, 4.0));
    assert_eq!(pair.get(14 + 5, 5), DVec3::ZERO);

    let mask = [true, false, true, false];
    let valid = [true, true, false, false];
    let sm = image_out::sampling_map(2, 2, &mask, Some(&valid));
    assert_eq!(sm.get_pixel(0, 0).0, image_out::OVERSAMPLED_COLOR);
    assert_eq!(sm.get_pixel(1, 0).0, image_out::NOT_OVERSAMPLED_COLOR);
    assert_eq!(sm.get_pixel(0, 1).0, image_out::INVALID_COLOR);

    let series = vec![
        plot::Series::new(
            "ABMC sobol",
            vec![(20.0, 0.031), (40.0, 0.022), (80.0, 0.015)],
        ),
        plot::Series::new(
            "AQMC sobol",
            vec![(20.0, 0.033), (40.0, 0.023), (80.0, 0.016)],
        )
        .line(plot::LineStyle::Dashed)
        .marker(plot::Marker::Square),
    ];
    let spec = plot::PlotSpec::default();
    let csv = plot::write_plot(dir.join("rmse.png"), &spec, &series).unwrap();
    let p = image::open(dir.join("rmse.png")).unwrap().into_rgb8();
    assert_eq!((p.width(), p.height()), (spec.width, spec.height));
    let count = |c: [u8; 3]| p.pixels().filter(|q| q.0 == c).count();
    assert!(count(plot::PALETTE[0]) > 200 && count(plot::PALETTE[1]) > 100);
    // dark pixels: the frame, ticks and the anti-aliased text; the labels add to them
    let dark = |p: &image::RgbImage| p.pixels().filter(|q| q.0.iter().all(|&c| c < 128)).count();
    let unlabelled = plot::PlotSpec {
        title: String::new(),
        x_label: String::new(),
        y_label: String::new(),
        ..spec.clone()
    };
    let bare = plot::render_plot(&unlabelled, &series).unwrap();
    let bare = image::RgbImage::from_raw(spec.width, spec.height, bare).unwrap();
    assert!(dark(&bare) > 2000, "frame and tick labels: {}", dark(&bare));
    assert!(
        dark(&p) > dark(&bare) + 300,
        "{} vs {}",
        dark(&p),
        dark(&bare)
    );
    let text = std::fs::read_to_string(csv).unwrap();
    assert_eq!(text.lines().count(), 7);
    assert!(text.starts_with("series,x,y\nABMC sobol,20,0.031\n"));

    let rows = vec![
        csvout::ResultRow {
            map: "potsdamer_platz_1k".into(),
            method: "ABMC".into(),
            point_set: "sobol".into(),
            n1: 10,
            n2: 30,
            rmse_oversampled: 0.0123,
            rmse_all: 0.01,
            oversampled_fraction: 0.25,
            seconds: 1.5,
            relmse_oversampled: 0.5,
            relmse_all: 0.25,
            median_rel_oversampled: 0.125,
            median_rel_all: 0.0625,
            p99_rel_all: 2.0,
        },
        csvout::ResultRow {
            map: "a,b".into(),
            method: "AQMC".into(),
            point_set: "fibonacci".into(),
            n1: 10,
            n2: 70,
            rmse_oversampled: 0.02,
            rmse_all: 0.011,
            oversampled_fraction: 0.5,
            seconds: 12.25,
            relmse_oversampled: 0.5,
            relmse_all: 0.25,
            median_rel_oversampled: 0.125,
            median_rel_all: 0.0625,
            p99_rel_all: 2.0,
        },
    ];
    csvout::write_csv(dir.join("results.csv"), &rows).unwrap();
    let text = std::fs::read_to_string(dir.join("results.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(
        lines[0],
        "map,method,point_set,n1,n2,rmse_oversampled,rmse_all,oversampled_fraction,seconds,\
         relmse_oversampled,relmse_all,median_rel_oversampled,median_rel_all,p99_rel_all"
    );
    assert!(lines[1].ends_with(",1.500,5.0000e-1,2.5000e-1,1.2500e-1,6.2500e-2,2.0000e0"));
    assert_eq!(lines.len(), 3);
    assert!(lines[1].starts_with("potsdamer_platz_1k,ABMC,sobol,10,30,1.230000e-2,"));
    assert!(lines[2].starts_with("\"a,b\",AQMC,fibonacci,10,70,"));
    let table = csvout::format_table(&rows);
    let tl: Vec<&str> = table.lines().collect();
    assert_eq!(tl.len(), 4);
    // right-aligned numeric columns end at the same position
    let end = |l: &str, pat: &str| l.find(pat).unwrap() + pat.len();
    assert_eq!(end(tl[0], "seconds"), end(tl[2], "1.500"));
    assert_eq!(end(tl[0], "seconds"), end(tl[3], "12.250"));
    std::fs::remove_dir_all(&dir).unwrap();
}

//! The light split (`adaptive_bmc::lights`): the identity L = R + S, exact integrals against an
//! independent high-order reference, the sampler against its pdf, the clamp rule, bad input.

mod common;

use adaptive_bmc::brdf::{Brdf, Distribution};
use adaptive_bmc::frame::Frame;
use adaptive_bmc::lights::{
    direction_to_uv, uv_to_direction, Clamp, ClampRule, LatLongMap, LightSplit, Reconstruction,
    SplitOptions, MAX_SPHERE_SHARE,
};
use adaptive_bmc::measure::{Measure, SgMeasure};
use adaptive_bmc::sg::SphericalGaussian;
use adaptive_bmc::Error;
use glam::DVec3;
use rand::{rngs::StdRng, Rng, SeedableRng};
use std::f64::consts::{PI, TAU};

const RECONS: [Reconstruction; 2] = [Reconstruction::Nearest, Reconstruction::Bilinear];

fn lum(c: DVec3) -> f64 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

/// A sky gradient with a sun, a lamp straddling the φ = 0 seam and a light at the north pole.
fn test_map(w: usize, h: usize) -> LatLongMap {
    let sun = DVec3::new(0.5, 0.4, 0.5).normalize();
    let seam = uv_to_direction(0.0, 0.6);
    LatLongMap::from_fn(w, h, 2, |d| {
        let mut c = DVec3::new(0.2, 0.3, 0.6) * (1.0 + d.z.max(0.0)) + DVec3::splat(0.05);
        if d.dot(sun) > (1.5f64).to_radians().cos() {
            c += DVec3::new(4e3, 3.5e3, 3e3);
        }
        if d.dot(seam) > (2.0f64).to_radians().cos() {
            c += DVec3::new(3000.0, 2000.0, 1000.0);
        }
        if d.z > (2.0f64).to_radians().cos() {
            c += DVec3::splat(3000.0);
        }
        c
    })
    .unwrap()
}

fn options(r: Reconstruction) -> SplitOptions {
    SplitOptions {
        reconstruction: r,
        ..SplitOptions::default()
    }
}

fn random_dir(rng: &mut StdRng) -> DVec3 {
    let z: f64 = 2.0 * rng.random::<f64>() - 1.0;
    let phi = TAU * rng.random::<f64>();
    let r = (1.0 - z * z).sqrt();
    DVec3::new(r * phi.cos(), r * phi.sin(), z)
}

#[test]
fn remainder_plus_light_part_is_the_map_everywhere() {
    let map = test_map(96, 48);
    let mut rng = StdRng::seed_from_u64(1);
    for r in RECONS {
        let split = LightSplit::new(&map, &options(r)).unwrap();
        assert!(!split.is_empty());
        let t = split.clamp_level();
        let mut dirs: Vec<DVec3> = (0..4000).map(|_| random_dir(&mut rng)).collect();
        dirs.extend(split.lights().iter().map(|l| l.direction));
        dirs.extend([DVec3::Z, -DVec3::Z, DVec3::X, uv_to_direction(0.0, 0.6)]);
        for d in dirs {
            let l = map.lookup(d, r);
            let sum = split.remainder_radiance(d) + split.light_radiance(d);
            assert!(
                (sum - l).abs().max_element() <= 1e-12 * l.max_element(),
                "{r:?} {d}"
            );
            assert!(
                lum(split.remainder_radiance(d)) <= t * (1.0 + 1e-6),
                "remainder above t"
            );
            assert!(split.light_radiance(d).min_element() >= 0.0);
        }
        // Texel by texel, in the stored precision.
        for tx in split.texels() {
            let l = map.texel(tx.row, tx.col);
            let sum = split.remainder().texel(tx.row, tx.col) + tx.radiance;
            assert_eq!(sum, l);
        }
    }
}

#[test]
fn lights_are_connected_across_the_seam_and_the_pole() {
    let map = test_map(192, 96);
    for r in RECONS {
        let split = LightSplit::new(&map, &options(r)).unwrap();
        // Sun, seam lamp, pole light: three components, brightest first.
        for l in split.lights() {
            println!(
                "{r:?}: {} texels, power {:.3e}, dir {}",
                l.solid_angle, l.power, l.direction
            );
        }
        println!(
            "t = {}, share {}",
            split.clamp_level(),
            split.sphere_share()
        );
        assert_eq!(split.lights().len(), 3, "{r:?}");
        let p: Vec<f64> = split.lights().iter().map(|l| l.power).collect();
        assert!(p[0] >= p[1] && p[1] >= p[2]);
        let seam_light = split
            .lights()
            .iter()
            .position(|l| l.direction.dot(uv_to_direction(0.0, 0.6)) > 0.99)
            .expect("one light around the seam");
        let cols: Vec<usize> = split
            .light_texels(seam_light)
            .iter()
            .map(|t| t.col)
            .collect();
        assert!(
            cols.contains(&0) && cols.contains(&191),
            "seam light spans both sides"
        );
        assert!(split
            .lights()
            .iter()
            .any(|l| l.direction.z > 0.999 && split.light_texels(0).len() > 1));
        assert!(split.sphere_share() <= ClampRule::default().sphere_share + 1e-12);
        assert!(split.energy_share() > 0.5 && split.energy_share() <= 1.0);
    }
}

#[test]
fn radiance_integral_is_exact_and_nodes_reproduce_it() {
    let map = test_map(96, 48);
    for r in RECONS {
        let split = LightSplit::new(&map, &options(r)).unwrap();
        // Closed form: Σ S_k Ω^B_k.
        let closed: DVec3 = split
            .texels()
            .iter()
            .map(|t| t.radiance * map.basis_solid_angle(t.row, r))
            .sum();
        let nodes = split.integrate(|_| 1.0);
        let rel = (nodes - closed).abs().max_element() / closed.max_element();
        assert!(rel <= 1e-10, "{r:?}: {rel:e} {nodes} {closed}");
        assert!(
            (split.radiance_integral() - closed).abs().max_element()
                <= 1e-12 * closed.max_element()
        );
        // Whole map: ∫ L = ∫ R + ∫ S with the map's own mean.
        let total = map.mean_radiance(r) * 4.0 * PI;
        let parts = split.remainder().mean_radiance(r) * 4.0 * PI + closed;
        assert!((total - parts).abs().max_element() <= 1e-6 * total.max_element());
        // Per light.
        for k in 0..split.lights().len() {
            let a = split.integrate_light(k, |_| 1.0);
            let b = split.lights()[k].radiance_integral;
            assert!(
                (a - b).abs().max_element() <= 1e-9 * b.max_element(),
                "{r:?} light {k}: {a} vs {b}"
            );
        }
    }
}

/// `∫ f` over a (θ, φ) rectangle by a 16 × 16 Gauss–Legendre rule (Jacobian sin θ), halved
/// recursively (to depth 6) where `f` is zero at some nodes and not at others.
fn adaptive_rect(
    f: &dyn Fn(DVec3) -> DVec3,
    th: (f64, f64),
    ph: (f64, f64),
    depth: usize,
) -> DVec3 {
    let (x, wt) = common::gauss_legendre(16);
    let (mut acc, mut zero, mut nonzero) = (DVec3::ZERO, false, false);
    for (a, wa) in x.iter().zip(&wt) {
        let t = th.0 + (th.1 - th.0) * 0.5 * (a + 1.0);
        for (b, wb) in x.iter().zip(&wt) {
            let p = ph.0 + (ph.1 - ph.0) * 0.5 * (b + 1.0);
            let d = DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos());
            let v = f(d);
            if v == DVec3::ZERO {
                zero = true;
            } else {
                nonzero = true;
            }
            acc += v * (wa * wb * 0.25 * (th.1 - th.0) * (ph.1 - ph.0) * t.sin());
        }
    }
    if zero && nonzero && depth > 0 {
        let (tm, pm) = (0.5 * (th.0 + th.1), 0.5 * (ph.0 + ph.1));
        return adaptive_rect(f, (th.0, tm), (ph.0, pm), depth - 1)
            + adaptive_rect(f, (th.0, tm), (pm, ph.1), depth - 1)
            + adaptive_rect(f, (tm, th.1), (ph.0, pm), depth - 1)
            + adaptive_rect(f, (tm, th.1), (pm, ph.1), depth - 1);
    }
    acc
}

/// An independent reference for `∫ S p`: every half-texel next to a light texel (split at the
/// texel's centre lines, so that no piece straddles a kink of the bilinear reconstruction)
/// integrated by [`adaptive_rect`], with `S` evaluated through the public lookup (direction →
/// texel coordinates) rather than the split's own cells.
fn reference_integral(split: &LightSplit, w: usize, h: usize, p: &dyn Fn(DVec3) -> f64) -> DVec3 {
    let mut cells = std::collections::BTreeSet::new();
    for t in split.texels() {
        for di in -1i64..=1 {
            for dj in -1i64..=1 {
                let ii = t.row as i64 + di;
                if ii >= 0 && ii < h as i64 {
                    cells.insert((ii, (t.col as i64 + dj).rem_euclid(w as i64)));
                }
            }
        }
    }
    let f = |d: DVec3| split.light_radiance(d) * p(d);
    let mut acc = DVec3::ZERO;
    for (i, j) in cells {
        for (t0, t1) in [(0.0, 0.5), (0.5, 1.0)] {
            for (p0, p1) in [(0.0, 0.5), (0.5, 1.0)] {
                let th = (
                    (i as f64 + t0) * PI / h as f64,
                    (i as f64 + t1) * PI / h as f64,
                );
                let ph = (
                    (j as f64 + p0) * TAU / w as f64,
                    (j as f64 + p1) * TAU / w as f64,
                );
                acc += adaptive_rect(&f, th, ph, 6);
            }
        }
    }
    acc
}

/// The texel rule's error against the independent reference, per order, for a vMF lobe of
/// sharpness 1000 aimed at the sun (p varies on the scale of 2.5 texels of a 256 × 128 map) and
/// a diffuse cosine whose horizon cuts the seam lamp and the polar light. Printed (run with
/// `--nocapture`); the default order must stay below 1e-5 relative.
#[test]
fn quadrature_order_error() {
    let (w, h) = (256, 128);
    let map = test_map(w, h);
    let sun = DVec3::new(0.5, 0.4, 0.5).normalize();
    let kappa: f64 = 1000.0;
    let vmf = move |d: DVec3| {
        kappa / (TAU * (1.0 - (-2.0 * kappa).exp())) * (kappa * (d.dot(sun) - 1.0)).exp()
    };
    let seam = uv_to_direction(0.0, 0.6);
    // A horizon through the seam lamp and the polar light, crossing texels and dual cells
    // mid-way (not along their edges).
    let normal = (DVec3::new(seam.x, seam.y, 0.0).normalize().cross(DVec3::Z)
        + DVec3::new(0.03, 0.0, 0.02))
    .normalize();
    let frame = Frame::from_normal(normal).unwrap();
    let diffuse = SgMeasure::diffuse(1.0).unwrap();
    let cosine = move |d: DVec3| diffuse.density(frame.to_local(d));
    for r in RECONS {
        let base = LightSplit::new(&map, &options(r)).unwrap();
        for (name, p) in [
            ("vmf1000", &vmf as &dyn Fn(DVec3) -> f64),
            ("cos-horizon", &cosine),
        ] {
            let reference = reference_integral(&base, w, h, p);
            let mut line = format!("{r:?} {name}: ref {:.6e};", lum(reference));
            for order in [1, 2, 3, 4, 6] {
                let opts = SplitOptions {
                    quadrature_order: order,
                    ..options(r)
                };
                let split = LightSplit::new(&map, &opts).unwrap();
                let v = split.integrate(p);
                let err = (lum(v) - lum(reference)).abs() / lum(reference);
                line += &format!(" m={order}: {err:.1e}");
                // Smooth p: ~5e-6 at order 3; cells a horizon crosses are refined.
                let limit = 1e-5;
                if order == 3 {
                    assert!(err < limit, "{r:?} {name} order 3: {err:e}");
                }
            }
            println!("{line}");
        }
    }
}

#[test]
fn centroid_rule_error() {
    let (w, h) = (256, 128);
    let map = test_map(w, h);
    let split = LightSplit::new(&map, &SplitOptions::default()).unwrap();
    let n = DVec3::new(0.2, -0.3, 0.9).normalize();
    let frame = Frame::from_normal(n).unwrap();
    for (name, m) in [
        ("diffuse", SgMeasure::diffuse(1.0).unwrap()),
        (
            "glossy100",
            SgMeasure::glossy(
                SphericalGaussian::new(DVec3::new(0.3, 0.3, 0.9).normalize(), 100.0, 1.0).unwrap(),
            ),
        ),
    ] {
        let exact = split.integrate_measure(&frame, &m);
        let approx = split.integrate_centroid(|d| m.density(frame.to_local(d)));
        let err = (lum(approx) - lum(exact)).abs() / lum(exact);
        println!("centroid rule, {name}: relative error {err:.2e}");
        assert!(err.is_finite());
    }
}

#[test]
fn measure_and_brdf_integrals_agree_with_the_closure_form() {
    let map = test_map(96, 48);
    let split = LightSplit::new(&map, &SplitOptions::default()).unwrap();
    let frame = Frame::from_normal(DVec3::new(0.3, 0.2, 0.9).normalize()).unwrap();
    let brdf = Brdf::microfacet(Distribution::Ggx, 0.2, 0.04).unwrap();
    let wo = DVec3::new(0.6, 0.0, 0.8);
    let a = split.integrate_brdf(&frame, &brdf, wo).unwrap();
    let b = split.integrate(|d| brdf.eval_cos(wo, frame.to_local(d)));
    assert_eq!(a, b);
    assert!(a.max_element() > 0.0);
    let m = SgMeasure::diffuse(0.5).unwrap();
    let c = split.integrate_measure(&frame, &m);
    let d = split.integrate(|w| 0.5 / PI * frame.to_local(w).z.max(0.0));
    assert!((c - d).abs().max_element() <= 1e-12 * d.max_element());
    assert!(matches!(
        split.integrate_brdf(&frame, &brdf, DVec3::new(0.6, 0.0, -0.8)),
        Err(Error::BelowHorizon { .. })
    ));
    assert!(matches!(
        split.integrate_brdf(&frame, &brdf, DVec3::new(2.0, 0.0, 0.8)),
        Err(Error::NonUnitDirection { .. })
    ));
    assert!(matches!(
        split.integrate_brdf(&frame, &brdf, DVec3::NAN),
        Err(Error::NonFiniteDirection { .. })
    ));
}

/// Samples land with the density the pdf states: χ² over the texel footprints of a small map
/// (expected counts from the pdf integrated over each footprint by an independent rule), the
/// returned pdf equals `pdf(direction)`, and `E[g/pdf] = ∫ S-support g` for the MC estimate of
/// the light integral.
#[test]
fn sampler_matches_its_pdf() {
    let (w, h) = (24, 12);
    let map = LatLongMap::from_fn(w, h, 4, |d| {
        let sun = DVec3::new(0.3, -0.5, 0.8).normalize();
        let c = 40.0 * (20.0 * (d.dot(sun) - 1.0)).exp() + 0.1;
        if (d - DVec3::Z).length() < 0.3 {
            DVec3::new(c + 30.0, c, c)
        } else {
            DVec3::splat(c)
        }
    })
    .unwrap();
    let (x, wt) = common::gauss_legendre(12);
    for r in RECONS {
        let opts = SplitOptions {
            clamp: Clamp::Rule(ClampRule {
                sphere_share: MAX_SPHERE_SHARE,
                min_contrast: 1.0,
                min_energy_share: 0.0,
            }),
            ..options(r)
        };
        let split = LightSplit::new(&map, &opts).unwrap();
        assert!(!split.texels().is_empty());
        // Expected probability per texel footprint, from the pdf.
        let mut expected = vec![0.0; w * h];
        for i in 0..h {
            for j in 0..w {
                let (t0, t1) = (i as f64 * PI / h as f64, (i + 1) as f64 * PI / h as f64);
                let (p0, p1) = (j as f64 * TAU / w as f64, (j + 1) as f64 * TAU / w as f64);
                let mut acc = 0.0;
                // Split at the centre lines (kinks of the bilinear pdf).
                for (a0, a1) in [(t0, 0.5 * (t0 + t1)), (0.5 * (t0 + t1), t1)] {
                    for (b0, b1) in [(p0, 0.5 * (p0 + p1)), (0.5 * (p0 + p1), p1)] {
                        for (xa, wa) in x.iter().zip(&wt) {
                            let th = a0 + (a1 - a0) * 0.5 * (xa + 1.0);
                            for (xb, wb) in x.iter().zip(&wt) {
                                let ph = b0 + (b1 - b0) * 0.5 * (xb + 1.0);
                                let d = uv_to_direction(ph / TAU, th / PI);
                                acc += split.pdf(d)
                                    * wa
                                    * wb
                                    * 0.25
                                    * (a1 - a0)
                                    * (b1 - b0)
                                    * th.sin();
                            }
                        }
                    }
                }
                expected[i * w + j] = acc;
            }
        }
        let total: f64 = expected.iter().sum();
        assert!(
            (total - 1.0).abs() < 1e-6,
            "{r:?}: pdf integrates to {total}"
        );
        let n = 200_000;
        let mut counts = vec![0usize; w * h];
        let mut rng = StdRng::seed_from_u64(7);
        let g = |d: DVec3| 1.0 + d.x * d.x;
        let exact_g = split.integrate(g);
        let (mut sum, mut sum2) = (DVec3::ZERO, DVec3::ZERO);
        for _ in 0..n {
            let s = split
                .sample(rng.random(), [rng.random(), rng.random()])
                .unwrap();
            assert!((s.direction.length() - 1.0).abs() < 1e-12);
            assert!(s.pdf > 0.0, "{r:?}: zero pdf at a sample");
            assert!((s.pdf - split.pdf(s.direction)).abs() <= 1e-12 * s.pdf);
            let (i, j) = map.texel_of(s.direction);
            counts[i * w + j] += 1;
            let v = s.radiance * (g(s.direction) / s.pdf);
            sum += v;
            sum2 += v * v;
        }
        let mut chi2 = 0.0;
        let mut dof = 0usize;
        let mut stray = 0;
        for k in 0..w * h {
            let e = expected[k] * n as f64;
            if e >= 5.0 {
                chi2 += (counts[k] as f64 - e).powi(2) / e;
                dof += 1;
            } else if e < 1e-9 {
                stray += counts[k];
            }
        }
        assert_eq!(stray, 0, "{r:?}: samples where the pdf is 0");
        // χ²(dof) has mean dof and sd √(2 dof): allow 5 sd.
        let limit = dof as f64 + 5.0 * (2.0 * dof as f64).sqrt();
        println!("{r:?}: chi2 {chi2:.1} over {dof} bins (limit {limit:.1})");
        assert!(chi2 < limit, "{r:?}: chi2 {chi2} dof {dof}");
        let mean = sum / n as f64;
        let var = sum2 / n as f64 - mean * mean;
        let se = (var / n as f64).max_element().sqrt();
        assert!(
            (mean - exact_g).abs().max_element() < 5.0 * se + 1e-9 * exact_g.max_element(),
            "{r:?}: MC {mean} vs {exact_g} (se {se})"
        );
        // Per-light sampling and pdf agree too, and each light's pdf integrates to 1.
        for k in 0..split.lights().len() {
            let s = split.sample_light(k, 0.37, [0.61, 0.23]);
            assert!(
                s.pdf > 0.0 && (s.pdf - split.light_pdf(k, s.direction)).abs() <= 1e-12 * s.pdf
            );
        }
    }
}

#[test]
fn the_rule_never_takes_more_than_its_share() {
    let map = test_map(128, 64);
    for share in [1e-4, 1e-3, 0.002, 0.005, MAX_SPHERE_SHARE] {
        for r in RECONS {
            let opts = SplitOptions {
                clamp: Clamp::Rule(ClampRule {
                    sphere_share: share,
                    min_contrast: 1.0,
                    min_energy_share: 0.0,
                }),
                ..options(r)
            };
            let split = LightSplit::new(&map, &opts).unwrap();
            assert!(
                split.sphere_share() <= share + 1e-12,
                "{share} {}",
                split.sphere_share()
            );
        }
    }
    for bad in [0.0, -0.1, 0.011, f64::NAN] {
        let opts = SplitOptions {
            clamp: Clamp::Rule(ClampRule {
                sphere_share: bad,
                ..ClampRule::default()
            }),
            ..SplitOptions::default()
        };
        assert!(matches!(
            LightSplit::new(&map, &opts),
            Err(Error::InvalidParameter {
                name: "sphere_share",
                ..
            })
        ));
    }
}

#[test]
fn overcast_and_uniform_maps_give_an_empty_split() {
    // An overcast sky (CIE overcast: zenith 3× the horizon) over a dark ground.
    let overcast = LatLongMap::from_fn(128, 64, 2, |d| {
        if d.z >= 0.0 {
            DVec3::splat((1.0 + 2.0 * d.z) / 3.0)
        } else {
            DVec3::splat(0.1)
        }
    })
    .unwrap();
    let constant = LatLongMap::new(8, 4, vec![[0.5; 3]; 32]).unwrap();
    for map in [overcast, constant] {
        for r in RECONS {
            let split = LightSplit::new(&map, &options(r)).unwrap();
            assert!(split.is_empty());
            assert_eq!(split.energy_share(), 0.0);
            assert_eq!(split.sphere_share(), 0.0);
            assert_eq!(split.remainder(), &map);
            assert_eq!(split.pdf(DVec3::Z), 0.0);
            assert!(split.sample(0.5, [0.5, 0.5]).is_none());
            assert_eq!(split.integrate(|_| 1.0), DVec3::ZERO);
        }
    }
}

#[test]
fn all_zero_map_is_an_empty_split_without_nan() {
    let map = LatLongMap::new(16, 8, vec![[0.0; 3]; 128]).unwrap();
    for r in RECONS {
        let split = LightSplit::new(&map, &options(r)).unwrap();
        assert!(split.is_empty());
        assert_eq!(split.energy_share(), 0.0);
        assert_eq!(split.clamp_level(), 0.0);
        assert_eq!(split.pdf(DVec3::X), 0.0);
        assert!(split.sample(0.1, [0.2, 0.3]).is_none());
        assert_eq!(split.radiance(DVec3::Y), DVec3::ZERO);
        // An explicit level 0 on the zero map: nothing is above it either.
        let s0 = LightSplit::new(
            &map,
            &SplitOptions {
                clamp: Clamp::Level(0.0),
                ..options(r)
            },
        )
        .unwrap();
        assert!(s0.is_empty());
    }
}

#[test]
fn one_bright_texel() {
    let (w, h) = (128, 64);
    let mut texels = vec![[0.0f32; 3]; w * h];
    let (i0, j0) = (20, 127); // next to the seam
    texels[i0 * w + j0] = [1e6, 2e6, 3e6];
    let map = LatLongMap::new(w, h, texels).unwrap();
    for r in RECONS {
        let split = LightSplit::new(&map, &options(r)).unwrap();
        assert_eq!(split.lights().len(), 1);
        assert_eq!(split.texels().len(), 1);
        let t = split.texels()[0];
        assert_eq!((t.row, t.col), (i0, j0));
        // Everything else is zero: the clamp is the contrast floor 8 Ȳ.
        let y = lum(DVec3::new(1e6, 2e6, 3e6));
        let ybar = y * map.basis_solid_angle(i0, r) / (4.0 * PI);
        assert!((split.clamp_level() - 8.0 * ybar).abs() < 1e-9 * ybar);
        let share = 1.0 - split.clamp_level() / y;
        assert!((split.energy_share() - share).abs() < 1e-6);
        assert_eq!(split.remainder_radiance(DVec3::Z), DVec3::ZERO);
        let exact = DVec3::new(1e6, 2e6, 3e6) * (share * map.basis_solid_angle(i0, r));
        assert!(
            (split.radiance_integral() - exact).abs().max_element() <= 1e-6 * exact.max_element()
        );
        let s = split.sample(0.9, [0.1, 0.9]).unwrap();
        assert!(s.pdf.is_finite() && s.pdf > 0.0);
        assert!(s.radiance.is_finite());
        let (u, _) = direction_to_uv(s.direction);
        assert!(u.is_finite());
    }
}

#[test]
fn clamp_above_the_maximum_is_an_empty_split() {
    let map = test_map(64, 32);
    let max = map
        .texels()
        .iter()
        .map(|t| lum(DVec3::new(t[0] as f64, t[1] as f64, t[2] as f64)))
        .fold(0.0, f64::max);
    for level in [max, 2.0 * max, f64::INFINITY] {
        let split = LightSplit::new(
            &map,
            &SplitOptions {
                clamp: Clamp::Level(level),
                ..SplitOptions::default()
            },
        )
        .unwrap();
        assert!(split.is_empty());
        assert_eq!(split.remainder(), &map);
    }
    for bad in [-1.0, f64::NAN] {
        assert!(matches!(
            LightSplit::new(
                &map,
                &SplitOptions {
                    clamp: Clamp::Level(bad),
                    ..SplitOptions::default()
                }
            ),
            Err(Error::InvalidParameter { .. })
        ));
    }
    for order in [0, 17] {
        assert!(matches!(
            LightSplit::new(
                &map,
                &SplitOptions {
                    quadrature_order: order,
                    ..SplitOptions::default()
                }
            ),
            Err(Error::InvalidParameter {
                name: "quadrature_order",
                ..
            })
        ));
    }
}

#[test]
fn bad_maps_are_typed_errors() {
    assert!(matches!(
        LatLongMap::new(0, 4, vec![]),
        Err(Error::InvalidParameter { name: "width", .. })
    ));
    assert!(matches!(
        LatLongMap::new(4, 0, vec![]),
        Err(Error::InvalidParameter { name: "height", .. })
    ));
    assert!(matches!(
        LatLongMap::new(4, 2, vec![[0.0; 3]; 7]),
        Err(Error::LengthMismatch {
            expected: 8,
            found: 7,
            ..
        })
    ));
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -1e-3] {
        let mut t = vec![[1.0f32; 3]; 8];
        t[5][1] = bad;
        let e = LatLongMap::new(4, 2, t.clone()).unwrap_err();
        assert!(matches!(e, Error::InvalidTexel { index: 5, .. }), "{e}");
        assert!(e.to_string().contains("texel 5"));
        let (m, changed) = LatLongMap::sanitized(4, 2, t).unwrap();
        assert_eq!(changed, 1);
        assert_eq!(m.texels()[5], [1.0, 0.0, 1.0]);
    }
    assert!(matches!(
        LatLongMap::from_fn(4, 2, 1, |_| DVec3::NAN),
        Err(Error::InvalidTexel { index: 0, .. })
    ));
    assert!(matches!(
        LatLongMap::from_fn(4, 2, 0, |_| DVec3::ONE),
        Err(Error::InvalidParameter {
            name: "supersample",
            ..
        })
    ));
}

#[test]
fn lookup_follows_the_renderer_convention() {
    // Texel centres reproduce the texel in both reconstructions; row 0 is the zenith; φ = 0 is
    // +x; bilinear wraps in φ and clamps at the poles.
    let (w, h) = (8, 4);
    let texels: Vec<[f32; 3]> = (0..w * h).map(|k| [k as f32, 0.0, 1.0]).collect();
    let map = LatLongMap::new(w, h, texels).unwrap();
    for i in 0..h {
        for j in 0..w {
            let d = map.texel_center(i, j);
            for r in RECONS {
                assert!((map.lookup(d, r) - map.texel(i, j)).length() < 1e-9);
            }
            assert_eq!(map.texel_of(d), (i, j));
        }
    }
    assert_eq!(map.texel_of(DVec3::new(0.1, 1e-9, 0.99)), (0, 0));
    // Seam: halfway between column 7 and column 0 centres.
    let d = uv_to_direction(0.0, 0.375);
    let v = map.lookup(d, Reconstruction::Bilinear).x;
    assert!((v - 0.5 * (map.texel(1, 7).x + map.texel(1, 0).x)).abs() < 1e-9);
    // Pole: the first row's horizontal interpolation.
    let v = map
        .lookup(uv_to_direction(2.0 / 16.0, 0.01), Reconstruction::Bilinear)
        .x;
    assert!((v - 0.5 * (map.texel(0, 0).x + map.texel(0, 1).x)).abs() < 1e-9);
}

/// The clustered render-time rule against the exact integral, for a diffuse and two glossy
/// measures over 64 normals (clusters at the horizon fall back to their members), at the radius
/// the docs recommend (≈ 0.06/√(κ + 1)) and 3× coarser. Printed.
#[test]
fn clusters_error() {
    let map = test_map(256, 128);
    let split = LightSplit::new(&map, &SplitOptions::default()).unwrap();
    let sun = DVec3::new(0.5, 0.4, 0.5).normalize();
    let normals = adaptive_bmc::hyper::fibonacci_sphere(64, 0.5);
    for kappa in [0.0, 100.0, 1000.0] {
        let mut line = format!("kappa {kappa}: {} fine nodes;", split.nodes().len());
        for factor in [1.0, 3.0] {
            let r = factor * 0.06 / (kappa + 1.0f64).sqrt();
            let clusters = split.clusters(r).unwrap();
            let mut worst = 0.0f64;
            let mut scale = 0.0f64;
            let mut errs = Vec::new();
            for &n in &normals {
                let frame = Frame::from_normal(n).unwrap();
                let m = if kappa == 0.0 {
                    SgMeasure::diffuse(1.0).unwrap()
                } else {
                    let axis = frame.to_local(sun);
                    SgMeasure::glossy(SphericalGaussian::new(axis, kappa, 1.0).unwrap())
                };
                let exact = lum(split.integrate_measure(&frame, &m));
                let fast = lum(clusters.integrate_measure(&frame, &m));
                scale = scale.max(exact);
                errs.push((fast - exact, exact));
            }
            // Relative to the value where it matters (above 1 % of the largest over normals).
            for (e, x) in errs {
                if x > 0.01 * scale {
                    worst = worst.max(e.abs() / x);
                }
            }
            line += &format!(
                " r={r:.4}: {} clusters, worst error {worst:.1e};",
                clusters.len()
            );
            if factor == 1.0 {
                assert!(worst < 3e-3, "kappa {kappa}: {worst}");
                assert!(clusters.len() < split.nodes().len());
            }
        }
        println!("{line}");
    }
    // The full set at radius 0; total weight is preserved at any radius.
    assert_eq!(split.clusters(0.0).unwrap().len(), split.nodes().len());
    let total =
        |v: &[adaptive_bmc::lights::LightNode]| v.iter().fold(DVec3::ZERO, |a, n| a + n.weight);
    let c = split.clusters(0.3).unwrap();
    let (a, b) = (total(c.nodes()), total(split.nodes()));
    assert!((a - b).abs().max_element() <= 1e-12 * b.max_element());
    assert!(matches!(
        split.clusters(f64::NAN),
        Err(Error::InvalidParameter {
            name: "max_radius",
            ..
        })
    ));
}

/// The SG-mixture prior and the hyperparameter rule run on the remainder: the fitted mixture
/// stays within the remainder's bound (no lobe chasing the sun), and everything is finite.
#[test]
fn environment_prior_fits_the_remainder() {
    use adaptive_bmc::envprior::{EnvFitOptions, EnvPriorOptions, EnvironmentPrior};
    use adaptive_bmc::points::PointGenerator;
    use adaptive_bmc::warp::HemisphereMap;
    let map = test_map(128, 64);
    let split = LightSplit::new(&map, &SplitOptions::default()).unwrap();
    let points = adaptive_bmc::points::Sobol::new(HemisphereMap::Uniform)
        .generate(16)
        .unwrap();
    let options = EnvPriorOptions {
        env_fit: EnvFitOptions {
            width: 64,
            height: 32,
            lobes: 8,
            narrow_lobes: 2,
            ..EnvFitOptions::default()
        },
        training_normals: 24,
        reference_samples: 256,
        ..EnvPriorOptions::default()
    };
    let on_split = EnvironmentPrior::from_split(&split, &points, &options).unwrap();
    let on_map = EnvironmentPrior::from_fn(
        |d| map.lookup(d, Reconstruction::Bilinear),
        &points,
        &options,
    )
    .unwrap();
    let t = split.clamp_level();
    use adaptive_bmc::prior::PriorMean;
    let dirs = adaptive_bmc::hyper::fibonacci_sphere(4000, 0.5);
    let peak = |p: &EnvironmentPrior| {
        let m = p.mixture();
        dirs.iter()
            .map(|&d| lum(PriorMean::<SgMeasure>::value(&m, d)))
            .fold(0.0, f64::max)
    };
    let (ps, pm) = (peak(&on_split), peak(&on_map));
    println!("mixture peak: remainder {ps:.3} (clamp {t:.3}), whole map {pm:.3}");
    assert!(
        ps.is_finite() && ps <= 1.5 * t,
        "the remainder's mixture exceeds its bound"
    );
    assert!(pm > ps, "the whole map's mixture chases the lights");
    // The remainder's average is the map's minus the lights' part.
    let avg = on_split.env_fit.average;
    let expect =
        map.mean_radiance(Reconstruction::Bilinear) - split.radiance_integral() / (4.0 * PI);
    assert!(
        ((avg - expect) / expect).abs().max_element() < 0.02,
        "{avg} vs {expect}"
    );
    assert!(on_split.hyper.length_scale > 0.0 && on_split.hyper.length_scale.is_finite());
}

/// The radius rule `cluster_radius(κ, tol)` against the exact texel quadrature: the clustered
/// integral of vMF lobes × cosine (κ = 0, 20, 150, 1000) is within 3 × tol of the exact one where
/// the exact value matters, and the cone walk (`integrate_in_cone` with `vmf_cone(κ, 1e-9)`)
/// agrees with the full cut to within the dropped tail.
#[test]
fn cluster_radius_rule() {
    use adaptive_bmc::lights::{cluster_radius, vmf_cone};
    let map = test_map(256, 128);
    let split = LightSplit::new(&map, &SplitOptions::default()).unwrap();
    let sun = DVec3::new(0.5, 0.4, 0.5).normalize();
    let normals = adaptive_bmc::hyper::fibonacci_sphere(48, 0.5);
    let tol = 1e-3;
    for kappa in [0.0, 20.0, 150.0, 1000.0] {
        let clusters = split.clusters(cluster_radius(kappa, tol).unwrap()).unwrap();
        let (mut worst, mut worst_cone, mut scale) = (0.0f64, 0.0f64, 0.0f64);
        let mut rows = Vec::new();
        for &n in &normals {
            // The lobe axis: the sun tilted towards the normal (so many lobes see a light).
            let axis = (sun + 0.3 * n).normalize();
            let p = |w: DVec3| {
                let c = n.dot(w);
                if c <= 0.0 {
                    0.0
                } else if kappa == 0.0 {
                    c / PI
                } else {
                    kappa / (TAU * -(-2.0 * kappa).exp_m1())
                        * (kappa * (axis.dot(w) - 1.0)).exp()
                        * c
                }
            };
            let exact = lum(split.integrate(p));
            let fast = lum(clusters.integrate(n, p));
            let cone = if kappa > 0.0 {
                lum(clusters.integrate_in_cone(n, axis, vmf_cone(kappa, 1e-9).unwrap(), p))
            } else {
                fast
            };
            scale = scale.max(exact);
            rows.push((exact, fast, cone));
        }
        for (exact, fast, cone) in rows {
            if exact > 0.01 * scale {
                worst = worst.max((fast - exact).abs() / exact);
                worst_cone = worst_cone.max((cone - fast).abs() / exact);
            }
        }
        println!(
            "kappa {kappa}: {} clusters of {} nodes, worst relative error {worst:.1e}, cone vs full cut {worst_cone:.1e}",
            clusters.len(),
            split.nodes().len()
        );
        assert!(worst < 3.0 * tol, "kappa {kappa}: {worst}");
        assert!(worst_cone < 1e-6, "kappa {kappa}: {worst_cone}");
    }
    assert!(matches!(
        cluster_radius(-1.0, tol),
        Err(Error::InvalidParameter {
            name: "sharpness",
            ..
        })
    ));
    assert!(matches!(
        cluster_radius(1.0, 0.0),
        Err(Error::InvalidParameter {
            name: "tolerance",
            ..
        })
    ));
    assert!(matches!(
        vmf_cone(0.0, 1e-9),
        Err(Error::InvalidParameter {
            name: "sharpness",
            ..
        })
    ));
    assert!(matches!(
        vmf_cone(10.0, 1.0),
        Err(Error::InvalidParameter { name: "delta", .. })
    ));
}

//! Tests of frames, hemisphere warps and point sets against independent facts.

use std::f64::consts::{FRAC_1_SQRT_2, PI, TAU};

use adaptive_bmc::frame::Frame;
use adaptive_bmc::points::{
    level_rotation, levels_with_rotations, Fibonacci, PointGenerator, PointSet, SampleDensity,
    Sobol, UniformRandom,
};
use adaptive_bmc::warp::{
    cosine_hemisphere_pdf, invert_cosine_hemisphere_sample, invert_uniform_hemisphere_sample,
    sample_cosine_hemisphere, sample_uniform_hemisphere, uniform_hemisphere_pdf, HemisphereMap,
};
use adaptive_bmc::Error;
use approx::assert_abs_diff_eq;
use glam::DVec3;
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, UnitSphere};

const MAPS: [HemisphereMap; 2] = [HemisphereMap::Uniform, HemisphereMap::Cosine];

fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// A random unit direction in the closed upper hemisphere.
fn random_upper(rng: &mut StdRng) -> DVec3 {
    let [x, y, z]: [f64; 3] = UnitSphere.sample(rng);
    DVec3::new(x, y, z.abs())
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).abs().max((a[1] - b[1]).abs())
}

// ---------------------------------------------------------------------------------------------
// Warps
// ---------------------------------------------------------------------------------------------

#[test]
fn warp_maps_are_unit_and_upper() {
    let mut r = rng(1);
    for map in MAPS {
        for _ in 0..20_000 {
            let u = [r.random::<f64>(), r.random::<f64>()];
            let w = map.map(u);
            assert!((w.length() - 1.0).abs() < 1e-14, "{map:?} {u:?} -> {w}");
            assert!(w.z >= 0.0, "{map:?} {u:?} -> {w}");
        }
        // Corners and edges of the square.
        for u in [
            [0.0, 0.0],
            [0.0, 1.0],
            [1.0, 0.0],
            [1.0, 1.0],
            [0.5, 0.0],
            [0.999_999, 0.3],
        ] {
            let w = map.map(u);
            assert!(
                (w.length() - 1.0).abs() < 1e-14 && w.z >= 0.0,
                "{map:?} {u:?} -> {w}"
            );
        }
    }
}

#[test]
fn warp_invert_after_map_is_identity() {
    let mut r = rng(2);
    for map in MAPS {
        for _ in 0..20_000 {
            // Keep away from the uniform map's pole, where the azimuth is undefined.
            let u = [1e-6 + (1.0 - 2e-6) * r.random::<f64>(), r.random::<f64>()];
            let back = map.invert(map.map(u));
            assert!(back[0] >= 0.0 && back[0] < 1.0 && back[1] >= 0.0 && back[1] < 1.0);
            // u1 ≈ 1 and u1 ≈ 0 are the same azimuth for the uniform map.
            let mut d = dist2(back, u);
            if map == HemisphereMap::Uniform {
                d = d.min(dist2(back, [u[0], u[1] - 1.0]));
            }
            assert!(d < 1e-9, "{map:?}: {u:?} -> {back:?}");
        }
    }
}

#[test]
fn warp_map_after_invert_is_identity() {
    let mut r = rng(3);
    for map in MAPS {
        for _ in 0..20_000 {
            let w = random_upper(&mut r);
            let u = map.invert(w);
            assert!(
                u[0] >= 0.0 && u[0] < 1.0 && u[1] >= 0.0 && u[1] < 1.0,
                "{u:?}"
            );
            let back = map.map(u);
            assert!(
                (back - w).length() < 1e-7,
                "{map:?}: {w} -> {u:?} -> {back}"
            );
        }
        for w in [
            DVec3::Z,
            DVec3::X,
            DVec3::Y,
            -DVec3::X,
            -DVec3::Y,
            DVec3::new(-1.0, 0.0, 0.0),
            DVec3::new(-1.0, -0.0, 0.0),
            DVec3::new(0.0, -1.0, 0.0),
            DVec3::new(-0.0, 1.0, 0.0),
        ] {
            let back = map.map(map.invert(w));
            assert!((back - w).length() < 1e-7, "{map:?}: {w} -> {back}");
        }
    }
}

#[test]
fn uniform_map_known_values() {
    assert_eq!(sample_uniform_hemisphere([0.0, 0.7]), DVec3::Z);
    let w = sample_uniform_hemisphere([0.5, 0.25]);
    assert_abs_diff_eq!(w, DVec3::new(0.0, 0.75f64.sqrt(), 0.5), epsilon = 1e-15);
    let w = sample_uniform_hemisphere([1.0 - 1e-12, 0.5]);
    assert_abs_diff_eq!(w, -DVec3::X, epsilon = 1e-5);
    assert_eq!(invert_uniform_hemisphere_sample(DVec3::Z), [0.0, 0.0]);
    // cosθ is exactly 1 − u0 (Lambert cylindrical equal-area).
    let mut r = rng(4);
    for _ in 0..1000 {
        let u = [r.random::<f64>(), r.random::<f64>()];
        let w = sample_uniform_hemisphere(u);
        assert_abs_diff_eq!(w.z, 1.0 - u[0], epsilon = 1e-15);
        let phi = w.y.atan2(w.x).rem_euclid(TAU);
        let d = (phi - TAU * u[1]).abs();
        assert!(d.min(TAU - d) < 1e-6, "{u:?}");
    }
}

#[test]
fn cosine_map_is_the_concentric_disk_lifted() {
    assert_eq!(sample_cosine_hemisphere([0.5, 0.5]), DVec3::Z);
    assert_eq!(invert_cosine_hemisphere_sample(DVec3::Z), [0.5, 0.5]);
    // Independent facts about Shirley–Chiu: the disk radius is the Chebyshev norm of the offset
    // (a, b) = 2u − 1, and on the wedge |a| > |b| the angle is (π/4)(b/a) (+π if a < 0).
    let mut r = rng(5);
    for _ in 0..5000 {
        let u = [r.random::<f64>(), r.random::<f64>()];
        let (a, b) = (2.0 * u[0] - 1.0, 2.0 * u[1] - 1.0);
        let w = sample_cosine_hemisphere(u);
        let radius = a.abs().max(b.abs());
        assert_abs_diff_eq!(w.x.hypot(w.y), radius, epsilon = 1e-12);
        assert_abs_diff_eq!(w.z, (1.0 - radius * radius).sqrt(), epsilon = 1e-7);
        if a.abs() > b.abs() {
            let expected = (PI / 4.0 * (b / a) + if a < 0.0 { PI } else { 0.0 }).rem_euclid(TAU);
            let phi = w.y.atan2(w.x).rem_euclid(TAU);
            let d = (phi - expected).abs();
            assert!(d.min(TAU - d) < 1e-9, "{u:?}");
        }
    }
    // The corner (0, 0) is the horizon direction (−√½, −√½, 0).
    assert_abs_diff_eq!(
        sample_cosine_hemisphere([0.0, 0.0]),
        DVec3::new(-FRAC_1_SQRT_2, -FRAC_1_SQRT_2, 0.0),
        epsilon = 1e-15
    );
}

#[test]
fn pdfs_integrate_to_one() {
    // Midpoint rule in (cosθ, φ), dω = d(cosθ) dφ.
    let (nc, nphi) = (2000, 16);
    for map in MAPS {
        let mut total = 0.0;
        for i in 0..nc {
            let c = (i as f64 + 0.5) / nc as f64;
            let s = (1.0 - c * c).sqrt();
            for k in 0..nphi {
                let phi = TAU * (k as f64 + 0.5) / nphi as f64;
                let w = DVec3::new(s * phi.cos(), s * phi.sin(), c);
                total += map.pdf(w) * (1.0 / nc as f64) * (TAU / nphi as f64);
            }
        }
        assert_abs_diff_eq!(total, 1.0, epsilon = 1e-6);
        assert_eq!(map.pdf(DVec3::new(0.0, 0.6, -0.8)), 0.0);
    }
    assert_abs_diff_eq!(uniform_hemisphere_pdf(), 1.0 / TAU, epsilon = 1e-17);
    assert_abs_diff_eq!(cosine_hemisphere_pdf(0.5), 0.5 / PI, epsilon = 1e-17);
    assert_eq!(cosine_hemisphere_pdf(-0.5), 0.0);
}

/// Chi-square statistic of mapped uniform samples against a density, on 10 cosθ × 8 φ bins.
/// `cdf_cos(a, b)` is the probability of cosθ ∈ [a, b] (azimuth uniform).
fn chi_square(map: HemisphereMap, cdf_cos: impl Fn(f64, f64) -> f64) -> f64 {
    const NC: usize = 10;
    const NP: usize = 8;
    const N: usize = 200_000;
    let mut counts = [[0usize; NP]; NC];
    let mut r = rng(6);
    for _ in 0..N {
        let w = map.map([r.random::<f64>(), r.random::<f64>()]);
        let ic = ((w.z * NC as f64) as usize).min(NC - 1);
        let phi = w.y.atan2(w.x).rem_euclid(TAU);
        let ip = ((phi / TAU * NP as f64) as usize).min(NP - 1);
        counts[ic][ip] += 1;
    }
    let mut chi2 = 0.0;
    for (ic, row) in counts.iter().enumerate() {
        let p = cdf_cos(ic as f64 / NC as f64, (ic + 1) as f64 / NC as f64) / NP as f64;
        let expected = p * N as f64;
        for &c in row {
            chi2 += (c as f64 - expected).powi(2) / expected;
        }
    }
    chi2
}

#[test]
fn pdfs_match_empirical_density() {
    let uniform = |a: f64, b: f64| b - a;
    let cosine = |a: f64, b: f64| b * b - a * a;
    // 79 degrees of freedom: mean 79, sd ≈ 12.6; 160 is beyond 6 sd.
    let limit = 160.0;
    let u = chi_square(HemisphereMap::Uniform, uniform);
    let c = chi_square(HemisphereMap::Cosine, cosine);
    assert!(u < limit, "uniform chi2 = {u}");
    assert!(c < limit, "cosine chi2 = {c}");
    // The check can fail: the wrong density is rejected by far.
    assert!(chi_square(HemisphereMap::Uniform, cosine) > 10.0 * limit);
    assert!(chi_square(HemisphereMap::Cosine, uniform) > 10.0 * limit);
}

// ---------------------------------------------------------------------------------------------
// Sobol
// ---------------------------------------------------------------------------------------------

/// Whether every aligned block of `2^m` points is a (0, m, 2)-net in base 2: one point in each
/// elementary box of shape 2^-a × 2^-(m−a), for all a = 0..=m.
fn is_02_net(points: &[[f64; 2]], m: u32) -> bool {
    let block = 1usize << m;
    for chunk in points.chunks_exact(block) {
        for a in 0..=m {
            let (na, nb) = (1usize << a, 1usize << (m - a));
            let mut seen = vec![false; block];
            for p in chunk {
                assert!((0.0..1.0).contains(&p[0]) && (0.0..1.0).contains(&p[1]));
                let i = (p[0] * na as f64).floor() as usize;
                let j = (p[1] * nb as f64).floor() as usize;
                let cell = i * nb + j;
                if seen[cell] {
                    return false;
                }
                seen[cell] = true;
            }
        }
    }
    true
}

fn sobol_points(s: &Sobol, n: u32) -> Vec<[f64; 2]> {
    (0..n).map(|i| s.point_2d(i).unwrap()).collect()
}

#[test]
fn sobol_first_points_are_the_reference_values() {
    // Joe & Kuo's reference generator, dimensions 1 and 2 (Gray-code order).
    let expected = [
        [0.0, 0.0],
        [0.5, 0.5],
        [0.75, 0.25],
        [0.25, 0.75],
        [0.375, 0.375],
        [0.875, 0.875],
        [0.625, 0.125],
        [0.125, 0.625],
        [0.1875, 0.3125],
        [0.6875, 0.8125],
    ];
    let s = Sobol::new(HemisphereMap::Uniform);
    for (i, e) in expected.iter().enumerate() {
        assert_eq!(s.point_2d(i as u32).unwrap(), *e, "point {i}");
    }
    // Index 0 is the pole under the uniform map.
    assert_eq!(s.generate(1).unwrap().directions()[0], DVec3::Z);
}

#[test]
fn sobol_is_a_02_sequence() {
    let pts = sobol_points(&Sobol::new(HemisphereMap::Uniform), 1024);
    for m in 0..=8 {
        assert!(is_02_net(&pts, m), "m = {m}");
    }
    // Also the last power of two representable with the first 1024 points.
    assert!(is_02_net(&pts, 10));
    // The checker can fail: pseudo-random points are not nets.
    let mut r = rng(7);
    let random: Vec<[f64; 2]> = (0..1024).map(|_| [r.random(), r.random()]).collect();
    assert!(!is_02_net(&random, 4));
    // Nor are blocks that are not aligned to multiples of 2^m.
    let mut shifted = pts.clone();
    shifted.rotate_left(1);
    assert!(!is_02_net(&shifted, 2));
}

#[test]
fn owen_scrambled_prefixes_are_nets() {
    for seed in [0u32, 1, 12345] {
        let s = Sobol::owen(HemisphereMap::Uniform, seed);
        let pts = sobol_points(&s, 1024);
        for m in 0..=8 {
            assert!(is_02_net(&pts, m), "seed {seed}, m = {m}");
            assert!(is_02_net(&pts[..1 << m], m), "seed {seed}, prefix 2^{m}");
        }
    }
    let a = sobol_points(&Sobol::owen(HemisphereMap::Uniform, 1), 16);
    let b = sobol_points(&Sobol::owen(HemisphereMap::Uniform, 2), 16);
    let plain = sobol_points(&Sobol::new(HemisphereMap::Uniform), 16);
    assert_ne!(a, b);
    assert_ne!(a, plain);
}

#[test]
fn sobol_generate_applies_the_map() {
    for s in [
        Sobol::new(HemisphereMap::Uniform),
        Sobol::new(HemisphereMap::Cosine),
        Sobol::owen(HemisphereMap::Cosine, 3),
    ] {
        let set = s.generate(256).unwrap();
        assert_eq!(set.len(), 256);
        assert!(set.is_nested() && s.is_nested());
        assert_eq!(set.density(), SampleDensity::from(s.map()));
        for (i, w) in set.directions().iter().enumerate() {
            let expected = s.map().map(s.point_2d(i as u32).unwrap());
            assert_abs_diff_eq!(*w, expected, epsilon = 1e-15);
        }
    }
    assert_eq!(Sobol::new(HemisphereMap::Uniform).name(), "sobol");
    assert_eq!(Sobol::owen(HemisphereMap::Uniform, 0).name(), "sobol_owen");
    assert_eq!(Fibonacci.name(), "fibonacci");
    assert_eq!(
        UniformRandom::new(HemisphereMap::Uniform, 0).name(),
        "random"
    );
}

#[test]
fn owen_limit_is_2_pow_16() {
    let s = Sobol::owen(HemisphereMap::Uniform, 9);
    assert_eq!(s.generate(1 << 16).unwrap().len(), 1 << 16);
    assert!(matches!(
        s.generate((1 << 16) + 1),
        Err(Error::InvalidParameter { name: "n", .. })
    ));
    assert!(matches!(
        s.point_2d(1 << 16),
        Err(Error::InvalidParameter { name: "index", .. })
    ));
    assert!(matches!(
        s.levels(&[1 << 15, 1 << 15, 1]),
        Err(Error::InvalidParameter { .. })
    ));
}

#[test]
fn pdf_per_point_follows_the_density() {
    let cos = Sobol::new(HemisphereMap::Cosine).generate(32).unwrap();
    for (i, w) in cos.directions().iter().enumerate() {
        assert_abs_diff_eq!(cos.pdf(i).unwrap(), w.z / PI, epsilon = 1e-16);
    }
    assert_eq!(cos.pdf(32), None);
    let uni = Fibonacci.generate(8).unwrap();
    assert_eq!(uni.pdf(3), Some(1.0 / TAU));
    let unknown = PointSet::from_directions(vec![DVec3::Z], SampleDensity::Unknown).unwrap();
    assert_eq!(unknown.pdf(0), None);
}

// ---------------------------------------------------------------------------------------------
// Fibonacci and random
// ---------------------------------------------------------------------------------------------

#[test]
fn fibonacci_points() {
    for n in [1usize, 2, 10, 37, 256] {
        let set = Fibonacci.generate(n).unwrap();
        assert_eq!(set.len(), n);
        assert!(!set.is_nested());
        assert_eq!(set.density(), SampleDensity::Uniform);
        let d = set.directions();
        for (j, w) in d.iter().enumerate() {
            assert!(w.z > 0.0 && w.z < 1.0, "n={n} j={j} {w}");
            assert!((w.length() - 1.0).abs() < 1e-14);
            // Equal-area bands: the heights are the band midpoints.
            assert_abs_diff_eq!(w.z, 1.0 - (j as f64 + 0.5) / n as f64, epsilon = 1e-14);
        }
        // Successive azimuths differ by minus the golden angle π(3 − √5), modulo 2π.
        let golden = PI * (3.0 - 5f64.sqrt());
        for pair in d.windows(2) {
            let dphi =
                (pair[1].y.atan2(pair[1].x) - pair[0].y.atan2(pair[0].x) + golden).rem_euclid(TAU);
            assert!(dphi.min(TAU - dphi) < 1e-9, "n={n}");
        }
        // Distinct, and well separated.
        for i in 0..n {
            for j in 0..i {
                assert!((d[i] - d[j]).length() > 1.0 / n as f64);
            }
        }
    }
    // Not nested: SF(10) is not a prefix of SF(20).
    assert_ne!(
        Fibonacci.generate(10).unwrap().directions(),
        &Fibonacci.generate(20).unwrap().directions()[..10]
    );
}

#[test]
fn uniform_random_is_deterministic_and_nested() {
    let g = UniformRandom::new(HemisphereMap::Cosine, 99);
    let a = g.generate(100).unwrap();
    let b = g.generate(300).unwrap();
    assert_eq!(a.directions(), &b.directions()[..100]);
    assert_eq!(a, g.generate(100).unwrap());
    assert_ne!(
        a,
        UniformRandom::new(HemisphereMap::Cosine, 100)
            .generate(100)
            .unwrap()
    );
    assert_eq!(a.density(), SampleDensity::Cosine);
    assert!(a.is_nested());
    let levels = g.levels(&[100, 200]).unwrap();
    assert_eq!(levels[1].directions(), &b.directions()[100..]);
}

// ---------------------------------------------------------------------------------------------
// Rotations and levels
// ---------------------------------------------------------------------------------------------

#[test]
fn rotation_by_pi_is_exact_and_valid() {
    let set = Sobol::owen(HemisphereMap::Cosine, 5).generate(128).unwrap();
    let turned = set.rotated(PI);
    for (a, b) in set.directions().iter().zip(turned.directions()) {
        assert_eq!(*b, DVec3::new(-a.x, -a.y, a.z));
    }
    assert_eq!(turned.density(), set.density());
    assert_eq!(turned.is_nested(), set.is_nested());
    PointSet::from_directions(turned.directions().to_vec(), turned.density()).unwrap();
    assert_eq!(set.rotated(0.0), set);
}

#[test]
fn general_rotation_is_about_the_normal() {
    let set = Fibonacci.generate(64).unwrap();
    let angle = 0.7;
    let turned = set.rotated(angle);
    PointSet::from_directions(turned.directions().to_vec(), SampleDensity::Uniform).unwrap();
    for (a, b) in set.directions().iter().zip(turned.directions()) {
        assert_eq!(a.z, b.z);
        let dphi = (b.y.atan2(b.x) - a.y.atan2(a.x) - angle).rem_euclid(TAU);
        assert!(dphi.min(TAU - dphi) < 1e-12);
        assert!((b.length() - 1.0).abs() < 1e-15);
    }
    let back = turned.rotated(-angle);
    for (a, b) in set.directions().iter().zip(back.directions()) {
        assert_abs_diff_eq!(*a, *b, epsilon = 1e-15);
    }
}

#[test]
fn level_rotations() {
    assert_eq!(level_rotation(1), 0.0);
    assert_eq!(level_rotation(2), PI);
    let golden = PI * (3.0 - 5f64.sqrt());
    assert_abs_diff_eq!(level_rotation(3), PI + golden, epsilon = 1e-15);
    let angles: Vec<f64> = (1..=64).map(level_rotation).collect();
    for (i, a) in angles.iter().enumerate() {
        assert!((0.0..TAU).contains(a));
        for b in &angles[..i] {
            let d = (a - b).abs();
            assert!(d.min(TAU - d) > 1e-3, "levels share an angle: {a} {b}");
        }
    }
}

#[test]
fn sobol_levels_nest() {
    for s in [
        Sobol::new(HemisphereMap::Uniform),
        Sobol::owen(HemisphereMap::Cosine, 11),
    ] {
        let sizes = [16, 48, 64];
        let levels = s.levels(&sizes).unwrap();
        let all = s.generate(128).unwrap();
        let mut start = 0;
        for (set, &n) in levels.iter().zip(&sizes) {
            assert_eq!(set.directions(), &all.directions()[start..start + n]);
            assert_eq!(set.density(), all.density());
            start += n;
        }
        // The union of levels 1 and 2 is the 64-point prefix.
        let union = levels[0].concat(&levels[1]).unwrap();
        assert_eq!(union, all.prefix(64).unwrap());
    }
}

#[test]
fn fibonacci_levels_are_rotated() {
    let levels = Fibonacci.levels(&[10, 30, 20]).unwrap();
    assert_eq!(levels[0], Fibonacci.generate(10).unwrap());
    let l2 = Fibonacci.generate(30).unwrap();
    for (a, b) in l2.directions().iter().zip(levels[1].directions()) {
        assert_eq!(*b, DVec3::new(-a.x, -a.y, a.z));
    }
    let l3 = Fibonacci.generate(20).unwrap().rotated(level_rotation(3));
    assert_eq!(levels[2], l3);
    // Same sizes: the unrotated levels would coincide; the π rotation separates them.
    let same = Fibonacci.levels(&[10, 10]).unwrap();
    let min = same[0]
        .directions()
        .iter()
        .flat_map(|a| same[1].directions().iter().map(move |b| (*a - *b).length()))
        .fold(f64::INFINITY, f64::min);
    assert!(min > 0.3, "min distance {min}");
    assert_eq!(
        levels_with_rotations(&Fibonacci, &[10, 10], &[0.0, 0.0]),
        Err(Error::DuplicateDirection {
            first: 0,
            second: 10,
            distance: 0.0,
            tolerance: PointSet::DUPLICATE_TOLERANCE
        })
    );
}

#[test]
fn explicit_level_rotations() {
    let levels = levels_with_rotations(&Fibonacci, &[8, 16], &[0.25, 1.5]).unwrap();
    assert_eq!(levels[0], Fibonacci.generate(8).unwrap().rotated(0.25));
    assert_eq!(levels[1], Fibonacci.generate(16).unwrap().rotated(1.5));
    assert_eq!(
        levels_with_rotations(&Fibonacci, &[8, 16], &[0.0]),
        Err(Error::LengthMismatch {
            what: "level rotation angles",
            expected: 2,
            found: 1
        })
    );
    assert!(matches!(
        levels_with_rotations(&Fibonacci, &[8, 16], &[0.0, f64::NAN]),
        Err(Error::InvalidParameter { name: "angles", .. })
    ));
}

#[test]
fn level_size_errors() {
    let generators: [&dyn PointGenerator; 3] = [
        &Sobol::new(HemisphereMap::Uniform),
        &Fibonacci,
        &UniformRandom::new(HemisphereMap::Uniform, 1),
    ];
    for g in generators {
        assert_eq!(
            g.levels(&[]),
            Err(Error::Empty {
                what: "level sizes"
            })
        );
        assert_eq!(g.levels(&[4, 0]), Err(Error::Empty { what: "level 2" }));
        assert_eq!(g.generate(0), Err(Error::Empty { what: "point set" }));
    }
}

// ---------------------------------------------------------------------------------------------
// Validation
// ---------------------------------------------------------------------------------------------

fn ok_dirs() -> Vec<DVec3> {
    vec![
        DVec3::Z,
        DVec3::new(0.6, 0.0, 0.8),
        DVec3::new(0.0, -0.6, 0.8),
        DVec3::X,
    ]
}

#[test]
fn validation_empty() {
    assert_eq!(
        PointSet::from_directions(vec![], SampleDensity::Uniform),
        Err(Error::Empty { what: "point set" })
    );
}

#[test]
fn validation_non_finite() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut d = ok_dirs();
        d[2].y = bad;
        match PointSet::from_directions(d, SampleDensity::Unknown) {
            Err(Error::NonFiniteDirection { index: 2, value }) => {
                assert_eq!(value[0], 0.0);
                assert!(value[1].is_nan() || value[1] == bad);
            }
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn validation_non_unit() {
    let mut d = ok_dirs();
    d[1] *= 1.1;
    match PointSet::from_directions(d, SampleDensity::Unknown) {
        Err(Error::NonUnitDirection {
            index: 1,
            length,
            tolerance,
        }) => {
            assert_abs_diff_eq!(length, 1.1, epsilon = 1e-12);
            assert_eq!(tolerance, 1e-9);
        }
        other => panic!("{other:?}"),
    }
    let mut d = ok_dirs();
    d[3] = DVec3::ZERO;
    assert!(matches!(
        PointSet::from_directions(d, SampleDensity::Unknown),
        Err(Error::NonUnitDirection { index: 3, .. })
    ));
    // Within tolerance: accepted and renormalised.
    let mut d = ok_dirs();
    d[1] *= 1.0 + 5e-10;
    let set = PointSet::from_directions(d, SampleDensity::Unknown).unwrap();
    assert!((set.directions()[1].length() - 1.0).abs() < 1e-15);
}

#[test]
fn validation_below_horizon() {
    let mut d = ok_dirs();
    d[3] = DVec3::new(0.6, 0.0, -0.8);
    match PointSet::from_directions(d, SampleDensity::Unknown) {
        Err(Error::BelowHorizon { index: 3, z }) => assert_abs_diff_eq!(z, -0.8, epsilon = 1e-15),
        other => panic!("{other:?}"),
    }
    // Just below the tolerance: clamped onto the horizon.
    let mut d = ok_dirs();
    d[3] = DVec3::new(1.0, 0.0, -1e-13);
    let set = PointSet::from_directions(d, SampleDensity::Unknown).unwrap();
    let w = set.directions()[3];
    assert_eq!(w.z, 0.0);
    assert!(w.z.is_sign_positive());
    assert!((w.length() - 1.0).abs() < 1e-15);
    // −0 is the horizon too; the horizon itself is allowed.
    let set = PointSet::from_directions(vec![DVec3::new(0.0, 1.0, -0.0)], SampleDensity::Uniform)
        .unwrap();
    assert!(set.directions()[0].z.is_sign_positive());
    // Beyond the clamp tolerance.
    let mut d = ok_dirs();
    d[0] = DVec3::new(1.0, 0.0, -1e-11);
    assert!(matches!(
        PointSet::from_directions(d, SampleDensity::Unknown),
        Err(Error::BelowHorizon { index: 0, .. })
    ));
}

#[test]
fn validation_duplicates() {
    let mut d = ok_dirs();
    d.push(DVec3::new(0.6, 1e-10, 0.8).normalize());
    match PointSet::from_directions(d, SampleDensity::Unknown) {
        Err(Error::DuplicateDirection {
            first: 1,
            second: 4,
            distance,
            tolerance,
        }) => {
            assert!(distance <= 1e-9 && distance > 0.0);
            assert_eq!(tolerance, PointSet::DUPLICATE_TOLERANCE);
        }
        other => panic!("{other:?}"),
    }
    // The first direction that repeats an earlier one is reported, with the earliest partner.
    let a = DVec3::new(0.0, 0.6, 0.8);
    let b = DVec3::new(0.8, 0.0, 0.6);
    let d = vec![b, a, DVec3::Z, a, b];
    assert!(matches!(
        PointSet::from_directions(d, SampleDensity::Unknown),
        Err(Error::DuplicateDirection {
            first: 1,
            second: 3,
            ..
        })
    ));
    let d = vec![a, b, b, a, a];
    assert!(matches!(
        PointSet::from_directions(d, SampleDensity::Unknown),
        Err(Error::DuplicateDirection {
            first: 1,
            second: 2,
            ..
        })
    ));
}

#[test]
fn duplicate_grid_finds_near_pairs_anywhere() {
    // Random pairs at distances just inside / outside the tolerance, in random directions, so
    // that grid-cell boundaries are crossed.
    let mut r = rng(8);
    let tol = PointSet::DUPLICATE_TOLERANCE;
    let base: Vec<DVec3> = (0..2000).map(|_| random_upper(&mut r)).collect();
    for trial in 0..200 {
        let i = r.random_range(0..base.len());
        let w = base[i];
        let (t, s) = w.any_orthonormal_pair();
        let angle = r.random::<f64>() * TAU;
        let tangent = t * angle.cos() + s * angle.sin();
        let inside = trial % 2 == 0;
        let d = if inside { 0.9 * tol } else { 1.2 * tol };
        let mut near = (w + tangent * d).normalize();
        near.z = near.z.abs();
        let mut dirs = base.clone();
        dirs.push(near);
        let res = PointSet::from_directions(dirs, SampleDensity::Unknown);
        if inside {
            assert!(
                matches!(res, Err(Error::DuplicateDirection { first, second: 2000, .. }) if first == i),
                "{res:?}"
            );
        } else {
            assert!(res.is_ok(), "{res:?}");
        }
    }
}

#[test]
fn large_sets_validate_quickly() {
    let set = Sobol::owen(HemisphereMap::Uniform, 1)
        .generate(4096)
        .unwrap();
    let t = std::time::Instant::now();
    for _ in 0..10 {
        PointSet::from_directions(set.directions().to_vec(), SampleDensity::Uniform).unwrap();
    }
    assert!(t.elapsed().as_secs_f64() < 2.0);
}

#[test]
fn prefix_and_concat() {
    let set = Sobol::new(HemisphereMap::Uniform).generate(32).unwrap();
    let p = set.prefix(8).unwrap();
    assert_eq!(p.directions(), &set.directions()[..8]);
    assert!(p.is_nested());
    assert_eq!(set.prefix(32).unwrap(), set);
    assert_eq!(set.prefix(0), Err(Error::Empty { what: "point set" }));
    assert!(matches!(
        set.prefix(33),
        Err(Error::InvalidParameter { name: "n", .. })
    ));

    let fib = Fibonacci.generate(10).unwrap();
    let both = set.concat(&fib).unwrap();
    assert_eq!(both.len(), 42);
    assert_eq!(both.density(), SampleDensity::Uniform);
    assert!(!both.is_nested());
    let cos = Sobol::new(HemisphereMap::Cosine).generate(4).unwrap();
    assert_eq!(fib.concat(&cos).unwrap().density(), SampleDensity::Unknown);

    // Duplicates across the two parts, with union indices.
    let other = PointSet::from_directions(
        vec![DVec3::new(0.0, 0.6, 0.8), set.directions()[5]],
        SampleDensity::Uniform,
    )
    .unwrap();
    assert!(matches!(
        set.concat(&other),
        Err(Error::DuplicateDirection {
            first: 5,
            second: 33,
            ..
        })
    ));
    assert!(!set.is_empty());
    assert!(
        PointSet::from_directions(vec![DVec3::Z], SampleDensity::Unknown)
            .unwrap()
            .with_nested(true)
            .is_nested()
    );
}

// ---------------------------------------------------------------------------------------------
// Frames
// ---------------------------------------------------------------------------------------------

fn check_frame(n: DVec3) {
    let f = Frame::from_normal(n).unwrap();
    let (x, y, z) = (f.tangent(), f.bitangent(), f.normal());
    for v in [x, y, z] {
        assert!((v.length() - 1.0).abs() < 1e-14, "{n}");
    }
    assert!(x.dot(y).abs() < 1e-14 && x.dot(z).abs() < 1e-14 && y.dot(z).abs() < 1e-14);
    assert_abs_diff_eq!(x.cross(y), z, epsilon = 1e-14);
    assert_abs_diff_eq!(z, n.normalize(), epsilon = 1e-15);
    assert_abs_diff_eq!(f.to_local(n), DVec3::Z, epsilon = 1e-14);
    assert_abs_diff_eq!(f.to_world(DVec3::Z), z, epsilon = 1e-15);
    let mut r = rng(n.x.to_bits() ^ n.z.to_bits());
    for _ in 0..4 {
        let [a0, a1, a2]: [f64; 3] = UnitSphere.sample(&mut r);
        let a = DVec3::new(a0, a1, a2) * 3.0;
        let b = random_upper(&mut r);
        assert_abs_diff_eq!(f.to_world(f.to_local(a)), a, epsilon = 1e-13);
        assert_abs_diff_eq!(f.to_local(f.to_world(a)), a, epsilon = 1e-13);
        // A rotation preserves dot products.
        assert_abs_diff_eq!(f.to_world(a).dot(f.to_world(b)), a.dot(b), epsilon = 1e-13);
    }
}

#[test]
fn frame_round_trip_and_orthonormality() {
    for n in [
        DVec3::Z,
        -DVec3::Z,
        DVec3::X,
        -DVec3::X,
        DVec3::Y,
        -DVec3::Y,
        DVec3::new(0.0, 0.0, -0.0),
        DVec3::new(1e-9, -1e-9, -1.0).normalize(),
        DVec3::new(1e-9, 1e-9, 1.0).normalize(),
        DVec3::new(1.0, 1e-300, 0.0),
    ] {
        if n.length() > 0.5 {
            check_frame(n);
        }
    }
    let mut r = rng(9);
    for _ in 0..2000 {
        let [x, y, z]: [f64; 3] = UnitSphere.sample(&mut r);
        check_frame(DVec3::new(x, y, z));
    }
    assert_eq!(Frame::default(), Frame::from_normal(DVec3::Z).unwrap());
    assert_eq!(Frame::default().tangent(), DVec3::X);
    assert_eq!(Frame::default().bitangent(), DVec3::Y);
    let down = Frame::from_normal(-DVec3::Z).unwrap();
    assert_eq!(down.normal(), -DVec3::Z);
}

#[test]
fn frame_errors() {
    assert!(matches!(
        Frame::from_normal(DVec3::new(f64::NAN, 0.0, 1.0)),
        Err(Error::NonFiniteDirection { index: 0, .. })
    ));
    assert!(matches!(
        Frame::from_normal(DVec3::ZERO),
        Err(Error::NonUnitDirection { index: 0, .. })
    ));
    assert!(matches!(
        Frame::from_normal(DVec3::new(0.0, 0.0, 1.0 + 2e-6)),
        Err(Error::NonUnitDirection { index: 0, .. })
    ));
    let f = Frame::from_normal(DVec3::new(0.0, 0.0, 1.0 + 5e-7)).unwrap();
    assert_eq!(f.normal(), DVec3::Z);
}

#[test]
fn frame_from_normal_and_tangent() {
    let mut r = rng(10);
    for _ in 0..500 {
        let n = random_upper(&mut r);
        let [a, b, c]: [f64; 3] = UnitSphere.sample(&mut r);
        let t = DVec3::new(a, b, c) * 2.5;
        let f = Frame::from_normal_and_tangent(n, t).unwrap();
        let expected = (t - t.dot(n) * n).normalize();
        assert_abs_diff_eq!(f.tangent(), expected, epsilon = 1e-12);
        assert_abs_diff_eq!(
            f.tangent().cross(f.bitangent()),
            f.normal(),
            epsilon = 1e-14
        );
        assert!(f.tangent().dot(f.normal()).abs() < 1e-15);
        assert_abs_diff_eq!(f.normal(), n, epsilon = 1e-15);
    }
    let n = DVec3::new(0.0, 0.6, 0.8);
    assert!(matches!(
        Frame::from_normal_and_tangent(n, n * 3.0),
        Err(Error::InvalidParameter {
            name: "tangent",
            ..
        })
    ));
    assert!(matches!(
        Frame::from_normal_and_tangent(n, DVec3::ZERO),
        Err(Error::InvalidParameter {
            name: "tangent",
            ..
        })
    ));
    assert!(matches!(
        Frame::from_normal_and_tangent(n, DVec3::new(f64::INFINITY, 0.0, 0.0)),
        Err(Error::NonFiniteDirection { index: 1, .. })
    ));
    assert!(matches!(
        Frame::from_normal_and_tangent(n * 2.0, DVec3::X),
        Err(Error::NonUnitDirection { index: 0, .. })
    ));
}

#[test]
fn public_types_are_send_sync() {
    fn check<T: Send + Sync>() {}
    check::<Frame>();
    check::<PointSet>();
    check::<Sobol>();
    check::<Fibonacci>();
    check::<UniformRandom>();
    check::<HemisphereMap>();
    check::<SampleDensity>();
    check::<Box<dyn PointGenerator>>();
}

// ---------------------------------------------------------------------------------------------
// Properties
// ---------------------------------------------------------------------------------------------

proptest! {
    #[test]
    fn from_directions_never_panics(
        raw in proptest::collection::vec((any::<f64>(), any::<f64>(), any::<f64>()), 0..12)
    ) {
        let dirs: Vec<DVec3> = raw.iter().map(|&(x, y, z)| DVec3::new(x, y, z)).collect();
        if let Ok(set) = PointSet::from_directions(dirs, SampleDensity::Unknown) {
            for w in set.directions() {
                prop_assert!((w.length() - 1.0).abs() < 1e-14 && w.z >= 0.0);
            }
        }
    }

    #[test]
    fn from_directions_near_unit(
        raw in proptest::collection::vec(
            (-1.0f64..1.0, -1.0f64..1.0, -1e-11f64..1.0, -2e-9f64..2e-9), 1..12)
    ) {
        let dirs: Vec<DVec3> = raw
            .iter()
            .filter_map(|&(x, y, z, e)| DVec3::new(x, y, z).try_normalize().map(|w| w * (1.0 + e)))
            .collect();
        match PointSet::from_directions(dirs.clone(), SampleDensity::Unknown) {
            Ok(set) => {
                prop_assert_eq!(set.len(), dirs.len());
                for w in set.directions() {
                    prop_assert!((w.length() - 1.0).abs() < 1e-14 && w.z >= 0.0);
                }
            }
            Err(Error::NonUnitDirection { index, length, .. }) => {
                prop_assert!((length - 1.0).abs() > 1e-9);
                prop_assert!(index < dirs.len());
            }
            Err(Error::BelowHorizon { z, .. }) => prop_assert!(z < -1e-12),
            Err(Error::Empty { .. }) => prop_assert!(dirs.is_empty()),
            Err(e) => prop_assert!(false, "unexpected {:?}", e),
        }
    }

    #[test]
    fn warps_stay_on_the_hemisphere(u0 in -2.0f64..3.0, u1 in -2.0f64..3.0) {
        for map in MAPS {
            let w = map.map([u0, u1]);
            prop_assert!((w.length() - 1.0).abs() < 1e-14 && w.z >= 0.0, "{:?}", w);
            let u = map.invert(w);
            prop_assert!((0.0..1.0).contains(&u[0]) && (0.0..1.0).contains(&u[1]));
        }
    }

    #[test]
    fn frame_never_panics(x in any::<f64>(), y in any::<f64>(), z in any::<f64>()) {
        let _ = Frame::from_normal(DVec3::new(x, y, z));
        let _ = Frame::from_normal_and_tangent(DVec3::Z, DVec3::new(x, y, z));
    }
}

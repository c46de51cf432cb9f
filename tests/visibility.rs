//! BQ over the visibility (`src/visibility/`) against closed forms and brute-force integrals.

use adaptive_bmc::envprior::constant_mixture;
use adaptive_bmc::prelude::*;
use adaptive_bmc::prior::RgbLobe;
use adaptive_bmc::visibility::{KnownRadiance, LengthScale, PointLight, VisibilityQuadrature};
use glam::DVec3;

fn sky() -> KnownRadiance {
    KnownRadiance::new(Some(constant_mixture(DVec3::ONE).unwrap()), Vec::new()).unwrap()
}

fn dirs(n: usize) -> Vec<DVec3> {
    Fibonacci.generate(n).unwrap().directions().to_vec()
}

/// A product Gauss-free midpoint rule on the hemisphere (θ, φ), fine enough for smooth integrands.
fn hemisphere_sum(n: usize, f: impl Fn(DVec3) -> f64) -> f64 {
    let (nt, np) = (n, 4 * n);
    let mut s = 0.0;
    for i in 0..nt {
        let t = (i as f64 + 0.5) * std::f64::consts::FRAC_PI_2 / nt as f64;
        for j in 0..np {
            let p = (j as f64 + 0.5) * std::f64::consts::TAU / np as f64;
            let w = DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos());
            s += f(w) * t.sin();
        }
    }
    s * (std::f64::consts::FRAC_PI_2 / nt as f64) * (std::f64::consts::TAU / np as f64)
}

#[test]
fn unoccluded_is_exact_and_fully_occluded_is_near_zero() {
    let bq = VisibilityQuadrature::new(LengthScale::Fixed(0.4), 1e-6).unwrap();
    let m = SgMeasure::diffuse(0.7).unwrap();
    let x = dirs(40);
    let e = bq
        .integrate(&Frame::default(), &m, &sky(), &x, &vec![1.0; 40])
        .unwrap();
    assert!((e.mean - DVec3::splat(0.7)).abs().max_element() < 1e-13);
    assert_eq!(e.unoccluded, e.mean);
    let e = bq
        .integrate(&Frame::default(), &m, &sky(), &x, &vec![0.0; 40])
        .unwrap();
    assert!(e.mean.max_element() < 0.01 * 0.7, "{:?}", e.mean);
}

#[test]
fn embedding_matches_brute_force() {
    // Mixture of a constant and a coloured lobe, plus one point light, against a glossy measure.
    let mix = SgMixture::new(vec![
        RgbLobe {
            shape: SphericalGaussian::new(DVec3::Z, 0.0, 1.0).unwrap(),
            color: DVec3::new(0.2, 0.3, 0.4),
        },
        RgbLobe {
            shape: SphericalGaussian::new(DVec3::new(0.6, 0.0, 0.8), 8.0, 1.0).unwrap(),
            color: DVec3::new(2.0, 1.0, 0.5),
        },
    ])
    .unwrap();
    let light = PointLight {
        direction: DVec3::new(0.0, 0.6, 0.8),
        power: DVec3::new(0.5, 0.4, 0.1),
    };
    let known = KnownRadiance::new(Some(mix.clone()), vec![light]).unwrap();
    let measure = SgMeasure::glossy(
        SphericalGaussian::new(DVec3::new(0.3, 0.0, 0.954).normalize(), 20.0, 3.0).unwrap(),
    )
    .plus(&SgMeasure::diffuse(0.5).unwrap());
    let kernel = SeKernel::new(0.3, 1.0).unwrap();
    let x = DVec3::new(0.2, 0.1, 0.97).normalize();
    let frame = Frame::default();
    let z = VisibilityQuadrature::embedding(&kernel, &frame, &measure, &known, x);
    for c in 0..3 {
        let brute = hemisphere_sum(400, |w| {
            kernel.eval(x, w) * mix.value(w)[c] * measure.density(w)
        }) + kernel.eval(x, light.direction)
            * light.power[c]
            * measure.density(light.direction);
        assert!(
            (z[c] - brute).abs() < 1e-4 * brute.abs(),
            "channel {c}: {} vs {brute}",
            z[c]
        );
    }
    // ∫μ likewise.
    let i = known.integral(&frame, &measure);
    for c in 0..3 {
        let brute = hemisphere_sum(400, |w| mix.value(w)[c] * measure.density(w))
            + light.power[c] * measure.density(light.direction);
        assert!((i[c] - brute).abs() < 1e-4 * brute, "{c}");
    }
}

/// `V = 0` in the cap `cos θ > 0.8`, 1 elsewhere.
fn cap(x: &[DVec3]) -> Vec<f64> {
    x.iter()
        .map(|d| if d.z > 0.8 { 0.0 } else { 1.0 })
        .collect()
}

#[test]
fn converges_to_a_partially_occluded_integral() {
    // Uniform sky, diffuse measure, V = 0 above elevation cos θ > 0.8 (a cap): the exact answer is
    // ρ (1 − (1 − 0.8²)) ... i.e. ∫ cos/π over θ with cos θ ≤ 0.8 = 0.8² = 0.64 (times ρ).
    let bq = VisibilityQuadrature::new(LengthScale::default_grid(), 1e-4).unwrap();
    let m = SgMeasure::diffuse(1.0).unwrap();
    let x = dirs(300);
    let v = cap(&x);
    let e = bq.integrate(&Frame::default(), &m, &sky(), &x, &v).unwrap();
    assert!((e.mean.x - 0.64).abs() < 0.01, "{}", e.mean.x);
    // A tilted frame: the cap is in world coordinates now, the answer is the same.
    let frame = Frame::from_normal(DVec3::new(0.6, 0.0, 0.8)).unwrap();
    let e2 = bq.integrate(&frame, &m, &sky(), &x, &v).unwrap();
    assert!((e2.mean.x - 0.64).abs() < 0.01, "{}", e2.mean.x);
}

#[test]
fn recommended_rule_estimates_lie_in_the_feasible_box() {
    let bq = VisibilityQuadrature::recommended();
    let m = SgMeasure::diffuse(0.8).unwrap();
    let x = dirs(24);
    // An adversarial alternating pattern.
    let v: Vec<f64> = (0..24).map(|i| (i % 2) as f64).collect();
    let e = bq.integrate(&Frame::default(), &m, &sky(), &x, &v).unwrap();
    assert!(e.mean.min_element() >= 0.0 && e.mean.max_element() <= 0.8 + 1e-12);
    assert!([0.01, 0.03, 0.1, 0.3].contains(&e.noise_ratio));
}

#[test]
fn bad_input_is_a_typed_error() {
    let bq = VisibilityQuadrature::new(LengthScale::Fixed(0.4), 1e-6).unwrap();
    let m = SgMeasure::diffuse(0.8).unwrap();
    let f = Frame::default();
    let x = dirs(4);
    assert!(matches!(
        bq.integrate(&f, &m, &sky(), &[], &[]),
        Err(Error::Empty { .. })
    ));
    assert!(matches!(
        bq.integrate(&f, &m, &sky(), &x, &[1.0; 3]),
        Err(Error::LengthMismatch { .. })
    ));
    assert!(matches!(
        bq.integrate(&f, &m, &sky(), &x, &[1.0, f64::NAN, 1.0, 1.0]),
        Err(Error::NonFiniteSample { index: 1, .. })
    ));
    let mut bad = x.clone();
    bad[2] = DVec3::new(f64::NAN, 0.0, 1.0);
    assert!(matches!(
        bq.integrate(&f, &m, &sky(), &bad, &[1.0; 4]),
        Err(Error::NonFiniteDirection { index: 2, .. })
    ));
    bad[2] = DVec3::new(0.0, 0.0, 2.0);
    assert!(matches!(
        bq.integrate(&f, &m, &sky(), &bad, &[1.0; 4]),
        Err(Error::NonUnitDirection { index: 2, .. })
    ));
    assert!(VisibilityQuadrature::new(LengthScale::Fixed(-1.0), 1e-6).is_err());
    assert!(VisibilityQuadrature::new(LengthScale::MaxLikelihood(vec![]), 1e-6).is_err());
    assert!(VisibilityQuadrature::new(LengthScale::Fixed(0.3), f64::NAN).is_err());
    assert!(VisibilityQuadrature::with_noise_grid(LengthScale::Fixed(0.3), vec![]).is_err());
    let l = PointLight {
        direction: DVec3::Z,
        power: DVec3::new(-1.0, 0.0, 0.0),
    };
    assert!(KnownRadiance::new(None, vec![l]).is_err());
    let l = PointLight {
        direction: DVec3::new(0.0, 0.0, 0.5),
        power: DVec3::ONE,
    };
    assert!(matches!(
        KnownRadiance::new(None, vec![l]),
        Err(Error::NonUnitDirection { .. })
    ));
}

/// A unit sky as `cols × cols/2` lat-long cells (power = the cell's solid angle, at its centre),
/// as the occlusion renderer passes a map.
fn sky_cells(cols: usize) -> KnownRadiance {
    let rows = cols / 2;
    let mut points = Vec::new();
    for i in 0..rows {
        let (t0, t1) = (
            i as f64 * std::f64::consts::PI / rows as f64,
            (i + 1) as f64 * std::f64::consts::PI / rows as f64,
        );
        let omega = std::f64::consts::TAU / cols as f64 * (t0.cos() - t1.cos());
        let t = 0.5 * (t0 + t1);
        for j in 0..cols {
            let p = (j as f64 + 0.5) * std::f64::consts::TAU / cols as f64;
            points.push(PointLight {
                direction: DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos()),
                power: DVec3::splat(omega),
            });
        }
    }
    KnownRadiance::new(None, points).unwrap()
}

#[test]
fn cell_radiance_fine_and_coarse_kernel_means_agree_with_the_closed_form() {
    // The cap of `converges_to_a_partially_occluded_integral`, with the sky as 64 × 32 cells:
    // ℓ = 0.15 and 0.22 use every cell for z, ℓ = 0.5 the merged 32 × 16 cells (ℓ = 0.33:
    // 40 × 20; CELL_WIDTH_PER_LENGTH), the recommended rule whichever it picks; all within the
    // cell discretisation of 0.64 (measured: 3e-4 … 6.5e-3; 20 × 10 cells at ℓ = 0.5 were off
    // by 0.027).
    let known = sky_cells(64);
    let m = SgMeasure::diffuse(1.0).unwrap();
    let x = dirs(300);
    let v = cap(&x);
    for bq in [
        VisibilityQuadrature::new(LengthScale::Fixed(0.15), 1e-4).unwrap(),
        VisibilityQuadrature::new(LengthScale::Fixed(0.22), 1e-4).unwrap(),
        VisibilityQuadrature::new(LengthScale::Fixed(0.5), 1e-4).unwrap(),
        VisibilityQuadrature::recommended(),
    ] {
        let e = bq.integrate(&Frame::default(), &m, &known, &x, &v).unwrap();
        assert!((e.unoccluded.x - 1.0).abs() < 2e-3, "{}", e.unoccluded.x);
        assert!(
            (e.mean.x - 0.64).abs() < 0.015,
            "ℓ {}: {}",
            e.length_scale,
            e.mean.x
        );
    }
}

#[test]
fn coordinate_and_joint_search_pick_grid_values() {
    use adaptive_bmc::visibility::Search;
    let m = SgMeasure::diffuse(1.0).unwrap();
    let x = dirs(40);
    let v: Vec<f64> = x
        .iter()
        .map(|d| if d.x > 0.3 { 0.0 } else { 1.0 })
        .collect();
    let rec = VisibilityQuadrature::recommended();
    assert_eq!(rec.search(), Search::Coordinate);
    let joint = rec.clone().with_search(Search::Joint);
    let a = rec
        .integrate(&Frame::default(), &m, &sky(), &x, &v)
        .unwrap();
    let b = joint
        .integrate(&Frame::default(), &m, &sky(), &x, &v)
        .unwrap();
    for e in [a, b] {
        assert!([0.15, 0.22, 0.33, 0.5].contains(&e.length_scale));
        assert!([0.01, 0.03, 0.1, 0.3].contains(&e.noise_ratio));
        assert!(e.mean.x >= 0.0 && e.mean.x <= 1.0);
    }
}

#[test]
fn exp_neg_matches_libm() {
    use adaptive_bmc::visibility::exp_neg;
    let mut worst: f64 = 0.0;
    for i in 0..=100_000 {
        let x = -700.0 * f64::from(i) / 100_000.0;
        let (a, b) = (exp_neg(x), x.exp());
        worst = worst.max((a - b).abs() / b);
    }
    assert!(worst < 1e-9, "{worst}");
    assert_eq!(exp_neg(-800.0), 0.0);
    assert_eq!(exp_neg(0.0), 1.0);
}

#[test]
fn calibrated_std_is_bounded_and_covers_the_cap() {
    let bq = VisibilityQuadrature::recommended();
    let m = SgMeasure::diffuse(1.0).unwrap();
    let known = sky_cells(32);
    // Every sample unoccluded: the estimate is ∫μ and σ is the binomial floor (> 0: the truth
    // may be occluded where no sample looked), below the cap ∫μ/2.
    let x = dirs(40);
    let e = bq
        .integrate_with_std(&Frame::default(), &m, &known, &x, &[1.0; 40])
        .unwrap();
    let s = e.std.unwrap();
    let share: f64 = 0.5 / 41.0;
    let floor = e.unoccluded.x * (share * (1.0 - share) / 41.0).sqrt();
    assert!(
        (s.x - floor).abs() < 1e-12 * floor.max(1.0),
        "{} vs {floor}",
        s.x
    );
    // `integrate` gives no σ.
    assert!(bq
        .integrate(&Frame::default(), &m, &known, &x, &[1.0; 40])
        .unwrap()
        .std
        .is_none());
    // The cap of 0.64 (see above) at 40 and 120 samples: σ within (0, ∫μ/2] and the error
    // within 3σ.
    for n in [40, 120] {
        let x = dirs(n);
        let v = cap(&x);
        let e = bq
            .integrate_with_std(&Frame::default(), &m, &known, &x, &v)
            .unwrap();
        let s = e.std.unwrap().x;
        let err = (e.mean.x - 0.64).abs();
        eprintln!("n {n}: error {err:.2e}, σ {s:.2e}");
        assert!(s > 0.0 && s <= 0.5 * e.unoccluded.x + 1e-15);
        assert!(err < 3.0 * s, "n {n}: error {err} vs σ {s}");
    }
}

#[test]
fn pooled_rule_with_one_pilot_is_the_per_call_choice() {
    use adaptive_bmc::visibility::Search;
    let m = SgMeasure::diffuse(1.0).unwrap();
    let x = dirs(40);
    let v = cap(&x);
    for search in [Search::Joint, Search::Coordinate] {
        let rule = VisibilityQuadrature::recommended().with_search(search);
        let per_call = rule
            .integrate(&Frame::default(), &m, &sky(), &x, &v)
            .unwrap();
        let pooled = rule.pooled(&[(&x[..], &v[..])]).unwrap();
        assert_eq!(
            pooled.fixed_hyperparameters(),
            Some((per_call.length_scale, per_call.noise_ratio))
        );
        let e = pooled
            .integrate(&Frame::default(), &m, &sky(), &x, &v)
            .unwrap();
        assert!((e.mean - per_call.mean).abs().max_element() < 1e-12);
    }
    // Pooling two pilots: the sum of their profiled likelihoods, so the choice is a grid pair
    // and the same whatever their order.
    let y = dirs(24);
    let w: Vec<f64> = y
        .iter()
        .map(|d| if d.x > 0.2 { 0.0 } else { 1.0 })
        .collect();
    let rule = VisibilityQuadrature::recommended().with_search(Search::Joint);
    let ab = rule.pooled(&[(&x[..], &v[..]), (&y[..], &w[..])]).unwrap();
    let ba = rule.pooled(&[(&y[..], &w[..]), (&x[..], &v[..])]).unwrap();
    assert_eq!(ab.fixed_hyperparameters(), ba.fixed_hyperparameters());
    // Pilots without contrast say nothing: the first grid values.
    let none = rule
        .pooled(&[(&x[..], &[1.0; 40][..]), (&x[..], &[0.0; 40][..])])
        .unwrap();
    assert_eq!(none.fixed_hyperparameters(), Some((0.15, 0.01)));
    assert_eq!(
        rule.pooled(&[]).unwrap().fixed_hyperparameters(),
        Some((0.15, 0.01))
    );
    // Bad pilots are typed errors.
    assert!(matches!(
        rule.pooled(&[(&x[..], &v[..3])]),
        Err(adaptive_bmc::Error::LengthMismatch { .. })
    ));
    assert!(matches!(
        rule.pooled(&[(&x[..0], &v[..0])]),
        Err(adaptive_bmc::Error::Empty { .. })
    ));
}

/// A fixed random SG-mixture map (12 lobes, sharpness 2…60) as `cols × cols/2` cells: power by
/// 4 × 4 sub-samples, at the luminance-weighted centroid (as the renderer's `map_cells`).
fn mixture_cells(cols: usize) -> Vec<PointLight> {
    let env = SgMixture::random(42, 12, (2.0, 60.0));
    let (rows, sub) = (cols / 2, 4);
    let mut out = Vec::new();
    for i in 0..rows {
        for j in 0..cols {
            let (mut power, mut dir) = (DVec3::ZERO, DVec3::ZERO);
            for a in 0..sub {
                let t0 = (i * sub + a) as f64 / (rows * sub) as f64 * std::f64::consts::PI;
                let t1 = (i * sub + a + 1) as f64 / (rows * sub) as f64 * std::f64::consts::PI;
                let om = (t0.cos() - t1.cos()) * std::f64::consts::TAU / (cols * sub) as f64;
                let t = 0.5 * (t0 + t1);
                for b in 0..sub {
                    let p =
                        ((j * sub + b) as f64 + 0.5) / (cols * sub) as f64 * std::f64::consts::TAU;
                    let d = DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos());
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

/// `Q⁻¹ b` for the small SPD `q` (row-major) by a textbook Cholesky (the test's own solver).
fn spd_solve(q: &[f64], n: usize, b: &[f64]) -> Vec<f64> {
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            l[i * n + j] = if i == j {
                (q[i * n + i] - s).sqrt()
            } else {
                (q[i * n + j] - s) / l[j * n + j]
            };
        }
    }
    let mut y = b.to_vec();
    for i in 0..n {
        let s: f64 = (0..i).map(|k| l[i * n + k] * y[k]).sum();
        y[i] = (y[i] - s) / l[i * n + i];
    }
    for i in (0..n).rev() {
        let s: f64 = (i + 1..n).map(|k| l[k * n + i] * y[k]).sum();
        y[i] = (y[i] - s) / l[i * n + i];
    }
    y
}

#[test]
fn cell_kernel_means_match_the_exact_point_sum() {
    // The estimate with the kernel means of the coarse cells (a vMF per cell, grid by
    // CELL_WIDTH_PER_LENGTH) against the same estimate from the exact point sum
    // `z_i = Σ_p k(x_i, ω_p) Φ_p ρ(ω_p)` (libm exponentials, `ρ` by `Measure::density`) and this
    // test's own solve of `Q w = V − 1`: a non-uniform map of 64 × 32 cells (the renderer's
    // `KNOWN_CELLS`), diffuse and GGX measures, four frames (one facing down), 40 samples
    // occluded behind a wall, every ℓ of the recommended grid (0.15 uses every point: the
    // comparison then checks the f32 lanes only).
    let cells = mixture_cells(64);
    let known = KnownRadiance::new(None, cells.clone()).unwrap();
    let n = 40;
    let x: Vec<DVec3> = (0..n)
        .map(|i| {
            let z = (1.0 - (i as f64 + 0.5) / n as f64).sqrt();
            let r = (1.0 - z * z).sqrt();
            let p = i as f64 * 2.399_963_229_728_653;
            DVec3::new(r * p.cos(), r * p.sin(), z)
        })
        .collect();
    let ggx = Brdf::microfacet(Distribution::Ggx, 0.25, 0.8).unwrap();
    let wall = DVec3::new(0.6, 0.2, 0.77).normalize();
    let (mut worst_scale, mut worst_total) = (0.0f64, 0.0f64);
    for normal in [
        DVec3::Z,
        DVec3::new(0.6, 0.0, 0.8),
        DVec3::new(-0.3, 0.9, 0.3).normalize(),
        DVec3::new(0.2, -0.4, -0.9).normalize(),
    ] {
        let frame = Frame::from_normal(normal).unwrap();
        let v: Vec<f64> = x
            .iter()
            .map(|d| f64::from(frame.to_world(*d).dot(wall) > 0.1))
            .collect();
        let wo = DVec3::new(0.5, 0.1, 0.86).normalize();
        for m in [
            SgMeasure::diffuse(0.5).unwrap(),
            ggx.to_measure(wo).unwrap(),
        ] {
            // μ_p = Φ_p ρ(ω_p) in the local frame.
            let mu: Vec<(DVec3, DVec3)> = cells
                .iter()
                .map(|c| {
                    let d = frame.to_local(c.direction);
                    (d, c.power * m.density(d))
                })
                .collect();
            let unoccluded: DVec3 = mu.iter().map(|p| p.1).sum();
            for l in [0.15, 0.22, 0.33, 0.5] {
                let eta = 0.03;
                let bq = VisibilityQuadrature::new(LengthScale::Fixed(l), eta).unwrap();
                let e = bq.integrate(&frame, &m, &known, &x, &v).unwrap();
                let lam = 1.0 / (l * l);
                let k = |a: DVec3, b: DVec3| (lam * (a.dot(b) - 1.0)).exp();
                let q: Vec<f64> = (0..n * n)
                    .map(|idx| {
                        let (i, j) = (idx / n, idx % n);
                        k(x[i], x[j]) + if i == j { eta } else { 0.0 }
                    })
                    .collect();
                let r: Vec<f64> = v.iter().map(|v| v - 1.0).collect();
                let w = spd_solve(&q, n, &r);
                let corr: DVec3 = (0..n)
                    .map(|i| mu.iter().map(|(d, m)| *m * k(x[i], *d)).sum::<DVec3>() * w[i])
                    .sum();
                let exact = (unoccluded + corr).clamp(DVec3::ZERO, unoccluded);
                assert!(
                    (e.unoccluded - unoccluded).abs().max_element()
                        < 1e-6 * unoccluded.max_element()
                );
                let d = (e.mean - exact).abs().max_element();
                // The larger of the two terms the cells enter: the estimate (small where nearly
                // everything is occluded) and the correction (small where little is).
                let scale = exact.max_element().max(corr.abs().max_element());
                worst_scale = worst_scale.max(d / scale);
                worst_total = worst_total.max(d / unoccluded.max_element());
                eprintln!(
                    "n {normal:.2?} ℓ {l}: |Δ| / estimate {:.2e}, / correction {:.2e}, / ∫μ {:.2e}",
                    d / exact.max_element(),
                    d / corr.abs().max_element(),
                    d / unoccluded.max_element()
                );
            }
        }
    }
    // Measured at CELL_WIDTH_PER_LENGTH = 0.8: worst 8.1e-3 of max(estimate, |correction|)
    // and 6.6e-3 of ∫μ (both at n = z, GGX, ℓ = 0.5: 16 × 8 cells); ℓ = 0.15 (every point)
    // within 1.3e-6 of the estimate.
    eprintln!("worst: {worst_scale:.2e} of max(estimate, |correction|), {worst_total:.2e} of ∫μ");
    assert!(
        worst_scale < 1.5e-2 && worst_total < 1e-2,
        "{worst_scale} {worst_total}"
    );
}

/// `integrate_many_with_std` is `integrate_with_std` / `integrate` per entry (same `(ℓ, η)` choice,
/// one factorisation) under the per-call search, and rejects an empty list.
#[test]
fn integrate_many_with_std_matches_the_single_calls() {
    let bq = VisibilityQuadrature::recommended();
    let m = SgMeasure::diffuse(0.8).unwrap();
    let frame = Frame::from_normal(DVec3::new(0.3, 0.1, 0.9).normalize()).unwrap();
    let x = dirs(40);
    let v = cap(&x);
    let lamp = KnownRadiance::new(
        None,
        vec![PointLight {
            direction: DVec3::new(0.1, 0.2, 0.97).normalize(),
            power: DVec3::new(3.0, 2.0, 1.0),
        }],
    )
    .unwrap();
    let both = bq
        .integrate_many_with_std(&frame, &m, &[(&sky(), false), (&lamp, true)], &x, &v)
        .unwrap();
    let sky_alone = bq.integrate(&frame, &m, &sky(), &x, &v).unwrap();
    let lamp_alone = bq.integrate_with_std(&frame, &m, &lamp, &x, &v).unwrap();
    assert_eq!(both[0], sky_alone);
    assert_eq!(both[1], lamp_alone);
    assert!(lamp_alone.std.unwrap().min_element() > 0.0);
    assert!(matches!(
        bq.integrate_many_with_std(&frame, &m, &[], &x, &v),
        Err(adaptive_bmc::Error::Empty { .. })
    ));
}

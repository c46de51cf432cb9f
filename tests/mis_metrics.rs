//! The paper renderer's pbrt-grade MIS (`examples/common/mis.rs`), the compensated environment
//! sampler, the image metrics and the heat maps, against closed forms.

#[path = "../examples/common/mod.rs"]
mod common;

use adaptive_bmc::prelude::*;
use common::envmap::{luminance, EnvMap};
use common::envsampling::EnvSampler;
use common::heatmap::{heat_map, HeatScale, NO_DATA};
use common::metrics::{quantile_sorted, relative_error_map, ErrorStats};
use common::mis::{self, MaterialLobe, SobolStream};
use common::scene::MaterialKind;
use glam::DVec3;
use std::f64::consts::PI;

fn total_probability(s: &EnvSampler, map: &EnvMap) -> f64 {
    (0..map.height)
        .flat_map(|i| (0..map.width).map(move |j| (i, j)))
        .map(|(i, j)| s.pixel_probability(i, j, map.pixel_solid_angle(i)))
        .sum()
}

#[test]
fn compensated_sampler_is_a_density_and_constant_maps_are_uniform() {
    let mix = SgMixture::random(7, 5, (2.0, 30.0));
    let map = EnvMap::from_dir_fn(128, 64, |d| mix.value(d));
    let s = EnvSampler::compensated(&map);
    assert_eq!(s.uniform_fraction(), 0.0);
    assert!((total_probability(&s, &map) - 1.0).abs() < 1e-9);
    // Below-mean texels are never drawn; the brightest texel has the largest density.
    let mut below = 0;
    for i in 0..map.height {
        for j in 0..map.width {
            let d = map.pixel_center_dir(i, j);
            if luminance(map.lookup(d)) < 0.5 * map_mean(&map) {
                below += 1;
                assert_eq!(s.pdf(d), 0.0, "texel ({i}, {j}) is far below the mean");
            }
        }
    }
    assert!(below > 0);
    let c = EnvMap::constant(64, 32, DVec3::splat(2.0));
    let u = EnvSampler::compensated(&c);
    assert!((u.pdf(DVec3::Z) - 1.0 / (4.0 * PI)).abs() < 1e-12);
    assert!((total_probability(&u, &c) - 1.0).abs() < 1e-9);
}

fn map_mean(map: &EnvMap) -> f64 {
    let (mut s, mut a) = (0.0, 0.0);
    for i in 0..map.height {
        for j in 0..map.width {
            let om = map.pixel_solid_angle(i);
            s += luminance(map.lookup(map.pixel_center_dir(i, j))) * om;
            a += om;
        }
    }
    s / a
}

/// The pbrt-grade MIS converges to the closed-form integral of an SG-mixture environment, for a
/// diffuse and a sharp glossy lobe, and its error falls with n.
#[test]
fn pbrt_mis_converges_to_the_closed_form() {
    let mix = SgMixture::random(11, 6, (2.0, 40.0));
    let map = EnvMap::from_dir_fn(1024, 512, |d| mix.value(d));
    let light = EnvSampler::compensated(&map);
    let n = DVec3::new(0.3, -0.2, 0.9).normalize();
    let frame = Frame::from_normal(n).unwrap();
    let local = mix.transformed(|d| frame.to_local(d));
    let view = frame.to_world(DVec3::new(0.5, 0.0, 0.75f64.sqrt()));
    let r = common::scene::reflect(view, n);
    let cases = [
        (
            MaterialKind::Diffuse { albedo: 0.8 },
            SgMeasure::diffuse(0.8).unwrap(),
        ),
        (
            MaterialKind::Glossy {
                sharpness: 150.0,
                albedo: 0.8,
            },
            SgMeasure::glossy(
                SphericalGaussian::new(
                    frame.to_local(r),
                    150.0,
                    0.8 * common::scene::vmf_normalization(150.0),
                )
                .unwrap(),
            ),
        ),
    ];
    for (material, measure) in cases {
        let exact = local.integral(&measure);
        let lobe = MaterialLobe::new(&material, n, r);
        let rel_rms = |spp: usize| {
            let pixels = 64;
            let e2: f64 = (0..pixels)
                .map(|k| {
                    let s = SobolStream::for_pixel(5, k);
                    let v = mis::estimate(&light, &lobe, &s, spp, |d| map.lookup(d));
                    (v - exact).length_squared()
                })
                .sum();
            (e2 / pixels as f64).sqrt() / exact.length()
        };
        let (e16, e256) = (rel_rms(16), rel_rms(256));
        println!(
            "{}: relative RMS error {e16:.3e} (16 spp), {e256:.3e} (256 spp)",
            material.label()
        );
        // The bilinear map matches the mixture to ~1e-3; the estimate must get there.
        assert!(e256 < 2e-2, "{e256}");
        assert!(e256 < 0.5 * e16, "{e16} → {e256}");
    }
}

#[test]
fn mis_plan_counts_samples_and_extends_the_stream() {
    let map = EnvMap::constant(64, 32, DVec3::ONE);
    let light = EnvSampler::compensated(&map);
    let m = MaterialKind::Diffuse { albedo: 1.0 };
    let lobe = MaterialLobe::new(&m, DVec3::Z, DVec3::Z);
    let s = SobolStream::for_pixel(1, 2);
    let small = mis::plan(&light, &lobe, &s, 9);
    let big = mis::plan(&light, &lobe, &s, 20);
    assert_eq!(small.len(), 9);
    assert_eq!(big.len(), 20);
    assert_eq!(mis::split_count(9), (5, 4));
    // The first 5 light and 4 material draws are the same directions.
    assert_eq!(
        small[..5].iter().map(|x| x.dir).collect::<Vec<_>>(),
        big[..5].iter().map(|x| x.dir).collect::<Vec<_>>()
    );
    assert_eq!(small[5].dir, big[10].dir);
    // White furnace: a constant map of radiance 1 against albedo 1 integrates to 1; MIS with the
    // uniform light and cosine sampling is not exact per sample, but close with 2^10 samples.
    let v = mis::estimate(&light, &lobe, &s, 1024, |d| map.lookup(d));
    assert!((v - DVec3::ONE).abs().max_element() < 0.02, "{v}");
    // Samples below the surface carry weight 0 and are not evaluated.
    let mut calls = 0;
    let _ = mis::estimate(&light, &lobe, &s, 64, |_| {
        calls += 1;
        DVec3::ONE
    });
    let positive = mis::plan(&light, &lobe, &s, 64)
        .iter()
        .filter(|x| x.weight > 0.0)
        .count();
    assert_eq!(calls, positive);
    assert!(
        positive < 64,
        "half the uniform light samples fall below the surface"
    );
}

#[test]
fn error_stats_match_hand_computed_values() {
    // Grey pixels, so luminance = the channel value.
    let g = DVec3::splat;
    let r = vec![g(1.0), g(2.0), g(4.0), g(1.0)];
    let x = vec![g(1.5), g(2.0), g(3.0), g(9.0)];
    let mask = [true, true, true, false];
    let s = ErrorStats::of(&x, &r, Some(&mask));
    let mean = 7.0 / 3.0;
    let eps = 1e-2 * mean * mean;
    let want = (0.25 / (1.0 + eps) + 0.0 + 1.0 / (16.0 + eps)) / 3.0;
    assert!((s.relmse - want).abs() < 1e-12, "{} vs {want}", s.relmse);
    // Relative errors 0.5, 0, 0.25 → median 0.25, p99 = 0.25 + 0.98·0.25.
    assert!((s.median_rel - 0.25).abs() < 1e-12);
    assert!((s.p99_rel - (0.25 + 0.98 * 0.25)).abs() < 1e-12);
    assert!((s.rmse - ((0.25 + 1.0) / 3.0f64).sqrt()).abs() < 1e-12);
    assert_eq!(
        ErrorStats::of(&x, &r, Some(&[false; 4])),
        ErrorStats::default()
    );
    assert_eq!(quantile_sorted(&[], 0.5), 0.0);
    let m = relative_error_map(&x, &r, Some(&mask));
    assert_eq!(m[3], None);
    assert_eq!(m[0], Some(0.5));
    assert_eq!(common::metrics::relative_error(1.0, 0.0), f64::INFINITY);
    assert_eq!(common::metrics::relative_error(0.0, 0.0), 0.0);
}

#[test]
fn heat_map_uses_one_log_scale() {
    let s = HeatScale::default();
    assert_eq!(s.position(1e-4), 0.0);
    assert_eq!(s.position(2.0), 1.0);
    assert!((s.position(1e-2) - 1.0 / 3.0).abs() < 1e-12);
    assert_eq!(s.position(f64::NAN), 1.0);
    let errors = vec![Some(1e-3), Some(1.0), None, Some(f64::INFINITY)];
    let img = heat_map(2, 2, &errors, s, "");
    assert_eq!((img.width(), img.height()), (2, 2 + 24));
    assert_eq!(img.get_pixel(0, 0).0, s.color(0.0));
    assert_eq!(img.get_pixel(1, 0).0, s.color(1.0));
    assert_eq!(img.get_pixel(0, 1).0, NO_DATA);
    assert_eq!(img.get_pixel(1, 1).0, s.color(1.0));
    assert_ne!(s.color(1e-3), s.color(1.0));
}

/// The BMC + MIS-residual hybrid (`examples/common/hybrid.rs`, THEORY §11.4) is unbiased given
/// level 1: over independent MIS streams its mean matches the closed-form integral within four
/// standard errors, although the level-1 posterior mean it corrects is off by many of them; and
/// its `∫ m p` is the plan's own level-1 estimate (the posterior mean's integral is the
/// integral of the function the MIS samples subtract).
#[test]
fn bmc_mis_hybrid_is_unbiased_given_level_one() {
    use common::hybrid::{self, PosteriorMean};
    let mix = SgMixture::random(13, 6, (2.0, 40.0));
    let map = EnvMap::from_dir_fn(512, 256, |d| mix.value(d));
    let light = EnvSampler::compensated(&map);
    let n = DVec3::new(-0.2, 0.4, 0.8).normalize();
    let frame = Frame::from_normal(n).unwrap();
    let local_mix = mix.transformed(|d| frame.to_local(d));
    let view = frame.to_world(DVec3::new(0.6, 0.0, 0.64f64.sqrt()));
    let r = common::scene::reflect(view, n);
    let cases = [
        (
            MaterialKind::Diffuse { albedo: 0.8 },
            SgMeasure::diffuse(0.8).unwrap(),
        ),
        (
            MaterialKind::Glossy {
                sharpness: 20.0,
                albedo: 0.8,
            },
            SgMeasure::glossy(
                SphericalGaussian::new(
                    frame.to_local(r),
                    20.0,
                    0.8 * common::scene::vmf_normalization(20.0),
                )
                .unwrap(),
            ),
        ),
    ];
    let n1 = 10;
    let level1 = Sobol::new(HemisphereMap::Cosine).levels(&[n1]).unwrap();
    let local: Vec<DVec3> = level1[0].directions().to_vec();
    let world: Vec<DVec3> = local.iter().map(|&d| frame.to_world(d)).collect();
    let values: Vec<DVec3> = world.iter().map(|&d| mix.value(d)).collect();
    for (material, measure) in cases {
        let exact = local_mix.integral(&measure);
        let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::ZERO);
        let plan = BmcQuadrature::builder(prior, measure.clone())
            .levels(level1.iter().cloned())
            .with_variance(false)
            .build()
            .unwrap();
        let posterior = PosteriorMean::new(&plan, n1).unwrap();
        let mut alpha = Vec::new();
        posterior.coefficients(&values, &mut alpha);
        let bmc = plan.estimate_rgb(&values).unwrap().mean;
        let integral = posterior.integral(&local, &alpha, &measure);
        assert!(
            (integral - bmc).length() <= 1e-9 * bmc.length(),
            "{}: ∫ m p = {integral} but the plan's level-1 estimate is {bmc}",
            material.label()
        );
        let lobe = MaterialLobe::new(&material, n, r);
        let streams = 400;
        let estimates: Vec<DVec3> = (0..streams)
            .map(|k| {
                let stream = SobolStream::for_pixel(17, k);
                let samples = mis::plan(&light, &lobe, &stream, 16);
                hybrid::estimate(
                    &posterior,
                    &measure,
                    DVec3::ZERO,
                    &local,
                    &world,
                    &values,
                    &samples,
                    |d| mix.value(d),
                    |_| DVec3::ZERO,
                    &mut alpha,
                )
            })
            .collect();
        let s = streams as f64;
        let mean = estimates.iter().sum::<DVec3>() / s;
        let var = estimates
            .iter()
            .map(|e| (*e - mean) * (*e - mean))
            .sum::<DVec3>()
            / (s - 1.0);
        let stderr = (var / s).powf(0.5);
        let (bias, level1_error) = ((mean - exact).abs(), (bmc - exact).abs());
        println!(
            "{}: exact {exact}, hybrid mean {mean} ± {stderr}, level-1 BMC {bmc}",
            material.label()
        );
        for c in 0..3 {
            assert!(
                bias[c] <= 4.0 * stderr[c],
                "{} channel {c}: hybrid mean off by {:.3e} = {:.1} standard errors",
                material.label(),
                bias[c],
                bias[c] / stderr[c]
            );
        }
        // The check has power: the level-1 estimate alone (no correction) would be rejected by
        // the per-channel 4σ criterion above, with a margin (a correction that missed the GP
        // part would be off by the whole level-1 estimate).
        assert!(
            (0..3).any(|c| level1_error[c] > 5.0 * stderr[c]),
            "{}: level-1 error {level1_error} is within 5 standard errors {stderr}",
            material.label()
        );
    }
}

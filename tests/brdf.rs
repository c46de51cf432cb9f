//! BRDF lobes as SGs: SG approximations vs the true BRDFs, closed-form masses vs brute-force
//! quadrature, the K-lobe fitter, and typed errors. References are independent: own
//! Gauss–Legendre rules (tests/common), own NDF / Smith formulas, and the Smith projected-area
//! identity by quadrature.
//!
//! The error tables quoted in `src/brdf.rs` are printed by `phong_errors`,
//! `microfacet_error_table`, `microfacet_sharpness_mappings` and `fit_ggx_slice`
//! (`cargo test --test brdf -- --nocapture`).

mod common;

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use adaptive_bmc::brdf::{
    fit_sg_lobes, reflect, Brdf, Distribution, FitOptions, FitWeight, SgLobes,
};
use adaptive_bmc::measure::{Measure, SgMeasure};
use adaptive_bmc::sg::SphericalGaussian;
use adaptive_bmc::Error;
use common::gauss_legendre;
use glam::DVec3;

// ---------------------------------------------------------------------------------------------
// Independent quadrature

/// 16-point Gauss–Legendre nodes on `[a, b]` split at the sorted `breaks`.
fn panels(a: f64, b: f64, breaks: &[f64], gl: &(Vec<f64>, Vec<f64>)) -> Vec<(f64, f64)> {
    let mut pts: Vec<f64> = breaks.iter().copied().filter(|&t| t > a && t < b).collect();
    pts.push(a);
    pts.push(b);
    pts.sort_by(f64::total_cmp);
    pts.dedup_by(|x, y| (*x - *y).abs() < 1e-13);
    let mut out = Vec::new();
    for p in pts.windows(2) {
        let (lo, hi) = (p[0], p[1]);
        for (x, w) in gl.0.iter().zip(&gl.1) {
            out.push((lo + 0.5 * (hi - lo) * (x + 1.0), 0.5 * (hi - lo) * w));
        }
    }
    out
}

/// Uniform base breaks plus geometric refinement (factor 2, from `h`) around `c`; with
/// `split > 1` every panel is split into `split` equal parts (for convergence checks).
fn breaks_around(a: f64, b: f64, c: f64, h: f64, base: usize, split: usize) -> Vec<f64> {
    let mut v: Vec<f64> = (0..=base)
        .map(|i| a + (b - a) * i as f64 / base as f64)
        .collect();
    v.push(c);
    let mut d = h;
    for _ in 0..30 {
        v.push(c - d);
        v.push(c + d);
        d *= 2.0;
    }
    let mut v: Vec<f64> = v.into_iter().filter(|&t| t >= a && t <= b).collect();
    v.sort_by(f64::total_cmp);
    v.dedup_by(|x, y| (*x - *y).abs() < 1e-13);
    let mut out = Vec::new();
    for p in v.windows(2) {
        for s in 0..split {
            out.push(p[0] + (p[1] - p[0]) * s as f64 / split as f64);
        }
    }
    out.push(b);
    out
}

/// A product rule over the upper hemisphere in (θ, φ), graded around `peak` on the scale `h`
/// (radians). Weights include sin θ.
fn rule_around(peak: DVec3, h: f64, split: usize) -> Vec<(DVec3, f64)> {
    let gl = gauss_legendre(16);
    let tp = peak.z.clamp(-1.0, 1.0).acos().min(FRAC_PI_2);
    let pp = peak.y.atan2(peak.x);
    let th = panels(
        0.0,
        FRAC_PI_2,
        &breaks_around(0.0, FRAC_PI_2, tp, h, 8, split),
        &gl,
    );
    let hp = (h / tp.sin().max(h)).min(0.5);
    let ph = panels(
        pp - PI,
        pp + PI,
        &breaks_around(pp - PI, pp + PI, pp, hp, 16, split),
        &gl,
    );
    let mut out = Vec::with_capacity(th.len() * ph.len());
    for &(t, wt) in &th {
        let (st, ct) = t.sin_cos();
        for &(p, wp) in &ph {
            out.push((DVec3::new(st * p.cos(), st * p.sin(), ct), wt * wp * st));
        }
    }
    out
}

fn integrate(rule: &[(DVec3, f64)], f: impl Fn(DVec3) -> f64) -> f64 {
    rule.iter().map(|&(w, wt)| wt * f(w)).sum()
}

fn rel_l2(
    rule: &[(DVec3, f64)],
    approx: impl Fn(DVec3) -> f64,
    truth: impl Fn(DVec3) -> f64,
) -> f64 {
    let e = integrate(rule, |w| (approx(w) - truth(w)).powi(2));
    let n = integrate(rule, |w| truth(w).powi(2));
    (e / n).sqrt()
}

fn view(deg: f64) -> DVec3 {
    let t = deg.to_radians();
    DVec3::new(t.sin(), 0.0, t.cos())
}

// ---------------------------------------------------------------------------------------------
// Independent reference BRDF pieces

fn ref_ggx_d(c: f64, a: f64) -> f64 {
    // α² / (π cos⁴θ (α² + tan²θ)²)
    let t2 = (1.0 - c * c) / (c * c);
    a * a / (PI * c.powi(4) * (a * a + t2).powi(2))
}

fn ref_beckmann_d(c: f64, a: f64) -> f64 {
    let t2 = (1.0 - c * c) / (c * c);
    (-t2 / (a * a)).exp() / (PI * a * a * c.powi(4))
}

fn ref_ggx_lambda(c: f64, a: f64) -> f64 {
    let t2 = (1.0 - c * c) / (c * c);
    (-1.0 + (1.0 + a * a * t2).sqrt()) / 2.0
}

/// The reference GGX BRDF (Walter et al. 2007 form with height-correlated Smith G).
fn ref_ggx_brdf(wo: DVec3, wi: DVec3, a: f64, f0: f64) -> f64 {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return 0.0;
    }
    let h = (wo + wi).normalize();
    let f = f0 + (1.0 - f0) * (1.0 - wo.dot(h)).powi(5);
    let g = 1.0 / (1.0 + ref_ggx_lambda(wo.z, a) + ref_ggx_lambda(wi.z, a));
    ref_ggx_d(h.z, a) * f * g / (4.0 * wo.z * wi.z)
}

// ---------------------------------------------------------------------------------------------
// True BRDF evaluation vs independent references

#[test]
fn true_microfacet_matches_references() {
    // GGX: direct comparison with the independent formula.
    let dirs = [view(0.0), view(20.0), view(45.0), view(70.0), view(85.0)];
    for &a in &[0.05, 0.2, 0.5, 1.0] {
        let b = Brdf::microfacet(Distribution::Ggx, a, 0.04).unwrap();
        for (i, &wo) in dirs.iter().enumerate() {
            for (j, &wi0) in dirs.iter().enumerate() {
                let phi = 0.7 * (i + j) as f64;
                let wi = DVec3::new(wi0.x * phi.cos(), wi0.x * phi.sin(), wi0.z);
                let (got, want) = (b.eval(wo, wi), ref_ggx_brdf(wo, wi, a, 0.04));
                assert!(
                    (got - want).abs() <= 1e-12 * want.abs().max(1e-300),
                    "GGX a={a} wo={wo} wi={wi}: {got} vs {want}"
                );
                // Reciprocity.
                assert!((b.eval(wi, wo) - got).abs() <= 1e-12 * got.max(1e-300));
            }
        }
    }
    // NDF values and normalisation ∫ D (n·h) dh = 1, both distributions.
    for &a in &[0.05, 0.1, 0.3, 0.5] {
        let rule = rule_around(DVec3::Z, 0.2 * a, 1);
        for (dist, rd) in [
            (Distribution::Ggx, ref_ggx_d as fn(f64, f64) -> f64),
            (Distribution::Beckmann, ref_beckmann_d),
        ] {
            for &c in &[0.3, 0.7, 0.95, 0.999] {
                let (got, want) = (dist.ndf(c, a), rd(c, a));
                assert!(
                    (got - want).abs() <= 1e-12 * want.max(1e-300),
                    "{dist:?} D({c})"
                );
            }
            let norm = integrate(&rule, |h| dist.ndf(h.z, a) * h.z);
            // GGX tails beyond the hemisphere rule's resolution are negligible (< 1e-9).
            assert!((norm - 1.0).abs() < 1e-9, "{dist:?} a={a}: ∫D cos = {norm}");
        }
    }
}

#[test]
fn smith_lambda_matches_projected_area_identity() {
    // Smith: 1 + Λ(v) = ∫ max(0, v·m) D(m) dm / (n·v), independently of the closed forms.
    for dist in [Distribution::Ggx, Distribution::Beckmann] {
        for &a in &[0.1, 0.3, 0.6] {
            let rule = rule_around(DVec3::Z, 0.2 * a, 1);
            for &deg in &[10.0, 45.0, 70.0, 85.0] {
                let v = view(deg);
                let proj = integrate(&rule, |m| v.dot(m).max(0.0) * dist.ndf(m.z, a)) / v.z;
                let want = proj - 1.0;
                let got = dist.smith_lambda(v.z, a);
                assert!(
                    (got - want).abs() < 3e-5 * (1.0 + want),
                    "{dist:?} a={a} θ={deg}: Λ = {got}, identity gives {want}"
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Phong

#[test]
fn phong_errors() {
    // (m, rel-L2 lobe, lobe integral ratio − 1, ∫p error at 0°/30°/60°) as documented.
    let documented = [
        (10.0, 6.139e-2, 1.00e-1, [8.00e-2, 8.02e-2, 8.92e-2]),
        (100.0, 6.126e-3, 1.00e-2, [9.80e-3, 9.80e-3, 9.80e-3]),
        (1000.0, 6.124e-4, 1.00e-3, [9.98e-4, 9.98e-4, 9.98e-4]),
    ];
    let gl = gauss_legendre(16);
    println!("Phong: m | rel L2 lobe | lobe integral SG/Phong-1 | ∫p err 0° 30° 60°");
    for (m, doc_l2, doc_int, doc_views) in documented {
        // Lobe frame, u = cos α over the whole sphere: 1D integrals, graded towards u = 1.
        let br: Vec<f64> = (0..40)
            .map(|j| 1.0 - f64::powi(2.0, j) / (4.0 * m))
            .collect();
        let nodes = panels(-1.0, 1.0, &br, &gl);
        let sg = |u: f64| (m * (u - 1.0)).exp();
        let ph = |u: f64| u.max(0.0).powf(m);
        let e2: f64 = nodes
            .iter()
            .map(|&(u, w)| w * (sg(u) - ph(u)).powi(2))
            .sum();
        let n2 = 1.0 / (2.0 * m + 1.0);
        let l2 = (e2 / n2).sqrt();
        let int_sg: f64 = nodes.iter().map(|&(u, w)| w * sg(u)).sum();
        let ratio = int_sg / (1.0 / (m + 1.0)) - 1.0;
        // Closed form of the ratio.
        let closed = (m + 1.0) * (-(-2.0 * m).exp_m1()) / m - 1.0;
        assert!((ratio - closed).abs() < 1e-10, "m={m}: {ratio} vs {closed}");

        let brdf = Brdf::phong(m, 1.0).unwrap();
        let mut errs = [0.0; 3];
        for (k, deg) in [0.0, 30.0, 60.0].into_iter().enumerate() {
            let wo = view(deg);
            let rule = rule_around(reflect(wo), 0.25 / m.sqrt(), 1);
            let truth = integrate(&rule, |w| brdf.eval_cos(wo, w));
            let sg_mass = brdf.to_measure(wo).unwrap().mass();
            errs[k] = sg_mass / truth - 1.0;
        }
        println!(
            "  {m:6} | {l2:.3e} | {ratio:+.3e} | {:+.2e} {:+.2e} {:+.2e}",
            errs[0], errs[1], errs[2]
        );
        // The documented numbers are reproduced (to their printed precision).
        assert!(
            (l2 - doc_l2).abs() <= 0.01 * doc_l2,
            "m={m}: L2 {l2:.3e} vs documented {doc_l2:.3e}"
        );
        assert!((ratio - doc_int).abs() <= 0.01 * doc_int);
        for k in 0..3 {
            assert!(
                (errs[k] - doc_views[k]).abs() <= 0.01 * doc_views[k].abs() + 2e-5,
                "m={m} view {}°: ∫p error {:.3e} vs documented {:.3e}",
                VIEWS[k],
                errs[k],
                doc_views[k]
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Microfacet

const ROUGHNESS: [f64; 5] = [0.05, 0.1, 0.2, 0.3, 0.5];
const VIEWS: [f64; 3] = [0.0, 30.0, 60.0];

/// (∫p error, rel. L2) of `p_sg` against the true BRDF times cosine, and the quadrature's own
/// convergence (true integral on the rule vs a rule twice as fine).
fn microfacet_errors(brdf: &Brdf, wo: DVec3, p_sg: &SgMeasure, alpha: f64) -> (f64, f64, f64) {
    let r = reflect(wo);
    let rule = rule_around(r, 0.25 * alpha, 1);
    let fine = rule_around(r, 0.25 * alpha, 2);
    let truth = |w: DVec3| brdf.eval_cos(wo, w);
    let t = integrate(&rule, truth);
    let t_fine = integrate(&fine, truth);
    let int_err = p_sg.mass() / t_fine - 1.0;
    let l2 = rel_l2(&rule, |w| p_sg.density(w), truth);
    (int_err, l2, (t - t_fine).abs() / t_fine)
}

#[test]
fn microfacet_error_table() {
    // Documented ∫p errors and L2 [α][view] (src/brdf.rs module docs).
    type Table = [[f64; 3]; 5];
    let documented: [(Distribution, Table, Table); 2] = [
        (
            Distribution::Ggx,
            [
                [0.0001, -0.0008, -0.016],
                [0.0012, -0.0004, -0.009],
                [0.0071, 0.010, 0.087],
                [0.0054, 0.025, 0.224],
                [-0.067, 0.011, 0.518],
            ],
            [
                [0.276, 0.288, 0.468],
                [0.267, 0.286, 0.523],
                [0.232, 0.278, 0.626],
                [0.177, 0.266, 0.706],
                [0.092, 0.222, 0.871],
            ],
        ),
        (
            Distribution::Beckmann,
            [
                [-0.0000, 0.0004, -0.008],
                [-0.0004, 0.0014, -0.029],
                [-0.0076, -0.0011, 0.005],
                [-0.045, -0.016, 0.210],
                [-0.221, -0.060, 0.974],
            ],
            [
                [0.002, 0.076, 0.368],
                [0.007, 0.089, 0.444],
                [0.028, 0.134, 0.609],
                [0.065, 0.203, 0.683],
                [0.211, 0.293, 0.985],
            ],
        ),
    ];
    for (dist, doc_int, doc_l2) in documented {
        println!("{dist:?}: α | ∫p err 0° 30° 60° | rel L2 0° 30° 60°");
        for (i, &a) in ROUGHNESS.iter().enumerate() {
            let brdf = Brdf::microfacet(dist, a, 0.04).unwrap();
            let mut line = format!("  {a:4} |");
            let mut l2s = String::new();
            for (k, &deg) in VIEWS.iter().enumerate() {
                let wo = view(deg);
                let p = brdf.to_measure(wo).unwrap();
                let (ie, l2, conv) = microfacet_errors(&brdf, wo, &p, a);
                assert!(
                    conv < 1e-7,
                    "{dist:?} α={a} {deg}°: quadrature not converged ({conv:e})"
                );
                line += &format!(" {ie:+.4}");
                l2s += &format!(" {l2:.3}");
                // The documented numbers are reproduced (to their printed precision).
                let tol_i = 0.0006 + 0.01 * doc_int[i][k].abs();
                assert!(
                    (ie - doc_int[i][k]).abs() <= tol_i,
                    "{dist:?} α={a} {deg}°: ∫p error {ie:+.4} vs documented {:+.4}",
                    doc_int[i][k]
                );
                assert!(
                    (l2 - doc_l2[i][k]).abs() <= 0.0015 + 0.005 * doc_l2[i][k],
                    "{dist:?} α={a} {deg}°: L2 {l2:.3} vs documented {:.3}",
                    doc_l2[i][k]
                );
            }
            println!("{line} |{l2s}");
        }
    }
}

#[test]
fn microfacet_sharpness_mappings() {
    // The ∫p error of the warped lobe for the candidate NDF sharpness mappings λ_h(α); the
    // library's choice must be the best of them at 0° and 30° (summed |error|) for every α.
    type Mapping = (&'static str, fn(f64) -> f64);
    let candidates: [Mapping; 5] = [
        ("2/a2", |a| 2.0 / (a * a)),
        ("2/a2-1", |a| 2.0 / (a * a) - 1.0),
        ("2/a2-2", |a| 2.0 / (a * a) - 2.0),
        ("2/a2-4", |a| 2.0 / (a * a) - 4.0),
        ("4/a2-4", |a| 4.0 / (a * a) - 4.0),
    ];
    for dist in [Distribution::Ggx, Distribution::Beckmann] {
        let chosen = match dist {
            Distribution::Ggx => 2,
            Distribution::Beckmann => 3,
        };
        println!("{dist:?}: ∫p error at 0° / 30° per λ_h mapping (f0 = 0.04)");
        for &a in &[0.1, 0.3, 0.5] {
            let brdf = Brdf::microfacet(dist, a, 0.04).unwrap();
            let mut score = [0.0; 5];
            let mut line = format!("  α={a}:");
            let truth: Vec<f64> = [0.0, 30.0]
                .iter()
                .map(|&deg| {
                    let wo = view(deg);
                    integrate(&rule_around(reflect(wo), 0.25 * a, 1), |w| {
                        brdf.eval_cos(wo, w)
                    })
                })
                .collect();
            for (c, (name, lam)) in candidates.iter().enumerate() {
                line += &format!(" {name}:");
                for (k, deg) in [0.0, 30.0].into_iter().enumerate() {
                    let wo = view(deg);
                    // The library's lobe with another λ_h (amplitude and warp unchanged).
                    let lib = brdf.to_measure(wo).unwrap();
                    let amp = lib.terms()[0].lobe.amplitude();
                    let lobe =
                        SphericalGaussian::new(reflect(wo), lam(a).max(0.0) / (4.0 * wo.z), amp)
                            .unwrap();
                    let ie = SgMeasure::glossy(lobe).mass() / truth[k] - 1.0;
                    score[c] += ie.abs();
                    line += &format!(" {ie:+.3}");
                }
            }
            println!("{line}");
            // Library sharpness is the chosen candidate.
            let lib_l = brdf.to_measure(DVec3::Z).unwrap().terms()[0]
                .lobe
                .sharpness()
                * 4.0;
            assert!((lib_l - candidates[chosen].1(a).max(0.0)).abs() < 1e-9);
            assert_eq!(dist.ndf_sharpness(a), candidates[chosen].1(a).max(0.0));
            let best = (0..5)
                .min_by(|&i, &j| score[i].total_cmp(&score[j]))
                .unwrap();
            assert_eq!(
                best, chosen,
                "{dist:?} α={a}: best mapping is {}",
                candidates[best].0
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Closed-form mass vs brute-force quadrature of the SG density

#[test]
fn measure_mass_matches_quadrature() {
    let mut cases: Vec<(String, SgMeasure, DVec3, f64)> = Vec::new();
    for &deg in &VIEWS {
        let wo = view(deg);
        for &m in &[10.0, 100.0, 1000.0] {
            let p = Brdf::phong(m, 0.7).unwrap().to_measure(wo).unwrap();
            cases.push((
                format!("Phong m={m} {deg}°"),
                p,
                reflect(wo),
                1.0 / m.sqrt(),
            ));
        }
        for dist in [Distribution::Ggx, Distribution::Beckmann] {
            for &a in &ROUGHNESS {
                let p = Brdf::microfacet(dist, a, 0.04)
                    .unwrap()
                    .to_measure(wo)
                    .unwrap();
                let l = p.terms()[0].lobe.sharpness();
                cases.push((
                    format!("{dist:?} α={a} {deg}°"),
                    p,
                    reflect(wo),
                    1.0 / l.max(1.0).sqrt(),
                ));
            }
        }
        let layered = Brdf::lambert(0.6)
            .unwrap()
            .plus(Brdf::microfacet(Distribution::Ggx, 0.2, 0.04).unwrap());
        let p = layered.to_measure(wo).unwrap();
        cases.push((format!("Lambert+GGX {deg}°"), p, reflect(wo), 0.1));
    }
    let wo = view(45.0);
    let lobes = SgLobes::new(
        wo,
        vec![
            SphericalGaussian::new(reflect(wo), 80.0, 2.0).unwrap(),
            SphericalGaussian::new(DVec3::new(0.3, 0.2, 0.5f64.sqrt()).normalize(), 5.0, 0.3)
                .unwrap(),
        ],
    )
    .unwrap();
    let p = Brdf::SgSum(lobes).to_measure(wo).unwrap();
    cases.push(("SgSum 45°".into(), p, reflect(wo), 0.1));

    let mut worst: f64 = 0.0;
    for (name, p, peak, h) in &cases {
        let rule = rule_around(*peak, 0.25 * h, 2);
        let brute = integrate(&rule, |w| p.density(w));
        let rel = (p.mass() - brute).abs() / brute;
        worst = worst.max(rel);
        assert!(
            rel <= 1e-10,
            "{name}: mass {} vs quadrature {brute} (rel {rel:e})",
            p.mass()
        );
    }
    println!(
        "closed-form mass vs quadrature, {} measures: worst rel. error {worst:.1e}",
        cases.len()
    );
}

#[test]
fn lambert_and_sums() {
    let wo = view(40.0);
    let lam = Brdf::lambert(0.8).unwrap();
    assert_eq!(
        lam.to_measure(wo).unwrap(),
        SgMeasure::diffuse(0.8).unwrap()
    );
    let spec = Brdf::microfacet(Distribution::Ggx, 0.25, 0.5).unwrap();
    let both = Brdf::sum(vec![lam.clone(), spec.clone()]).unwrap();
    let (pl, ps, pb) = (
        lam.to_measure(wo).unwrap(),
        spec.to_measure(wo).unwrap(),
        both.to_measure(wo).unwrap(),
    );
    assert_eq!(pb.terms().len(), 2);
    assert!((pb.mass() - pl.mass() - ps.mass()).abs() < 1e-14);
    let wi = DVec3::new(-0.5, 0.1, 0.86).normalize();
    assert!((pb.density(wi) - pl.density(wi) - ps.density(wi)).abs() < 1e-14);
    assert!((both.eval(wo, wi) - lam.eval(wo, wi) - spec.eval(wo, wi)).abs() < 1e-14);
    // plus flattens.
    let three = both.clone().plus(Brdf::phong(20.0, 0.1).unwrap());
    match &three {
        Brdf::Sum(parts) => assert_eq!(parts.len(), 3),
        other => panic!("expected a sum, got {other:?}"),
    }
    assert_eq!(three.to_measure(wo).unwrap().terms().len(), 3);
}

// ---------------------------------------------------------------------------------------------
// Fitting

#[test]
fn fit_recovers_known_two_lobe_sum() {
    let wo = view(35.0);
    let a1 = reflect(wo);
    let a2 = DVec3::new(0.35, -0.4, 0.85).normalize();
    let truth = [
        SphericalGaussian::new(a1, 60.0, 2.5).unwrap(),
        SphericalGaussian::new(a2, 6.0, 0.4).unwrap(),
    ];
    let f = |_: DVec3, w: DVec3| truth.iter().map(|g| g.eval(w)).sum::<f64>();
    let fit = fit_sg_lobes(
        f,
        wo,
        &FitOptions {
            lobes: 2,
            ..FitOptions::default()
        },
    )
    .unwrap();
    // Independent check of the error on our own rule, through the public BRDF model.
    let model = fit.clone().into_brdf();
    let rule = rule_around(a1, 0.03, 1);
    let l2 = rel_l2(&rule, |w| model.eval(wo, w), |w| f(wo, w));
    println!(
        "2-lobe recovery: reported rel L2 {:.2e}, independent {:.2e}, {} iterations, {} nodes",
        fit.relative_l2_error(),
        l2,
        fit.iterations(),
        fit.nodes()
    );
    assert!(fit.relative_l2_error() <= 1e-6);
    assert!(l2 <= 1e-6, "independent rel L2 {l2:e}");
    // Parameters recovered (lobes in the canonical frame; the view has azimuth 0).
    let mut got: Vec<SphericalGaussian> = fit.model().lobes().to_vec();
    got.sort_by(|x, y| y.sharpness().total_cmp(&x.sharpness()));
    for (g, t) in got.iter().zip(&truth) {
        assert!((g.sharpness() - t.sharpness()).abs() < 1e-5 * t.sharpness());
        assert!((g.amplitude() - t.amplitude()).abs() < 1e-5 * t.amplitude());
        assert!((g.axis() - t.axis()).length() < 1e-6);
    }
}

#[test]
fn fit_ggx_slice() {
    // GGX α = 0.3, f0 = 0.04, view 30°: documented relative L2 per K (src/brdf.rs).
    let documented = [0.2848, 0.1349, 0.0575, 0.0361];
    let documented_cos = [0.1459, 0.0834, 0.0354, 0.0167];
    let a = 0.3;
    let wo = view(30.0);
    let ggx = Brdf::microfacet(Distribution::Ggx, a, 0.04).unwrap();
    let rule = rule_around(reflect(wo), 0.25 * a, 1);
    let single = rel_l2(
        &rule,
        |w| ggx.to_measure(wo).unwrap().density(w) / w.z.max(1e-300),
        |w| ggx.eval(wo, w),
    );
    println!("GGX α=0.3 30°: warped single lobe rel L2 (BRDF) {single:.3}");
    let mut prev = f64::INFINITY;
    for (k, &doc) in documented.iter().enumerate() {
        let opts = FitOptions {
            lobes: k + 1,
            ..FitOptions::default()
        };
        let t0 = std::time::Instant::now();
        let fit = ggx.fit(wo, &opts).unwrap();
        let model = fit.clone().into_brdf();
        let l2 = rel_l2(&rule, |w| model.eval(wo, w), |w| ggx.eval(wo, w));
        let cos_fit = ggx
            .fit(
                wo,
                &FitOptions {
                    weight: FitWeight::Cosine,
                    ..opts
                },
            )
            .unwrap();
        let cos_model = cos_fit.clone().into_brdf();
        let l2p = rel_l2(
            &rule,
            |w| cos_model.eval_cos(wo, w),
            |w| ggx.eval_cos(wo, w),
        );
        println!(
            "  K={}: rel L2 {:.4} (independent {l2:.4}); cosine-weighted fit: L2 of p {:.4} (independent {l2p:.4}); {} it, {} nodes, {:.0} ms",
            k + 1,
            fit.relative_l2_error(),
            cos_fit.relative_l2_error(),
            fit.iterations(),
            fit.nodes(),
            t0.elapsed().as_secs_f64() * 1e3
        );
        assert_eq!(fit.model().lobes().len(), k + 1);
        assert!(fit.model().lobes().iter().all(|g| g.amplitude() > 0.0));
        assert!(
            (l2 - fit.relative_l2_error()).abs() <= 0.05 * l2 + 1e-4,
            "reported vs independent"
        );
        assert!(l2 < prev);
        prev = l2;
        assert!(
            (l2 - doc).abs() <= 0.02 * doc,
            "K={}: rel L2 {l2:.4} vs documented {doc}",
            k + 1
        );
        let doc_c = documented_cos[k];
        assert!(
            (l2p - doc_c).abs() <= 0.02 * doc_c,
            "K={}: cosine fit {l2p:.4} vs documented {doc_c}",
            k + 1
        );
        assert!((l2p - cos_fit.relative_l2_error()).abs() <= 0.05 * l2p + 1e-4);
        // Deterministic.
        let again = ggx.fit(wo, &opts).unwrap();
        assert_eq!(again, fit);
    }
    assert!(
        (single - 0.437).abs() < 0.005,
        "single warped lobe: {single}"
    );
    assert!(single > documented[0]);
}

#[test]
fn fit_is_reused_by_rotation_about_the_normal() {
    let a = 0.2;
    let ggx = Brdf::microfacet(Distribution::Ggx, a, 0.04).unwrap();
    let wo = view(45.0);
    let fit = ggx.fit(wo, &FitOptions::default()).unwrap();
    let model = fit.into_brdf();
    for phi in [0.0, 1.0, 2.5, -2.0] {
        let rot = |v: DVec3| {
            DVec3::new(
                v.x * f64::cos(phi) - v.y * f64::sin(phi),
                v.x * f64::sin(phi) + v.y * f64::cos(phi),
                v.z,
            )
        };
        let wo_r = rot(wo);
        for wi in [
            reflect(wo),
            DVec3::new(-0.3, 0.2, 0.93).normalize(),
            view(10.0),
        ] {
            let (m0, m1) = (model.eval(wo, wi), model.eval(wo_r, rot(wi)));
            assert!((m0 - m1).abs() <= 1e-12 * m0.max(1e-300), "φ={phi}");
            let (t0, t1) = (ggx.eval(wo, wi), ggx.eval(wo_r, rot(wi)));
            assert!((t0 - t1).abs() <= 1e-12 * t0);
        }
        // The measure of the rotated view is the rotated measure: same mass.
        let (p0, p1) = (
            model.to_measure(wo).unwrap(),
            model.to_measure(wo_r).unwrap(),
        );
        assert!((p0.mass() - p1.mass()).abs() <= 1e-12 * p0.mass());
    }
}

// ---------------------------------------------------------------------------------------------
// Errors

#[test]
fn invalid_parameters_give_typed_errors() {
    let bad = |r: adaptive_bmc::Result<Brdf>, name: &str| match r {
        Err(Error::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
        other => panic!("expected InvalidParameter {name}, got {other:?}"),
    };
    bad(Brdf::microfacet(Distribution::Ggx, -0.1, 0.04), "roughness");
    bad(
        Brdf::microfacet(Distribution::Beckmann, f64::NAN, 0.04),
        "roughness",
    );
    bad(Brdf::microfacet(Distribution::Ggx, 0.0, 0.04), "roughness");
    bad(Brdf::microfacet(Distribution::Ggx, 1.5, 0.04), "roughness");
    bad(Brdf::microfacet(Distribution::Ggx, 0.3, -0.01), "f0");
    bad(Brdf::microfacet(Distribution::Ggx, 0.3, f64::NAN), "f0");
    bad(Brdf::phong(f64::NAN, 1.0), "exponent");
    bad(Brdf::phong(-3.0, 1.0), "exponent");
    bad(Brdf::phong(f64::INFINITY, 1.0), "exponent");
    bad(Brdf::phong(10.0, f64::NAN), "specular");
    bad(Brdf::lambert(-1.0), "albedo");
    bad(Brdf::lambert(f64::INFINITY), "albedo");
    assert!(matches!(Brdf::sum(vec![]), Err(Error::Empty { .. })));
    assert!(matches!(
        Brdf::sum(vec![Brdf::Lambert { albedo: f64::NAN }]),
        Err(Error::InvalidParameter { name: "albedo", .. })
    ));

    // Directly constructed invalid variants are caught by to_measure, and eval does not panic.
    let raw = Brdf::Microfacet {
        distribution: Distribution::Ggx,
        roughness: -0.2,
        f0: 0.04,
    };
    assert!(matches!(
        raw.to_measure(DVec3::Z),
        Err(Error::InvalidParameter {
            name: "roughness",
            ..
        })
    ));
    let _ = raw.eval(DVec3::Z, DVec3::Z);
    let raw = Brdf::Phong {
        exponent: f64::NAN,
        specular: 1.0,
    };
    assert!(matches!(
        raw.to_measure(DVec3::Z),
        Err(Error::InvalidParameter {
            name: "exponent",
            ..
        })
    ));
    let _ = raw.eval(DVec3::Z, DVec3::Z);

    // Views.
    let b = Brdf::microfacet(Distribution::Ggx, 0.3, 0.04).unwrap();
    assert!(matches!(
        b.to_measure(DVec3::new(0.6, 0.0, -0.8)),
        Err(Error::BelowHorizon { index: 0, .. })
    ));
    assert!(matches!(
        b.to_measure(DVec3::X),
        Err(Error::BelowHorizon { .. })
    ));
    assert!(matches!(
        b.to_measure(DVec3::new(f64::NAN, 0.0, 1.0)),
        Err(Error::NonFiniteDirection { .. })
    ));
    assert!(matches!(
        b.to_measure(DVec3::new(0.0, 0.0, 2.0)),
        Err(Error::NonUnitDirection { .. })
    ));
    assert_eq!(b.eval(DVec3::new(0.6, 0.0, -0.8), DVec3::Z), 0.0);
    assert!(matches!(
        b.fit(DVec3::new(0.0, 0.6, -0.8), &FitOptions::default()),
        Err(Error::BelowHorizon { .. })
    ));

    // Fit options and BRDF values.
    let wo = view(20.0);
    let f = |_: DVec3, w: DVec3| w.z;
    for lobes in [0, 5] {
        assert!(matches!(
            fit_sg_lobes(
                f,
                wo,
                &FitOptions {
                    lobes,
                    ..FitOptions::default()
                }
            ),
            Err(Error::InvalidParameter { name: "lobes", .. })
        ));
    }
    assert!(matches!(
        fit_sg_lobes(
            f,
            wo,
            &FitOptions {
                max_iterations: 0,
                ..FitOptions::default()
            }
        ),
        Err(Error::InvalidParameter {
            name: "max_iterations",
            ..
        })
    ));
    assert!(matches!(
        fit_sg_lobes(
            f,
            wo,
            &FitOptions {
                tolerance: f64::NAN,
                ..FitOptions::default()
            }
        ),
        Err(Error::InvalidParameter {
            name: "tolerance",
            ..
        })
    ));
    assert!(matches!(
        fit_sg_lobes(|_, _| 0.0, wo, &FitOptions::default()),
        Err(Error::InvalidParameter { name: "brdf", .. })
    ));
    assert!(matches!(
        fit_sg_lobes(
            |_, w| if w.z < 0.2 { f64::NAN } else { 1.0 },
            wo,
            &FitOptions::default()
        ),
        Err(Error::InvalidParameter { name: "brdf", .. })
    ));
    // SG lobes with negative amplitude or no lobes.
    assert!(matches!(SgLobes::new(wo, vec![]), Err(Error::Empty { .. })));
    assert!(matches!(
        SgLobes::new(
            wo,
            vec![SphericalGaussian::from_normalized(DVec3::Z, 2.0, -1.0)]
        ),
        Err(Error::InvalidParameter {
            name: "amplitude",
            ..
        })
    ));
}

#[test]
fn extreme_but_valid_parameters_do_not_panic() {
    for dist in [Distribution::Ggx, Distribution::Beckmann] {
        for &a in &[1e-3, 1.0] {
            let b = Brdf::microfacet(dist, a, 1.0).unwrap();
            for wo in [
                DVec3::Z,
                view(89.9),
                DVec3::new(1.0, 0.0, 1e-12).normalize(),
            ] {
                let p = b.to_measure(wo).unwrap();
                assert!(
                    p.mass().is_finite() && p.mass() >= 0.0,
                    "{dist:?} α={a} wo={wo}"
                );
                assert!(b.eval(wo, reflect(wo)).is_finite());
            }
        }
    }
    let p = Brdf::phong(1e6, 1.0)
        .unwrap()
        .to_measure(view(60.0))
        .unwrap();
    assert!(p.mass().is_finite());
    let _ = TAU;
}

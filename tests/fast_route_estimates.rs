//! The fast SG route at the level that matters: the BMC *estimate*, not the integral.
//!
//! BMC weights `w = Q⁻¹ z` amplify an error `δz` of the embeddings by up to `cond(Q)`, so an
//! integral route that is good to 1e-5 moved estimates by 1e-3…1e-1 (issue 13 §1). Here every
//! plan is built twice, with `Route::Exact` and with `Route::Fast`, on a grid of length scales,
//! sizes, point sets, conditioning (up to cond Q ≈ 1e8) and measures (diffuse, an unnormalised
//! glossy SG lobe, Phong lobes up to m = 1000 at grazing views), and the estimates on the same
//! samples are compared: the stated guarantee is a relative difference ≤ 1e-6 (measured worst:
//! printed with `--nocapture`, quoted in the `Route::Fast` docs). The three cases reported in
//! the issue are regression tests of their own. The exact route itself is checked against an
//! independent brute-force quadrature in `tests/sg_integrals.rs`.

use std::sync::Arc;

use adaptive_bmc::prelude::*;
use glam::DVec3;

/// The guarantee on the estimate (relative to the exact route's estimate).
const ESTIMATE_BOUND: f64 = 1e-6;

fn rel(a: DVec3, b: DVec3) -> f64 {
    ((a - b).abs() / b.abs().max(DVec3::splat(1e-300))).max_element()
}

fn prior(ell: f64, sf: f64, sn: f64, mean: f64) -> GpPrior<SeKernel, ConstantMean> {
    GpPrior::new(
        SeKernel::new(ell, sf * sf).unwrap(),
        ConstantMean::grey(mean),
    )
    .with_noise_variance(sn * sn)
    .unwrap()
}

/// `(Î_fast, Î_exact, cond Q)` of the last level for `measure` on `levels`, samples from `env`.
fn estimates(
    prior: &GpPrior<SeKernel, ConstantMean>,
    measure: &SgMeasure,
    levels: &[PointSet],
    env: &SgMixture,
    with_variance: bool,
) -> (Estimate<DVec3>, Estimate<DVec3>, f64) {
    let build = |route| {
        BmcQuadrature::builder(prior.clone(), measure.clone().with_route(route))
            .levels(levels.to_vec())
            .with_variance(with_variance)
            .build()
            .unwrap()
    };
    let exact = build(Route::Exact);
    let fast = build(Route::Fast);
    let ys: Vec<DVec3> = exact.directions().iter().map(|&d| env.value(d)).collect();
    let cond = exact.condition_number(levels.len()).unwrap();
    (
        fast.estimate_rgb(&ys).unwrap(),
        exact.estimate_rgb(&ys).unwrap(),
        cond,
    )
}

/// The issue's unnormalised glossy lobe.
fn issue_lobe() -> SgMeasure {
    SgMeasure::glossy(
        SphericalGaussian::new(DVec3::new(0.777, 0.626, 0.067).normalize(), 5.94, 1.371).unwrap(),
    )
}

fn phong(m: f64, cos_view: f64) -> SgMeasure {
    PhongLobe::new(m, 1.0).unwrap().measure(cos_view).unwrap()
}

#[test]
fn issue_case_glossy_lobe_sobol_80() {
    // Issue 13 §1, case 1: 3.5e-3 relative before.
    let p = prior(0.797, 0.545, 1.52e-3, 1.325);
    let set = Sobol::new(HemisphereMap::Cosine).generate(80).unwrap();
    for seed in 0..4 {
        let env = SgMixture::random(seed, 8, (1.0, 30.0));
        let (f, e, cond) = estimates(&p, &issue_lobe(), std::slice::from_ref(&set), &env, true);
        let d = rel(f.mean, e.mean);
        println!("issue case 1 (seed {seed}): cond {cond:.2e}, estimate rel diff {d:.2e}");
        assert!(d <= ESTIMATE_BOUND, "{d:e}");
        let dv = (f.variance.x - e.variance.x).abs() / e.variance.x;
        println!(
            "  variance {:.3e} vs {:.3e}: rel diff {dv:.2e}",
            f.variance.x, e.variance.x
        );
        assert!(dv <= 1e-3, "{dv:e}");
    }
}

#[test]
fn issue_case_sg_mixture_fibonacci_80_diffuse() {
    // Issue 13 §1, case 2: the fast route's deviation was 290× BMC's own error.
    let env = SgMixture::random(11, 8, (2.0, 40.0));
    let m = SgMeasure::diffuse(1.0).unwrap();
    let set = Fibonacci.generate(80).unwrap();
    let truth = env.integral(&m);
    for ell in [0.2, 0.35, 0.5] {
        let p = prior(ell, 1.0, 1e-3, 0.5);
        let (f, e, cond) = estimates(&p, &m, std::slice::from_ref(&set), &env, false);
        let d = rel(f.mean, e.mean);
        let own = rel(e.mean, truth);
        println!(
            "issue case 2 (ℓ = {ell}): cond {cond:.2e}, fast vs exact {d:.2e}, BMC error {own:.2e}"
        );
        assert!(
            d <= ESTIMATE_BOUND && d <= 1e-3 * own,
            "{d:e} vs BMC error {own:e}"
        );
        // The per-point mixture integral (the prior-mean part at render time).
        let mi = rel(
            env.integral(&m.clone().with_route(Route::Fast)),
            env.integral(&m),
        );
        assert!(mi <= 1e-12, "{mi:e}");
    }
}

#[test]
fn issue_case_ill_conditioned_sobol_10_plus_70() {
    // Issue 13 §1, case 3: cond Q ≈ 7e7, the fast route shifted Î by 10 %.
    let levels = Sobol::new(HemisphereMap::Cosine).levels(&[10, 70]).unwrap();
    let p = prior(2.46, 1.0, 1e-3, 0.3);
    for (name, m) in [
        ("diffuse", SgMeasure::diffuse(1.0).unwrap()),
        ("issue lobe", issue_lobe()),
    ] {
        let env = SgMixture::random(5, 6, (1.0, 20.0));
        let (f, e, cond) = estimates(&p, &m, &levels, &env, false);
        let d = rel(f.mean, e.mean);
        println!("issue case 3 ({name}): cond {cond:.2e}, estimate rel diff {d:.2e}");
        assert!(cond >= 1e7, "{cond:e}");
        assert!(d <= ESTIMATE_BOUND, "{name}: {d:e}");
    }
}

#[test]
fn estimate_grid_fast_vs_exact() {
    let measures = [
        ("diffuse", SgMeasure::diffuse(0.8).unwrap()),
        ("issue lobe", issue_lobe()),
        ("phong 10 @ 60°", phong(10.0, 0.5)),
        ("phong 100 @ 30°", phong(100.0, 0.866)),
        ("phong 1000 @ 85°", phong(1000.0, 0.087)),
    ];
    let env = SgMixture::random(3, 10, (1.0, 60.0));
    let mut worst = (0.0f64, String::new());
    let mut worst_cond = 0.0f64;
    let mut cases = 0;
    for ell in [0.2, 0.35, 0.797, 2.46] {
        for sn in [1e-3, 1e-2] {
            let p = prior(ell, 1.0, sn, 0.4);
            for (set_name, levels) in [
                (
                    "sobol 16",
                    vec![Sobol::new(HemisphereMap::Cosine).generate(16).unwrap()],
                ),
                ("fibonacci 40", vec![Fibonacci.generate(40).unwrap()]),
                (
                    "sobol 80",
                    vec![Sobol::new(HemisphereMap::Uniform).generate(80).unwrap()],
                ),
                (
                    "sobol 10+70",
                    Sobol::new(HemisphereMap::Cosine).levels(&[10, 70]).unwrap(),
                ),
            ] {
                for (m_name, m) in &measures {
                    let (f, e, cond) = estimates(&p, m, &levels, &env, false);
                    let d = rel(f.mean, e.mean);
                    cases += 1;
                    worst_cond = worst_cond.max(cond);
                    if d > worst.0 {
                        worst = (
                            d,
                            format!("ℓ={ell} σn={sn} {set_name} {m_name} cond {cond:.1e}"),
                        );
                    }
                    assert!(
                        d <= ESTIMATE_BOUND,
                        "ℓ={ell} σn={sn} {set_name} {m_name} (cond {cond:.1e}): {d:e}"
                    );
                }
            }
        }
    }
    println!(
        "estimate grid: {cases} plans, cond Q up to {worst_cond:.1e}; worst fast-vs-exact \
         relative difference {:.2e} ({})",
        worst.0, worst.1
    );
    assert!(worst_cond >= 1e7);
}

#[test]
fn glossy_on_the_fly_fast_matches_exact() {
    // The render-time glossy path (on the fly, default route = Fast) against the same plan with
    // the exact route, both levels, over views from normal to grazing incidence.
    let env = SgMixture::random(9, 8, (1.0, 40.0));
    let mut worst = 0.0f64;
    for ell in [0.35, 0.797, 2.46] {
        let p = prior(ell, 1.0, 1e-3, 0.2);
        let base = Arc::new(
            BmcQuadrature::builder(p, SgMeasure::diffuse(1.0).unwrap())
                .levels(Sobol::new(HemisphereMap::Cosine).levels(&[10, 70]).unwrap())
                .with_variance(false)
                .build()
                .unwrap(),
        );
        for m in [10.0, 100.0, 1000.0] {
            let material: Arc<dyn ViewMeasure> = Arc::new(PhongLobe::new(m, 1.0).unwrap());
            let plan = |route| {
                GlossyPlan::builder(base.clone(), material.clone())
                    .mode(GlossyMode::OnTheFly)
                    .route(route)
                    .build()
                    .unwrap()
            };
            let (fast, exact) = (plan(Route::Fast), plan(Route::Exact));
            for cos in [1.0, 0.7, 0.3, 0.05, 0.002] {
                for level in 1..=2 {
                    let n = base.level_end(level);
                    let ys: Vec<DVec3> = base.directions()[..n]
                        .iter()
                        .map(|&d| env.value(d))
                        .collect();
                    let a = fast.estimate_local(GlossyMode::OnTheFly, cos, &ys).unwrap();
                    let b = exact
                        .estimate_local(GlossyMode::OnTheFly, cos, &ys)
                        .unwrap();
                    let d = rel(a.mean, b.mean);
                    worst = worst.max(d);
                    assert!(
                        d <= ESTIMATE_BOUND,
                        "ℓ={ell} m={m} cos={cos} level {level}: {d:e}"
                    );
                }
            }
        }
    }
    println!("glossy on the fly: worst fast-vs-exact relative difference {worst:.2e}");
}

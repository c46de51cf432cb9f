//! Multi-level (adaptive) BMC: the paper's level-2 formulas, L-level identities with one-level BMC
//! on the union, the run-time reuse path, criteria and the adaptive QMC baseline.

mod common;

use adaptive_bmc::prelude::*;
use glam::DVec3;
use nalgebra::{DMatrix, DVector};

fn glossy() -> SgMeasure {
    let a = DVec3::new(-0.3, 0.5, 0.81).normalize();
    SgMeasure::glossy(SphericalGaussian::new(a, 15.0, 1.0).unwrap())
}

fn gram(k: &SeKernel, a: &[DVec3], b: &[DVec3]) -> DMatrix<f64> {
    DMatrix::from_fn(a.len(), b.len(), |i, j| k.eval(a[i], b[j]))
}

fn cond(m: &DMatrix<f64>) -> f64 {
    let e = nalgebra::SymmetricEigen::new(m.clone()).eigenvalues;
    e.max() / e.min()
}

/// The paper's Eqs. (4)–(6) written out densely with explicit solves: returns (Î1, V1, Î2, V2, z2).
#[allow(clippy::too_many_arguments)]
fn paper_two_level(
    k: &SeKernel,
    noise: f64,
    fbar: f64,
    m: &SgMeasure,
    x1: &[DVec3],
    x2: &[DVec3],
    y1: &[f64],
    y2: &[f64],
) -> (f64, f64, f64, f64, DVector<f64>) {
    let (n1, n2) = (x1.len(), x2.len());
    let q1 = gram(k, x1, x1) + DMatrix::identity(n1, n1) * noise;
    let k21 = gram(k, x2, x1);
    let k22 = gram(k, x2, x2);
    let z1 = DVector::from_fn(n1, |i, _| k.kernel_mean(m, x1[i]));
    let sgi = DVector::from_fn(n2, |i, _| k.kernel_mean(m, x2[i]));
    let v0 = k.kernel_variance(m);
    let ibar = fbar * m.mass();
    let q1lu = q1.clone().lu();
    let w1 = q1lu.solve(&z1).unwrap();
    let r1 = DVector::from_fn(n1, |i, _| y1[i] - fbar);
    let i1 = ibar + w1.dot(&r1);
    let v1 = v0 - z1.dot(&w1);
    // Level 2: prior = level-1 posterior.
    let z2 = &sgi - &k21 * &w1; // the reuse: SGI − K21 (Q1⁻¹ z1)
    let q2 =
        &k22 - &k21 * q1lu.solve(&k21.transpose()).unwrap() + DMatrix::identity(n2, n2) * noise;
    let fbar2 = DVector::from_fn(n2, |_, _| fbar) + &k21 * q1lu.solve(&r1).unwrap();
    let y2v = DVector::from_column_slice(y2);
    let q2lu = q2.lu();
    let i2 = i1 + z2.dot(&q2lu.solve(&(y2v - fbar2)).unwrap());
    let v2 = v1 - z2.dot(&q2lu.solve(&z2).unwrap());
    (i1, v1, i2, v2, z2)
}

/// One-level BMC on the union by dense solves: (Î, V).
fn dense_union(
    k: &SeKernel,
    noise: f64,
    fbar: f64,
    m: &SgMeasure,
    x: &[DVec3],
    y: &[f64],
) -> (f64, f64, f64) {
    let n = x.len();
    let q = gram(k, x, x) + DMatrix::identity(n, n) * noise;
    let z = DVector::from_fn(n, |i, _| k.kernel_mean(m, x[i]));
    let r = DVector::from_fn(n, |i, _| y[i] - fbar);
    let lu = q.clone().lu();
    let w = lu.solve(&z).unwrap();
    (
        fbar * m.mass() + w.dot(&r),
        k.kernel_variance(m) - z.dot(&w),
        cond(&q),
    )
}

fn levels_for(kind: usize, sizes: &[usize]) -> Vec<PointSet> {
    match kind {
        0 => Sobol::new(HemisphereMap::Uniform).levels(sizes).unwrap(),
        1 => Fibonacci.levels(sizes).unwrap(),
        _ => Sobol::owen(HemisphereMap::Cosine, 9).levels(sizes).unwrap(),
    }
}

#[test]
fn two_level_equals_paper_formulas_and_union() {
    let env = SgMixture::random(21, 5, (1.0, 10.0));
    let mut worst: f64 = 0.0;
    let mut worst_raw: f64 = 0.0;
    let mut worst_cond: f64 = 0.0;
    let mut case = 0;
    for &n1 in &[5, 10, 40, 70] {
        for &n2 in &[5, 10, 40, 70] {
            case += 1;
            let ell = [0.3, 0.6, 1.0][case % 3];
            let kind = case % 3;
            let noise = 1e-6;
            let k = SeKernel::new(ell, 1.0).unwrap();
            let fbar = 0.2;
            let levels = levels_for(kind, &[n1, n2]);
            let x1 = levels[0].directions().to_vec();
            let x2 = levels[1].directions().to_vec();
            let y1: Vec<f64> = x1.iter().map(|&d| env.value(d).y).collect();
            let y2: Vec<f64> = x2.iter().map(|&d| env.value(d).y).collect();
            let all: Vec<f64> = y1.iter().chain(&y2).copied().collect();
            let union: Vec<DVec3> = x1.iter().chain(&x2).copied().collect();
            for (mname, m) in [
                ("diffuse", SgMeasure::diffuse(1.0).unwrap()),
                ("glossy", glossy()),
            ] {
                let prior = GpPrior::new(k, ConstantMean::grey(fbar))
                    .with_noise_variance(noise)
                    .unwrap();
                let plan = BmcQuadrature::builder(prior, m.clone())
                    .levels(levels.clone())
                    .build()
                    .unwrap();
                let (i1, v1, i2, v2, _) = paper_two_level(&k, noise, fbar, &m, &x1, &x2, &y1, &y2);
                let (iu, vu, c) = dense_union(&k, noise, fbar, &m, &union, &all);
                // Dense LU solves lose ~cond·ε; the identity itself is exact.
                let tol = 1e-9f64.max(c * 1e-16 * 50.0);
                let e1 = plan.estimate(&y1).unwrap();
                let e2 = plan.estimate(&all).unwrap();
                let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
                let relv = |a: f64, b: f64, v0: f64| (a - b).abs() / b.abs().max(1e-9 * v0);
                let v0 = plan.prior_variance().unwrap();
                let errs = [
                    rel(e1.mean, i1),
                    rel(e2.mean, i2),
                    rel(e2.mean, iu),
                    relv(e1.variance, v1, v0),
                    relv(e2.variance, v2, v0),
                    relv(e2.variance, vu, v0),
                ];
                for (j, &e) in errs.iter().enumerate() {
                    assert!(e <= tol, "{mname} n1={n1} n2={n2} ell={ell} kind={kind}: check {j} err {e:e} > {tol:e} (cond {c:e})");
                    worst = worst.max(e / tol * 1e-9);
                    worst_raw = worst_raw.max(e);
                    worst_cond = worst_cond.max(c);
                }
            }
        }
    }
    println!(
        "two-level identity: worst relative error {worst_raw:.2e} (cond(Q) up to {worst_cond:.1e}; normalised to a 1e-9 tolerance {worst:.2e})"
    );
}

#[test]
fn many_levels_equal_one_level_on_the_union() {
    let env = SgMixture::random(4, 6, (1.0, 10.0));
    let (mut worst_mean, mut worst_var): (f64, f64) = (0.0, 0.0);
    for (case, sizes) in [
        vec![5, 10, 40],
        vec![10, 5, 20, 12],
        vec![40, 10, 10, 30],
        vec![7, 7, 7],
    ]
    .iter()
    .enumerate()
    {
        let ell = [0.35, 0.7, 0.5, 1.0][case];
        let noise = 1e-5;
        let k = SeKernel::new(ell, 2.0).unwrap();
        let levels = levels_for(case % 3, sizes);
        for m in [SgMeasure::diffuse(0.8).unwrap(), glossy()] {
            let prior = GpPrior::new(k, ConstantMean::grey(0.1))
                .with_noise_variance(noise)
                .unwrap();
            let plan = BmcQuadrature::builder(prior, m.clone())
                .levels(levels.clone())
                .build()
                .unwrap();
            let mut xs = Vec::new();
            let mut v_prev = plan.prior_variance().unwrap();
            for (l, set) in levels.iter().enumerate() {
                xs.extend_from_slice(set.directions());
                let ys: Vec<f64> = xs.iter().map(|&d| env.value(d).z).collect();
                let e = plan.estimate(&ys).unwrap();
                let (iu, vu, c) = dense_union(&k, noise, 0.1, &m, &xs, &ys);
                worst_mean = worst_mean.max((e.mean - iu).abs() / iu.abs());
                worst_var = worst_var.max((e.variance - vu).abs() / vu.abs().max(1e-9 * v_prev));
                let tol = 1e-9f64.max(c * 5e-15);
                assert!(
                    (e.mean - iu).abs() <= tol * iu.abs(),
                    "L={} level {}: {} vs {iu}",
                    sizes.len(),
                    l + 1,
                    e.mean
                );
                assert!(
                    (e.variance - vu).abs() <= tol * vu.abs().max(1e-9 * v_prev),
                    "variance {} vs {vu}",
                    e.variance
                );
                assert!(
                    e.variance <= v_prev * (1.0 + 1e-12),
                    "variance grew at level {}",
                    l + 1
                );
                v_prev = e.variance;
            }
        }
    }
    println!("L = 3, 4 levels vs one level on the union: worst relative error mean {worst_mean:.2e}, variance {worst_var:.2e}");
}

#[test]
fn runtime_reuse_path_equals_constant_weights() {
    let env = SgMixture::random(8, 4, (1.0, 8.0));
    let mut worst: f64 = 0.0;
    for sizes in [
        vec![10, 10],
        vec![10, 30],
        vec![10, 70],
        vec![40, 40],
        vec![8, 8, 16],
    ] {
        for m in [SgMeasure::diffuse(1.0).unwrap(), glossy()] {
            let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(0.3));
            let levels = Sobol::new(HemisphereMap::Uniform).levels(&sizes).unwrap();
            let plan = BmcQuadrature::builder(prior, m.clone())
                .levels(levels)
                .build()
                .unwrap();
            let ys: Vec<DVec3> = plan.directions().iter().map(|&d| env.value(d)).collect();
            let mut state = ViewState::new(true);
            plan.begin_view(&m, &mut state).unwrap();
            for l in 1..=sizes.len() {
                if l > 1 {
                    plan.refine_view(&mut state).unwrap();
                }
                let n = plan.level_end(l);
                let a = plan.estimate_rgb(&ys[..n]).unwrap();
                let b = plan.estimate_view(&mut state, &ys[..n]).unwrap();
                let e = ((a.mean - b.mean) / a.mean).abs().max_element();
                // V_l is a difference V0 − |ẑ|²: compare on the scale of V0.
                let v0 = plan.prior_variance().unwrap();
                let ev = ((a.variance - b.variance) / v0).abs().max_element();
                worst = worst.max(e).max(ev);
                assert!(
                    e <= 1e-12 && ev <= 1e-10,
                    "sizes {sizes:?} level {l}: {e:e} {ev:e}"
                );
            }
            assert!(matches!(
                plan.refine_view(&mut state),
                Err(Error::LevelOutOfRange { .. })
            ));
        }
    }
    println!("reuse path vs constant weights: worst relative difference {worst:.2e}");
}

#[test]
fn variances_decrease_across_levels() {
    for m in [SgMeasure::diffuse(1.0).unwrap(), glossy()] {
        let prior = GpPrior::new(SeKernel::new(0.6, 1.0).unwrap(), ConstantMean::ZERO);
        let plan = BmcQuadrature::builder(prior, m)
            .levels(Fibonacci.levels(&[10, 30, 20]).unwrap())
            .build()
            .unwrap();
        let v0 = plan.prior_variance().unwrap();
        let (v1, v2, v3) = (
            plan.variance(1).unwrap(),
            plan.variance(2).unwrap(),
            plan.variance(3).unwrap(),
        );
        assert!(v3 <= v2 && v2 <= v1 && v1 <= v0, "{v0} {v1} {v2} {v3}");
        assert!(v1 < v0);
    }
}

#[test]
fn colour_entropy_hand_values() {
    assert!(ColorEntropy::contrast(&[DVec3::splat(0.7); 10]) < 1e-12);
    let mut one = vec![DVec3::ZERO; 10];
    one[4] = DVec3::new(5.0, 5.0, 5.0);
    assert!((ColorEntropy::contrast(&one) - 1.0).abs() < 1e-12);
    // Grey [1, 1, 2, 0]: p = (¼, ¼, ½, 0), H = ½ ln 4 + ½ ln 2 = 1.5 ln 2, C = 1 − 1.5 ln2 / ln 4 = 0.25.
    let v: Vec<DVec3> = [1.0, 1.0, 2.0, 0.0]
        .iter()
        .map(|&s| DVec3::splat(s))
        .collect();
    let c = ColorEntropy::contrast(&v);
    assert!((c - 0.25).abs() < 1e-12, "{c}");
    // Per-channel weighting by luminance × channel mean: only red varies.
    let v: Vec<DVec3> = [1.0, 1.0, 2.0, 0.0]
        .iter()
        .map(|&s| DVec3::new(s, 1.0, 1.0))
        .collect();
    let want = 0.2126 * 1.0 * 0.25 / (0.2126 + 0.7152 + 0.0722);
    assert!((ColorEntropy::contrast(&v) - want).abs() < 1e-12);
    // The refine decision flips at the threshold.
    let v: Vec<DVec3> = [1.0, 1.0, 2.0, 0.0]
        .iter()
        .map(|&s| DVec3::splat(s))
        .collect();
    let est = Estimate::new(DVec3::ONE, DVec3::ZERO);
    let info = adaptive_bmc::refine::LevelInfo {
        level: 1,
        values: &v,
        estimate: est,
        scaled_std: None,
    };
    assert!(ColorEntropy::new(0.2499).unwrap().should_refine(&info));
    assert!(!ColorEntropy::new(0.2501).unwrap().should_refine(&info));
    assert!(matches!(
        ColorEntropy::new(1.5),
        Err(Error::InvalidParameter {
            name: "threshold",
            ..
        })
    ));
    assert!(matches!(
        ColorEntropy::new(f64::NAN),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        SampleVariance::new(0.0),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        PosteriorStd::new(-1.0),
        Err(Error::InvalidParameter { .. })
    ));
}

#[test]
fn adaptive_qmc_equals_plain_qmc() {
    let env = SgMixture::random(2, 5, (2.0, 30.0));
    let m = SgMeasure::diffuse(1.0).unwrap();
    let levels = Sobol::new(HemisphereMap::Uniform)
        .levels(&[10, 30])
        .unwrap();
    let aqmc = QmcQuadrature::new(&m, levels).unwrap();
    let q40 = QmcQuadrature::new(
        &m,
        vec![Sobol::new(HemisphereMap::Uniform).generate(40).unwrap()],
    )
    .unwrap();
    let q10 = QmcQuadrature::new(
        &m,
        vec![Sobol::new(HemisphereMap::Uniform).generate(10).unwrap()],
    )
    .unwrap();
    let frame = Frame::from_normal(DVec3::new(0.3, -0.2, 0.93).normalize()).unwrap();
    let mut scratch = Vec::new();
    let refined = integrate_adaptive(
        &aqmc,
        &frame,
        |w| env.value(w),
        &adaptive_bmc::refine::Always,
        &mut scratch,
    )
    .unwrap();
    assert_eq!((refined.level, refined.evaluations), (2, 40));
    let plain = q40.integrate(&frame, |w| env.value(w)).unwrap();
    assert!((refined.estimate.mean - plain.mean).abs().max_element() < 1e-14);
    let not = integrate_adaptive(
        &aqmc,
        &frame,
        |w| env.value(w),
        &adaptive_bmc::refine::Never,
        &mut scratch,
    )
    .unwrap();
    let plain10 = q10.integrate(&frame, |w| env.value(w)).unwrap();
    assert_eq!((not.level, not.evaluations), (1, 10));
    assert!((not.estimate.mean - plain10.mean).abs().max_element() < 1e-14);
}

#[test]
fn posterior_std_criterion_depends_on_the_data() {
    let m = SgMeasure::diffuse(1.0).unwrap();
    let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::grey(1.0));
    let plan = BmcQuadrature::builder(prior, m)
        .levels(
            Sobol::new(HemisphereMap::Uniform)
                .levels(&[10, 10])
                .unwrap(),
        )
        .build()
        .unwrap();
    let smooth = |w: DVec3| DVec3::splat(1.0 + 0.05 * w.z);
    let spiky = |w: DVec3| DVec3::splat(1.0 + 10.0 * (25.0 * w.x + 17.0 * w.y).sin().powi(2));
    let c = PosteriorStd::new(0.05).unwrap();
    let mut s = Vec::new();
    let a = integrate_adaptive(&plan, &Frame::default(), smooth, &c, &mut s).unwrap();
    let b = integrate_adaptive(&plan, &Frame::default(), spiky, &c, &mut s).unwrap();
    let lv = |f: &dyn Fn(DVec3) -> DVec3| {
        let y: Vec<DVec3> = plan.directions()[..10].iter().map(|&d| f(d)).collect();
        plan.scaled_std_dev(&y).unwrap()
    };
    assert!(lv(&spiky).x > 10.0 * lv(&smooth).x);
    assert_eq!(a.level, 1, "smooth data should not refine");
    assert_eq!(b.level, 2, "spiky data should refine");
}

#[test]
fn view_state_misuse_is_a_typed_error() {
    let prior = GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::ZERO);
    let plan = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .levels(Sobol::new(HemisphereMap::Uniform).levels(&[4, 4]).unwrap())
        .build()
        .unwrap();
    let mut st = ViewState::new(false);
    assert!(matches!(
        plan.refine_view(&mut st),
        Err(Error::Missing { .. })
    ));
    assert!(matches!(
        plan.estimate_view(&mut st, &[DVec3::ONE; 4]),
        Err(Error::Missing { .. })
    ));
    plan.begin_view(&glossy(), &mut st).unwrap();
    // A state begun by another plan is refused, not misread.
    let other = BmcQuadrature::builder(
        GpPrior::new(SeKernel::new(0.5, 1.0).unwrap(), ConstantMean::ZERO),
        SgMeasure::diffuse(1.0).unwrap(),
    )
    .levels(Sobol::new(HemisphereMap::Uniform).levels(&[8, 8]).unwrap())
    .build()
    .unwrap();
    assert!(matches!(
        other.refine_view(&mut st),
        Err(Error::PlanMismatch { .. })
    ));
    assert!(matches!(
        other.estimate_view(&mut st, &[DVec3::ONE; 8]),
        Err(Error::PlanMismatch { .. })
    ));
    assert!(matches!(
        plan.estimate_view(&mut st, &[DVec3::ONE; 8]),
        Err(Error::LengthMismatch {
            expected: 4,
            found: 8,
            ..
        })
    ));
}

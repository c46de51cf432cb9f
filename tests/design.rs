//! Sample-set design: gradients, shipped tables, and the variance reductions they promise.

use adaptive_bmc::design::*;
use adaptive_bmc::prelude::*;
use glam::DVec3;

fn prior(l: f64) -> GpPrior<SeKernel, ConstantMean> {
    GpPrior::new(SeKernel::new(l, 1.0).unwrap(), ConstantMean::ZERO)
}

/// Worst relative error of the tangent gradient against central differences along geodesics.
fn gradient_error(obj: &DesignObjective, pts: &[DVec3]) -> f64 {
    let (_, g) = obj.variance_and_gradient(pts).unwrap();
    let gnorm = g.iter().map(|v| v.length()).fold(0.0, f64::max);
    let mut worst = 0.0f64;
    for i in 0..pts.len() {
        let x = pts[i];
        let t1 = x.cross(DVec3::new(0.3, -0.4, 0.87)).normalize();
        let t2 = x.cross(t1);
        for t in [t1, t2] {
            let h = 1e-5f64;
            let mut p = pts.to_vec();
            p[i] = x * h.cos() + t * h.sin();
            let vp = obj.variance(&p).unwrap();
            p[i] = x * h.cos() - t * h.sin();
            let vm = obj.variance(&p).unwrap();
            let fd = (vp - vm) / (2.0 * h);
            worst = worst.max((fd - g[i].dot(t)).abs() / gnorm);
        }
        // The gradient is tangent.
        assert!(g[i].dot(x).abs() <= 1e-12 * gnorm);
    }
    worst
}

#[test]
fn gradients_match_finite_differences() {
    let glossy = SgMeasure::glossy(
        SphericalGaussian::new(DVec3::new(0.5, 0.1, 0.86).normalize(), 12.0, 2.0).unwrap(),
    );
    let sum = SgMeasure::diffuse(0.5).unwrap().plus(&SgMeasure::lobe(
        SphericalGaussian::new(DVec3::new(-0.3, 0.6, 0.74).normalize(), 40.0, 1.0).unwrap(),
    ));
    let pts = UniformRandom::new(HemisphereMap::Uniform, 3)
        .generate(12)
        .unwrap()
        .directions()
        .to_vec();
    for (name, measure) in [
        ("diffuse", SgMeasure::diffuse(1.0).unwrap()),
        ("glossy", glossy),
        ("diffuse+lobe", sum),
    ] {
        for l in [0.25, 0.5] {
            let obj = DesignObjective::new(&prior(l), &measure);
            let e = gradient_error(&obj, &pts);
            println!("{name} l={l}: worst relative gradient error {e:.2e}");
            assert!(e <= 1e-6, "{name} l={l}: {e:e}");
            // With fixed points (level 2 given level 1).
            let obj2 = obj.clone().with_fixed(&pts[..5]);
            let e2 = gradient_error(&obj2, &pts[5..]);
            assert!(e2 <= 1e-6, "{name} l={l} fixed: {e2:e}");
            // The embedding gradient, directly.
            for &x in &pts[..3] {
                let g = obj.embedding_gradient(x);
                let t = x.cross(DVec3::Z).normalize();
                let h = 1e-5f64;
                let fd = (obj.embedding(x * h.cos() + t * h.sin())
                    - obj.embedding(x * h.cos() - t * h.sin()))
                    / (2.0 * h);
                assert!((fd - g.dot(t)).abs() <= 1e-6 * g.length().max(1e-3 * obj.embedding(x)));
            }
        }
    }
}

#[test]
fn posterior_variance_matches_the_quadrature_plan() {
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let p = prior(0.35);
    let set = Fibonacci.generate(24).unwrap();
    let plan = BmcQuadrature::builder(p.clone(), measure.clone())
        .level(set.clone())
        .build()
        .unwrap();
    let v = posterior_variance(set.directions(), &p, &measure).unwrap();
    let vp = plan.variance(1).unwrap();
    assert!(
        (v - vp).abs() <= 1e-12 * plan.prior_variance().unwrap(),
        "{v} vs {vp}"
    );
    let (vg, g) = posterior_variance_gradient(set.directions(), &p, &measure).unwrap();
    assert_eq!(vg, v);
    assert_eq!(g.len(), 24);
}

#[test]
fn shipped_tables_load_and_are_valid() {
    let tables = shipped_tables();
    assert_eq!(tables.len(), SHIPPED_LENGTH_SCALES.len());
    for t in tables {
        assert_eq!(t.measure, "diffuse");
        for n in [10, 20, 30, 40, 70, 80] {
            let s = t
                .set(n)
                .unwrap_or_else(|| panic!("l={} n={n} missing", t.length_scale));
            assert_eq!(s.directions.len(), n);
        }
        let all = t
            .sets
            .iter()
            .map(|s| &s.directions)
            .chain(t.pairs.iter().flat_map(|p| [&p.greedy, &p.joint]));
        for dirs in all {
            for w in dirs {
                assert!((w.length() - 1.0).abs() <= 1e-12, "{w:?}");
                assert!(w.z >= 0.0, "{w:?}");
            }
            PointSet::from_directions(dirs.clone(), SampleDensity::Unknown).unwrap();
        }
        // Stored variances are what the objective gives.
        let obj = TableSpec::shipped(t.length_scale).objective().unwrap();
        for s in &t.sets {
            let v = obj.variance(&s.directions).unwrap();
            assert!((v - s.variance).abs() <= 1e-12 * obj.prior_variance());
        }
    }
    let opt = Optimized::diffuse(0.35).unwrap();
    assert_eq!(opt.name(), "optimized");
    assert!(!opt.is_nested());
    assert!(opt.generate(33).is_err());
    assert!(Optimized::diffuse(0.3).is_err());
    assert_eq!(Optimized::diffuse_nearest(0.3).table().length_scale, 0.35);
}

#[test]
fn optimised_sets_beat_sobol_and_fibonacci() {
    let measure = SgMeasure::diffuse(1.0).unwrap();
    for &l in &SHIPPED_LENGTH_SCALES {
        let p = prior(l);
        let opt = Optimized::diffuse(l).unwrap();
        let v0 = DesignObjective::new(&p, &measure).prior_variance();
        println!("l = {l}: V/V0");
        println!(
            "{:>4} {:>12} {:>12} {:>12} {:>12}",
            "n", "Sobol", "Owen-Sobol", "Fibonacci", "optimised"
        );
        for n in [10, 20, 40, 80] {
            let v = |s: PointSet| posterior_variance(s.directions(), &p, &measure).unwrap() / v0;
            let vs = v(Sobol::new(HemisphereMap::Uniform).generate(n).unwrap());
            let vo = v(Sobol::owen(HemisphereMap::Uniform, 7).generate(n).unwrap());
            let vf = v(Fibonacci.generate(n).unwrap());
            let vx = v(opt.generate(n).unwrap());
            println!("{n:>4} {vs:>12.4e} {vo:>12.4e} {vf:>12.4e} {vx:>12.4e}");
            assert!(vx < vs && vx < vo && vx < vf, "l={l} n={n}");
        }
    }
}

#[test]
fn designed_level_two_beats_pi_rotation() {
    let measure = SgMeasure::diffuse(1.0).unwrap();
    for &l in &SHIPPED_LENGTH_SCALES {
        let p = prior(l);
        let opt = Optimized::diffuse(l).unwrap();
        let v0 = DesignObjective::new(&p, &measure).prior_variance();
        println!("l = {l}: two-level V/V0");
        println!(
            "{:>7} {:>12} {:>12} {:>12} {:>12} {:>12}",
            "n1+n2", "SF π-rot", "opt π-rot", "opt best-α", "greedy", "joint"
        );
        for (n1, n2) in [(10, 10), (10, 30), (10, 70), (40, 40)] {
            let v2 = |[a, b]: [PointSet; 2]| {
                posterior_variance(a.concat(&b).unwrap().directions(), &p, &measure).unwrap() / v0
            };
            let sf = Fibonacci.levels(&[n1, n2]).unwrap();
            let vsf = v2([sf[0].clone(), sf[1].clone()]);
            let [pi, rot, gr, jo] = [
                Level2Method::PiRotated,
                Level2Method::BestRotation,
                Level2Method::Greedy,
                Level2Method::Joint,
            ]
            .map(|m| v2(opt.level_pair(n1, n2, m).unwrap()));
            println!(
                "{:>7} {vsf:>12.4e} {pi:>12.4e} {rot:>12.4e} {gr:>12.4e} {jo:>12.4e}",
                format!("{n1}+{n2}")
            );
            assert!(rot <= pi * (1.0 + 1e-12), "l={l} {n1}+{n2}");
            // Pure greedy placement is myopic: it beats the π-rotated optimised set only when
            // level 2 is small (10+10); for larger level 2 it is worse (printed above).
            if n2 == 10 {
                assert!(gr < pi, "greedy l={l} {n1}+{n2}");
            }
            assert!(jo < pi && jo <= gr, "joint l={l} {n1}+{n2}");
        }
    }
}

#[test]
fn greedy_is_nested_and_consistent() {
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let p = prior(0.35);
    let g = Greedy::new(&p, &measure).with_candidates(1024);
    assert!(g.is_nested());
    assert_eq!(g.name(), "greedy");
    let a = g.generate(15).unwrap();
    let b = g.generate(25).unwrap();
    assert_eq!(a.directions(), &b.directions()[..15]);
    let levels = g.levels(&[10, 15]).unwrap();
    assert_eq!(levels[1].directions(), &b.directions()[10..]);
    // Incremental variances agree with a fresh computation.
    let obj = DesignObjective::new(&p, &measure);
    let (dirs, vs) = greedy_extend(&obj, 25, &fibonacci_candidates(1024).unwrap()).unwrap();
    for k in [0, 9, 24] {
        let v = obj.variance(&dirs[..=k]).unwrap();
        assert!(
            (v - vs[k]).abs() <= 1e-10 * obj.prior_variance(),
            "{k}: {v} vs {}",
            vs[k]
        );
    }
    // Continuing fixed points: greedy level 2 of the shipped 10-point set.
    let x1 = Optimized::diffuse(0.35).unwrap().generate(10).unwrap();
    let obj2 = obj.clone().with_fixed(x1.directions());
    let (d2, v2) = greedy_extend(&obj2, 5, &fibonacci_candidates(1024).unwrap()).unwrap();
    let mut all = x1.directions().to_vec();
    all.extend_from_slice(&d2);
    assert!((obj.variance(&all).unwrap() - v2[4]).abs() <= 1e-10 * obj.prior_variance());
}

#[test]
fn three_levels_by_design() {
    let measure = SgMeasure::diffuse(1.0).unwrap();
    let obj = DesignObjective::new(&prior(0.35), &measure);
    let first = OptimizeOptions {
        starts: vec![Start::Fibonacci],
        max_iterations: 100,
        ..OptimizeOptions::default()
    };
    let (levels, vs) =
        design_levels(&obj, &[6, 6, 6], &first, &LevelStrategy::Greedy(512)).unwrap();
    assert_eq!(levels.iter().map(Vec::len).collect::<Vec<_>>(), [6, 6, 6]);
    assert!(vs[0] > vs[1] && vs[1] > vs[2]);
    let joint = LevelStrategy::Joint(OptimizeOptions {
        starts: vec![],
        max_iterations: 60,
        ..OptimizeOptions::default()
    });
    let (_, vj) = design_levels(&obj, &[6, 6], &first, &joint).unwrap();
    assert!(vj[1] <= vs[1] * (1.0 + 1e-12));
}

#[test]
fn shipped_small_cases_regenerate_bit_for_bit() {
    // The rest: `cargo run --release --example generate_sets -- --check`.
    let shipped = Optimized::diffuse(0.35).unwrap().table();
    let fresh = TableSpec::shipped(0.35)
        .restricted(&[10], &[(10, 10)])
        .generate(|_| {})
        .unwrap();
    assert_eq!(fresh.set(10), shipped.set(10));
    assert_eq!(fresh.pair(10, 10), shipped.pair(10, 10));
    assert_eq!(fresh.params, shipped.params);
}

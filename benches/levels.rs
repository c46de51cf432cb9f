//! Adaptive BMC per shading point (issue: adaptive BMC): the level-2 update with the reuse of
//! level 1 versus rebuilding one-level BMC on the union from scratch, for a view-dependent
//! (glossy) measure; and the constant-weight two-level path versus the QMC mean over the same
//! samples (view-independent, diffuse). Run: `cargo bench --bench levels`.

use adaptive_bmc::prelude::*;
use criterion::{criterion_group, criterion_main, Criterion};
use glam::DVec3;
use std::hint::black_box;
use std::time::Duration;

mod support;
use support::{glossy, LevelPair};

fn bench_reuse(c: &mut Criterion) {
    let mut group = c.benchmark_group("level2_view_dependent");
    group
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500));
    for (n1, n2) in [(10, 10), (10, 30), (10, 70), (40, 40)] {
        let LevelPair { two, one, ys } = LevelPair::new(n1, n2);
        let m = glossy(3);
        // Reuse: level 1 already done at this shading point; time the level-2 update only.
        let mut base = ViewState::new(false);
        two.begin_view(&m, &mut base).unwrap();
        let _ = two.estimate_view(&mut base, &ys[..n1]).unwrap();
        group.bench_function(format!("reuse_{n1}+{n2}"), |b| {
            let mut st = base.clone();
            b.iter(|| {
                st.clone_from(&base);
                two.refine_view(&mut st).unwrap();
                black_box(two.estimate_view(&mut st, black_box(&ys)).unwrap())
            })
        });
        group.bench_function(format!("rebuild_union_{n1}+{n2}"), |b| {
            let mut st = ViewState::new(false);
            b.iter(|| {
                one.begin_view(black_box(&m), &mut st).unwrap();
                black_box(one.estimate_view(&mut st, black_box(&ys)).unwrap())
            })
        });
    }
    group.finish();
}

fn bench_constant(c: &mut Criterion) {
    let mut group = c.benchmark_group("level2_constant_weights");
    group
        .measurement_time(Duration::from_secs(2))
        .warm_up_time(Duration::from_millis(500));
    let env = SgMixture::random(1, 6, (2.0, 20.0));
    for (n1, n2) in [(10, 10), (10, 30), (10, 70), (40, 40)] {
        let measure = SgMeasure::diffuse(1.0).unwrap();
        let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.3));
        let levels = Sobol::new(HemisphereMap::Uniform)
            .levels(&[n1, n2])
            .unwrap();
        let bmc = BmcQuadrature::builder(prior, measure.clone())
            .levels(levels.clone())
            .build()
            .unwrap();
        let qmc = QmcQuadrature::new(&measure, levels).unwrap();
        let ys: Vec<DVec3> = bmc.directions().iter().map(|&d| env.value(d)).collect();
        group.bench_function(format!("bmc_{n1}+{n2}"), |b| {
            b.iter(|| black_box(bmc.estimate_rgb(black_box(&ys)).unwrap()))
        });
        group.bench_function(format!("qmc_{n1}+{n2}"), |b| {
            b.iter(|| black_box(qmc.estimate_rgb(black_box(&ys)).unwrap()))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_reuse, bench_constant);
criterion_main!(benches);

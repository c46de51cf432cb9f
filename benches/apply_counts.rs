//! Deterministic companion of `benches/apply.rs` for instruction counts: the same plans, map and
//! shading points, each apply path in its own `#[inline(never)]` function that shades all 256
//! points once, after a warm-up pass (tables and caches filled). Run under callgrind:
//!
//! ```text
//! cargo bench --bench apply_counts --no-run
//! valgrind --tool=callgrind --toggle-collect=apply_counts::run_qmc_mean \
//!     --toggle-collect=apply_counts::run_bmc_diffuse_fused … \
//!     target/release/deps/apply_counts-<hash> 40
//! callgrind_annotate --inclusive=yes callgrind.out.<pid> | grep 'apply_counts::run_'
//! ```
//!
//! Name each `run_*` function exactly: a wildcard also matches the closures inside them
//! (`run_…::{{closure}}`) and switches collection off there.
//!
//! Each `run_*` inclusive count / 256 is the instructions per shading point, lookups included;
//! ratios to `run_qmc_mean` are the machine-independent version of `benches/apply.rs`. Without
//! valgrind it just runs (a smoke test of the paths).

use std::hint::black_box;
use std::sync::Arc;

use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::{Always, Never};
use glam::{DVec3, Vec3};

mod support;
use support::{
    frames32, glossy, phong_plan, points32, shading_points, two_level_diffuse, Diffuse, LatLong,
    LevelPair,
};

struct Setup {
    map: LatLong,
    frames: Vec<[Vec3; 3]>,
    points32: Vec<(Vec3, Vec3)>,
    dirs32: Vec<Vec3>,
    qmc_w: Vec<f32>,
    bmc: Arc<BmcQuadrature>,
    tab: GlossyPlan,
    otf: GlossyPlan,
    otf2: GlossyPlan,
}

#[inline(never)]
fn run_qmc_mean(s: &Setup) -> Vec3 {
    let mut total = Vec3::ZERO;
    for &[t, bt, nn] in &s.frames {
        let mut acc = Vec3::ZERO;
        for (d, &w) in s.dirs32.iter().zip(&s.qmc_w) {
            acc += w * s.map.lookup(t * d.x + bt * d.y + nn * d.z);
        }
        total += black_box(acc);
    }
    total
}

#[inline(never)]
fn run_bmc_diffuse_two_pass(s: &Setup, values: &mut Vec<Vec3>) -> Vec3 {
    diffuse_two_pass(s, values)
}

/// Fills the values, then `estimate_rgb_f32`, at every shading point (the warm-up calls it
/// directly, outside the toggled `run_*` functions).
fn diffuse_two_pass(s: &Setup, values: &mut Vec<Vec3>) -> Vec3 {
    let mut total = Vec3::ZERO;
    for &[t, bt, nn] in &s.frames {
        values.clear();
        values.extend(
            s.dirs32
                .iter()
                .map(|d| s.map.lookup(t * d.x + bt * d.y + nn * d.z)),
        );
        total += black_box(s.bmc.estimate_rgb_f32(values).unwrap().mean);
    }
    total
}

#[inline(never)]
fn run_bmc_diffuse_fused(s: &Setup) -> Vec3 {
    let mut total = Vec3::ZERO;
    for &f in &s.frames {
        total += black_box(
            s.bmc
                .integrate_rgb_f32(1, f, |d| s.map.lookup(d))
                .unwrap()
                .mean,
        );
    }
    total
}

#[inline(never)]
fn shade_glossy(plan: &GlossyPlan, s: &Setup, refine: bool, scratch: &mut GlossyScratch) -> Vec3 {
    let mut total = Vec3::ZERO;
    for &(nn, wo) in &s.points32 {
        let r = if refine {
            plan.render_f32(nn, wo, |d| s.map.lookup(d), &Always, scratch)
        } else {
            plan.render_f32(nn, wo, |d| s.map.lookup(d), &Never, scratch)
        };
        total += black_box(r.unwrap().estimate.mean);
    }
    total
}

#[inline(never)]
fn run_glossy_tabulated(s: &Setup, scratch: &mut GlossyScratch) -> Vec3 {
    shade_glossy(&s.tab, s, false, scratch)
}

#[inline(never)]
fn run_glossy_on_the_fly(s: &Setup, scratch: &mut GlossyScratch) -> Vec3 {
    shade_glossy(&s.otf, s, false, scratch)
}

#[inline(never)]
fn run_glossy_on_the_fly_level2(s: &Setup, scratch: &mut GlossyScratch) -> Vec3 {
    shade_glossy(&s.otf2, s, true, scratch)
}

fn setup(n: usize) -> Setup {
    let points = shading_points();
    let Diffuse {
        qmc_w, bmc, dirs32, ..
    } = Diffuse::new(n);
    let tab = phong_plan(bmc.clone(), GlossyMode::Tabulated);
    let otf = phong_plan(bmc.clone(), GlossyMode::OnTheFly);
    let otf2 = phong_plan(two_level_diffuse(n / 2, n / 2), GlossyMode::OnTheFly);
    Setup {
        map: LatLong::synthetic(),
        frames: frames32(&points),
        points32: points32(&points),
        dirs32,
        qmc_w,
        bmc,
        tab,
        otf,
        otf2,
    }
}

/// One shading point's level-2 update with the reuse of level 1 (as `benches/levels.rs`).
#[inline(never)]
fn run_level2_reuse(
    two: &BmcQuadrature,
    base: &ViewState,
    st: &mut ViewState,
    ys: &[DVec3],
) -> DVec3 {
    let mut total = DVec3::ZERO;
    for _ in 0..64 {
        st.clone_from(base);
        two.refine_view(st).unwrap();
        total += black_box(two.estimate_view(st, ys).unwrap().mean);
    }
    total
}

/// One-level BMC rebuilt on the union for the same shading point.
#[inline(never)]
fn run_level2_rebuild(
    one: &BmcQuadrature,
    m: &SgMeasure,
    st: &mut ViewState,
    ys: &[DVec3],
) -> DVec3 {
    let mut total = DVec3::ZERO;
    for _ in 0..64 {
        one.begin_view(m, st).unwrap();
        total += black_box(one.estimate_view(st, ys).unwrap().mean);
    }
    total
}

/// `levels N1 N2`: the level-2 reuse against the rebuild on the union, 64 times each, for the
/// glossy measure of `benches/levels.rs`.
fn levels(n1: usize, n2: usize) {
    let m = glossy(3);
    let LevelPair { two, one, ys } = LevelPair::new(n1, n2);
    let mut base = ViewState::new(false);
    two.begin_view(&m, &mut base).unwrap();
    let _ = two.estimate_view(&mut base, &ys[..n1]).unwrap();
    let mut st = base.clone();
    let mut st1 = ViewState::new(false);
    // Warm-up (fast-route cells), then the counted runs.
    one.begin_view(&m, &mut st1).unwrap();
    let mut sum = one.estimate_view(&mut st1, &ys).unwrap().mean * 0.0;
    sum += run_level2_reuse(&two, &base, &mut st, &ys);
    sum += run_level2_rebuild(&one, &m, &mut st1, &ys);
    println!("levels {n1}+{n2}: checksum {sum:?}");
}

fn main() {
    // `cargo bench` passes `--bench`; the first numeric argument is n (default 40), or
    // `levels N1 N2`.
    let args: Vec<String> = std::env::args().skip(1).collect();
    let nums: Vec<usize> = args.iter().filter_map(|a| a.parse().ok()).collect();
    if args.iter().any(|a| a == "levels") && nums.len() >= 2 {
        levels(nums[0], nums[1]);
        return;
    }
    let n = nums.first().copied().unwrap_or(40);
    let s = setup(n);
    let mut scratch = GlossyScratch::new();
    let mut values = Vec::with_capacity(n);
    // Warm-up: fill the glossy table, the fast-route cells and every scratch buffer.
    let mut sum = Vec3::ZERO;
    for _ in 0..2 {
        sum += diffuse_two_pass(&s, &mut values)
            + shade_glossy(&s.tab, &s, false, &mut scratch)
            + shade_glossy(&s.otf, &s, false, &mut scratch)
            + shade_glossy(&s.otf2, &s, true, &mut scratch);
    }
    // The measured passes (each `run_*` once).
    sum += run_qmc_mean(&s);
    sum += run_bmc_diffuse_two_pass(&s, &mut values);
    sum += run_bmc_diffuse_fused(&s);
    sum += run_glossy_tabulated(&s, &mut scratch);
    sum += run_glossy_on_the_fly(&s, &mut scratch);
    sum += run_glossy_on_the_fly_level2(&s, &mut scratch);
    println!("n = {n}: checksum {sum:?}");
}

//! Deterministic companion of `benches/apply.rs` for instruction counts: the same plans, map and
//! shading points, each apply path in its own `#[inline(never)]` function that shades all 256
//! points once, after a warm-up pass (tables and caches filled). Run under callgrind:
//!
//! ```text
//! cargo bench --bench apply_counts --no-run
//! valgrind --tool=callgrind --toggle-collect='apply_counts::run_*' \
//!     target/release/deps/apply_counts-<hash> 40
//! callgrind_annotate --inclusive=yes callgrind.out.<pid> | grep run_
//! ```
//!
//! Each `run_*` inclusive count / 256 is the instructions per shading point, lookups included;
//! ratios to `run_qmc_mean` are the machine-independent version of `benches/apply.rs`. Without
//! valgrind it just runs (a smoke test of the paths).

use std::hint::black_box;
use std::sync::Arc;

use adaptive_bmc::prelude::*;
use adaptive_bmc::refine::{Always, Never};
use glam::{DVec3, Vec3};
use rand::{Rng, SeedableRng};

struct LatLong {
    w: usize,
    h: usize,
    texels: Vec<Vec3>,
}

impl LatLong {
    fn synthetic(w: usize, h: usize) -> Self {
        let env = SgMixture::random(42, 12, (2.0, 60.0));
        let mut texels = Vec::with_capacity(w * h);
        for j in 0..h {
            let theta = (j as f64 + 0.5) / h as f64 * std::f64::consts::PI;
            for i in 0..w {
                let phi =
                    (i as f64 + 0.5) / w as f64 * std::f64::consts::TAU - std::f64::consts::PI;
                let d = DVec3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                );
                texels.push(env.value(d).as_vec3());
            }
        }
        Self { w, h, texels }
    }

    #[inline]
    fn lookup(&self, d: Vec3) -> Vec3 {
        let u = (d.y.atan2(d.x) * std::f32::consts::FRAC_1_PI * 0.5 + 0.5) * self.w as f32 - 0.5;
        let v = d.z.clamp(-1.0, 1.0).acos() * std::f32::consts::FRAC_1_PI * self.h as f32 - 0.5;
        let (x0, y0) = (u.floor(), v.floor());
        let (fx, fy) = (u - x0, v - y0);
        let xi = |x: f32| (x as isize).rem_euclid(self.w as isize) as usize;
        let yi = |y: f32| (y as isize).clamp(0, self.h as isize - 1) as usize;
        let (xa, xb, ya, yb) = (xi(x0), xi(x0 + 1.0), yi(y0), yi(y0 + 1.0));
        let t = |x: usize, y: usize| self.texels[y * self.w + x];
        let top = t(xa, ya) * (1.0 - fx) + t(xb, ya) * fx;
        let bot = t(xa, yb) * (1.0 - fx) + t(xb, yb) * fx;
        top * (1.0 - fy) + bot * fy
    }
}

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
    let map = LatLong::synthetic(512, 256);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let points: Vec<(DVec3, DVec3)> = (0..256)
        .map(|_| {
            let n = DVec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize();
            let f = Frame::from_normal(n).unwrap();
            let c: f64 = rng.random_range(0.05..1.0);
            let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let s = (1.0 - c * c).sqrt();
            (n, f.to_world(DVec3::new(s * phi.cos(), s * phi.sin(), c)))
        })
        .collect();
    let points32 = points
        .iter()
        .map(|(n, v)| (n.as_vec3(), v.as_vec3()))
        .collect();
    let frames = points
        .iter()
        .map(|(nn, _)| {
            let f = Frame::from_normal(*nn).unwrap();
            [
                f.tangent().as_vec3(),
                f.bitangent().as_vec3(),
                f.normal().as_vec3(),
            ]
        })
        .collect();
    let set = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
    let diffuse = SgMeasure::diffuse(1.0).unwrap();
    let qmc = QmcQuadrature::new(&diffuse, vec![set.clone()]).unwrap();
    let qmc_w = qmc.weights(1).unwrap().iter().map(|&w| w as f32).collect();
    let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.0));
    let bmc = Arc::new(
        BmcQuadrature::builder(prior.clone(), diffuse.clone())
            .level(set)
            .with_variance(false)
            .build()
            .unwrap(),
    );
    let dirs32 = bmc.directions().iter().map(|d| d.as_vec3()).collect();
    let phong: Arc<dyn ViewMeasure> = Arc::new(PhongLobe::new(100.0, 1.0).unwrap());
    let tab = GlossyPlan::builder(bmc.clone(), phong.clone())
        .build()
        .unwrap();
    let otf = GlossyPlan::builder(bmc.clone(), phong.clone())
        .mode(GlossyMode::OnTheFly)
        .build()
        .unwrap();
    let bmc2 = Arc::new(
        BmcQuadrature::builder(prior, diffuse)
            .levels(
                Sobol::new(HemisphereMap::Cosine)
                    .levels(&[n / 2, n / 2])
                    .unwrap(),
            )
            .with_variance(false)
            .build()
            .unwrap(),
    );
    let otf2 = GlossyPlan::builder(bmc2, phong)
        .mode(GlossyMode::OnTheFly)
        .build()
        .unwrap();
    Setup {
        map,
        frames,
        points32,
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
    let t: f64 = 0.2 + 0.6 * ((3 * 37 % 101) as f64 / 101.0);
    let axis = DVec3::new(t.sin(), 0.0, t.cos());
    let m =
        SgMeasure::glossy(SphericalGaussian::new(axis, 40.0, 1.0).unwrap()).with_route(Route::Fast);
    let env = SgMixture::random(1, 6, (2.0, 20.0));
    let prior = GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.3));
    let levels = Sobol::new(HemisphereMap::Uniform)
        .levels(&[n1, n2])
        .unwrap();
    let two = BmcQuadrature::builder(prior.clone(), SgMeasure::diffuse(1.0).unwrap())
        .levels(levels.clone())
        .with_variance(false)
        .build()
        .unwrap();
    let union = levels[0].concat(&levels[1]).unwrap();
    let one = BmcQuadrature::builder(prior, SgMeasure::diffuse(1.0).unwrap())
        .level(union)
        .with_variance(false)
        .build()
        .unwrap();
    let ys: Vec<DVec3> = two.directions().iter().map(|&d| env.value(d)).collect();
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
        sum += warm_diffuse(&s, &mut values)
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

/// The warm-up diffuse pass (not toggled: its name does not start with `run_`).
fn warm_diffuse(s: &Setup, values: &mut Vec<Vec3>) -> Vec3 {
    let mut total = Vec3::ZERO;
    for &[t, bt, nn] in &s.frames {
        values.clear();
        values.extend(
            s.dirs32
                .iter()
                .map(|d| s.map.lookup(t * d.x + bt * d.y + nn * d.z)),
        );
        total += s.bmc.estimate_rgb_f32(values).unwrap().mean;
    }
    total
}

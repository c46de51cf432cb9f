//! The setup the benches share: a synthetic lat-long map with bilinear lookup, 256 random shading
//! points, the diffuse plans of one sample set, and the two-level versus union pair of the
//! level-2 benches. Each bench uses a part of it, hence the `dead_code` allowance.
#![allow(dead_code)]

use std::sync::Arc;

use adaptive_bmc::prelude::*;
use glam::{DVec3, Vec3};
use rand::{Rng, SeedableRng};

/// A lat-long RGB f32 environment map with bilinear lookup.
pub struct LatLong {
    w: usize,
    h: usize,
    texels: Vec<Vec3>,
}

impl LatLong {
    /// The 512×256 map of a fixed random SG mixture (12 lobes, sharpness 2…60).
    pub fn synthetic() -> Self {
        let (w, h) = (512, 256);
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

    /// Bilinear lookup in f32 (a renderer's texture fetch). Always inlined, so that every apply
    /// path (QMC's loop, the fused BMC loops) pays the same for it.
    #[inline(always)]
    pub fn lookup(&self, d: Vec3) -> Vec3 {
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

    /// [`lookup`](Self::lookup) for the library's f64 paths.
    #[inline]
    pub fn lookup64(&self, d: DVec3) -> DVec3 {
        self.lookup(d.as_vec3()).as_dvec3()
    }
}

/// 256 random shading points `(normal, view)` (fixed seed; views in the normal's hemisphere,
/// `cos θ ∈ [0.05, 1)`).
pub fn shading_points() -> Vec<(DVec3, DVec3)> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    (0..256)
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
        .collect()
}

/// The points in f32.
pub fn points32(points: &[(DVec3, DVec3)]) -> Vec<(Vec3, Vec3)> {
    points
        .iter()
        .map(|(n, v)| (n.as_vec3(), v.as_vec3()))
        .collect()
}

/// The shading frames of the points' normals, as f32 `[tangent, bitangent, normal]`.
pub fn frames32(points: &[(DVec3, DVec3)]) -> Vec<[Vec3; 3]> {
    points
        .iter()
        .map(|(nn, _)| {
            let f = Frame::from_normal(*nn).unwrap();
            [
                f.tangent().as_vec3(),
                f.bitangent().as_vec3(),
                f.normal().as_vec3(),
            ]
        })
        .collect()
}

/// The prior of the apply benches: SE kernel ℓ = 0.4, σf = 1, zero mean.
pub fn prior() -> GpPrior<SeKernel, ConstantMean> {
    GpPrior::new(SeKernel::new(0.4, 1.0).unwrap(), ConstantMean::grey(0.0))
}

/// The diffuse plans on one cosine-distributed Sobol set of `n` points.
pub struct Diffuse {
    /// QMC on the set.
    pub qmc: QmcQuadrature,
    /// Its weights in f32.
    pub qmc_w: Vec<f32>,
    /// One-level BMC on the set (no variances).
    pub bmc: Arc<BmcQuadrature>,
    /// The set's directions in f32.
    pub dirs32: Vec<Vec3>,
}

impl Diffuse {
    /// The plans for `n` points.
    pub fn new(n: usize) -> Self {
        let set = Sobol::new(HemisphereMap::Cosine).generate(n).unwrap();
        let diffuse = SgMeasure::diffuse(1.0).unwrap();
        let qmc = QmcQuadrature::new(&diffuse, vec![set.clone()]).unwrap();
        let qmc_w = qmc.weights(1).unwrap().iter().map(|&w| w as f32).collect();
        let bmc = Arc::new(
            BmcQuadrature::builder(prior(), diffuse)
                .level(set)
                .with_variance(false)
                .build()
                .unwrap(),
        );
        let dirs32 = bmc.directions().iter().map(|d| d.as_vec3()).collect();
        Self {
            qmc,
            qmc_w,
            bmc,
            dirs32,
        }
    }
}

/// Two-level diffuse BMC on cosine Sobol levels `n1 + n2` (no variances).
pub fn two_level_diffuse(n1: usize, n2: usize) -> Arc<BmcQuadrature> {
    Arc::new(
        BmcQuadrature::builder(prior(), SgMeasure::diffuse(1.0).unwrap())
            .levels(Sobol::new(HemisphereMap::Cosine).levels(&[n1, n2]).unwrap())
            .with_variance(false)
            .build()
            .unwrap(),
    )
}

/// The Phong lobe (exponent 100) of the glossy apply benches.
pub fn phong() -> Arc<dyn ViewMeasure> {
    Arc::new(PhongLobe::new(100.0, 1.0).unwrap())
}

/// A glossy plan for the Phong lobe of [`phong`] on `bmc`'s samples.
pub fn phong_plan(bmc: Arc<BmcQuadrature>, mode: GlossyMode) -> GlossyPlan {
    GlossyPlan::builder(bmc, phong())
        .mode(mode)
        .build()
        .unwrap()
}

/// A glossy SG measure (sharpness 40, fast route) whose axis depends on `i`, as at successive
/// shading points.
pub fn glossy(i: usize) -> SgMeasure {
    let t = 0.2 + 0.6 * ((i * 37 % 101) as f64 / 101.0);
    let axis = DVec3::new(t.sin(), 0.0, t.cos());
    SgMeasure::glossy(SphericalGaussian::new(axis, 40.0, 1.0).unwrap()).with_route(Route::Fast)
}

/// The level-2 pair: BMC on uniform Sobol levels `n1 + n2` and one-level BMC rebuilt on their
/// union (prior ℓ = 0.4, mean 0.3, no variances), with the values of a smooth SG environment at
/// the directions.
pub struct LevelPair {
    /// Two levels.
    pub two: BmcQuadrature,
    /// One level on the union.
    pub one: BmcQuadrature,
    /// The environment at `two`'s directions.
    pub ys: Vec<DVec3>,
}

impl LevelPair {
    /// The pair for `n1 + n2`.
    pub fn new(n1: usize, n2: usize) -> Self {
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
        let ys = two.directions().iter().map(|&d| env.value(d)).collect();
        Self { two, one, ys }
    }
}

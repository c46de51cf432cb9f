//! Shared by the studies on real maps (`hyper_study`, `point_set_study`): exact references of
//! the illumination integral over the map's pixel grid.

use adaptive_bmc::prelude::*;
use glam::DVec3;
use rayon::prelude::*;

use super::envmap::EnvMap;

/// `∫_H L p dω` at each shading frame and for each measure, with the map treated as piecewise
/// constant per pixel (each pixel's radiance times its exact solid angle, at the pixel centre):
/// `out[m][f]` is measure `m` at frame `f`. Exact for the nearest-pixel map; the studies compare
/// every estimator against the same reference.
pub fn pixel_references(
    map: &EnvMap,
    frames: &[Frame],
    measures: &[&SgMeasure],
) -> Vec<Vec<DVec3>> {
    let mut px = Vec::with_capacity(map.width * map.height);
    for i in 0..map.height {
        let om = map.pixel_solid_angle(i);
        for j in 0..map.width {
            let t = map.texel(i, j) * om;
            if t.max_element() > 0.0 {
                px.push((map.pixel_center_dir(i, j), t));
            }
        }
    }
    let per_frame: Vec<Vec<DVec3>> = frames
        .par_iter()
        .map(|fr| {
            let mut acc = vec![DVec3::ZERO; measures.len()];
            for (d, t) in &px {
                let l = fr.to_local(*d);
                if l.z > 0.0 {
                    for (a, m) in acc.iter_mut().zip(measures) {
                        *a += *t * m.density(l);
                    }
                }
            }
            acc
        })
        .collect();
    (0..measures.len())
        .map(|m| per_frame.iter().map(|v| v[m]).collect())
        .collect()
}

/// The shading frames of a study: `n` Fibonacci normals over the whole sphere.
pub fn study_frames(n: usize) -> Vec<Frame> {
    adaptive_bmc::hyper::fibonacci_sphere(n, 0.0)
        .iter()
        .map(|&n| Frame::from_normal(n).expect("Fibonacci normals are unit"))
        .collect()
}

/// The studies' glossy measure: an SG lobe of sharpness 20 tilted 30° from the normal (a fixed
/// view), normalised to albedo ≈ 1, times the clamped cosine.
pub fn study_glossy() -> SgMeasure {
    let lobe = SphericalGaussian::new(
        DVec3::new(0.5, 0.0, 0.75f64.sqrt()),
        20.0,
        20.0 / std::f64::consts::TAU,
    )
    .expect("a valid lobe");
    SgMeasure::glossy(lobe)
}

//! Integrates a seeded smooth SG-mixture environment with BMC and QMC on the same Sobol points and
//! prints both errors against the exact (closed-form) value.
//!
//! Run: `cargo run --release --example quickstart`

use adaptive_bmc::prelude::*;
use glam::DVec3;

fn main() -> Result<()> {
    // A smooth synthetic environment: a constant plus 8 SG lobes (sharpness 2..12). Its integral
    // against any SG measure is known in closed form.
    let env = SgMixture::random(2026, 8, (2.0, 12.0));
    let normal = DVec3::new(0.3, 0.2, 0.93).normalize();
    let frame = Frame::from_normal(normal)?;
    let local_env = env.transformed(|d| frame.to_local(d));
    let measure = SgMeasure::diffuse(1.0)?;
    let exact = local_env.integral(&measure);

    println!("diffuse shading point, normal {normal:.3}; exact L_o = {exact:.6}");
    println!(
        "{:>5} {:>14} {:>14} {:>9}",
        "n", "QMC rel.err", "BMC rel.err", "QMC/BMC"
    );
    for n in [16, 32, 64, 128, 256] {
        let points = Sobol::new(HemisphereMap::Uniform).generate(n)?;
        let qmc = QmcQuadrature::new(&measure, vec![points.clone()])?;
        // Prior: SE kernel with a length scale matched to the lobes, mean = a rough constant.
        let prior = GpPrior::new(SeKernel::new(0.35, 1.0)?, ConstantMean::grey(0.5));
        let bmc = BmcQuadrature::builder(prior, measure.clone())
            .level(points)
            .build()?;
        let q = qmc.integrate(&frame, |w| env.value(w))?;
        let b = bmc.integrate(&frame, |w| env.value(w))?;
        let err = |e: DVec3| ((e - exact) / exact).abs().max_element();
        println!(
            "{n:>5} {:>14.3e} {:>14.3e} {:>9.1}   (BMC posterior std {:.1e})",
            err(q.mean),
            err(b.mean),
            err(q.mean) / err(b.mean),
            b.std_dev().x
        );
    }
    Ok(())
}

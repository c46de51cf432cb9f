//! Serialised plans: bit-exact round trips, and typed errors for tampered payloads, other
//! parameters and other crate versions.

use adaptive_bmc::prelude::*;
use adaptive_bmc::quadrature::SerializedPlan;
use serde_json::Value;

fn setup() -> (
    GpPrior<SeKernel, ConstantMean>,
    SgMeasure,
    Vec<PointSet>,
    BmcQuadrature,
) {
    let prior = GpPrior::new(SeKernel::new(0.45, 1.3).unwrap(), ConstantMean::grey(0.2));
    let lobe =
        SphericalGaussian::new(glam::DVec3::new(0.5, 0.1, 0.86).normalize(), 25.0, 0.7).unwrap();
    let measure = SgMeasure::glossy(lobe).plus(&SgMeasure::diffuse(0.3).unwrap());
    let levels = Sobol::new(HemisphereMap::Uniform)
        .levels(&[12, 12])
        .unwrap();
    let plan = BmcQuadrature::builder(prior.clone(), measure.clone())
        .levels(levels.clone())
        .build()
        .unwrap();
    (prior, measure, levels, plan)
}

fn load(
    json: &str,
    prior: &GpPrior<SeKernel, ConstantMean>,
    measure: &SgMeasure,
    levels: &[PointSet],
) -> Result<BmcQuadrature> {
    let parsed: SerializedPlan = serde_json::from_str(json).unwrap();
    BmcQuadrature::from_serialized(parsed, prior, measure, levels)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn round_trip_is_bit_exact() {
    let (prior, measure, levels, plan) = setup();
    let json = serde_json::to_string(&plan).unwrap();
    let loaded = load(&json, &prior, &measure, &levels).unwrap();
    for l in 1..=2 {
        assert_eq!(
            bits(plan.weights(l).unwrap()),
            bits(loaded.weights(l).unwrap())
        );
        let (a, b) = (plan.weights_f32(l).unwrap(), loaded.weights_f32(l).unwrap());
        assert!(a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert_eq!(
            plan.variance(l).unwrap().to_bits(),
            loaded.variance(l).unwrap().to_bits()
        );
    }
    assert_eq!(bits(plan.embeddings()), bits(loaded.embeddings()));
    assert_eq!(plan.checksum(), loaded.checksum());
    assert_eq!(
        plan.prior_variance().unwrap().to_bits(),
        loaded.prior_variance().unwrap().to_bits()
    );
    // Estimates (which use the offsets) agree bit for bit, and so does a re-serialisation.
    let env = SgMixture::random(2, 5, (1.0, 10.0));
    let ys: Vec<glam::DVec3> = plan.directions().iter().map(|&d| env.value(d)).collect();
    let (a, b) = (
        plan.estimate_rgb(&ys).unwrap(),
        loaded.estimate_rgb(&ys).unwrap(),
    );
    assert_eq!(
        a.mean.to_array().map(f64::to_bits),
        b.mean.to_array().map(f64::to_bits)
    );
    // The view path uses the factor: identical too.
    let mut s1 = ViewState::new(false);
    let mut s2 = ViewState::new(false);
    plan.begin_view(&measure, &mut s1).unwrap();
    loaded.begin_view(&measure, &mut s2).unwrap();
    assert_eq!(
        bits(plan.view_weights(&mut s1).unwrap()),
        bits(loaded.view_weights(&mut s2).unwrap())
    );
    assert_eq!(json, serde_json::to_string(&loaded).unwrap());
    // A plan built without variances round-trips too.
    let lean = BmcQuadrature::builder(prior.clone(), measure.clone())
        .levels(levels.clone())
        .with_variance(false)
        .build()
        .unwrap();
    let json = serde_json::to_string(&lean).unwrap();
    assert!(load(&json, &prior, &measure, &levels)
        .unwrap()
        .variance(1)
        .is_err());
}

fn tampered(json: &str, f: impl FnOnce(&mut Value)) -> String {
    let mut v: Value = serde_json::from_str(json).unwrap();
    f(&mut v);
    serde_json::to_string(&v).unwrap()
}

fn is_mismatch(r: Result<BmcQuadrature>, what: &str) {
    match r {
        Err(Error::PlanMismatch { reason }) => println!("{what}: {reason}"),
        other => panic!("{what}: expected PlanMismatch, got {other:?}"),
    }
}

#[test]
fn tampered_payloads_are_rejected() {
    let (prior, measure, levels, plan) = setup();
    let json = serde_json::to_string(&plan).unwrap();
    // Numbers are stored as bit patterns: flip the lowest mantissa bit.
    let bump = |x: &mut Value| {
        let b = x.as_u64().unwrap();
        *x = Value::from(b ^ 1);
    };
    let cases: Vec<(&str, String)> = vec![
        (
            "one weight",
            tampered(&json, |v| bump(&mut v["weights"][1]["weights"][5])),
        ),
        (
            "one f32 weight",
            tampered(&json, |v| bump(&mut v["weights"][0]["weights_f32"][3])),
        ),
        ("one embedding", tampered(&json, |v| bump(&mut v["z"][2]))),
        (
            "the prior variance",
            tampered(&json, |v| bump(&mut v["prior_variance"])),
        ),
        ("an offset", tampered(&json, |v| bump(&mut v["offsets"][1]))),
        (
            "a direction",
            tampered(&json, |v| bump(&mut v["directions"][4])),
        ),
        (
            "the diagonal (hence the factor)",
            tampered(&json, |v| bump(&mut v["diagonal"])),
        ),
        ("the jitter", tampered(&json, |v| bump(&mut v["jitter"]))),
        (
            "the prior key",
            tampered(&json, |v| bump(&mut v["prior_key"])),
        ),
        (
            "the checksum",
            tampered(&json, |v| {
                let c = v["checksum"].as_u64().unwrap();
                v["checksum"] = Value::from(c ^ 1);
            }),
        ),
        (
            "a truncated level",
            tampered(&json, |v| {
                v["weights"][0]["weights"].as_array_mut().unwrap().pop();
            }),
        ),
        (
            "the version",
            tampered(&json, |v| v["crate_version"] = Value::from("0.0.0-other")),
        ),
        (
            "the format",
            tampered(&json, |v| v["format"] = Value::from("other/9")),
        ),
    ];
    for (what, j) in cases {
        is_mismatch(load(&j, &prior, &measure, &levels), what);
    }
    // Garbage does not even parse (a serde error, not a plan).
    assert!(serde_json::from_str::<SerializedPlan>("{\"format\": 1}").is_err());
}

#[test]
fn mismatched_parameters_are_rejected() {
    let (prior, measure, levels, plan) = setup();
    let json = serde_json::to_string(&plan).unwrap();
    let other_ell = GpPrior::new(SeKernel::new(0.46, 1.3).unwrap(), ConstantMean::grey(0.2));
    is_mismatch(load(&json, &other_ell, &measure, &levels), "length scale");
    let other_noise = prior.clone().with_noise_variance(1e-4).unwrap();
    is_mismatch(load(&json, &other_noise, &measure, &levels), "noise");
    let other_mean = prior.clone().with_mean(ConstantMean::grey(0.3));
    is_mismatch(load(&json, &other_mean, &measure, &levels), "prior mean");
    is_mismatch(
        load(&json, &prior, &SgMeasure::diffuse(0.3).unwrap(), &levels),
        "measure",
    );
    is_mismatch(
        load(
            &json,
            &prior,
            &measure.clone().with_route(Route::Fast),
            &levels,
        ),
        "route",
    );
    let other_points = Sobol::new(HemisphereMap::Cosine).levels(&[12, 12]).unwrap();
    is_mismatch(load(&json, &prior, &measure, &other_points), "point sets");
    is_mismatch(load(&json, &prior, &measure, &levels[..1]), "levels");
    let rotated: Vec<PointSet> = levels.iter().map(|l| l.rotated(1e-9)).collect();
    is_mismatch(load(&json, &prior, &measure, &rotated), "rotated points");
}

//! `distribution::PiecewiseConstant1D`: probabilities, exact inversion, zero-weight bins, the
//! uniform fallback and typed errors.

use adaptive_bmc::distribution::PiecewiseConstant1D;
use adaptive_bmc::Error;

#[test]
fn inversion_is_exact_and_skips_zero_bins() {
    let weights = [2.0, 0.0, 1.0, 5.0, 0.0];
    let d = PiecewiseConstant1D::from_weights(weights).unwrap();
    assert_eq!(d.len(), 5);
    assert_eq!(d.total(), 8.0);
    assert_eq!(d.cdf().first(), Some(&0.0));
    assert_eq!(d.cdf().last(), Some(&1.0));
    for (k, w) in weights.iter().enumerate() {
        assert!((d.probability(k) - w / 8.0).abs() < 1e-15);
    }
    assert_eq!(d.probability(9), 0.0);
    // u = cdf[k] + t · p_k maps back to (k, t) for every bin with weight.
    for k in [0, 2, 3] {
        for t in [0.0, 0.25, 0.5, 0.999] {
            let u = d.cdf()[k] + t * d.probability(k);
            let (bin, s) = d.sample(u);
            assert_eq!(bin, k, "u {u}");
            assert!((s - t).abs() < 1e-12, "{s} vs {t}");
        }
    }
    // A fine sweep of u never lands in a zero-weight bin, and the bins' hit fractions are
    // their probabilities to the sweep's resolution.
    let m = 100_000;
    let mut hits = [0usize; 5];
    for i in 0..m {
        let (bin, t) = d.sample((i as f64 + 0.5) / m as f64);
        assert!((0.0..1.0).contains(&t));
        hits[bin] += 1;
    }
    assert_eq!(hits[1], 0);
    assert_eq!(hits[4], 0);
    for (k, w) in weights.iter().enumerate() {
        assert!((hits[k] as f64 / m as f64 - w / 8.0).abs() < 2.0 / m as f64);
    }
    // u outside [0, 1) is clamped.
    assert_eq!(d.sample(-1.0).0, 0);
    assert_eq!(d.sample(1.0).0, 3);
}

#[test]
fn all_zero_or_infinite_weights_are_uniform() {
    for w in [[0.0; 4], [1.0, f64::INFINITY, 0.0, 2.0]] {
        let d = PiecewiseConstant1D::from_weights(w).unwrap();
        for k in 0..4 {
            assert_eq!(d.probability(k), 0.25);
        }
    }
    let one = PiecewiseConstant1D::from_weights([3.0]).unwrap();
    assert_eq!(one.sample(0.7), (0, 0.7));
}

#[test]
fn bad_weights_are_typed_errors() {
    assert!(matches!(
        PiecewiseConstant1D::from_weights(std::iter::empty()),
        Err(Error::Empty { .. })
    ));
    for bad in [-1.0, f64::NAN] {
        assert!(matches!(
            PiecewiseConstant1D::from_weights([1.0, bad]),
            Err(Error::InvalidParameter { name: "weight", .. })
        ));
    }
}

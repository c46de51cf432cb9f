//! Special functions and quadrature helpers (crate-private).
//!
//! * [`i0e`], [`i1e_over_x`] — exponentially scaled modified Bessel functions, evaluated from the
//!   Chebyshev expansions published with the Cephes library (S. L. Moshier), ported here. Relative
//!   accuracy ≈ 1e-16 (checked against power series and the asymptotic expansion in the unit tests).
//! * [`gauss_legendre`], [`gl16`], [`integrate_panels`], [`peak_breaks`] — composite
//!   Gauss–Legendre quadrature on panels graded towards a peak (THEORY §1.4).

use std::sync::OnceLock;

/// Chebyshev coefficients of `exp(-x) I0(x)` on `[0, 8]` (argument `x/2 - 2`).
#[allow(clippy::excessive_precision)] // the published Cephes digits, kept verbatim
const I0_A: [f64; 30] = [
    -4.415_341_646_479_339_379_50e-18,
    3.330_794_518_822_238_097_83e-17,
    -2.431_279_846_547_954_693_59e-16,
    1.715_391_285_555_133_030_61e-15,
    -1.168_533_287_799_345_168_08e-14,
    7.676_185_498_604_935_616_88e-14,
    -4.856_446_783_111_929_460_90e-13,
    2.955_052_663_129_639_834_61e-12,
    -1.726_826_291_441_555_707_23e-11,
    9.675_809_035_373_236_912_24e-11,
    -5.189_795_601_635_262_906_66e-10,
    2.659_823_724_682_386_650_35e-9,
    -1.300_025_009_986_248_042_12e-8,
    6.046_995_022_541_918_949_32e-8,
    -2.670_793_853_940_611_733_91e-7,
    1.117_387_539_120_103_718_15e-6,
    -4.416_738_358_458_750_563_59e-6,
    1.644_844_807_072_889_708_93e-5,
    -5.754_195_010_082_103_703_98e-5,
    1.885_028_850_958_416_557_29e-4,
    -5.763_755_745_385_823_658_85e-4,
    1.639_475_616_941_335_798_42e-3,
    -4.324_309_995_050_575_944_30e-3,
    1.054_646_039_459_499_831_83e-2,
    -2.373_741_480_589_946_881_56e-2,
    4.930_528_423_967_070_848_78e-2,
    -9.490_109_704_804_764_442_10e-2,
    1.716_209_015_222_087_753_49e-1,
    -3.046_826_723_431_983_986_83e-1,
    6.767_952_744_094_760_849_95e-1,
];

/// Chebyshev coefficients of `exp(-x) sqrt(x) I0(x)` on `[8, ∞)` (argument `32/x - 2`).
#[allow(clippy::excessive_precision)] // the published Cephes digits, kept verbatim
const I0_B: [f64; 25] = [
    -7.233_180_487_874_753_954_56e-18,
    -4.830_504_485_944_182_071_26e-18,
    4.465_621_420_296_759_999_01e-17,
    3.461_222_867_697_461_093_10e-17,
    -2.827_623_980_516_583_484_94e-16,
    -3.425_485_619_677_219_134_62e-16,
    1.772_560_133_056_526_383_60e-15,
    3.811_680_669_352_622_420_75e-15,
    -9.554_846_698_828_307_648_70e-15,
    -4.150_569_347_287_222_086_63e-14,
    1.540_086_217_521_409_826_91e-14,
    3.852_778_382_742_142_701_14e-13,
    7.180_124_451_383_666_233_67e-13,
    -1.794_178_531_506_806_117_78e-12,
    -1.321_581_184_044_771_311_88e-11,
    -3.149_916_527_963_241_364_54e-11,
    1.188_914_710_784_643_834_24e-11,
    4.940_602_388_224_969_589_10e-10,
    3.396_232_025_708_386_345_15e-9,
    2.266_668_990_498_178_064_59e-8,
    2.048_918_589_469_063_741_83e-7,
    2.891_370_520_834_756_482_97e-6,
    6.889_758_346_916_823_984_26e-5,
    3.369_116_478_255_694_089_90e-3,
    8.044_904_110_141_088_316_08e-1,
];

/// Chebyshev coefficients of `exp(-x) I1(x) / x` on `[0, 8]` (argument `x/2 - 2`).
#[allow(clippy::excessive_precision)] // the published Cephes digits, kept verbatim
const I1_A: [f64; 29] = [
    2.777_914_112_761_046_399_59e-18,
    -2.111_421_214_358_166_081_15e-17,
    1.553_631_957_736_200_469_21e-16,
    -1.105_596_947_735_386_308_05e-15,
    7.600_684_294_735_406_934_10e-15,
    -5.042_185_504_727_911_687_11e-14,
    3.223_793_365_945_574_709_81e-13,
    -1.983_974_397_764_943_715_20e-12,
    1.173_618_629_889_090_163_08e-11,
    -6.663_489_723_502_027_742_23e-11,
    3.625_590_281_552_117_037_01e-10,
    -1.887_249_751_722_829_287_90e-9,
    9.381_537_386_495_771_783_88e-9,
    -4.445_059_128_796_328_080_65e-8,
    2.003_294_753_552_135_262_29e-7,
    -8.568_720_264_695_454_740_66e-7,
    3.470_251_308_137_678_476_74e-6,
    -1.327_316_365_603_943_582_79e-5,
    4.781_565_107_550_054_226_38e-5,
    -1.617_608_158_258_967_455_88e-4,
    5.122_859_561_685_757_728_95e-4,
    -1.513_572_450_631_253_148_99e-3,
    4.156_422_944_312_888_156_69e-3,
    -1.056_408_489_462_619_815_58e-2,
    2.472_644_903_062_651_682_83e-2,
    -5.294_598_120_809_499_142_69e-2,
    1.026_436_586_898_470_953_84e-1,
    -1.764_165_183_578_340_551_53e-1,
    2.525_871_864_436_336_548_23e-1,
];

/// Chebyshev coefficients of `exp(-x) sqrt(x) I1(x)` on `[8, ∞)` (argument `32/x - 2`).
#[allow(clippy::excessive_precision)] // the published Cephes digits, kept verbatim
const I1_B: [f64; 25] = [
    7.517_296_310_842_104_813_53e-18,
    4.414_348_323_071_707_911_51e-18,
    -4.650_305_368_489_358_321_53e-17,
    -3.209_525_921_993_423_959_80e-17,
    2.962_628_997_645_950_138_76e-16,
    3.308_202_310_920_928_283_24e-16,
    -1.880_354_775_510_782_448_54e-15,
    -3.814_403_072_437_007_804_78e-15,
    1.042_027_698_412_880_276_42e-14,
    4.272_440_016_711_951_354_29e-14,
    -2.101_541_842_772_664_313_02e-14,
    -4.083_551_111_092_197_318_23e-13,
    -7.198_551_776_245_908_512_09e-13,
    2.035_628_544_147_089_507_22e-12,
    1.412_580_743_661_378_133_16e-11,
    3.252_603_583_015_488_238_56e-11,
    -1.897_495_812_350_541_234_50e-11,
    -5.589_743_462_196_583_806_87e-10,
    -3.835_380_385_964_237_022_05e-9,
    -2.631_468_846_889_519_506_84e-8,
    -2.512_236_237_870_208_925_29e-7,
    -3.882_564_808_877_690_393_46e-6,
    -1.105_889_387_626_237_162_91e-4,
    -9.761_097_491_361_468_407_77e-3,
    7.785_762_350_182_801_204_74e-1,
];

/// Clenshaw evaluation of a Chebyshev series in the Cephes convention
/// (`0.5 (b0 − b2)`, coefficients from the highest order down).
#[inline]
fn chbevl(y: f64, coef: &[f64]) -> f64 {
    let mut b0 = coef[0];
    let mut b1 = 0.0;
    let mut b2 = 0.0;
    for &c in &coef[1..] {
        b2 = b1;
        b1 = b0;
        b0 = y * b1 + (c - b2);
    }
    0.5 * (b0 - b2)
}

/// Exponentially scaled modified Bessel function of the first kind of order 0,
/// `I0e(x) = e^{−|x|} I0(x)`; `0 < I0e ≤ 1`, `I0e(0) = 1`, `I0e(∞) = 0`.
///
/// Relative error ≈ 1e-16 (Cephes Chebyshev expansions). NaN propagates.
#[inline]
pub(crate) fn i0e(x: f64) -> f64 {
    let x = x.abs();
    if x <= 8.0 {
        chbevl(0.5 * x - 2.0, &I0_A)
    } else if x < f64::INFINITY {
        chbevl(32.0 / x - 2.0, &I0_B) / x.sqrt()
    } else if x.is_nan() {
        x
    } else {
        0.0
    }
}

/// `I1e(x) / x = e^{−|x|} I1(x) / x` for `x ≥ 0` (even extension for `x < 0`); equals ½ at 0,
/// decays like `(2π)^{−1/2} x^{−3/2}`. Relative error ≈ 1e-16.
#[inline]
pub(crate) fn i1e_over_x(x: f64) -> f64 {
    let x = x.abs();
    if x <= 8.0 {
        chbevl(0.5 * x - 2.0, &I1_A)
    } else if x < f64::INFINITY {
        chbevl(32.0 / x - 2.0, &I1_B) / (x * x.sqrt())
    } else if x.is_nan() {
        x
    } else {
        0.0
    }
}

/// A Gauss–Legendre rule on `[-1, 1]`: nodes in increasing order and their weights.
#[derive(Clone, Debug)]
pub(crate) struct GaussLegendre {
    /// Nodes, increasing, symmetric about 0.
    pub nodes: Vec<f64>,
    /// Positive weights summing to 2.
    pub weights: Vec<f64>,
}

/// Legendre polynomial `P_n(x)` and its derivative by the three-term recurrence.
fn legendre_and_derivative(n: usize, x: f64) -> (f64, f64) {
    let mut p0 = 1.0;
    let mut p1 = x;
    for k in 2..=n {
        let kf = k as f64;
        let p2 = ((2.0 * kf - 1.0) * x * p1 - (kf - 1.0) * p0) / kf;
        p0 = p1;
        p1 = p2;
    }
    let (pn, pn1) = if n == 0 { (1.0, 0.0) } else { (p1, p0) };
    let nf = n as f64;
    // P_n'(x) = n (x P_n − P_{n−1}) / (x² − 1)
    let dp = nf * (x * pn - pn1) / (x * x - 1.0);
    (pn, dp)
}

/// The `order`-point Gauss–Legendre rule on `[-1, 1]`, nodes by Newton's method on the Legendre
/// recurrence (nodes and weights correct to ≈ 1e-15). `order = 0` gives an empty rule.
pub(crate) fn gauss_legendre(order: usize) -> GaussLegendre {
    let n = order;
    let mut nodes = vec![0.0; n];
    let mut weights = vec![0.0; n];
    let nf = n as f64;
    for i in 0..n.div_ceil(2) {
        // Tricomi's initial guess for the i-th largest root.
        let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (nf + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (p, d) = legendre_and_derivative(n, x);
            dp = d;
            let dx = p / d;
            x -= dx;
            if dx.abs() <= 1e-16 * x.abs().max(1e-3) {
                break;
            }
        }
        let (_, d) = legendre_and_derivative(n, x);
        if d.is_finite() {
            dp = d;
        }
        let w = 2.0 / ((1.0 - x * x) * dp * dp);
        // i-th largest root goes to the end; its mirror to the front.
        nodes[n - 1 - i] = x;
        nodes[i] = -x;
        weights[n - 1 - i] = w;
        weights[i] = w;
    }
    if n % 2 == 1 {
        nodes[n / 2] = 0.0;
    }
    GaussLegendre { nodes, weights }
}

/// The cached 16-point Gauss–Legendre rule.
pub(crate) fn gl16() -> &'static GaussLegendre {
    static GL16: OnceLock<GaussLegendre> = OnceLock::new();
    GL16.get_or_init(|| gauss_legendre(16))
}

/// `∫_a^b f` over panels split at the given interior breakpoints (sorted, clipped to `(a, b)` and
/// deduplicated here; the caller may pass them in any order), 16-point Gauss–Legendre on each
/// panel. If `b < a` the result is `−∫_b^a f`.
pub(crate) fn integrate_panels(f: impl Fn(f64) -> f64, a: f64, b: f64, breaks: &[f64]) -> f64 {
    if b < a {
        return -integrate_panels(f, b, a, breaks);
    }
    if a == b {
        return 0.0;
    }
    let mut stack = [0.0f64; 40];
    let mut heap;
    let pts: &mut [f64] = if breaks.len() <= stack.len() {
        stack[..breaks.len()].copy_from_slice(breaks);
        &mut stack[..breaks.len()]
    } else {
        heap = breaks.to_vec();
        &mut heap
    };
    pts.sort_unstable_by(f64::total_cmp);
    let rule = gl16();
    let mut total = 0.0;
    let mut lo = a;
    for &t in pts.iter().chain(std::iter::once(&b)) {
        // Clip to (a, b] and skip NaN, duplicates and non-increasing points.
        if t.is_nan() || t <= lo || t > b {
            continue;
        }
        let hi = t;
        let mid = 0.5 * (lo + hi);
        let half = 0.5 * (hi - lo);
        let mut s = 0.0;
        for (x, w) in rule.nodes.iter().zip(&rule.weights) {
            s += w * f(half * x + mid);
        }
        total += half * s;
        lo = hi;
        if lo >= b {
            break;
        }
    }
    total
}

/// Breakpoints of THEORY §1.4 for a peak at `t0` of width `h` inside `[a, b]`: `t0` and
/// `t0 ± 2^{j−1} h`, `j = 1..10`, keeping only points strictly inside `(a, b)`; sorted.
pub(crate) fn peak_breaks(t0: f64, h: f64, a: f64, b: f64) -> Vec<f64> {
    let mut out = Vec::with_capacity(21);
    let inside = |t: f64| t > a && t < b;
    let mut d = h;
    let mut below = Vec::with_capacity(10);
    let mut above = Vec::with_capacity(10);
    for _ in 0..10 {
        if inside(t0 - d) {
            below.push(t0 - d);
        }
        if inside(t0 + d) {
            above.push(t0 + d);
        }
        d *= 2.0;
    }
    out.extend(below.iter().rev());
    if inside(t0) {
        out.push(t0);
    }
    out.extend(above);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `e^{-x} Σ (x/2)^{2k} / (k!)^2`, all terms positive (reference for small/moderate x).
    fn i0e_series(x: f64) -> f64 {
        let q = 0.25 * x * x;
        let mut term = 1.0;
        let mut sum = 1.0;
        for k in 1..400 {
            let kf = k as f64;
            term *= q / (kf * kf);
            sum += term;
            if term < 1e-18 * sum {
                break;
            }
        }
        // Split the exponential to avoid overflow in `sum` being multiplied late.
        sum * (-x).exp()
    }

    fn i1e_over_x_series(x: f64) -> f64 {
        let q = 0.25 * x * x;
        let mut term = 0.5;
        let mut sum = 0.5;
        for k in 1..400 {
            let kf = k as f64;
            term *= q / (kf * (kf + 1.0));
            sum += term;
            if term < 1e-18 * sum {
                break;
            }
        }
        sum * (-x).exp()
    }

    /// Hankel asymptotic expansion of `e^{-x} I_ν(x)` (large x).
    fn ie_asymptotic(nu: f64, x: f64) -> f64 {
        let mu = 4.0 * nu * nu;
        let mut term = 1.0;
        let mut sum = 1.0;
        for k in 1..60 {
            let kf = k as f64;
            let odd = 2.0 * kf - 1.0;
            let next = -term * (mu - odd * odd) / (kf * 8.0 * x);
            if next.abs() > term.abs() {
                break;
            }
            term = next;
            sum += term;
            if term.abs() < 1e-18 {
                break;
            }
        }
        sum / (2.0 * std::f64::consts::PI * x).sqrt()
    }

    #[test]
    fn i0e_matches_series_and_asymptotics() {
        let mut worst: f64 = 0.0;
        for i in 0..=400 {
            let x = 30.0 * i as f64 / 400.0;
            let r = i0e_series(x);
            worst = worst.max((i0e(x) - r).abs() / r);
            let r1 = i1e_over_x_series(x);
            worst = worst.max((i1e_over_x(x) - r1).abs() / r1);
        }
        for i in 0..=200 {
            let x = 40.0 * 10f64.powf(i as f64 / 25.0);
            let r = ie_asymptotic(0.0, x);
            worst = worst.max((i0e(x) - r).abs() / r);
            let r1 = ie_asymptotic(1.0, x) / x;
            worst = worst.max((i1e_over_x(x) - r1).abs() / r1);
        }
        assert!(worst < 3e-15, "worst relative error {worst:e}");
        assert_eq!(i0e(0.0), 1.0);
        assert_eq!(i0e(f64::INFINITY), 0.0);
        assert!(i0e(f64::NAN).is_nan());
        assert!((i1e_over_x(0.0) - 0.5).abs() < 2e-16);
    }

    #[test]
    fn gauss_legendre_is_exact_for_polynomials() {
        for n in [1usize, 2, 3, 5, 8, 16, 20, 33, 64] {
            let r = gauss_legendre(n);
            assert_eq!(r.nodes.len(), n);
            assert!(r.nodes.windows(2).all(|w| w[0] < w[1]));
            for deg in 0..(2 * n) {
                let q: f64 = r
                    .nodes
                    .iter()
                    .zip(&r.weights)
                    .map(|(x, w)| w * x.powi(deg as i32))
                    .sum();
                let exact = if deg % 2 == 1 {
                    0.0
                } else {
                    2.0 / (deg as f64 + 1.0)
                };
                assert!((q - exact).abs() < 2e-15, "n={n} deg={deg}: {q} vs {exact}");
            }
        }
        assert!(gauss_legendre(0).nodes.is_empty());
    }

    #[test]
    fn panels_and_breaks() {
        let f = |x: f64| (-(x - 0.3).powi(2) * 1e4).exp();
        let br = peak_breaks(0.3, 0.01, 0.0, 1.0);
        assert!(br.windows(2).all(|w| w[0] < w[1]));
        assert!(br.iter().all(|&t| t > 0.0 && t < 1.0));
        assert!(br.contains(&0.3));
        // All 21 points when the interval is wide enough; t0 ± 2^9 h are the outermost.
        let all = peak_breaks(0.5, 1e-4, 0.0, 1.0);
        assert_eq!(all.len(), 21);
        assert_eq!(
            (all[0], all[10], all[20]),
            (0.5 - 512e-4, 0.5, 0.5 + 512e-4)
        );
        // A peak on the boundary keeps one side only.
        assert_eq!(peak_breaks(1.0, 1e-4, 0.0, 1.0).len(), 10);
        let v = integrate_panels(f, 0.0, 1.0, &br);
        let exact = std::f64::consts::PI.sqrt() / 100.0;
        assert!((v - exact).abs() < 1e-15 * exact * 10.0, "{v} vs {exact}");
        // unsorted, duplicated, out-of-range breaks
        let v2 = integrate_panels(|x| x * x, 0.0, 2.0, &[1.5, -3.0, 0.5, 0.5, 7.0, f64::NAN]);
        assert!((v2 - 8.0 / 3.0).abs() < 1e-15);
        assert!((integrate_panels(|x| x, 1.0, 0.0, &[]) + 0.5).abs() < 1e-15);
    }
}

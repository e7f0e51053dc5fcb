//! Elementary functions computed from IEEE-754 `+ - * /` and `sqrt` alone.
//!
//! Those five operations are correctly rounded on every conforming machine, and Rust never fuses
//! a multiply and an add on its own, so these functions return the same bits on every CPU, OS and
//! libm. The learner and the workers use them wherever a result must be reproducible across
//! machines: the Gaussian noise of mutations, and the `tanh`/`exp` of the policy's action.
//! Accuracy is within a few ulps of the correctly rounded value over the whole domain.

const LN2_HI: f64 = 6.931_471_803_691_238e-1; // high bits of ln 2 (exact product with small ints)
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10; // ln 2 - LN2_HI
const INV_LN2: f64 = std::f64::consts::LOG2_E;

/// `1 / (2k + 1)` for k = 0..12, the coefficients of the atanh series.
const ATANH_COEF: [f64; 12] = [
    1.0,
    1.0 / 3.0,
    1.0 / 5.0,
    1.0 / 7.0,
    1.0 / 9.0,
    1.0 / 11.0,
    1.0 / 13.0,
    1.0 / 15.0,
    1.0 / 17.0,
    1.0 / 19.0,
    1.0 / 21.0,
    1.0 / 23.0,
];

/// `1 / n` for n = 1..=17, the Taylor coefficients' ratios of `exp`.
const INV_N: [f64; 17] = [
    1.0,
    1.0 / 2.0,
    1.0 / 3.0,
    1.0 / 4.0,
    1.0 / 5.0,
    1.0 / 6.0,
    1.0 / 7.0,
    1.0 / 8.0,
    1.0 / 9.0,
    1.0 / 10.0,
    1.0 / 11.0,
    1.0 / 12.0,
    1.0 / 13.0,
    1.0 / 14.0,
    1.0 / 15.0,
    1.0 / 16.0,
    1.0 / 17.0,
];

/// Natural logarithm. `ln(0) = -inf`, negative or NaN input gives NaN.
pub fn ln(x: f64) -> f64 {
    if x.is_nan() || x < 0.0 {
        return f64::NAN;
    }
    if x == 0.0 {
        return f64::NEG_INFINITY;
    }
    if x.is_infinite() {
        return f64::INFINITY;
    }
    // Split x = m * 2^e with m in [sqrt(1/2), sqrt(2)).
    let (mut m, mut e) = frexp(x);
    if m < std::f64::consts::FRAC_1_SQRT_2 {
        m *= 2.0;
        e -= 1;
    }
    // ln m = 2 atanh(s), s = (m - 1) / (m + 1), |s| < 0.1716: the odd series
    // s + s^3/3 + ... + s^25/25 leaves a tail below 1e-19 (Horner form in s^2).
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p = 1.0 / 25.0;
    for k in (0..12).rev() {
        p = ATANH_COEF[k] + s2 * p;
    }
    let sum = s * p;
    let e = e as f64;
    e * LN2_HI + (2.0 * sum + e * LN2_LO)
}

/// `e^x`; overflows to `+inf` above ~709.78 and underflows to 0 below ~-745.
pub fn exp(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x > 709.782_712_893_384 {
        return f64::INFINITY;
    }
    if x < -745.133_219_101_941_1 {
        return 0.0;
    }
    // x = k ln2 + r with |r| <= ln2 / 2; e^x = 2^k e^r.
    let k = (x * INV_LN2).round();
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Taylor series of e^r to degree 17, Horner form; |r| < 0.35 so the tail is below 1e-19.
    let mut p = 1.0;
    for inv_n in INV_N.iter().rev() {
        p = 1.0 + p * r * inv_n;
    }
    ldexp(p, k as i32)
}

/// Hyperbolic tangent, odd, saturating to exactly +-1 for |x| > 22.
pub fn tanh(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    let a = x.abs();
    if a > 22.0 {
        return 1.0_f64.copysign(x);
    }
    let t = if a < 0.5 {
        // Avoid the cancellation of 1 - 2/(e^{2a}+1) near 0: tanh a = em1 / (em1 + 2), em1 = e^{2a} - 1.
        let em1 = expm1_small(2.0 * a);
        em1 / (em1 + 2.0)
    } else {
        1.0 - 2.0 / (exp(2.0 * a) + 1.0)
    };
    t.copysign(x)
}

/// `e^x - 1` for |x| <= 1 by its Taylor series (no cancellation).
fn expm1_small(x: f64) -> f64 {
    let mut p = 0.0;
    let mut n = 20.0;
    while n >= 1.0 {
        p = x / n * (1.0 + p);
        n -= 1.0;
    }
    p
}

/// `x = m * 2^e` with `m` in [0.5, 1), for finite positive `x` (subnormals included).
fn frexp(x: f64) -> (f64, i32) {
    let mut bits = x.to_bits();
    let mut bias = 0;
    if (bits >> 52) & 0x7ff == 0 {
        // Subnormal: scale into the normal range first (exact).
        bits = (x * f64::from_bits(0x4350_0000_0000_0000)).to_bits(); // * 2^54
        bias = -54;
    }
    let e = ((bits >> 52) & 0x7ff) as i32 - 1022;
    let m = f64::from_bits((bits & !(0x7ff << 52)) | (1022 << 52));
    (m, e + bias)
}

/// `x * 2^k`, exact where the result is representable, in two steps to reach subnormals.
fn ldexp(x: f64, k: i32) -> f64 {
    let pow2 = |k: i32| f64::from_bits(((k + 1023) as u64) << 52);
    if k > 1023 {
        x * pow2(1023) * pow2(k - 1023)
    } else if k < -1022 {
        x * pow2(-1022) * pow2(k + 1022)
    } else {
        x * pow2(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    #[test]
    fn ln_matches_libm_within_ulps() {
        let mut x = 1e-300;
        while x < 1e300 {
            assert!(ulps(ln(x), x.ln()) <= 2, "ln({x}) = {} vs {}", ln(x), x.ln());
            x *= 1.37;
        }
        for &x in &[0.5, 1.0, 2.0, 0.999_999_9, 1.000_000_1, 5e-324, f64::MIN_POSITIVE, f64::MAX] {
            let (a, b) = (ln(x), x.ln());
            assert!((a - b).abs() <= 4.0 * f64::EPSILON * b.abs().max(1e-300), "ln({x}) = {a} vs {b}");
        }
        assert_eq!(ln(1.0), 0.0);
        assert!(ln(-1.0).is_nan() && ln(f64::NAN).is_nan());
        assert_eq!(ln(0.0), f64::NEG_INFINITY);
    }

    #[test]
    fn exp_matches_libm_within_ulps() {
        let mut x = -744.0;
        while x < 709.0 {
            let (a, b) = (exp(x), x.exp());
            assert!(ulps(a, b) <= 2 || (a - b).abs() < 1e-320, "exp({x}) = {a} vs {b}");
            x += 0.731;
        }
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(1000.0), f64::INFINITY);
        assert_eq!(exp(-1000.0), 0.0);
    }

    #[test]
    fn tanh_matches_libm_and_saturates() {
        let mut x = -30.0;
        while x < 30.0 {
            let (a, b) = (tanh(x), x.tanh());
            assert!((a - b).abs() <= 2.0 * f64::EPSILON * b.abs().max(1e-300) + 1e-300, "tanh({x}) = {a} vs {b}");
            x += 0.0137;
        }
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(100.0), 1.0);
        assert_eq!(tanh(-100.0), -1.0);
        assert!((tanh(1e-10) - 1e-10).abs() < 1e-25);
    }
}

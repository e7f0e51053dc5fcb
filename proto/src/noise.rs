//! The seed-to-noise generator: a `u64` seed gives the same stream of uniforms and N(0, 1)
//! samples on every machine and build.
//!
//! Uniforms come from xoshiro256++ seeded through SplitMix64; normals from the ziggurat method
//! (Marsaglia & Tsang 2000, in Doornik's 2005 form: 128 layers, one 64-bit draw per try), whose
//! tables and rare slow paths use [`crate::detmath`], so no platform libm enters.
//! Golden-value tests pin the streams: changing them changes every run ever recorded, so it
//! needs a new [`PROTOCOL_VERSION`](crate::PROTOCOL_VERSION).

use crate::detmath;

/// A deterministic random stream (xoshiro256++) with uniform and standard-normal draws. Its
/// serde form is its state, so a checkpointed stream continues exactly.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct NoiseRng {
    s: [u64; 4],
}

/// Layers of the ziggurat.
const ZIG_LAYERS: usize = 128;
/// Start of the tail, `r`, and the area of each layer, `v` (Doornik 2005, 128 layers).
const ZIG_R: f64 = 3.442_619_855_899;
const ZIG_V: f64 = 9.912_563_035_262_17e-3;

/// Ziggurat tables: `x[i]` the layer edges (`x[0] = v / f(r)`, `x[1] = r`, ..., `x[128] = 0`),
/// `ratio[i] = x[i + 1] / x[i]`; computed once with `detmath`, so identical everywhere.
struct Ziggurat {
    x: [f64; ZIG_LAYERS + 1],
    ratio: [f64; ZIG_LAYERS],
}

fn ziggurat() -> &'static Ziggurat {
    static TABLES: std::sync::OnceLock<Ziggurat> = std::sync::OnceLock::new();
    TABLES.get_or_init(|| {
        let f = |x: f64| detmath::exp(-0.5 * x * x);
        let mut x = [0.0; ZIG_LAYERS + 1];
        x[0] = ZIG_V / f(ZIG_R);
        x[1] = ZIG_R;
        for i in 2..ZIG_LAYERS {
            x[i] = (-2.0 * detmath::ln(ZIG_V / x[i - 1] + f(x[i - 1]))).sqrt();
        }
        x[ZIG_LAYERS] = 0.0;
        let ratio = std::array::from_fn(|i| x[i + 1] / x[i]);
        Ziggurat { x, ratio }
    })
}

impl NoiseRng {
    /// A stream determined by `seed` alone.
    pub fn new(seed: u64) -> Self {
        let mut sm = seed;
        let mut next = || {
            // SplitMix64 (Steele, Lea, Flood 2014) spreads any seed over the 256-bit state.
            sm = sm.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = sm;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        };
        NoiseRng { s: [next(), next(), next(), next()] }
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = (s[0].wrapping_add(s[3])).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform on [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform on [low, high), as NumPy's `uniform(low, high)` computes it: `low + (high - low) * u`.
    #[inline]
    pub fn uniform_in(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.uniform()
    }

    /// A standard normal sample (ziggurat). Each try takes one 64-bit draw: 53 bits for a
    /// uniform in (-1, 1), 7 others for the layer; ~99% of samples return on the first test.
    pub fn standard_normal(&mut self) -> f64 {
        let z = ziggurat();
        loop {
            let bits = self.next_u64();
            let u = 2.0 * ((bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)) - 1.0;
            let i = (bits & 0x7f) as usize;
            if u.abs() < z.ratio[i] {
                return u * z.x[i];
            }
            if i == 0 {
                return self.normal_tail(u < 0.0);
            }
            let x = u * z.x[i];
            let f0 = detmath::exp(-0.5 * (z.x[i] * z.x[i] - x * x));
            let f1 = detmath::exp(-0.5 * (z.x[i + 1] * z.x[i + 1] - x * x));
            if f1 + self.uniform() * (f0 - f1) < 1.0 {
                return x;
            }
        }
    }

    /// A sample of the normal tail beyond `ZIG_R` (Marsaglia 1964), negated when `negative`.
    fn normal_tail(&mut self, negative: bool) -> f64 {
        loop {
            // 1 - uniform is in (0, 1]: ln never sees 0.
            let x = detmath::ln(1.0 - self.uniform()) / ZIG_R;
            let y = detmath::ln(1.0 - self.uniform());
            if -2.0 * y >= x * x {
                return if negative { x - ZIG_R } else { ZIG_R - x };
            }
        }
    }
}

/// A seed for an independent stream derived from `seed`: stream 0 is `seed` itself, other
/// streams are scrambled so that `(seed, stream)` pairs do not collide in practice.
pub fn derive_seed(seed: u64, stream: u64) -> u64 {
    if stream == 0 {
        return seed;
    }
    NoiseRng::new(seed ^ stream.wrapping_mul(0xd1b5_4a32_d192_ed03)).next_u64()
}

/// Fills `out` with the N(0, 1) vector `eps(seed)` (f32 of the f64 samples, in order).
pub fn fill_standard_normal(seed: u64, out: &mut [f32]) {
    let mut rng = NoiseRng::new(seed);
    for x in out {
        *x = rng.standard_normal() as f32;
    }
}

/// The mutation every AERL individual is built by: `out = base + scale * eps(seed)`, with
/// `scale = s * lambda` (s = +1/-1 the mirror sign, lambda the mutation rate), in `f32`.
///
/// Learner and workers both call this, so that an individual rebuilt anywhere is bit-identical.
pub fn perturb(base: &[f32], seed: u64, scale: f32, out: &mut [f32]) {
    assert_eq!(base.len(), out.len(), "perturb: base and out must have the same length");
    let mut rng = NoiseRng::new(seed);
    for (o, &b) in out.iter_mut().zip(base) {
        *o = b + scale * (rng.standard_normal() as f32);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Golden values (the u64s checked against the reference C xoshiro256++ with SplitMix64
    /// seeding): these bits are the protocol. If this test fails, runs recorded before the
    /// change cannot be reproduced any more.
    #[test]
    fn golden_values() {
        let mut rng = NoiseRng::new(0);
        let u: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(u, GOLDEN_U64_SEED0);
        let mut eps = [0f32; 6];
        fill_standard_normal(42, &mut eps);
        assert_eq!(eps.map(f32::to_bits), GOLDEN_NORMAL_SEED42);
        fill_standard_normal(u64::MAX, &mut eps);
        assert_eq!(eps.map(f32::to_bits), GOLDEN_NORMAL_SEED_MAX);
    }

    const GOLDEN_U64_SEED0: [u64; 3] = [5987356902031041503, 7051070477665621255, 6633766593972829180];
    /// 1.2845787, -0.85729223, 2.4485137, 0.6612028, 0.44274017, 0.07515645
    const GOLDEN_NORMAL_SEED42: [u32; 6] = [1067740435, 3210442625, 1075623027, 1059669142, 1055043287, 1033497504];
    /// -0.5568521, 1.9186233, 2.0053098, -0.34141323, 0.3352331, -0.44712454
    const GOLDEN_NORMAL_SEED_MAX: [u32; 6] = [3205402076, 1073059187, 1073764095, 3199126967, 1051435948, 3202674050];

    #[test]
    fn normal_moments_and_tails() {
        let n = 400_000;
        let mut rng = NoiseRng::new(7);
        let xs: Vec<f64> = (0..n).map(|_| rng.standard_normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let kurt = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n as f64 / (var * var);
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "variance {var}");
        assert!((kurt - 3.0).abs() < 0.05, "kurtosis {kurt}");
        // P(|z| > 2) = 0.0455; P(|z| > 3) = 0.0027.
        let p2 = xs.iter().filter(|x| x.abs() > 2.0).count() as f64 / n as f64;
        let p3 = xs.iter().filter(|x| x.abs() > 3.0).count() as f64 / n as f64;
        assert!((p2 - 0.0455).abs() < 0.002, "P(|z|>2) = {p2}");
        assert!((p3 - 0.0027).abs() < 0.0005, "P(|z|>3) = {p3}");
    }

    /// The empirical CDF at fixed points against the normal CDF (values of Phi to 6 digits).
    #[test]
    fn normal_quantiles() {
        let n = 1_000_000;
        let mut rng = NoiseRng::new(11);
        let xs: Vec<f64> = (0..n).map(|_| rng.standard_normal()).collect();
        for (z, phi) in [
            (-3.5, 0.000233),
            (-2.5, 0.006210),
            (-1.5, 0.066807),
            (-0.5, 0.308538),
            (0.0, 0.5),
            (0.3, 0.617911),
            (1.0, 0.841345),
            (2.0, 0.977250),
            (3.0, 0.998650),
            (3.6, 0.999841),
        ] {
            let p = xs.iter().filter(|&&x| x < z).count() as f64 / n as f64;
            let sd = (phi * (1.0 - phi) / n as f64).sqrt();
            assert!((p - phi).abs() < 5.0 * sd + 1e-6, "P(z < {z}) = {p}, normal {phi}");
        }
        let beyond = xs.iter().filter(|x| x.abs() > 3.442_619_855_899).count();
        assert!(beyond > 0, "the tail beyond r was never sampled");
    }

    #[test]
    fn uniform_is_uniform_and_in_range() {
        let mut rng = NoiseRng::new(3);
        let mut bins = [0usize; 10];
        for _ in 0..100_000 {
            let u = rng.uniform();
            assert!((0.0..1.0).contains(&u));
            bins[(u * 10.0) as usize] += 1;
        }
        for b in bins {
            assert!((b as i64 - 10_000).abs() < 500, "bins {bins:?}");
        }
    }

    #[test]
    fn streams_differ_by_seed_and_repeat_by_seed() {
        let (mut a, mut b) = ([0f32; 64], [0f32; 64]);
        fill_standard_normal(1, &mut a);
        fill_standard_normal(2, &mut b);
        assert_ne!(a, b);
        fill_standard_normal(1, &mut b);
        assert_eq!(a, b);
    }

    #[test]
    fn perturb_is_base_plus_scaled_noise_and_mirrors() {
        let base: Vec<f32> = (0..100).map(|i| i as f32 * 0.01).collect();
        let (mut plus, mut minus, mut eps) = (vec![0f32; 100], vec![0f32; 100], vec![0f32; 100]);
        perturb(&base, 9, 0.05, &mut plus);
        perturb(&base, 9, -0.05, &mut minus);
        fill_standard_normal(9, &mut eps);
        for i in 0..100 {
            assert_eq!(plus[i], base[i] + 0.05 * eps[i]);
            assert_eq!(minus[i], base[i] - 0.05 * eps[i]);
        }
    }
}

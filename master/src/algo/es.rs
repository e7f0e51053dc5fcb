//! The ES update: centered ranks over the evaluated individuals and the search gradient
//! `g = 1 / (N * lambda) * sum_i u_i * s_i * eps_i` (noise regenerated from the seeds), which the
//! trainer ascends on the ES mean with Adam ([`crate::algo::adam`]) at learning rate `beta_ES`.

use std::collections::HashMap;

use aerl_proto::noise::fill_standard_normal;

use crate::algo::population::ranks;

/// Centered ranks `u_i` in [-0.5, 0.5]: the best individual gets 0.5, the worst -0.5, evenly
/// spaced in between (ties by task id, as [`ranks`]). A single individual gets 0.
pub fn centered_ranks(fitness: &[f64]) -> Vec<f32> {
    let n = fitness.len();
    if n < 2 {
        return vec![0.0; n];
    }
    ranks(fitness).iter().map(|&r| ((n - r) as f64 / (n - 1) as f64 - 0.5) as f32).collect()
}

/// One evaluated individual's contribution: its noise seed, mirror sign `s_i` and utility `u_i`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Member<'a> {
    pub seed: u64,
    pub sign: f32,
    pub utility: f32,
    /// `(theta_i - base_i) / lambda` where the individual is not `base_i + s_i lambda eps_i`
    /// (CEM-RL's actor steps moved it on from there): its term is then `u_i` times this, in place
    /// of `u_i s_i eps_i`, so that the update reads where the individual really was.
    pub moved: Option<&'a [f32]>,
}

/// `eps(seed)` of one generation's seeds, each generated once: the learner fills it while the
/// workers run the rollouts, then the ES gradient and the elites read it.
pub struct NoiseTable {
    dim: usize,
    eps: HashMap<u64, Vec<f32>>,
}

impl NoiseTable {
    /// `eps(seed)` of length `dim` for every seed (mirrored pairs share theirs).
    pub fn new(seeds: impl IntoIterator<Item = u64>, dim: usize) -> Self {
        let mut eps = HashMap::new();
        for s in seeds {
            eps.entry(s).or_insert_with(|| {
                let mut v = vec![0f32; dim];
                fill_standard_normal(s, &mut v);
                v
            });
        }
        NoiseTable { dim, eps }
    }

    /// The length of each `eps`: the individual's.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// `eps(seed)`; the seed must be one the table was made for.
    pub fn get(&self, seed: u64) -> &[f32] {
        self.eps.get(&seed).unwrap_or_else(|| panic!("noise seed {seed} is not in this generation's table"))
    }

    /// `out = base + scale * eps(seed)`, bit for bit what [`aerl_proto::noise::perturb`] gives.
    pub fn perturb(&self, base: &[f32], seed: u64, scale: f32, out: &mut [f32]) {
        let eps = self.get(seed);
        assert!(
            base.len() == self.dim && out.len() == self.dim,
            "NoiseTable::perturb: lengths differ from the table's"
        );
        for ((o, &b), &e) in out.iter_mut().zip(base).zip(eps) {
            *o = b + scale * e;
        }
    }
}

/// The ES gradient `g = 1 / (N * lambda) * sum_i u_i s_i eps_i` over `members` (N of them),
/// with `eps_i = eps(seed_i)` from `noise` (or, for a member that moved, `u_i (theta_i - base_i)
/// / lambda`). Sums in f64 in member order, so the result is the same on every machine.
pub fn gradient(members: &[Member], lambda: f64, noise: &NoiseTable) -> Vec<f32> {
    let terms: Vec<(f64, &[f32])> = members
        .iter()
        .map(|m| match m.moved {
            Some(offset) => (m.utility as f64, offset),
            None => ((m.utility * m.sign) as f64, noise.get(m.seed)),
        })
        .filter(|&(w, _)| w != 0.0)
        .collect();
    assert!(
        terms.iter().all(|(_, v)| v.len() == noise.dim),
        "gradient: a member's offset is not of the table's length"
    );
    let scale = 1.0 / (members.len() as f64 * lambda);
    let mut g = vec![0f32; noise.dim];
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2.
        unsafe { weighted_sum_avx2(&terms, scale, &mut g) };
        return g;
    }
    weighted_sum(&terms, scale, &mut g);
    g
}

/// `out = scale * sum_i w_i eps_i` over `terms = (w_i, eps_i)`, each value summed in f64 in the
/// terms' order, a block of values at a time (every `eps_i` read once, the sums held in
/// registers). Written once, compiled for the baseline vector unit and for AVX2
/// ([`weighted_sum_avx2`]): the same operations in the same order, so the same bits.
#[inline(always)]
fn weighted_sum(terms: &[(f64, &[f32])], scale: f64, out: &mut [f32]) {
    const BLOCK: usize = 16;
    for (b, block) in out.chunks_mut(BLOCK).enumerate() {
        let start = b * BLOCK;
        let mut acc = [0f64; BLOCK];
        for &(w, eps) in terms {
            for (a, &e) in acc.iter_mut().zip(&eps[start..start + block.len()]) {
                *a += w * e as f64;
            }
        }
        for (o, a) in block.iter_mut().zip(acc) {
            *o = (a * scale) as f32;
        }
    }
}

/// [`weighted_sum`] in AVX2's 4-wide f64 vectors.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn weighted_sum_avx2(terms: &[(f64, &[f32])], scale: f64, out: &mut [f32]) {
    weighted_sum(terms, scale, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use aerl_proto::noise::{fill_standard_normal, perturb};

    #[test]
    fn centered_ranks_span_minus_half_to_half() {
        assert_eq!(centered_ranks(&[1.0, 5.0, 3.0]), vec![-0.5, 0.5, 0.0]);
        assert_eq!(centered_ranks(&[2.0, 2.0]), vec![0.5, -0.5]);
        assert_eq!(centered_ranks(&[7.0]), vec![0.0]);
    }

    #[test]
    fn gradient_matches_a_hand_computation() {
        let members = [
            Member { seed: 3, sign: 1.0, utility: 0.5, moved: None },
            Member { seed: 3, sign: -1.0, utility: -0.5, moved: None },
            Member { seed: 8, sign: 1.0, utility: 0.25, moved: None },
        ];
        let (mut e3, mut e8) = ([0f32; 16], [0f32; 16]);
        fill_standard_normal(3, &mut e3);
        fill_standard_normal(8, &mut e8);
        let g = gradient(&members, 0.02, &NoiseTable::new([3, 8], 16));
        for i in 0..16 {
            // (0.5 * 1 * e3 + (-0.5) * (-1) * e3 + 0.25 * e8) / (3 * 0.02)
            let want = (e3[i] as f64 + 0.25 * e8[i] as f64) / 0.06;
            assert!((g[i] as f64 - want).abs() < 1e-5 * want.abs().max(1.0), "{i}: {} vs {want}", g[i]);
        }
    }

    /// A member that moved enters with `u_i` times its offset, in place of `u_i s_i eps_i`; the
    /// others as before.
    #[test]
    fn a_moved_member_enters_with_its_offset() {
        let offset: Vec<f32> = (0..16).map(|i| i as f32 * 0.1 - 0.7).collect();
        let still = Member { seed: 3, sign: -1.0, utility: -0.5, moved: None };
        let moved = Member { seed: 3, sign: 1.0, utility: 0.5, moved: Some(&offset) };
        let noise = NoiseTable::new([3], 16);
        let g = gradient(&[moved, still], 0.02, &noise);
        let e3 = noise.get(3);
        for i in 0..16 {
            // (0.5 * offset + (-0.5) * (-1) * e3) / (2 * 0.02)
            let want = (0.5 * offset[i] as f64 + 0.5 * e3[i] as f64) / 0.04;
            assert!((g[i] as f64 - want).abs() < 1e-5 * want.abs().max(1.0), "{i}: {} vs {want}", g[i]);
        }
    }

    /// The blocked sum is the plain one bit for bit (f64, member order, a zero-utility member
    /// skipped), on every vector unit, over a length that is no multiple of the block.
    #[test]
    fn the_vector_paths_give_the_plain_loops_bits() {
        let dim = 1000 + 7;
        let members: Vec<Member> = (0..7)
            .map(|i| Member {
                seed: 10 + i as u64 / 2,
                sign: if i % 2 == 0 { 1.0 } else { -1.0 },
                utility: [0.3, -0.1, 0.0, 0.45, -0.2, 0.05, -0.5][i],
                moved: None,
            })
            .collect();
        let noise = NoiseTable::new(members.iter().map(|m| m.seed), dim);
        let mut plain = vec![0f64; dim];
        for m in &members {
            let w = (m.utility * m.sign) as f64;
            if w != 0.0 {
                plain.iter_mut().zip(noise.get(m.seed)).for_each(|(a, &e)| *a += w * e as f64);
            }
        }
        let scale = 1.0 / (members.len() as f64 * 0.03);
        let plain: Vec<f32> = plain.iter().map(|&a| (a * scale) as f32).collect();
        assert_eq!(gradient(&members, 0.03, &noise), plain);
        let terms: Vec<(f64, &[f32])> = members
            .iter()
            .map(|m| ((m.utility * m.sign) as f64, noise.get(m.seed)))
            .filter(|&(w, _)| w != 0.0)
            .collect();
        let mut portable = vec![0f32; dim];
        weighted_sum(&terms, scale, &mut portable);
        assert_eq!(portable, plain);

        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let mut wide = vec![0f32; dim];
            // SAFETY: this CPU has AVX2.
            unsafe { weighted_sum_avx2(&terms, scale, &mut wide) };
            assert_eq!(wide, plain);
        }
    }

    /// On F(theta) = -|theta - target|^2, the estimate points towards the target, and ES with
    /// Adam walks the mean there.
    #[test]
    fn gradient_points_uphill_on_a_quadratic_and_es_converges() {
        let dim = 50;
        let target: Vec<f32> = (0..dim).map(|i| (i as f32 * 0.37).sin()).collect();
        let f = |x: &[f32]| -x.iter().zip(&target).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>();
        let mut theta = vec![0f32; dim];
        let mut adam = crate::algo::adam::Adam::new(dim, 0.05);
        let (lambda, n) = (0.05f32, 40usize);
        let start = f(&theta);
        let mut x = vec![0f32; dim];
        for generation in 0..300u64 {
            let draws: Vec<(u64, f32)> =
                (0..n as u64).map(|i| (generation * 1000 + i / 2, if i % 2 == 0 { 1.0 } else { -1.0 })).collect();
            let fit: Vec<f64> = draws
                .iter()
                .map(|&(seed, sign)| {
                    perturb(&theta, seed, sign * lambda, &mut x);
                    f(&x)
                })
                .collect();
            let u = centered_ranks(&fit);
            let members: Vec<Member> = draws
                .iter()
                .zip(&u)
                .map(|(&(seed, sign), &utility)| Member { seed, sign, utility, moved: None })
                .collect();
            let g = gradient(&members, lambda as f64, &NoiseTable::new(draws.iter().map(|d| d.0), dim));
            if generation == 0 {
                let true_dir: Vec<f32> = target.iter().zip(&theta).map(|(t, th)| t - th).collect();
                let cos = g.iter().zip(&true_dir).map(|(a, b)| a * b).sum::<f32>()
                    / (g.iter().map(|a| a * a).sum::<f32>().sqrt()
                        * true_dir.iter().map(|b| b * b).sum::<f32>().sqrt());
                assert!(cos > 0.3, "first ES gradient is not uphill: cos = {cos}");
            }
            adam.ascend(&mut theta, &g);
        }
        let end = f(&theta);
        assert!(end > 0.01 * start, "ES did not converge: {start} -> {end}");
        assert_eq!(adam.t, 300);
    }

    #[test]
    fn noise_table_rebuilds_individuals_as_the_workers_do() {
        let base: Vec<f32> = (0..300).map(|i| (i as f32 * 0.1).cos()).collect();
        let table = NoiseTable::new([11, 12, 11], 300);
        let (mut a, mut b) = (vec![0f32; 300], vec![0f32; 300]);
        for (seed, scale) in [(11, 0.05f32), (12, -0.05), (11, -0.013)] {
            table.perturb(&base, seed, scale, &mut a);
            perturb(&base, seed, scale, &mut b);
            assert_eq!(a, b, "seed {seed} scale {scale}");
        }
    }
}

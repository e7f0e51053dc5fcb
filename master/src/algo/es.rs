//! The ES update: centered ranks over the evaluated individuals, the search gradient
//! `g = 1 / (N * lambda) * sum_i u_i * s_i * eps_i` (noise regenerated from the seeds), and Adam
//! ascent on the ES mean with learning rate `beta_ES`.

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
pub struct Member {
    pub seed: u64,
    pub sign: f32,
    pub utility: f32,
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

    /// `eps(seed)`; the seed must be one the table was made for.
    pub fn get(&self, seed: u64) -> &[f32] {
        self.eps.get(&seed).unwrap_or_else(|| panic!("noise seed {seed} is not in this generation's table"))
    }

    /// `out = base + scale * eps(seed)`, bit for bit what [`aerl_proto::noise::perturb`] gives.
    pub fn perturb(&self, base: &[f32], seed: u64, scale: f32, out: &mut [f32]) {
        let eps = self.get(seed);
        assert!(base.len() == self.dim && out.len() == self.dim, "NoiseTable::perturb: lengths differ from the table's");
        for ((o, &b), &e) in out.iter_mut().zip(base).zip(eps) {
            *o = b + scale * e;
        }
    }
}

/// The ES gradient `g = 1 / (N * lambda) * sum_i u_i s_i eps_i` over `members` (N of them),
/// with `eps_i = eps(seed_i)` from `noise`. Sums in f64 in member order, so the result is the
/// same on every machine.
pub fn gradient(members: &[Member], lambda: f64, noise: &NoiseTable) -> Vec<f32> {
    let mut acc = vec![0f64; noise.dim];
    for m in members {
        let w = (m.utility * m.sign) as f64;
        if w == 0.0 {
            continue;
        }
        for (a, &e) in acc.iter_mut().zip(noise.get(m.seed)) {
            *a += w * e as f64;
        }
    }
    let scale = 1.0 / (members.len() as f64 * lambda);
    acc.iter().map(|&a| (a * scale) as f32).collect()
}

/// Adam (Kingma & Ba) for gradient *ascent* on a parameter vector.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Adam {
    /// Learning rate (`beta_ES`).
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub epsilon: f32,
    /// First and second moment estimates.
    m: Vec<f32>,
    v: Vec<f32>,
    /// Steps taken.
    t: u32,
}

impl Adam {
    /// Adam with the usual betas (0.9, 0.999) and epsilon 1e-8, for `dim` parameters.
    pub fn new(dim: usize, lr: f32) -> Self {
        Adam { lr, beta1: 0.9, beta2: 0.999, epsilon: 1e-8, m: vec![0.0; dim], v: vec![0.0; dim], t: 0 }
    }

    /// `theta += lr * m_hat / (sqrt(v_hat) + epsilon)` for the ascent direction `grad`.
    pub fn ascend(&mut self, theta: &mut [f32], grad: &[f32]) {
        assert!(theta.len() == self.m.len() && grad.len() == self.m.len(), "Adam: dimension mismatch");
        self.t += 1;
        let bc1 = 1.0 - (self.beta1 as f64).powi(self.t as i32);
        let bc2 = 1.0 - (self.beta2 as f64).powi(self.t as i32);
        let step = (self.lr as f64 * bc2.sqrt() / bc1) as f32;
        for i in 0..theta.len() {
            self.m[i] = self.beta1 * self.m[i] + (1.0 - self.beta1) * grad[i];
            self.v[i] = self.beta2 * self.v[i] + (1.0 - self.beta2) * grad[i] * grad[i];
            theta[i] += step * self.m[i] / (self.v[i].sqrt() + self.epsilon);
        }
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u32 {
        self.t
    }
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
            Member { seed: 3, sign: 1.0, utility: 0.5 },
            Member { seed: 3, sign: -1.0, utility: -0.5 },
            Member { seed: 8, sign: 1.0, utility: 0.25 },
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

    /// On F(theta) = -|theta - target|^2, the estimate points towards the target, and ES with
    /// Adam walks the mean there.
    #[test]
    fn gradient_points_uphill_on_a_quadratic_and_es_converges() {
        let dim = 50;
        let target: Vec<f32> = (0..dim).map(|i| (i as f32 * 0.37).sin()).collect();
        let f = |x: &[f32]| -x.iter().zip(&target).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>();
        let mut theta = vec![0f32; dim];
        let mut adam = Adam::new(dim, 0.05);
        let (lambda, n) = (0.05f32, 40usize);
        let start = f(&theta);
        let mut x = vec![0f32; dim];
        for generation in 0..300u64 {
            let draws: Vec<(u64, f32)> = (0..n as u64).map(|i| (generation * 1000 + i / 2, if i % 2 == 0 { 1.0 } else { -1.0 })).collect();
            let fit: Vec<f64> = draws
                .iter()
                .map(|&(seed, sign)| {
                    perturb(&theta, seed, sign * lambda, &mut x);
                    f(&x)
                })
                .collect();
            let u = centered_ranks(&fit);
            let members: Vec<Member> =
                draws.iter().zip(&u).map(|(&(seed, sign), &utility)| Member { seed, sign, utility }).collect();
            let g = gradient(&members, lambda as f64, &NoiseTable::new(draws.iter().map(|d| d.0), dim));
            if generation == 0 {
                let true_dir: Vec<f32> = target.iter().zip(&theta).map(|(t, th)| t - th).collect();
                let cos = g.iter().zip(&true_dir).map(|(a, b)| a * b).sum::<f32>()
                    / (g.iter().map(|a| a * a).sum::<f32>().sqrt() * true_dir.iter().map(|b| b * b).sum::<f32>().sqrt());
                assert!(cos > 0.3, "first ES gradient is not uphill: cos = {cos}");
            }
            adam.ascend(&mut theta, &g);
        }
        let end = f(&theta);
        assert!(end > 0.01 * start, "ES did not converge: {start} -> {end}");
        assert_eq!(adam.steps(), 300);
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

    #[test]
    fn adam_first_step_is_lr_times_sign() {
        let mut theta = [1.0f32, -1.0, 0.0];
        let mut adam = Adam::new(3, 0.01);
        adam.ascend(&mut theta, &[2.0, -0.5, 0.0]);
        assert!((theta[0] - 1.01).abs() < 1e-6 && (theta[1] + 1.01).abs() < 1e-6 && theta[2] == 0.0, "{theta:?}");
    }
}

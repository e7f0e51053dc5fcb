//! Verified results: a result is a pure function of its task, so a second worker can recompute
//! it and the two must agree bit for bit; where they do not, a third worker's result decides
//! which of the two was wrong.
//!
//! Which results are verified (see the dispatcher): every result of a worker not yet vouched for
//! (one whose results have not agreed with another worker's [`VOUCH_AFTER`] times), and a share
//! `verify_fraction` of the others, chosen by task id. So a worker that forges every result is
//! caught on its first; one that forges a share of its results after being vouched for is caught,
//! for each forged result, with probability `verify_fraction` (it gets on average
//! `(1 - f) / f` forged results accepted before it is caught).

use aerl_proto::rollout::Rollout;

/// Agreements with other workers after which a worker's results are verified only by share.
pub(super) const VOUCH_AFTER: u32 = 2;

/// Whether task `id` is in the verified share `fraction` (the same choice on every run).
pub(super) fn chosen(id: u64, fraction: f64) -> bool {
    let draw = aerl_proto::noise::derive_seed(id, 0x7e21_f1ed) >> 11;
    (draw as f64) < fraction * (1u64 << 53) as f64
}

/// Whether two results of one task are the same, bit for bit (the wall time aside).
pub(super) fn same(a: &Rollout, b: &Rollout) -> bool {
    a.fitness.to_bits() == b.fitness.to_bits()
        && a.steps == b.steps
        && a.terminated == b.terminated
        && match (&a.transitions, &b.transitions) {
            (None, None) => true,
            (Some(x), Some(y)) => {
                let bits = |a: &[f32], b: &[f32]| {
                    a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits())
                };
                (x.obs_dim, x.act_dim, &x.terminated) == (y.obs_dim, y.act_dim, &y.terminated)
                    && bits(&x.obs, &y.obs)
                    && bits(&x.act, &y.act)
                    && bits(&x.reward, &y.reward)
                    && bits(&x.next_obs, &y.next_obs)
            }
            _ => false,
        }
}

/// What three results of one task from three workers say.
#[derive(Debug, PartialEq, Eq)]
pub(super) enum Verdict {
    /// The worker at this index (0 or 1) disagreed with the other two.
    Wrong(usize),
    /// All three differ: no majority (two wrong workers, or a result that is not a function of
    /// its task).
    NoMajority,
}

/// The verdict of a third result `c` on the disagreeing `a` and `b`.
pub(super) fn decide(a: &Rollout, b: &Rollout, c: &Rollout) -> Verdict {
    if same(c, a) {
        Verdict::Wrong(1)
    } else if same(c, b) {
        Verdict::Wrong(0)
    } else {
        Verdict::NoMajority
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aerl_proto::messages::Transitions;

    fn rollout(fitness: f64, reward: f32) -> Rollout {
        let transitions = Some(Transitions {
            obs_dim: 1,
            act_dim: 1,
            obs: vec![0.5],
            act: vec![0.1],
            reward: vec![reward],
            next_obs: vec![0.25],
            terminated: vec![false],
        });
        Rollout { fitness, steps: 1, terminated: false, transitions }
    }

    #[test]
    fn results_agree_only_bit_for_bit_and_the_odd_one_out_is_named() {
        let (a, b) = (rollout(1.0, 1.0), rollout(1.0, 1.0));
        assert!(same(&a, &b));
        assert!(!same(&a, &rollout(1.0 + 1e-15, 1.0)), "a fitness one ulp away agreed");
        assert!(!same(&a, &rollout(1.0, f32::from_bits(1.0f32.to_bits() + 1))), "a transition one ulp away agreed");
        assert!(!same(&rollout(0.0, 1.0), &rollout(-0.0, 1.0)), "0 and -0 agreed");
        let liar = rollout(1e6, 1.0);
        assert_eq!(decide(&a, &liar, &b), Verdict::Wrong(1));
        assert_eq!(decide(&liar, &a, &b), Verdict::Wrong(0));
        assert_eq!(decide(&a, &liar, &rollout(2.0, 1.0)), Verdict::NoMajority);
    }

    #[test]
    fn the_verified_share_is_the_fraction_asked_for() {
        let share = |f: f64| (0..100_000u64).filter(|&id| chosen(id, f)).count() as f64 / 1e5;
        assert_eq!(share(0.0), 0.0);
        assert_eq!(share(1.0), 1.0);
        for f in [0.05, 0.25, 0.5] {
            assert!((share(f) - f).abs() < 0.01, "{f}: {}", share(f));
        }
    }
}

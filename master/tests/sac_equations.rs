//! SAC-side equations: the policy direction and its gradient are Eq. 7/8 and Eq. 11/12 (the
//! whole update's gradients are checked against autograd in `sac`'s unit tests), and the tch
//! actor and the worker's Rust forward agree on actions.

use aerl_master::algo::sac::{Direction, Sac, SacParams};
use aerl_proto::layout::{LOG_STD_MAX, LOG_STD_MIN, PolicyLayout};
use aerl_proto::noise::NoiseRng;
use aerl_worker::Policy;
use tch::Tensor;

fn sac(layout: PolicyLayout, direction: Direction, kappa: f64) -> Sac {
    let params = SacParams { lr: 3e-4, gamma: 0.99, tau: 0.005, direction, kappa, squash_epsilon: 0.0 };
    Sac::new(layout, params, aerl_master::learner::prepare("cpu").unwrap(), 11).unwrap()
}

fn best_near(actor: &[f32], n: usize, seed: u64) -> Vec<f32> {
    let mut rng = NoiseRng::new(seed);
    actor[..n].iter().map(|&v| v + 0.05 * rng.standard_normal() as f32).collect()
}

#[test]
fn the_direction_term_and_its_gradient_are_eq7_to_eq12() {
    let layout = PolicyLayout::paper(11, 3);
    let n = layout.individual_len();
    for (direction, kappa) in [(Direction::L1, 0.01), (Direction::L2, 0.01), (Direction::L2, 0.5)] {
        let s = sac(layout, direction, kappa);
        let actor = s.actor_blob();
        let best = best_near(&actor, n, 3);
        let gradient = s.direction_gradient(&s.constant(&best));
        let diff: Vec<f64> = (0..n).map(|i| actor[i] as f64 - best[i] as f64).collect();
        let norm = diff.iter().map(|d| d * d).sum::<f64>().sqrt();
        for i in 0..layout.actor_len() {
            let want = if i >= n {
                0.0 // the log-std head is not part of the individual
            } else if direction == Direction::L1 {
                kappa * diff[i].signum() // Eq. 11
            } else {
                kappa * diff[i] / norm // Eq. 12
            };
            assert!(
                (gradient[i] as f64 - want).abs() <= 1e-6 * want.abs().max(1e-3),
                "{direction:?} [{i}]: {} vs Eq. 11/12's {}",
                gradient[i],
                want
            );
        }
        // D itself: Eq. 7 / Eq. 8.
        let d = s.direction_term(&s.constant(&best));
        let want =
            if direction == Direction::L1 { kappa * diff.iter().map(|d| d.abs()).sum::<f64>() } else { kappa * norm };
        assert!((d - want).abs() < 1e-4 * want, "{direction:?}: D = {d} vs {want}");
    }
    let off = sac(layout, Direction::None, 0.01);
    let best = best_near(&off.actor_blob(), n, 4);
    let constant = off.constant(&best);
    assert!(off.direction_gradient(&constant).iter().all(|&g| g == 0.0));
}

#[test]
fn actor_blob_run_by_the_worker_gives_the_tch_actors_actions() {
    for (obs_dim, act_dim) in [(17, 6), (11, 3), (4, 1), (105, 8)] {
        let layout = PolicyLayout::paper(obs_dim, act_dim);
        let s = sac(layout, Direction::None, 0.0);
        let mut rng = NoiseRng::new(obs_dim as u64);
        let b = 64;
        let obs: Vec<f32> = (0..b * obs_dim).map(|_| (3.0 * rng.standard_normal()) as f32).collect();
        let eps: Vec<f32> = (0..b * act_dim).map(|_| rng.standard_normal() as f32).collect();
        let (mean, log_std) = s.actor_forward(&Tensor::from_slice(&obs).view([b as i64, obs_dim as i64]));
        let std = log_std.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64).exp();
        let eps_t = Tensor::from_slice(&eps).view([b as i64, act_dim as i64]);
        let det: Vec<f32> = Vec::try_from(&mean.tanh().view([-1])).unwrap();
        let sto: Vec<f32> = Vec::try_from(&(&mean + std * eps_t).tanh().view([-1])).unwrap();
        let mut policy = Policy::new(layout, &s.actor_blob()).unwrap();
        let (mut d, mut st) = (vec![0f32; act_dim], vec![0f32; act_dim]);
        for k in 0..b {
            let o: Vec<f64> = obs[k * obs_dim..(k + 1) * obs_dim].iter().map(|&v| v as f64).collect();
            policy.act_deterministic(&o, &mut d);
            policy.act_stochastic(&o, &eps[k * act_dim..(k + 1) * act_dim], &mut st);
            for i in 0..act_dim {
                assert!(
                    (d[i] - det[k * act_dim + i]).abs() < 1e-5,
                    "det {k},{i}: {} vs {}",
                    d[i],
                    det[k * act_dim + i]
                );
                assert!(
                    (st[i] - sto[k * act_dim + i]).abs() < 1e-5,
                    "sto {k},{i}: {} vs {}",
                    st[i],
                    sto[k * act_dim + i]
                );
            }
        }
    }
}

#[test]
fn actor_maps_to_and_from_the_flat_layout() {
    let layout = PolicyLayout::paper(8, 2);
    let mut s = sac(layout, Direction::None, 0.0);
    let before = s.actor_blob();
    assert_eq!(before.len(), layout.actor_len());
    let n = layout.individual_len();
    let individual: Vec<f32> = (0..n).map(|i| (i as f32 * 0.001).sin()).collect();
    s.set_actor_individual(&individual);
    let after = s.actor_blob();
    assert_eq!(&after[..n], &individual[..]);
    assert_eq!(&after[n..], &before[n..], "the log-std head is not part of the individual");
    // The flat tensor is the network: fc1's first weight row is the blob's first `obs_dim` values.
    let obs = Tensor::from_slice(&[1f32, 0., 0., 0., 0., 0., 0., 0.]).view([1, 8]);
    let (mean, _) = s.actor_forward(&obs);
    let mut p = Policy::new(layout, &after).unwrap();
    let want = p.mean(&[1.0, 0., 0., 0., 0., 0., 0., 0.]).to_vec();
    let got: Vec<f32> = Vec::try_from(&mean.view([-1])).unwrap();
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() < 1e-5 * w.abs().max(1.0), "{g} vs {w}");
    }
}

//! Rollouts: reproducible from (blob, seed, sign, lambda, env seed), mirrored, with consistent
//! transitions, and refusing what they cannot run.

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::{fill_standard_normal, perturb};
use aerl_worker::{Env, EnvId, Episode, Mode, Policy, Roller, RolloutError, RolloutRequest};

fn roller(env: EnvId) -> Roller {
    let assets = std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("run through scripts/test.sh"));
    Roller::new(Env::new(env, &assets).unwrap(), PolicyLayout::paper(env.obs_dim(), env.act_dim()))
}

fn blob(layout: PolicyLayout, actor: bool, seed: u64) -> Vec<f32> {
    let mut b = vec![0f32; if actor { layout.actor_len() } else { layout.individual_len() }];
    fill_standard_normal(seed, &mut b);
    b.iter_mut().for_each(|v| *v *= 0.05);
    b
}

/// The tests' episode: seed 5's noise at lambda 0.05, episode seed 9, transitions recorded.
fn episode(mode: Mode) -> Episode {
    Episode { noise_seed: 5, sign: 1.0, lambda: 0.05, mode, env_seed: 9, record: true }
}

fn req(blob: &[f32], mode: Mode) -> RolloutRequest<&[f32]> {
    RolloutRequest { blob, episode: episode(mode) }
}

#[test]
fn same_request_same_bits_and_mirrors_differ() {
    let mut r = roller(EnvId::HalfCheetah);
    let b = blob(r.layout(), false, 1);
    let a = r.run(&req(&b, Mode::Deterministic)).unwrap();
    let again = r.run(&req(&b, Mode::Deterministic)).unwrap();
    assert_eq!(a, again);
    assert_eq!(a.steps, 1000);
    let mirror = r
        .run(&RolloutRequest { blob: &b[..], episode: Episode { sign: -1.0, ..episode(Mode::Deterministic) } })
        .unwrap();
    assert_ne!(a.fitness, mirror.fitness);
    // The rollout runs exactly base + s * lambda * eps(seed): rebuilding it by hand gives the same episode.
    let mut theta = vec![0f32; b.len()];
    perturb(&b, 5, 0.05, &mut theta);
    let by_hand = r
        .run(&RolloutRequest { blob: &theta[..], episode: Episode { lambda: 0.0, ..episode(Mode::Deterministic) } })
        .unwrap();
    assert_eq!(by_hand, a);
}

#[test]
fn transitions_chain_and_sum_to_the_fitness() {
    for id in [EnvId::Hopper, EnvId::InvertedPendulum] {
        let mut r = roller(id);
        let b = blob(r.layout(), true, 2);
        for mode in [Mode::Deterministic, Mode::Stochastic, Mode::Random] {
            let out = r.run(&req(&b, mode)).unwrap();
            let tr = out.transitions.unwrap();
            let (o, n) = (tr.obs_dim, tr.len());
            assert_eq!(n, out.steps as usize);
            assert_eq!((tr.obs.len(), tr.next_obs.len(), tr.act.len()), (n * o, n * o, n * tr.act_dim));
            for t in 0..n - 1 {
                assert_eq!(tr.next_obs[t * o..(t + 1) * o], tr.obs[(t + 1) * o..(t + 2) * o], "{id} {mode:?} t={t}");
                assert!(!tr.terminated[t]);
            }
            assert_eq!(tr.terminated[n - 1], out.terminated);
            assert!(tr.act.iter().all(|a| (-1.0..=1.0).contains(a)));
            let sum: f64 = tr.reward.iter().map(|&r| r as f64).sum();
            assert!((sum - out.fitness).abs() < 1e-4 * n as f64, "{id} {mode:?}: {sum} vs {}", out.fitness);
        }
    }
}

#[test]
fn stochastic_actions_follow_the_actor_and_random_ignores_it() {
    let mut r = roller(EnvId::Swimmer);
    let layout = r.layout();
    let b = blob(layout, true, 3);
    let s1 = r.run(&req(&b, Mode::Stochastic)).unwrap();
    let s2 = r
        .run(&RolloutRequest { blob: &b[..], episode: Episode { env_seed: 10, ..episode(Mode::Stochastic) } })
        .unwrap();
    assert_ne!(s1.fitness, s2.fitness, "a new episode seed draws new action noise");
    // The first stochastic action is tanh(mean + std * eps) of the first observation.
    let tr = s1.transitions.unwrap();
    let mut theta = b.clone();
    perturb(&b[..layout.individual_len()], 5, 0.05, &mut theta[..layout.individual_len()]);
    let mut p = Policy::new(layout, &theta).unwrap();
    let obs0: Vec<f64> = tr.obs[..layout.obs_dim].iter().map(|&v| v as f64).collect();
    let (mut det, mut first) = (vec![0f32; 2], vec![0f32; 2]);
    p.act_deterministic(&obs0, &mut det);
    assert_ne!(det[..], tr.act[..2], "stochastic actions must carry noise");
    let mut rng = aerl_proto::noise::NoiseRng::new(aerl_proto::noise::derive_seed(9, 1));
    let eps: Vec<f32> = (0..2).map(|_| rng.standard_normal() as f32).collect();
    p.act_stochastic(&obs0, &eps, &mut first);
    assert_eq!(first[..], tr.act[..2]);
    let empty: Vec<f32> = Vec::new();
    let rand = r.run(&req(&empty, Mode::Random)).unwrap();
    assert_eq!(rand.steps, 1000);
}

#[test]
fn refuses_what_it_cannot_run() {
    let mut r = roller(EnvId::Hopper);
    let ind = blob(r.layout(), false, 4);
    assert!(matches!(r.run(&req(&ind, Mode::Stochastic)), Err(RolloutError::NeedsActor { .. })));
    assert!(matches!(r.run(&req(&ind[1..], Mode::Deterministic)), Err(RolloutError::Policy(_))));
    assert!(matches!(
        r.run(&RolloutRequest { blob: &ind[..], episode: Episode { sign: 0.5, ..episode(Mode::Deterministic) } }),
        Err(RolloutError::BadSign(_))
    ));
    assert!(matches!(
        r.run(&RolloutRequest {
            blob: &ind[..],
            episode: Episode { lambda: f32::NAN, ..episode(Mode::Deterministic) }
        }),
        Err(RolloutError::BadLambda(_))
    ));
    let mut nan = ind.clone();
    nan[3] = f32::INFINITY;
    assert!(r.run(&req(&nan, Mode::Deterministic)).is_err());
}

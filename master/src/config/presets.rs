//! The presets: the paper's algorithm (`aesac`, Table 1 and spec section 3 defaults), its
//! comparisons (`esac`, `sac`, `es`), its ablations and the replay-matched controls.

use anyhow::bail;

use super::{Config, CrossoverPartner, EsGradientOver, Mode, MutationSchedule, ReplaySource};
use crate::algo::sac::Direction;

/// The presets: the paper's algorithm, its comparisons and ablations.
pub const PRESETS: [&str; 10] =
    ["aesac", "aesac-l1", "esac", "esac-adaptive", "esac-l1", "esac-l2", "sac", "es", "sac-more-data", "sac-perturbed"];

/// The configuration of preset `name` (paper Table 1 and spec section 3 defaults).
pub fn preset(name: &str) -> anyhow::Result<Config> {
    let aesac = Config {
        preset: "aesac".into(),
        mode: Mode::PopulationSac,
        env: "HalfCheetah-v5".into(),
        seed: 0,
        generations: 1000,
        max_sac_updates: 0,
        hidden: aerl_proto::layout::PAPER_HIDDEN,
        n_all: 10,
        n_rl: 4,
        crossover_fraction: 0.4,
        crossover_partner: CrossoverPartner::Mean,
        beta_es: 0.005,
        es_gradient: EsGradientOver::All,
        shared_episode_seed: true,
        lambda_start: 0.06,
        lambda_final: 0.01,
        mutation_schedule: MutationSchedule::Decay,
        n_decay: 0,
        amt_every: 20,
        amt_clip: 1e-4,
        adaptive: true,
        chi: 1.0,
        l_min: 0.2,
        l_max: 0.5,
        v_b: 0.3,
        v_max: 0.6,
        direction: Direction::L2,
        kappa: 0.01,
        direction_steps: 100,
        cem_rl_steps: 0,
        beta_rl: 3e-4,
        gamma: 0.99,
        tau: 0.005,
        squash_epsilon: 0.0,
        batch_size: 256,
        replay_capacity: 1_000_000,
        replay_source: ReplaySource::All,
        start_steps: 10_000,
        start_steps_at_once: false,
        sac_explore_episodes: 1,
        sac_updates_per_phase: 1000,
        sac_catch_up: true,
        eval_episodes: 0,
        mean_eval_every: 5,
        actor_eval_every: 5,
        checkpoint_every: 10,
        task_timeout_s: 300.0,
        verify_fraction: 0.0,
        diversity_every: 50,
        device: "auto".into(),
    };
    let esac = Config {
        preset: "esac".into(),
        adaptive: false,
        direction: Direction::None,
        mutation_schedule: MutationSchedule::Amt,
        sac_catch_up: false,
        ..aesac.clone()
    };
    let with = |base: &Config, preset: &str| Config { preset: preset.into(), ..base.clone() };
    Ok(match name {
        "aesac" => aesac,
        "aesac-l1" => Config { direction: Direction::L1, ..with(&aesac, name) },
        "esac" => esac,
        "esac-adaptive" => Config { adaptive: true, sac_catch_up: true, ..with(&esac, name) },
        "esac-l1" => Config { direction: Direction::L1, ..with(&esac, name) },
        "esac-l2" => Config { direction: Direction::L2, ..with(&esac, name) },
        "sac" => Config {
            mode: Mode::Sac,
            n_all: 0,
            n_rl: 0,
            crossover_fraction: 0.0,
            adaptive: false,
            direction: Direction::None,
            eval_episodes: 1,
            mean_eval_every: 0,
            actor_eval_every: 0,
            sac_updates_per_phase: 0,
            sac_catch_up: false,
            ..with(&aesac, name)
        },
        "es" => Config {
            mode: Mode::Population,
            n_rl: 0,
            actor_eval_every: 0,
            crossover_fraction: 0.0,
            adaptive: false,
            direction: Direction::None,
            sac_catch_up: false,
            ..with(&aesac, name)
        },
        // The replay-matched controls: aesac's env steps and SAC updates (a phase of
        // `sac_updates_per_phase` every generation), with a population that does not evolve.
        "sac-more-data" | "sac-perturbed" => Config {
            mode: if name == "sac-more-data" { Mode::SacMoreData } else { Mode::SacPerturbed },
            n_rl: 0,
            crossover_fraction: 0.0,
            adaptive: false,
            direction: Direction::None,
            sac_catch_up: false,
            mean_eval_every: 0,
            // Stochastic episodes of one actor: each its own episode seed, no snapshots of
            // identical parameters.
            shared_episode_seed: name == "sac-perturbed",
            diversity_every: if name == "sac-perturbed" { aesac.diversity_every } else { 0 },
            ..with(&aesac, name)
        },
        other => bail!("unknown preset {other:?}; expected one of: {}", PRESETS.join(", ")),
    })
}

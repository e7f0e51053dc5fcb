//! The modes: which parts of AESAC a run has, and which keys each reads.

use serde::{Deserialize, Serialize};

/// Which parts of AESAC a run has; each preset sets it, and a key its mode does not read is
/// refused ([`super::Config::refuse_unused`]), never ignored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// A population and SAC feeding each other (`aesac`, `esac` and their variants).
    PopulationSac,
    /// SAC alone (`sac`): each generation its exploration episodes, its updates, an evaluation.
    Sac,
    /// The population alone, no SAC (`es`).
    Population,
    /// A replay-matched control, more data and no evolution (`sac-more-data`): SAC, and every
    /// generation `N_ALL` stochastic episodes of its current actor (no mutation) for the replay.
    SacMoreData,
    /// A replay-matched control, perturbation and no evolution (`sac-perturbed`): SAC, and every
    /// generation `N_ALL` mutated copies of its actor (mirrored parameter noise at `lambda`); no
    /// ES mean, no elites, no crossover.
    SacPerturbed,
}

impl Mode {
    /// The preset whose values stand for the keys this mode does not read.
    pub(super) fn reference(self) -> &'static str {
        match self {
            Mode::PopulationSac => "aesac",
            Mode::Sac => "sac",
            Mode::Population => "es",
            Mode::SacMoreData => "sac-more-data",
            Mode::SacPerturbed => "sac-perturbed",
        }
    }

    /// What the mode runs, in words.
    pub(super) fn describe(self) -> &'static str {
        match self {
            Mode::PopulationSac => "a population and SAC (presets aesac, esac and their variants)",
            Mode::Sac => "SAC alone, no population (preset sac)",
            Mode::Population => "the population alone, no SAC (preset es)",
            Mode::SacMoreData => {
                "SAC with N_ALL stochastic episodes of its actor a generation, no evolution (preset sac-more-data)"
            }
            Mode::SacPerturbed => {
                "SAC with N_ALL mutated copies of its actor a generation, no evolution (preset sac-perturbed)"
            }
        }
    }

    /// Whether this mode reads `key`.
    pub fn reads(self, key: &str) -> bool {
        !self.unused().any(|k| k == key)
    }

    /// The keys this mode does not read.
    pub(super) fn unused(self) -> impl Iterator<Item = &'static str> {
        // Read only where an evolving population and SAC both run: the adaptive module (`N_RL`,
        // `RL_Flag`), the policy direction towards the population's best, the phases' catch-up of
        // the generations the module skipped, CEM-RL's actor steps through the critics.
        const BOTH: &[&str] = &[
            "n_rl",
            "adaptive",
            "chi",
            "l_min",
            "l_max",
            "v_b",
            "v_max",
            "direction",
            "kappa",
            "direction_steps",
            "sac_catch_up",
            "cem_rl_steps",
        ];
        // The SAC actor's evaluations beside a population.
        const ACTOR_EVAL: &[&str] = &["actor_eval_every"];
        // Evolution's own: crossover, the ES mean's update and its evaluations.
        const EVOLUTION: &[&str] =
            &["crossover_fraction", "crossover_partner", "beta_es", "es_gradient", "mean_eval_every"];
        // Mutation's: the rate and its schedule, mirrored pairs' episodes, the parameter snapshots.
        const MUTATION: &[&str] = &[
            "shared_episode_seed",
            "lambda_start",
            "lambda_final",
            "mutation_schedule",
            "n_decay",
            "amt_every",
            "amt_clip",
            "diversity_every",
        ];
        // SAC's own: its learner, replay and phases, its actor's evaluations.
        const SAC: &[&str] = &[
            "max_sac_updates",
            "beta_rl",
            "gamma",
            "tau",
            "squash_epsilon",
            "batch_size",
            "replay_capacity",
            "replay_source",
            "start_steps",
            "start_steps_at_once",
            "sac_explore_episodes",
            "sac_updates_per_phase",
            "eval_episodes",
        ];
        // The `sac` preset's own evaluation episodes.
        const SAC_EVAL: &[&str] = &["eval_episodes"];
        let lists: &[&[&str]] = match self {
            Mode::PopulationSac => &[SAC_EVAL],
            Mode::Sac => &[&["n_all"], EVOLUTION, MUTATION, BOTH, ACTOR_EVAL],
            Mode::Population => &[SAC, BOTH, ACTOR_EVAL],
            Mode::SacMoreData => &[SAC_EVAL, EVOLUTION, MUTATION, BOTH],
            Mode::SacPerturbed => &[SAC_EVAL, EVOLUTION, BOTH],
        };
        lists.iter().flat_map(|l| l.iter().copied())
    }
}

//! Variants of the generation with SAC: each a small piece, in a file of its own, that plugs
//! into the population and SAC components at the hooks of [`Variant`], so that the generation
//! ([`super::population_sac`]) has no branch for any of them. `docs/extending.md` walks through
//! adding one.
//!
//! - [`Aesac`]: the paper's own generation (no hook changed): `aesac`, `esac` and their ablations;
//! - [`CemRlSteps`]: CEM-RL's actor steps through the critics (`cem_rl_steps`);
//! - [`MoreData`]: the replay-matched control `sac-more-data` (copies of the actor, no evolution);
//! - [`Perturbed`]: the replay-matched control `sac-perturbed` (mutated copies, no evolution).

mod cem_rl_steps;
mod controls;

pub use self::cem_rl_steps::CemRlSteps;
pub use self::controls::{MoreData, Perturbed};

use aerl_proto::messages::Episode;

use super::sac_learner::SacLearner;
use crate::algo::population::Slot;
use crate::config::{Config, Mode};
use crate::runtime::evaluator::EvalTask;

/// The hooks a variant may change; each default is the paper's generation.
pub trait Variant {
    /// `N_RL` of the first generation, from the configured `n_rl` of a population of `n_all`.
    fn first_n_rl(&self, n_rl: usize, _n_all: usize) -> usize {
        n_rl
    }

    /// Whether the population evolves: its ES mean is updated and its elites bred. The
    /// replay-matched controls' population is copies of the actor, with no ES mean of its own.
    fn evolves(&self) -> bool {
        true
    }

    /// Changes one composed individual's episode (its mutation, how it acts).
    fn shape(&self, _episode: &mut Episode) {}

    /// Which of the crossover and ES slots (`slots`, from the first after the RL ones) wait
    /// until the generation starts, as indices into `slots`.
    fn hold(&self, _slots: &[Slot]) -> Vec<usize> {
        Vec::new()
    }

    /// When the generation starts, with SAC as the last phase left it: rewrites the `held`
    /// tasks of `tasks`, and says what it did.
    fn start(&self, _sac: &SacLearner, _generation: u64, held: &[usize], tasks: &mut [EvalTask]) -> Started {
        debug_assert!(held.is_empty(), "a variant that holds tasks back must start them");
        Started::nothing(tasks.len())
    }
}

/// What a variant did when its generation started.
#[derive(Clone, Debug, Default)]
pub struct Started {
    /// Per task: `(theta - base) / lambda` for an individual the variant moved from
    /// `base + s lambda eps`, `None` for the others (the ES update reads it, see
    /// [`crate::algo::es::Member::moved`]).
    pub moved: Vec<Option<Vec<f32>>>,
    /// Seconds the learner spent on it (`None` where it did nothing).
    pub seconds: Option<f64>,
    /// CEM-RL's steps: mean over the stepped individuals of how much their steps raised
    /// `min_j Q_j(s, tanh(mu(s)))` on their first minibatch.
    pub q_gain: Option<f64>,
}

impl Started {
    /// Nothing moved among `tasks` tasks.
    pub fn nothing(tasks: usize) -> Self {
        Started { moved: vec![None; tasks], seconds: None, q_gain: None }
    }
}

/// The paper's generation, with no hook changed.
pub struct Aesac;

impl Variant for Aesac {}

/// The variant `cfg` runs.
pub fn of(cfg: &Config) -> Box<dyn Variant> {
    match cfg.mode {
        Mode::SacMoreData => Box::new(MoreData),
        Mode::SacPerturbed => Box::new(Perturbed),
        _ if cfg.cem_rl_steps > 0 => {
            Box::new(CemRlSteps { steps: cfg.cem_rl_steps, seed: cfg.seed, batch_size: cfg.batch_size })
        }
        _ => Box::new(Aesac),
    }
}

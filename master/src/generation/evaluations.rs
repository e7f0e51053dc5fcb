//! The evaluations beside a population's generation: every `mean_eval_every` generations one
//! deterministic episode of the ES mean, every `actor_eval_every` one of the SAC actor, each on
//! an episode seed of its own stream for that generation, so that running them or not draws
//! nothing from any other stream. Nothing they return reaches the replay or the ranking.

use aerl_proto::messages::Mode;
use aerl_proto::noise::derive_seed;
use aerl_proto::rollout::Rollout;

use super::{StepCounts, stream};
use crate::config::Config;
use crate::runtime::evaluator::{Base, Batch, EvalTask, Evaluator};

/// One evaluated policy's schedule.
#[derive(Clone, Copy, Debug)]
pub struct Evaluation {
    /// Every this many generations (0: never).
    every: u64,
    /// Its episode seeds' stream of the run seed.
    stream_seed: u64,
}

impl Evaluation {
    /// The ES mean's evaluations of `cfg`.
    pub fn of_mean(cfg: &Config) -> Self {
        Evaluation { every: cfg.mean_eval_every, stream_seed: derive_seed(cfg.seed, stream::MEAN_EVAL) }
    }

    /// The SAC actor's evaluations of `cfg` beside a population.
    pub fn of_actor(cfg: &Config) -> Self {
        Evaluation { every: cfg.actor_eval_every, stream_seed: derive_seed(cfg.seed, stream::ACTOR_EVAL) }
    }

    /// Submits `policy`'s episode of `generation` where one is due.
    pub fn submit(&self, ev: &mut dyn Evaluator, generation: u64, policy: Base) -> anyhow::Result<Option<Batch>> {
        if self.every == 0 || !generation.is_multiple_of(self.every) {
            return Ok(None);
        }
        let env_seed = derive_seed(self.stream_seed, generation);
        Ok(Some(ev.submit(vec![EvalTask::unmutated(policy, Mode::Deterministic, env_seed, false)])?))
    }
}

/// The return of an evaluation episode, its steps counted as evaluation steps.
pub fn evaluated(out: Option<Vec<Rollout>>, steps: &mut StepCounts) -> Option<f64> {
    let out = out?;
    steps.evaluated(&out);
    out.first().map(|r| r.fitness)
}

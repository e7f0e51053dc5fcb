//! The `sac` preset's generation: SAC alone. Its exploration episodes, its updates (one per
//! exploration step after the random start steps), then `eval_episodes` deterministic episodes
//! of the actor.

use aerl_proto::messages::Mode;
use aerl_proto::noise::NoiseRng;

use super::sac_learner::SacLearner;
use super::{Outcome, StepCounts};
use crate::algo::population::ranks;
use crate::config::Config;
use crate::runtime::evaluator::{Base, EvalTask, Evaluator};

/// SAC alone.
pub struct SacAlone {
    pub sac: SacLearner,
    /// Seeds of the evaluation episodes.
    pub(crate) env_rng: NoiseRng,
    eval_episodes: usize,
}

impl SacAlone {
    /// SAC of `cfg`, its evaluation episodes' seeds from `env_rng`.
    pub fn new(cfg: &Config, sac: SacLearner, env_rng: NoiseRng) -> Self {
        SacAlone { sac, env_rng, eval_episodes: cfg.eval_episodes }
    }

    /// One generation.
    pub fn generation(&mut self, ev: &mut dyn Evaluator, steps: &mut StepCounts) -> anyhow::Result<Outcome> {
        let batch = self.sac.explore(ev)?;
        let stats = self.sac.train(ev, batch, 1, None, steps)?;
        let sac = &self.sac.sac;
        let base = Base::from(&sac.actor_blob()[..sac.layout.individual_len()]);
        let tasks: Vec<EvalTask> = (0..self.eval_episodes)
            .map(|_| EvalTask::unmutated(base.clone(), Mode::Deterministic, self.env_rng.next_u64(), false))
            .collect();
        let out = ev.evaluate(tasks)?;
        steps.evaluated(&out);
        let fitness: Vec<f64> = out.iter().map(|r| r.fitness).collect();
        let n = fitness.len();
        let mean = fitness.iter().sum::<f64>() / n.max(1) as f64;
        Ok(Outcome {
            ranks: ranks(&fitness),
            champion: ((n > 0).then_some(mean), base.to_vec()),
            fitness,
            kinds: vec!["actor"; n],
            paired: vec![false; n],
            best_kind: "actor",
            n_rl: 0,
            sac_phase: true,
            stats,
            learner_s: stats.seconds,
            ..Outcome::default()
        })
    }
}

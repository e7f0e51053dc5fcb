//! The `es` preset's generation: Algorithm 2 without SAC. The population (crossover and ES
//! individuals, no RL ones) is evaluated and ranked, and the ES mean, the elites and lambda
//! are updated; the next generation is composed at once.

use std::time::Instant;

use super::evaluations::{Evaluation, evaluated};
use super::population::Population;
use super::population_sac::ranked_outcome;
use super::variants::{Aesac, Started};
use super::{Outcome, StepCounts};
use crate::config::Config;
use crate::runtime::evaluator::{Base, Evaluator};

/// The population alone.
pub struct PopulationAlone {
    pub population: Population,
    mean_eval: Evaluation,
}

impl PopulationAlone {
    /// The population of `cfg`.
    pub fn new(cfg: &Config, population: Population) -> Self {
        PopulationAlone { population, mean_eval: Evaluation::of_mean(cfg) }
    }

    /// Generation `g`.
    pub fn generation(
        &mut self,
        ev: &mut dyn Evaluator,
        g: u64,
        steps: &mut StepCounts,
        snapshot: bool,
    ) -> anyhow::Result<Outcome> {
        let mut cohort = self.population.next(ev, &Aesac)?;
        let mean = Base::from(self.population.mean.as_slice());
        // No RL individuals (`N_RL` = 0): an empty batch, as every generation submits one.
        let rl = cohort.submit_rl(ev, &mean)?;
        let mean = self.mean_eval.submit(ev, g, mean)?;
        let noise = cohort.noise(self.population.mean.len());
        let (rollouts, [mean]) = cohort.collect(ev, rl, None, [mean])?;
        rollouts.iter().for_each(|r| steps.env += r.steps as u64);
        let mean_return = evaluated(mean, steps);
        let results_in = Instant::now();
        let n_rl = self.population.n_rl;
        let started = Started::nothing(cohort.tasks.len());
        let cohort = cohort.ranked(rollouts.iter().map(|r| r.fitness).collect(), noise);
        let best = cohort.exact(cohort.best());
        self.population.update(&cohort, &started.moved, true, 0, g);
        self.population.compose_ahead(ev, &Aesac, g)?;
        let learner_s = results_in.elapsed().as_secs_f64();
        let outcome = Outcome { n_rl, learner_s, mean_return, ..Outcome::default() };
        Ok(ranked_outcome(&cohort, best, started, snapshot, outcome))
    }
}

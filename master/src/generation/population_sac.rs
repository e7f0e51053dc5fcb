//! Algorithm 2's generation with a population and SAC (`aesac`, `esac`, their variants and
//! the replay-matched controls):
//!
//! 1. the population: `N_RL` RL individuals (SAC actor + noise), `N_CX` crossover individuals
//!    (crossover(elite_k, ES mean) + noise), the rest ES individuals (mean + noise), noise in
//!    mirrored pairs; composed while the previous SAC phase trained;
//! 2. evaluate them (one deterministic episode each), feed the replay, rank them;
//! 3. the adaptive module: `N_RL` of the next generation (Eq. 6) and, with `RL_Flag`, whether
//!    a SAC phase runs;
//! 4. the ES update (centered ranks, Adam), the elites, the mutation rate (Eq. 13 or AMT);
//! 5. the SAC phase: exploration episodes, then updates whose first `direction_steps` carry
//!    the policy direction towards `phi_best` (Eq. 9).

use std::time::Instant;

use super::evaluations::{Evaluation, evaluated};
use super::phase_control::PhaseControl;
use super::population::{Evaluated, Population};
use super::sac_learner::{PhaseStats, SacLearner};
use super::variants::{Started, Variant};
use super::{Outcome, StepCounts};
use crate::config::Config;
use crate::runtime::evaluator::{Base, Evaluator};

/// A population and SAC, and how they meet.
pub struct PopulationSac {
    pub population: Population,
    pub sac: SacLearner,
    pub control: PhaseControl,
    pub variant: Box<dyn Variant>,
    mean_eval: Evaluation,
    actor_eval: Evaluation,
}

impl PopulationSac {
    /// The components wired as `cfg` asks.
    pub fn new(cfg: &Config, population: Population, sac: SacLearner, variant: Box<dyn Variant>) -> Self {
        PopulationSac {
            population,
            sac,
            control: PhaseControl::new(cfg),
            variant,
            mean_eval: Evaluation::of_mean(cfg),
            actor_eval: Evaluation::of_actor(cfg),
        }
    }

    /// Generation `g` of Algorithm 2.
    pub fn generation(
        &mut self,
        ev: &mut dyn Evaluator,
        g: u64,
        steps: &mut StepCounts,
        snapshot: bool,
    ) -> anyhow::Result<Outcome> {
        // 1. The population, composed ahead (its crossover and ES individuals already running);
        //    its RL individuals are the actor as the last phase left it, and the variant's
        //    held-back individuals start now.
        let mut cohort = self.population.next(ev, &*self.variant)?;
        let actor = self.sac.actor();
        let rl = cohort.submit_rl(ev, &actor)?;
        let started = self.variant.start(&self.sac, g, &cohort.held, &mut cohort.tasks);
        let held = cohort.submit_held(ev)?;
        // The mean these ES individuals were mutated from, and the actor the RL ones were.
        let mean = self.mean_eval.submit(ev, g, Base::from(self.population.mean.as_slice()))?;
        let actor = self.actor_eval.submit(ev, g, actor)?;
        let noise = cohort.noise(self.population.mean.len());
        // 2. Evaluate, feed the replay (in task order), rank.
        let (rollouts, [mean, actor]) = cohort.collect(ev, rl, held, [mean, actor])?;
        self.sac.feed(&rollouts, |i| cohort.slots[i].kind.into(), steps);
        let (mean_return, actor_return) = (evaluated(mean, steps), evaluated(actor, steps));
        let results_in = Instant::now();
        let stepped =
            if cohort.held.is_empty() { Vec::new() } else { started.moved.iter().map(Option::is_some).collect() };
        let cohort = cohort.ranked(rollouts.iter().map(|r| r.fitness).collect(), noise);
        let phi_best = cohort.exact(cohort.best());
        // 3. The adaptive module: N_RL (Eq. 6), RL_Flag and whether a SAC phase runs.
        let n_rl = self.population.n_rl;
        let decision = self.control.decide(&cohort.rank[..cohort.comp.rl], n_rl);
        // 4. The ES update, the elites, lambda.
        self.population.update(&cohort, &started.moved, self.variant.evolves(), decision.n_rl_next, g);
        // 5. The SAC phase last: its exploration episodes go out first, then the next
        //    generation's crossover and ES individuals, which the workers run while SAC trains.
        let explore = if decision.phase { Some(self.sac.explore(ev)?) } else { None };
        self.population.compose_ahead(ev, &*self.variant, g)?;
        let learner_s = results_in.elapsed().as_secs_f64();
        let stats = match explore {
            Some(b) => self.sac.train(ev, b, decision.generations_owed, Some(&phi_best), steps)?,
            None => PhaseStats::default(),
        };
        let outcome = Outcome {
            n_rl,
            sac_phase: decision.phase,
            stats,
            learner_s,
            stepped,
            mean_return,
            actor_return,
            ..Outcome::default()
        };
        Ok(ranked_outcome(&cohort, phi_best, started, snapshot, outcome))
    }
}

/// `outcome` with what the ranked generation `cohort` and its variant's start say.
pub(super) fn ranked_outcome(
    cohort: &Evaluated,
    best: Vec<f32>,
    started: Started,
    snapshot: bool,
    outcome: Outcome,
) -> Outcome {
    let best_i = cohort.best();
    Outcome {
        fitness: cohort.fitness.clone(),
        ranks: cohort.rank.clone(),
        kinds: cohort.kinds(),
        paired: cohort.slots.iter().map(|s| s.paired).collect(),
        best_kind: cohort.slots[best_i].kind.label(),
        elite_kinds: cohort.elite_kinds(),
        actor_steps_s: started.seconds,
        actor_steps_q_gain: started.q_gain,
        champion: (Some(cohort.fitness[best_i]), best),
        individuals: snapshot.then(|| (0..cohort.tasks.len()).map(|i| cohort.exact(i)).collect()),
        ..outcome
    }
}

//! CEM-RL's mechanism (`cem_rl_steps`): the `+eps` half of every crossover and ES pair (and a
//! lone one) is held back when the generation is composed; when it starts, each takes
//! `cem_rl_steps` actor-gradient steps through the SAC critics as the last phase left them
//! ([`crate::algo::sac::actor_steps`]). Its task then carries where it ended, unmutated, and
//! the ES update reads `(theta - base) / lambda` for it ([`crate::algo::es::Member::moved`]),
//! so the population carries the critics' gradient into the ES mean.

use std::time::Instant;

use aerl_proto::noise::{NoiseRng, derive_seed, perturb};

use super::{Started, Variant};
use crate::algo::population::Slot;
use crate::generation::sac_learner::SacLearner;
use crate::generation::stream;
use crate::runtime::evaluator::{Base, EvalTask};

/// CEM-RL's actor steps.
pub struct CemRlSteps {
    /// Actor-gradient steps per held individual (`cem_rl_steps`).
    pub steps: u64,
    /// The run's seed: each generation's minibatches come from a stream of their own.
    pub seed: u64,
    /// Minibatch size of a step.
    pub batch_size: usize,
}

impl Variant for CemRlSteps {
    fn hold(&self, slots: &[Slot]) -> Vec<usize> {
        (0..slots.len()).filter(|&i| slots[i].sign > 0.0).collect()
    }

    /// Steps the held tasks (once SAC has updated; before that they run as composed) and
    /// rewrites each as its stepped parameters, unmutated.
    fn start(&self, learner: &SacLearner, generation: u64, held: &[usize], tasks: &mut [EvalTask]) -> Started {
        let mut started = Started::nothing(tasks.len());
        let (sac, replay) = (&learner.sac, &learner.replay);
        if held.is_empty() || sac.updates == 0 {
            return started;
        }
        let clock = Instant::now();
        let n = sac.layout.individual_len();
        let mut rng = NoiseRng::new(derive_seed(derive_seed(self.seed, stream::ACTOR_STEPS), generation));
        let mut gain = 0.0;
        for &i in held {
            let task = &mut tasks[i];
            let base = &task.blob[..n];
            let e = task.episode;
            let mut start = vec![0f32; n];
            perturb(base, e.noise_seed, e.sign * e.lambda, &mut start);
            let (theta, [before, after]) =
                sac.actor_steps(&start, self.steps, || replay.sample_with(&mut rng, self.batch_size, sac.device));
            gain += before - after;
            started.moved[i] = Some(theta.iter().zip(base).map(|(t, b)| (t - b) / e.lambda).collect());
            task.blob = Base::from(theta);
            task.episode.lambda = 0.0;
        }
        started.seconds = Some(clock.elapsed().as_secs_f64());
        started.q_gain = Some(gain / held.len() as f64);
        started
    }
}

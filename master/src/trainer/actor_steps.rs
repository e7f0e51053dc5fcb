//! CEM-RL's mechanism in the generation loop (`cem_rl_steps`): when a generation starts, each
//! individual its composition held back (the `+eps` half of every crossover and ES pair, and a
//! lone one) takes `cem_rl_steps` actor-gradient steps through the SAC critics as the last phase
//! left them ([`crate::algo::sac::actor_steps`]). Its task then carries where it ended, unmutated,
//! and the ES update reads `(theta - base) / lambda` for it ([`crate::algo::es::Member::moved`]),
//! so the population carries the critics' gradient into the ES mean.

use std::time::Instant;

use aerl_proto::noise::{NoiseRng, derive_seed, perturb};

use super::{Trainer, stream};
use crate::runtime::evaluator::{Base, EvalTask, Evaluator};

/// What the actor steps of one generation did.
pub(super) struct StepsTaken {
    /// Per task: `(theta - base) / lambda` for a stepped individual, `None` for the others.
    pub(super) moved: Vec<Option<Vec<f32>>>,
    /// Seconds the learner spent on the steps (`None` without them).
    pub(super) seconds: Option<f64>,
    /// Mean over the stepped individuals of how much their steps raised `min_j Q_j(s,
    /// tanh(mu(s)))` on their first minibatch.
    pub(super) q_gain: Option<f64>,
}

impl<E: Evaluator> Trainer<E> {
    /// Steps the held-back tasks `held` of `tasks` (once SAC has updated; before that they run
    /// as composed) and rewrites each as its stepped parameters, unmutated.
    pub(super) fn take_actor_steps(&self, held: &[usize], tasks: &mut [EvalTask]) -> StepsTaken {
        let mut taken = StepsTaken { moved: vec![None; tasks.len()], seconds: None, q_gain: None };
        let (Some(sac), Some(replay)) = (self.sac.as_ref(), self.replay.as_ref()) else { return taken };
        if held.is_empty() || sac.updates == 0 {
            return taken;
        }
        let started = Instant::now();
        let n = self.layout.individual_len();
        let mut rng = NoiseRng::new(derive_seed(derive_seed(self.cfg.seed, stream::ACTOR_STEPS), self.generation));
        let mut gain = 0.0;
        for &i in held {
            let task = &mut tasks[i];
            let base = &task.blob[..n];
            let e = task.episode;
            let mut start = vec![0f32; n];
            perturb(base, e.noise_seed, e.sign * e.lambda, &mut start);
            let (theta, [before, after]) = sac.actor_steps(&start, self.cfg.cem_rl_steps, || {
                replay.sample_with(&mut rng, self.cfg.batch_size, sac.device)
            });
            gain += before - after;
            taken.moved[i] = Some(theta.iter().zip(base).map(|(t, b)| (t - b) / e.lambda).collect());
            task.blob = Base::from(theta);
            task.episode.lambda = 0.0;
        }
        taken.seconds = Some(started.elapsed().as_secs_f64());
        taken.q_gain = Some(gain / held.len() as f64);
        taken
    }
}

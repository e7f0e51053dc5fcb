//! A SAC phase of the generation loop: the exploration episodes of the actor, then the updates
//! the phase owes (with the catch-up, those of every generation since the previous phase), the
//! first `direction_steps` directed towards `phi_best` (Eq. 9), and their statistics.

use std::time::Instant;

use aerl_worker::Mode;

use super::Trainer;
use crate::algo::replay::Source;
use crate::algo::sac::{Direction, UpdateStats};
use crate::runtime::evaluator::{Base, Batch, EvalTask, Evaluator};

impl<E: Evaluator> Trainer<E> {
    /// Submits a SAC phase's exploration episodes of the actor (uniform random actions until the
    /// replay holds `start_steps` transitions).
    pub(super) fn explore(&mut self) -> anyhow::Result<Batch> {
        self.explore_episodes(self.cfg.sac_explore_episodes)
    }

    /// Submits `episodes` exploration episodes of the actor, random or stochastic as
    /// [`Trainer::explore`]'s.
    fn explore_episodes(&mut self, episodes: usize) -> anyhow::Result<Batch> {
        let replay_len = self.replay.as_ref().unwrap().len();
        let mode = if replay_len < self.cfg.start_steps { Mode::Random } else { Mode::Stochastic };
        let blob = Base::from(self.sac.as_ref().unwrap().actor_blob());
        let tasks: Vec<EvalTask> =
            (0..episodes).map(|_| EvalTask::unmutated(blob.clone(), mode, self.explore_rng.next_u64(), true)).collect();
        self.evaluator.submit(tasks)
    }

    /// The rest of a SAC phase: collects the exploration episodes (with `start_steps_at_once`,
    /// random ones until the replay holds `start_steps` transitions), then runs
    /// `generations_owed x sac_updates_per_phase` updates (0: one per exploration step) once the
    /// replay holds `start_steps` transitions, the first `direction_steps` of them directed
    /// towards this generation's best individual; never past `max_sac_updates`.
    pub(super) fn train(&mut self, exploration: Batch, generations_owed: u64) -> anyhow::Result<PhaseStats> {
        let out = self.collect(exploration, |_| Source::Exploration)?;
        let explored: u64 = out.iter().map(|r| r.steps as u64).sum();
        if self.cfg.start_steps_at_once {
            self.fill_to_start_steps(explored as f64 / out.len().max(1) as f64)?;
        }
        let updates = if self.cfg.sac_updates_per_phase == 0 {
            explored
        } else {
            generations_owed * self.cfg.sac_updates_per_phase
        };
        let mut stats = PhaseStats::default();
        if self.replay.as_ref().unwrap().len() < self.cfg.start_steps {
            return Ok(stats);
        }
        let sac = self.sac.as_mut().unwrap();
        // The budget is a ceiling: a phase (a catch-up one too) stops where it reaches it.
        let updates = match self.cfg.max_sac_updates {
            0 => updates,
            max => updates.min(max.saturating_sub(sac.updates)),
        };
        // phi_best is frozen for the phase (a constant, no gradient).
        let directed = self.cfg.direction != Direction::None && self.cfg.uses_population();
        let best = directed.then(|| sac.constant(&self.last_best));
        let replay = self.replay.as_mut().unwrap();
        let t = Instant::now();
        for u in 0..updates {
            let batch = replay.sample(self.cfg.batch_size, sac.device);
            let guide = if u < self.cfg.direction_steps { best.as_ref() } else { None };
            let s = sac.update(&batch, guide);
            stats.add(&s, guide.is_some());
        }
        stats.seconds = t.elapsed().as_secs_f64();
        Ok(stats)
    }

    /// SAC's random start steps all at once (`start_steps_at_once`): uniform random episodes
    /// until the replay holds `start_steps` transitions, each round as many as the remaining
    /// steps over the previous round's mean episode length `mean_steps`.
    fn fill_to_start_steps(&mut self, mut mean_steps: f64) -> anyhow::Result<()> {
        loop {
            let held = self.replay.as_ref().unwrap().len();
            if held >= self.cfg.start_steps {
                return Ok(());
            }
            let episodes = ((self.cfg.start_steps - held) as f64 / mean_steps.max(1.0)).ceil().clamp(1.0, 1024.0);
            let batch = self.explore_episodes(episodes as usize)?;
            let out = self.collect(batch, |_| Source::Exploration)?;
            let steps: u64 = out.iter().map(|r| r.steps as u64).sum();
            if self.replay.as_ref().unwrap().len() <= held {
                anyhow::bail!(
                    "start_steps_at_once: {} random episodes ({steps} steps) added nothing to the replay, which holds {held} of start_steps = {}",
                    out.len(),
                    self.cfg.start_steps
                );
            }
            mean_steps = steps as f64 / out.len().max(1) as f64;
        }
    }
}

/// Sums of a phase's update statistics.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct PhaseStats {
    pub(super) updates: u64,
    pub(super) critic: f64,
    pub(super) actor: f64,
    pub(super) alpha: f64,
    pub(super) directed: u64,
    pub(super) direction: f64,
    /// Wall time of the updates.
    pub(super) seconds: f64,
}

impl PhaseStats {
    pub(super) fn add(&mut self, s: &UpdateStats, directed: bool) {
        self.updates += 1;
        self.critic += s.critic_loss;
        self.actor += s.actor_loss;
        self.alpha += s.alpha_loss;
        if directed {
            self.directed += 1;
            self.direction += s.direction;
        }
    }
    pub(super) fn mean(&self, sum: f64) -> f64 {
        if self.updates == 0 { 0.0 } else { sum / self.updates as f64 }
    }
}

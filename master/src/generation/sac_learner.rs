//! SAC as one component of the generation: the learner ([`Sac`]), its replay and its phase.
//! A phase is the actor's exploration episodes, then the updates it owes (with the catch-up,
//! those of every generation since the previous phase), the first `direction_steps` directed
//! towards `phi_best` (Eq. 9), never past `max_sac_updates`.

use std::time::Instant;

use aerl_proto::messages::Mode;
use aerl_proto::noise::NoiseRng;
use aerl_proto::rollout::Rollout;

use super::StepCounts;
use crate::algo::replay::{Replay, Source};
use crate::algo::sac::{Direction, Sac, UpdateStats};
use crate::config::{Config, ReplaySource};
use crate::runtime::evaluator::{Base, Batch, EvalTask, Evaluator};

/// The keys of the config a phase reads.
#[derive(Clone, Debug)]
struct Settings {
    start_steps: usize,
    start_steps_at_once: bool,
    sac_explore_episodes: usize,
    sac_updates_per_phase: u64,
    max_sac_updates: u64,
    batch_size: usize,
    direction: Direction,
    direction_steps: u64,
    replay_source: ReplaySource,
}

/// The SAC component: the learner, its replay and the seeds of its exploration episodes.
pub struct SacLearner {
    pub(crate) sac: Sac,
    pub(crate) replay: Replay,
    /// Seeds of the exploration episodes.
    pub(crate) explore_rng: NoiseRng,
    settings: Settings,
}

impl SacLearner {
    /// SAC of `cfg`, with its replay and its exploration seeds from `explore_seed`.
    pub fn new(cfg: &Config, sac: Sac, replay: Replay, explore_seed: u64) -> Self {
        let settings = Settings {
            start_steps: cfg.start_steps,
            start_steps_at_once: cfg.start_steps_at_once,
            sac_explore_episodes: cfg.sac_explore_episodes,
            sac_updates_per_phase: cfg.sac_updates_per_phase,
            max_sac_updates: cfg.max_sac_updates,
            batch_size: cfg.batch_size,
            direction: cfg.direction,
            direction_steps: cfg.direction_steps,
            replay_source: cfg.replay_source,
        };
        SacLearner { sac, replay, explore_rng: NoiseRng::new(explore_seed), settings }
    }

    /// The actor's whole blob (trunk, mean head, log-std head), as tasks carry it.
    pub fn actor(&self) -> Base {
        Base::from(self.sac.actor_blob())
    }

    /// SAC updates done so far.
    pub fn updates(&self) -> u64 {
        self.sac.updates
    }

    /// The minibatch size of the updates.
    pub fn batch_size(&self) -> usize {
        self.settings.batch_size
    }

    /// Counts the steps of `out` and feeds the replay the transitions it keeps, rollout `i`'s
    /// as coming from `source(i)` (a population's only with `replay_source = "all"`).
    pub fn feed(&mut self, out: &[Rollout], source: impl Fn(usize) -> Source, steps: &mut StepCounts) {
        for (i, r) in out.iter().enumerate() {
            steps.env += r.steps as u64;
            let source = source(i);
            let keep = source == Source::Exploration || self.settings.replay_source == ReplaySource::All;
            if let (Some(tr), true) = (r.transitions.as_ref(), keep) {
                self.replay.push(tr, source);
            }
        }
    }

    /// Submits a phase's exploration episodes of the actor (uniform random actions until the
    /// replay holds `start_steps` transitions).
    pub fn explore(&mut self, ev: &mut dyn Evaluator) -> anyhow::Result<Batch> {
        self.explore_episodes(ev, self.settings.sac_explore_episodes)
    }

    /// Submits `episodes` exploration episodes of the actor, random or stochastic as
    /// [`SacLearner::explore`]'s.
    fn explore_episodes(&mut self, ev: &mut dyn Evaluator, episodes: usize) -> anyhow::Result<Batch> {
        let mode = if self.replay.len() < self.settings.start_steps { Mode::Random } else { Mode::Stochastic };
        let blob = self.actor();
        let tasks: Vec<EvalTask> =
            (0..episodes).map(|_| EvalTask::unmutated(blob.clone(), mode, self.explore_rng.next_u64(), true)).collect();
        ev.submit(tasks)
    }

    /// The rest of a phase: collects the exploration episodes (with `start_steps_at_once`,
    /// random ones until the replay holds `start_steps` transitions), then runs
    /// `generations_owed x sac_updates_per_phase` updates (0: one per exploration step) once
    /// the replay holds `start_steps` transitions, the first `direction_steps` of them directed
    /// towards `phi_best` (Eq. 9; none without a direction); never past `max_sac_updates`.
    pub fn train(
        &mut self,
        ev: &mut dyn Evaluator,
        exploration: Batch,
        generations_owed: u64,
        phi_best: Option<&[f32]>,
        steps: &mut StepCounts,
    ) -> anyhow::Result<PhaseStats> {
        let out = ev.collect(exploration)?;
        self.feed(&out, |_| Source::Exploration, steps);
        let explored: u64 = out.iter().map(|r| r.steps as u64).sum();
        let s = self.settings.clone();
        if s.start_steps_at_once {
            self.fill_to_start_steps(ev, explored as f64 / out.len().max(1) as f64, steps)?;
        }
        let updates = if s.sac_updates_per_phase == 0 { explored } else { generations_owed * s.sac_updates_per_phase };
        let mut stats = PhaseStats::default();
        if self.replay.len() < s.start_steps {
            return Ok(stats);
        }
        // The budget is a ceiling: a phase (a catch-up one too) stops where it reaches it.
        let updates = match s.max_sac_updates {
            0 => updates,
            max => updates.min(max.saturating_sub(self.sac.updates)),
        };
        // phi_best is frozen for the phase (a constant, no gradient).
        let best = phi_best.filter(|_| s.direction != Direction::None).map(|b| self.sac.constant(b));
        let t = Instant::now();
        for u in 0..updates {
            let batch = self.replay.sample(s.batch_size, self.sac.device);
            let guide = if u < s.direction_steps { best.as_ref() } else { None };
            let stats_u = self.sac.update(&batch, guide);
            stats.add(&stats_u, guide.is_some());
        }
        stats.seconds = t.elapsed().as_secs_f64();
        Ok(stats)
    }

    /// SAC's random start steps all at once (`start_steps_at_once`): uniform random episodes
    /// until the replay holds `start_steps` transitions, each round as many as the remaining
    /// steps over the previous round's mean episode length `mean_steps`.
    fn fill_to_start_steps(
        &mut self,
        ev: &mut dyn Evaluator,
        mut mean_steps: f64,
        steps: &mut StepCounts,
    ) -> anyhow::Result<()> {
        let start_steps = self.settings.start_steps;
        loop {
            let held = self.replay.len();
            if held >= start_steps {
                return Ok(());
            }
            let episodes = ((start_steps - held) as f64 / mean_steps.max(1.0)).ceil().clamp(1.0, 1024.0);
            let batch = self.explore_episodes(ev, episodes as usize)?;
            let out = ev.collect(batch)?;
            self.feed(&out, |_| Source::Exploration, steps);
            let ran: u64 = out.iter().map(|r| r.steps as u64).sum();
            if self.replay.len() <= held {
                anyhow::bail!(
                    "start_steps_at_once: {} random episodes ({ran} steps) added nothing to the replay, which holds {held} of start_steps = {start_steps}",
                    out.len(),
                );
            }
            mean_steps = ran as f64 / out.len().max(1) as f64;
        }
    }
}

/// Sums of a phase's update statistics.
#[derive(Clone, Copy, Debug, Default)]
pub struct PhaseStats {
    pub updates: u64,
    pub critic: f64,
    pub actor: f64,
    pub alpha: f64,
    pub directed: u64,
    pub direction: f64,
    /// Wall time of the updates.
    pub seconds: f64,
}

impl PhaseStats {
    /// Adds one update's statistics.
    pub fn add(&mut self, s: &UpdateStats, directed: bool) {
        self.updates += 1;
        self.critic += s.critic_loss;
        self.actor += s.actor_loss;
        self.alpha += s.alpha_loss;
        if directed {
            self.directed += 1;
            self.direction += s.direction;
        }
    }

    /// A sum's mean over the phase's updates (0 without updates).
    pub fn mean(&self, sum: f64) -> f64 {
        if self.updates == 0 { 0.0 } else { sum / self.updates as f64 }
    }
}

//! The trainer: runs the generations of a run's [`Algorithm`] on an [`Evaluator`] and is the
//! one place that ties the algorithm to the runtime and the outputs. Per generation it writes
//! the metrics row and, every `diversity_every` generations, the population's parameter
//! snapshot; it keeps the best policies seen, checkpoints (`checkpoint.rs`) and stops when the
//! run's budget is spent or a stop is asked for.

use std::path::{Path, PathBuf};
use std::time::Instant;

use aerl_node::signals::Stop;
use aerl_proto::layout::PolicyLayout;
use aerl_worker::EnvId;
use anyhow::Context;

use crate::algo::sac::Sac;
use crate::config::Config;
use crate::generation::{Algorithm, Outcome, StepCounts};
use crate::learner::LearnerDevice;
use crate::outputs::metrics::{Metrics, Row};
use crate::runtime::evaluator::Evaluator;

mod checkpoint;

pub use self::checkpoint::TrainerState;

/// A run: its algorithm, its evaluator and what it writes.
pub struct Trainer<E: Evaluator> {
    cfg: Config,
    layout: PolicyLayout,
    evaluator: E,
    algorithm: Algorithm,
    generation: u64,
    steps: StepCounts,
    /// The best policy seen so far and its fitness.
    best: Option<(f64, Vec<f32>)>,
    /// The latest generation's best policy.
    last_best: Vec<f32>,
    started: Instant,
    metrics: Option<Metrics>,
    run_dir: Option<PathBuf>,
}

impl<E: Evaluator> Trainer<E> {
    /// A trainer for `cfg` (validated here) with its SAC learner on `device`, its rollouts on
    /// `evaluator`; with `run_dir` it writes the resolved config, the metrics (see
    /// [`crate::outputs::metrics`]) and the policies there.
    pub fn new(cfg: Config, device: LearnerDevice, evaluator: E, run_dir: Option<&Path>) -> anyhow::Result<Self> {
        cfg.validate()?;
        let layout = cfg.layout()?;
        let algorithm = Algorithm::new(&cfg, layout, device)?;
        let last_best = match algorithm.population() {
            Some(p) => p.mean.clone(),
            None => algorithm.sac().expect("a mode without a population has SAC").sac.actor_blob()
                [..layout.individual_len()]
                .to_vec(),
        };
        let metrics = match run_dir {
            Some(dir) => {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create run directory {}", dir.display()))?;
                std::fs::write(dir.join("config.toml"), cfg.to_toml())?;
                Some(Metrics::new(dir)?)
            }
            None => None,
        };
        Ok(Trainer {
            layout,
            evaluator,
            algorithm,
            generation: 0,
            steps: StepCounts::default(),
            best: None,
            last_best,
            started: Instant::now(),
            metrics,
            run_dir: run_dir.map(Path::to_path_buf),
            cfg,
        })
    }

    /// Generations done.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// The task being trained.
    pub fn env_id(&self) -> EnvId {
        self.cfg.env_id().expect("validated")
    }

    /// The SAC learner, if the preset has one.
    pub fn sac(&self) -> Option<&Sac> {
        self.algorithm.sac().map(|s| &s.sac)
    }

    /// The run's components.
    pub fn algorithm(&self) -> &Algorithm {
        &self.algorithm
    }

    /// The best individual seen so far and its fitness.
    pub fn best(&self) -> Option<&(f64, Vec<f32>)> {
        self.best.as_ref()
    }

    /// The final policy so far: the latest generation's best individual (for `sac`, the actor's).
    pub fn last_best(&self) -> &[f32] {
        &self.last_best
    }

    /// Whether the run is over: `generations` done, or `max_sac_updates` reached.
    pub fn finished(&self) -> bool {
        self.cfg.finished(self.generation, self.algorithm.sac().map_or(0, |s| s.updates()))
    }

    /// Runs until [`Trainer::finished`], checkpointing every `checkpoint_every` generations and
    /// at the end, then writes the policies. Returns `false` if `stop` was asked for (after a
    /// checkpoint at the end of the generation it came in).
    pub fn run(&mut self, stop: &Stop, mut on_row: impl FnMut(&Row)) -> anyhow::Result<bool> {
        while !self.finished() {
            let row = self.step()?;
            on_row(&row);
            let every = self.cfg.checkpoint_every;
            if stop.requested() {
                self.checkpoint()?;
                return Ok(false);
            }
            if every > 0 && self.generation.is_multiple_of(every) && !self.finished() {
                self.checkpoint()?;
            }
        }
        self.checkpoint()?;
        Ok(true)
    }

    /// One generation: the algorithm's, then its row, its snapshot and the records of the best.
    pub fn step(&mut self) -> anyhow::Result<Row> {
        let lambda = self.lambda();
        let every = self.cfg.diversity_every;
        let snapshot = self.run_dir.is_some() && every > 0 && self.generation.is_multiple_of(every);
        let outcome = self.algorithm.generation(&mut self.evaluator, self.generation, &mut self.steps, snapshot)?;
        if let (Some(dir), Some(individuals)) = (&self.run_dir, &outcome.individuals) {
            let fc1 = self.layout.fc1();
            let rows: Vec<Vec<f32>> = individuals.iter().map(|p| p[fc1.offset..fc1.bias_offset()].to_vec()).collect();
            crate::outputs::diversity::write(dir, self.generation, &outcome.kinds, &rows)?;
        }
        let (fitness, champion) = &outcome.champion;
        if let Some(f) = *fitness
            && self.best.as_ref().is_none_or(|(best, _)| f > *best)
        {
            self.best = Some((f, champion.clone()));
        }
        self.last_best = champion.clone();
        let row = Row { wall_time_s: self.started.elapsed().as_secs_f64(), ..self.row(outcome, lambda) };
        if let (Some(m), Some(dir)) = (self.metrics.as_mut(), &self.run_dir) {
            m.write(&row).map_err(|e| crate::outputs::metrics::explain_io(e, dir))?;
        }
        self.generation += 1;
        Ok(row)
    }

    /// lambda of the coming generation (a mode without a population keeps `lambda_start`).
    fn lambda(&self) -> f64 {
        self.algorithm.population().map_or(self.cfg.lambda_start, |p| p.lambda)
    }

    /// The metrics row of a generation's outcome, run at mutation rate `lambda` (its clock left
    /// for the caller).
    fn row(&self, o: Outcome, lambda: f64) -> Row {
        let sac = self.algorithm.sac();
        let [replay_exploration, replay_rl, replay_es, replay_cx] = sac.map_or([0.0; 4], |s| s.replay.shares());
        let best = o.fitness.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let worst = o.fitness.iter().cloned().fold(f64::INFINITY, f64::min);
        let mean = o.fitness.iter().sum::<f64>() / o.fitness.len().max(1) as f64;
        let s = o.stats;
        Row {
            generation: self.generation,
            env_steps: self.steps.env,
            eval_steps: self.steps.eval,
            sac_updates: sac.map_or(0, |s| s.updates()),
            best_fitness: best,
            worst_fitness: worst,
            mean_fitness: mean,
            fitness: o.fitness,
            ranks: o.ranks,
            kinds: o.kinds,
            paired: o.paired,
            best_kind: o.best_kind,
            elite_kinds: o.elite_kinds,
            mean_return: o.mean_return,
            actor_return: o.actor_return,
            replay_exploration,
            replay_rl,
            replay_es,
            replay_cx,
            n_rl: o.n_rl,
            rl_flag: self.algorithm.rl_flag(),
            sac_phase: o.sac_phase,
            lambda,
            alpha: sac.map_or(0.0, |s| s.sac.alpha()),
            phase_updates: s.updates,
            critic_loss: s.mean(s.critic),
            actor_loss: s.mean(s.actor),
            alpha_loss: s.mean(s.alpha),
            direction: if s.directed == 0 { 0.0 } else { s.direction / s.directed as f64 },
            directed_updates: s.directed,
            wall_time_s: 0.0,
            learner_s: o.learner_s,
            stepped: o.stepped,
            actor_steps_s: o.actor_steps_s,
            actor_steps_q_gain: o.actor_steps_q_gain,
            workers: self.evaluator.slots(),
            wire: self.evaluator.counters(),
            caught_workers: self.evaluator.caught(),
        }
    }
}

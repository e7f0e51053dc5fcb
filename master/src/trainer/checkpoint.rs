//! What a checkpoint holds of the generation loop ([`TrainerState`]: the ES mean and its Adam,
//! the elites, `N_RL`, `RL_Flag`, lambda, every random stream, the counters, SAC and its replay),
//! writing one with the run's policies, and continuing a run from one exactly.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;

use super::Trainer;
use crate::algo::adam::Adam;
use crate::algo::replay::Replay;
use crate::generation::{Algorithm, StepCounts, stream};
use crate::learner::LearnerDevice;
use crate::outputs::metrics::Metrics;
use crate::runtime::evaluator::{Base, Evaluator};
use aerl_proto::noise::NoiseRng;

/// Everything a checkpoint holds: with the run's config, the run continues exactly from here.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TrainerState {
    pub generation: u64,
    pub env_steps: u64,
    pub eval_steps: u64,
    /// Wall time spent so far, so that resumed rows continue the clock.
    pub wall_time_s: f64,
    pub mean: Vec<f32>,
    pub es_adam: Adam,
    pub elites: Vec<Vec<f32>>,
    pub n_rl: usize,
    pub rl_flag: u32,
    pub lambda: f64,
    pub noise_rng: NoiseRng,
    pub env_rng: NoiseRng,
    pub cx_rng: NoiseRng,
    pub explore_rng: NoiseRng,
    pub best: Option<(f64, Vec<f32>)>,
    pub last_best: Vec<f32>,
    pub sac: Option<crate::algo::sac::SacState>,
    pub replay: Option<crate::algo::replay::ReplayState>,
    /// The `metrics.jsonl` lines of the generations before this checkpoint: a resume rebuilds
    /// the metrics files from them, so a row lost with the page cache is not lost to the run.
    pub metrics_rows: Vec<String>,
}

impl<E: Evaluator> Trainer<E> {
    /// Continues the run in `run_dir` from `state`, read from `checkpoint` (see
    /// [`crate::outputs::checkpoint::read`], which checks it against the run's config): the config is the
    /// run's `config.toml`, and `metrics.jsonl` is cut back to the checkpoint's generation.
    pub fn resume(
        device: LearnerDevice,
        evaluator: E,
        run_dir: &Path,
        mut state: TrainerState,
        checkpoint: &Path,
    ) -> anyhow::Result<Self> {
        let (cfg, _) = crate::outputs::run_config(run_dir)?;
        let mut t = Trainer::new(cfg, device, evaluator, None)?;
        let rows = std::mem::take(&mut state.metrics_rows);
        anyhow::ensure!(
            rows.len() as u64 == state.generation,
            "{}: holds {} metrics rows for {} generations",
            checkpoint.display(),
            rows.len(),
            state.generation
        );
        t.restore(state)?;
        // Keep the rows of the generations the checkpoint holds; later rows are recomputed.
        t.metrics = Some(
            Metrics::resume(run_dir, rows)
                .map_err(|e| crate::outputs::metrics::explain_io(e, run_dir))
                .with_context(|| format!("resuming from {}", checkpoint.display()))?,
        );
        t.run_dir = Some(run_dir.to_path_buf());
        Ok(t)
    }

    /// The whole state, as a checkpoint stores it. A next generation composed ahead is not
    /// stored: the random streams are stored as they were before it, so that resuming composes
    /// it again, the same. The fields of a component the mode lacks keep their defaults.
    pub fn state(&self) -> TrainerState {
        let cfg = &self.cfg;
        let seeded = |s| NoiseRng::new(aerl_proto::noise::derive_seed(cfg.seed, s));
        let mut state = TrainerState {
            generation: self.generation,
            env_steps: self.steps.env,
            eval_steps: self.steps.eval,
            wall_time_s: self.started.elapsed().as_secs_f64(),
            mean: Vec::new(),
            es_adam: Adam::new(0, cfg.beta_es),
            elites: Vec::new(),
            n_rl: 0,
            rl_flag: self.algorithm.rl_flag(),
            lambda: cfg.lambda_start,
            noise_rng: seeded(stream::NOISE),
            env_rng: seeded(stream::ENV),
            cx_rng: seeded(stream::CROSSOVER),
            explore_rng: seeded(stream::EXPLORE),
            best: self.best.clone(),
            last_best: self.last_best.clone(),
            sac: self.algorithm.sac().map(|s| s.sac.state()),
            replay: self.algorithm.sac().map(|s| s.replay.state()),
            metrics_rows: self.metrics.as_ref().map_or_else(Vec::new, |m| m.lines().to_vec()),
        };
        if let Some(sac) = self.algorithm.sac() {
            state.explore_rng = sac.explore_rng.clone();
        }
        let p = match &self.algorithm {
            Algorithm::PopulationSac(a) => &a.population,
            Algorithm::Population(a) => &a.population,
            Algorithm::Sac(a) => {
                state.env_rng = a.env_rng.clone();
                return state;
            }
        };
        [state.noise_rng, state.env_rng, state.cx_rng] = p.streams_before();
        state.mean = p.mean.clone();
        state.es_adam = p.es_adam.clone();
        state.elites = p.elites.iter().map(|e| e.values.to_vec()).collect();
        state.n_rl = p.n_rl;
        state.lambda = p.lambda;
        state
    }

    fn restore(&mut self, s: TrainerState) -> anyhow::Result<()> {
        let n = self.layout.individual_len();
        anyhow::ensure!(
            s.sac.is_some() == self.algorithm.sac().is_some(),
            "checkpoint and config disagree on whether SAC runs"
        );
        if let (Some(learner), Some(sac), Some(replay)) = (self.algorithm.sac_mut(), s.sac.as_ref(), s.replay) {
            learner.sac.restore(sac)?;
            learner.replay = Replay::from_state(replay)?;
            learner.explore_rng = s.explore_rng;
        }
        self.generation = s.generation;
        self.steps = StepCounts { env: s.env_steps, eval: s.eval_steps };
        self.started = Instant::now() - std::time::Duration::from_secs_f64(s.wall_time_s.max(0.0));
        self.best = s.best;
        self.last_best = s.last_best;
        let population = match &mut self.algorithm {
            Algorithm::PopulationSac(a) => {
                a.control.set_rl_flag(s.rl_flag);
                &mut a.population
            }
            Algorithm::Population(a) => &mut a.population,
            Algorithm::Sac(a) => {
                a.env_rng = s.env_rng;
                return Ok(());
            }
        };
        anyhow::ensure!(s.mean.len() == n, "checkpoint's ES mean does not fit this network");
        // Elites resumed go out as blobs of their own (their recipes are not checkpointed).
        let elites: Vec<Base> = s.elites.into_iter().map(Base::from).collect();
        anyhow::ensure!(elites.iter().all(|e| e.len() == n), "checkpoint's elites do not fit this network");
        population.mean = s.mean;
        population.es_adam = s.es_adam;
        population.elites = elites;
        population.n_rl = s.n_rl;
        population.lambda = s.lambda;
        population.noise_rng = s.noise_rng;
        population.env_rng = s.env_rng;
        population.cx_rng = s.cx_rng;
        population.pending = None;
        Ok(())
    }

    /// Writes a checkpoint of the current state into the run directory, and the policies as
    /// they are now (see [`Trainer::write_policies`]).
    pub fn checkpoint(&self) -> anyhow::Result<Option<PathBuf>> {
        let Some(dir) = &self.run_dir else { return Ok(None) };
        let write = || -> anyhow::Result<PathBuf> {
            let (_, hash) = crate::outputs::run_config(dir)?;
            // The rows go to disk before the checkpoint that follows them.
            if let Some(m) = &self.metrics {
                m.sync()?;
            }
            let path = crate::outputs::checkpoint::write(dir, self.generation, hash, &self.state())?;
            self.write_policies()?;
            Ok(path)
        };
        write().map(Some).map_err(|e| crate::outputs::metrics::explain_io(e, dir))
    }

    /// Writes the run's policies (each an individual: trunk + mean head, `tanh(mean)` actions):
    /// - `final_policy.safetensors`: the latest generation's best individual (`sac`: the actor's);
    /// - `best_policy.safetensors`: the best individual seen (by its one training episode);
    /// - `actor_policy.safetensors`: the SAC actor's deterministic policy (presets with SAC);
    /// - `mean_policy.safetensors`: the ES mean, unmutated (presets whose population evolves; the
    ///   replay-matched controls have none).
    pub fn write_policies(&self) -> anyhow::Result<()> {
        let Some(dir) = &self.run_dir else { return Ok(()) };
        let write = |name: &str, individual: &[f32]| {
            crate::outputs::policy_file::write(&dir.join(name), self.layout, individual, self.env_id())
        };
        write("final_policy.safetensors", &self.last_best)?;
        if let Some((_, best)) = &self.best {
            write("best_policy.safetensors", best)?;
        }
        if let Some(sac) = self.sac() {
            write("actor_policy.safetensors", &sac.actor_blob()[..self.layout.individual_len()])?;
        }
        if let Some(mean) = self.algorithm.es_mean() {
            write("mean_policy.safetensors", mean)?;
        }
        Ok(())
    }
}

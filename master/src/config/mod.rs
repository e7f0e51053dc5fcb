//! Every hyperparameter of a run, in one TOML-serialisable struct named as in the paper
//! (Table 1 defaults), with CLI overrides (`--set key=value`); the modes and the keys each reads
//! (`mode.rs`), the presets (`presets.rs`, data in `presets/*.toml`: the paper's comparisons and
//! ablations), and validation
//! before anything starts (`validate.rs`).

use std::path::Path;
use std::str::FromStr;

mod mode;
mod presets;
#[cfg(test)]
mod tests;
mod validate;

pub use self::mode::Mode;

use aerl_worker::EnvId;
use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::algo::sac::Direction;

/// How the mutation rate `lambda` moves over a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MutationSchedule {
    /// Eq. 13: exponential decay from `lambda_start` to `lambda_final` over `generations`.
    Decay,
    /// ESAC's Automatic Mutation Tuning: every `amt_every` generations,
    /// `lambda += clip(beta_ES / (N_ALL lambda) * SmoothL1(max u, mean u), 0, amt_clip)`.
    Amt,
}

/// Which rollouts feed the replay buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplaySource {
    /// Every rollout: population and exploration.
    All,
    /// SAC exploration episodes only (as the ESAC reference does).
    Exploration,
}

/// Which individuals the ES gradient sums over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EsGradientOver {
    /// All evaluated individuals (as the ESAC reference).
    All,
    /// ES individuals only.
    Es,
}

/// Whom an elite is crossed with to make a crossover child.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CrossoverPartner {
    /// The ES mean (paper section 3.2): child `j` is `crossover(elite_j, ES mean)`.
    Mean,
    /// The next elite: child `j` is `crossover(elite_j, elite_(j+1 mod n))`, the mean only while
    /// there are fewer than two elites. Not the paper's; an experiment on crossover children
    /// that the near-random ES mean wrecks.
    Elite,
}

/// A whole run's configuration. Unknown keys are refused.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The preset this configuration started from.
    pub preset: String,
    /// Which parts run: `population-sac`, `sac` or `population` (the preset sets it).
    pub mode: Mode,
    /// Environment (Gymnasium id).
    pub env: String,
    /// Seed of everything random in the run.
    pub seed: u64,
    /// Generations to run; also `n_decay` of Eq. 13 unless `n_decay` is set.
    pub generations: u64,
    /// A budget of SAC updates (0 = none): the phase that reaches it stops there, and the run
    /// ends with that generation. For `sac` on tasks whose episodes end early, where a
    /// generation's updates are its episode's steps.
    pub max_sac_updates: u64,

    /// Width of both hidden layers of actor and critics (paper Fig. 2: 256).
    pub hidden: usize,
    /// `N_ALL`, individuals per generation (0 for `sac`).
    pub n_all: usize,
    /// Initial `N_RL` (fixed when `adaptive` is off).
    pub n_rl: usize,
    /// Fraction of crossover individuals, `N_CX = round(crossover_fraction * N_ALL)`.
    pub crossover_fraction: f64,
    /// Whom each elite is crossed with: the ES mean (the paper) or the next elite.
    pub crossover_partner: CrossoverPartner,
    /// `beta_ES`, the ES learning rate (Adam).
    pub beta_es: f64,
    /// Which individuals the ES gradient uses (complete mirrored pairs of them only).
    pub es_gradient: EsGradientOver,
    /// Both halves of a mirrored pair run on one episode seed (common random numbers), so that
    /// their difference measures the mutation, not the reset noise. `false`: each its own.
    pub shared_episode_seed: bool,
    /// `lambda_start`, the initial mutation rate.
    pub lambda_start: f64,
    /// `lambda_final` of Eq. 13.
    pub lambda_final: f64,
    /// How `lambda` moves.
    pub mutation_schedule: MutationSchedule,
    /// `n_decay` of Eq. 13 in generations (0 = `generations`): set it where `generations` is
    /// only a ceiling and `max_sac_updates` ends the run, so that the decay keeps its length.
    pub n_decay: u64,
    /// ESAC's AMT: generations between updates, and the clip of one update.
    pub amt_every: u64,
    pub amt_clip: f64,

    /// The adaptive module (Eq. 6 and `RL_Flag`); off = fixed `N_RL` and a SAC phase every generation.
    pub adaptive: bool,
    /// `chi` of Eq. 6.
    pub chi: f64,
    /// `l_min`, `l_max` of Eq. 6.
    pub l_min: f64,
    pub l_max: f64,
    /// `v_b`, the RL threshold coefficient.
    pub v_b: f64,
    /// `v_max`, the RL starting coefficient.
    pub v_max: f64,

    /// Policy direction norm (Eq. 7 L1, Eq. 8 L2, or none).
    pub direction: Direction,
    /// `kappa_1` / `kappa_2`.
    pub kappa: f64,
    /// Updates at the start of each SAC phase that carry the direction term.
    pub direction_steps: u64,
    /// CEM-RL's mechanism (Pourchot & Sigaud 2019): once SAC has updated, the `+eps` half of
    /// every mirrored pair of crossover and ES individuals (and a lone one) takes this many
    /// actor-gradient steps through the SAC critics before it is evaluated, and the ES update
    /// reads where they ended ([`crate::algo::sac::actor_steps`]). 0 = none (the paper).
    pub cem_rl_steps: u64,

    /// `beta_RL`, the SAC learning rate.
    pub beta_rl: f64,
    /// Discount `gamma`.
    pub gamma: f64,
    /// Polyak `tau`.
    pub tau: f64,
    /// `log pi`'s tanh correction: 0 = the exact `log(1 - tanh(u)^2)`; `e > 0` = `log(1 -
    /// tanh(u)^2 + e)`, as the original SAC code and SB3 write it (1e-6), which stops charging the
    /// entropy term for saturated actions past `1 - a^2 ~ e`.
    pub squash_epsilon: f64,
    /// SAC minibatch size.
    pub batch_size: usize,
    /// Replay capacity in transitions.
    pub replay_capacity: usize,
    /// Which rollouts feed the replay.
    pub replay_source: ReplaySource,
    /// Uniform random exploration (and no update) while the replay holds fewer transitions.
    pub start_steps: usize,
    /// A SAC phase whose replay holds fewer than `start_steps` transitions runs uniform random
    /// episodes until it does, as SAC takes its random start steps. `false` (the paper): one
    /// phase's `sac_explore_episodes`, so the population's episodes (or, with
    /// `replay_source = "exploration"`, many phases) fill it.
    pub start_steps_at_once: bool,
    /// Stochastic episodes of the SAC actor per SAC phase.
    pub sac_explore_episodes: usize,
    /// Gradient steps per SAC phase; 0 = one per environment step the phase's exploration
    /// episodes took (update-to-data ratio 1, as SB3; the `sac` preset's default).
    pub sac_updates_per_phase: u64,
    /// A SAC phase also runs the updates of the generations the adaptive module skipped since
    /// the previous phase, so that after G generations `sac_updates = G x sac_updates_per_phase`
    /// as in `esac` (paper section 4.5: "the reinforcement learning training steps in our
    /// algorithm are the same as in ESAC"). `false`: a skipped generation's updates are lost.
    pub sac_catch_up: bool,

    /// Deterministic evaluation episodes of the SAC actor per generation (`sac` preset; 0 = none).
    pub eval_episodes: usize,
    /// Generations between evaluation episodes of the unmutated ES mean (presets with a
    /// population; 0 = none). Kept out of the replay and the ranking, counted in `eval_steps`.
    pub mean_eval_every: u64,
    /// Generations between deterministic evaluation episodes of the SAC actor (presets with a
    /// population and SAC; 0 = none). Kept out of the replay and the ranking, in `eval_steps`.
    pub actor_eval_every: u64,
    /// Generations between checkpoints (0 = only at the end and on SIGINT/SIGTERM).
    pub checkpoint_every: u64,
    /// Generations between parameter-diversity snapshots (first layers of the population; 0 = none).
    pub diversity_every: u64,
    /// Seconds a worker may take for one task before it goes to another worker.
    pub task_timeout_s: f64,
    /// Share of the tasks whose result a second worker recomputes and must match bit for bit (a
    /// third decides a mismatch; the wrong worker is set aside): 0 = none, where every worker is
    /// trusted. Every result of a worker not yet vouched for is verified too (docs/clusters.md).
    pub verify_fraction: f64,
    /// Learner device: "auto" (CUDA if present), "cpu" or "cuda".
    pub device: String,
}

impl Config {
    /// The configuration of preset `name` (its file under `config/presets/`).
    pub fn preset(name: &str) -> anyhow::Result<Config> {
        presets::preset(name)
    }

    /// The presets' names.
    pub fn presets() -> impl Iterator<Item = &'static str> {
        presets::names()
    }

    /// What preset `name` runs, in one line.
    pub fn describe_preset(name: &str) -> Option<&'static str> {
        presets::describe(name)
    }

    /// Whether SAC runs at all (every mode but `population`).
    pub fn uses_sac(&self) -> bool {
        self.mode != Mode::Population
    }

    /// Whether there is a population (every mode but `sac`).
    pub fn uses_population(&self) -> bool {
        self.mode != Mode::Sac
    }

    /// Refuses a key that this configuration's mode does not read, set to anything but the
    /// value its mode's preset gives it: so that a setting the user asked for is never ignored
    /// (`--preset sac --set n_all=10` runs no population of 10, and says so).
    pub fn refuse_unused(&self) -> anyhow::Result<()> {
        let reference = toml::Table::try_from(Config::preset(self.mode.reference())?)?;
        let mine = toml::Table::try_from(self)?;
        for key in self.mode.unused() {
            if mine.get(key) != reference.get(key) {
                let mode = toml::Value::try_from(self.mode)?;
                bail!(
                    "{key} = {} is not used in mode {mode} ({}), where it stays {}: remove it, or choose a \
                     preset whose mode uses it (aerl train --help lists the presets)",
                    mine[key],
                    self.mode.describe(),
                    reference[key]
                );
            }
        }
        Ok(())
    }

    /// Reads a TOML file: `preset` (default `aesac`) gives the defaults, the file's keys override them.
    pub fn from_file(path: &Path) -> anyhow::Result<Config> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read config file {}", path.display()))?;
        let table: toml::Table =
            toml::from_str(&text).with_context(|| format!("{} is not valid TOML", path.display()))?;
        let preset = match table.get("preset") {
            Some(toml::Value::String(p)) => p.clone(),
            Some(other) => bail!("{}: preset must be a string, got {other}", path.display()),
            None => "aesac".into(),
        };
        let mut cfg = Config::preset(&preset)?;
        for (k, v) in table {
            cfg.set_value(&k, v).with_context(|| format!("in {}", path.display()))?;
        }
        Ok(cfg)
    }

    /// Applies one `key=value` override (the value parsed as TOML, or as a bare string).
    pub fn set(&mut self, assignment: &str) -> anyhow::Result<()> {
        let (key, raw) = assignment
            .split_once('=')
            .with_context(|| format!("override {assignment:?} is not of the form key=value"))?;
        let (key, raw) = (key.trim(), raw.trim());
        let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.to_string()));
        self.set_value(key, value)
    }

    pub(super) fn set_value(&mut self, key: &str, value: toml::Value) -> anyhow::Result<()> {
        let mut table = toml::Table::try_from(&*self)?;
        if !table.contains_key(key) {
            let known: Vec<&String> = table.keys().collect();
            bail!(
                "unknown key {key:?}; the keys are: {}",
                known.iter().map(|k| k.as_str()).collect::<Vec<_>>().join(", ")
            );
        }
        let old = table.insert(key.to_string(), value.clone()).unwrap();
        *self =
            toml::Value::Table(table).try_into().map_err(|e| anyhow::anyhow!("{key} = {value}: {e} (it was {old})"))?;
        Ok(())
    }

    /// The policy network's layout for this configuration's task.
    pub fn layout(&self) -> anyhow::Result<aerl_proto::layout::PolicyLayout> {
        let env = self.env_id()?;
        Ok(aerl_proto::layout::PolicyLayout {
            obs_dim: env.obs_dim(),
            act_dim: env.act_dim(),
            hidden: [self.hidden, self.hidden],
        })
    }

    /// The task this configuration trains on.
    pub fn env_id(&self) -> anyhow::Result<EnvId> {
        Ok(EnvId::from_str(&self.env)?)
    }

    /// Refuses values no run can use, naming the key and the allowed range.
    pub fn validate(&self) -> anyhow::Result<()> {
        validate::validate(self)
    }

    /// Whether a run of this configuration is over after `generations_done` generations and
    /// `sac_updates` updates.
    pub fn finished(&self, generations_done: u64, sac_updates: u64) -> bool {
        generations_done >= self.generations || (self.max_sac_updates > 0 && sac_updates >= self.max_sac_updates)
    }

    /// The resolved configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }
}

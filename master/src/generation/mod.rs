//! The algorithm of a generation (paper Algorithm 2), as components a mode wires together:
//!
//! - [`population::Population`]: the ES mean and its Adam, the elites, `N_RL`, lambda, the
//!   noise streams; it composes a generation, ranks it and updates itself;
//! - [`sac_learner::SacLearner`]: SAC, its replay and its phase (exploration, updates, the
//!   policy direction);
//! - [`phase_control::PhaseControl`]: the adaptive module (Eq. 6, `RL_Flag`) or a phase every
//!   generation;
//! - [`variants`]: the pieces that change how the population and SAC meet (CEM-RL's steps, the
//!   replay-matched controls), each in a file of its own.
//!
//! A mode is which components exist ([`Algorithm`]): a population and SAC
//! ([`population_sac`]), SAC alone ([`sac_alone`]), the population alone
//! ([`population_alone`]). What a generation returns ([`Outcome`]) the trainer turns into a
//! metrics row; it writes rows and snapshots, this module writes nothing.

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::{NoiseRng, derive_seed};
use aerl_proto::rollout::Rollout;

use crate::algo::replay::Replay;
use crate::algo::sac::networks::uniform_init;
use crate::algo::sac::{Sac, SacParams};
use crate::config::{Config, Mode, ReplaySource};
use crate::learner::LearnerDevice;
use crate::runtime::evaluator::Evaluator;

pub mod evaluations;
pub mod phase_control;
pub mod population;
pub mod population_alone;
pub mod population_sac;
pub mod sac_alone;
pub mod sac_learner;
pub mod variants;

use self::population::Population;
use self::population_alone::PopulationAlone;
use self::population_sac::PopulationSac;
use self::sac_alone::SacAlone;
use self::sac_learner::{PhaseStats, SacLearner};

/// Streams of the run seed (`derive_seed(seed, stream)`), one per use, so that adding draws to
/// one never shifts another.
pub mod stream {
    pub const NOISE: u64 = 1;
    pub const ENV: u64 = 2;
    pub const CROSSOVER: u64 = 3;
    pub const REPLAY: u64 = 4;
    pub const NETWORKS: u64 = 5;
    pub const ES_INIT: u64 = 6;
    pub const EXPLORE: u64 = 7;
    /// Episode seeds of the ES mean's evaluations, one per generation (`derive_seed(stream, g)`),
    /// so that evaluating it or not draws nothing from any other stream.
    pub const MEAN_EVAL: u64 = 8;
    /// Likewise for the SAC actor's evaluations.
    pub const ACTOR_EVAL: u64 = 9;
    /// Minibatches of CEM-RL's actor steps, one stream per generation, so that they shift no
    /// SAC minibatch.
    pub const ACTOR_STEPS: u64 = 10;
}

/// Environment steps of a run so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepCounts {
    /// Every episode's steps: the population's, exploration and evaluation.
    pub env: u64,
    /// Those of evaluation episodes.
    pub eval: u64,
}

impl StepCounts {
    /// Counts evaluation episodes.
    pub fn evaluated(&mut self, out: &[Rollout]) {
        let steps: u64 = out.iter().map(|r| r.steps as u64).sum();
        self.env += steps;
        self.eval += steps;
    }
}

/// What one generation did, for the trainer's row, records and snapshots.
#[derive(Clone, Debug, Default)]
pub struct Outcome {
    /// Each individual's fitness (for `sac`, each evaluation episode's return), task order.
    pub fitness: Vec<f64>,
    pub ranks: Vec<usize>,
    pub kinds: Vec<&'static str>,
    pub paired: Vec<bool>,
    pub best_kind: &'static str,
    pub elite_kinds: Vec<&'static str>,
    pub mean_return: Option<f64>,
    pub actor_return: Option<f64>,
    /// `N_RL` of this generation.
    pub n_rl: usize,
    pub sac_phase: bool,
    pub stats: PhaseStats,
    /// Seconds the learner spent between the last result and the SAC updates.
    pub learner_s: f64,
    /// Per individual, whether a variant moved it (empty where none can).
    pub stepped: Vec<bool>,
    pub actor_steps_s: Option<f64>,
    pub actor_steps_q_gain: Option<f64>,
    /// This generation's best policy (an individual's parameters) and, where it has a
    /// fitness to compete with earlier ones, that fitness.
    pub champion: (Option<f64>, Vec<f32>),
    /// Every individual's exact parameters, when the trainer asked for a snapshot.
    pub individuals: Option<Vec<Vec<f32>>>,
}

/// The components of a run's mode.
pub enum Algorithm {
    /// A population and SAC feeding each other (`aesac`, `esac`, their variants, the controls).
    PopulationSac(Box<PopulationSac>),
    /// SAC alone (`sac`).
    Sac(Box<SacAlone>),
    /// The population alone (`es`).
    Population(Box<PopulationAlone>),
}

impl Algorithm {
    /// The components of `cfg`'s mode, SAC's learner on `device`.
    pub fn new(cfg: &Config, layout: PolicyLayout, device: LearnerDevice) -> anyhow::Result<Self> {
        let seed = |s| derive_seed(cfg.seed, s);
        let streams = [seed(stream::NOISE), seed(stream::ENV), seed(stream::CROSSOVER)];
        if cfg.mode == Mode::Population {
            // The ES mean from its own draw.
            let mut rng = NoiseRng::new(seed(stream::ES_INIT));
            let mut mean = vec![0f32; layout.individual_len()];
            for l in layout.individual_layers() {
                uniform_init(&mut rng, l.inputs, &mut mean[l.offset..l.end()]);
            }
            let population = Population::new(cfg, layout, mean, cfg.n_rl, streams, false);
            return Ok(Algorithm::Population(Box::new(PopulationAlone::new(cfg, population))));
        }
        let params = SacParams {
            lr: cfg.beta_rl,
            gamma: cfg.gamma,
            tau: cfg.tau,
            direction: cfg.direction,
            kappa: cfg.kappa,
            squash_epsilon: cfg.squash_epsilon as f32,
        };
        let sac = Sac::new(layout, params, device, seed(stream::NETWORKS))?;
        let replay = Replay::new(cfg.replay_capacity, layout.obs_dim, layout.act_dim, seed(stream::REPLAY));
        // The ES mean starts where the SAC actor starts (the same individual).
        let mean = sac.actor_blob()[..layout.individual_len()].to_vec();
        let learner = SacLearner::new(cfg, sac, replay, seed(stream::EXPLORE));
        if cfg.mode == Mode::Sac {
            return Ok(Algorithm::Sac(Box::new(SacAlone::new(cfg, learner, NoiseRng::new(streams[1])))));
        }
        let variant = variants::of(cfg);
        let n_rl = variant.first_n_rl(cfg.n_rl, cfg.n_all);
        let population = Population::new(cfg, layout, mean, n_rl, streams, cfg.replay_source == ReplaySource::All);
        Ok(Algorithm::PopulationSac(Box::new(PopulationSac::new(cfg, population, learner, variant))))
    }

    /// Runs generation `generation`, counting its steps in `steps`; with `snapshot`, the
    /// outcome holds every individual's parameters.
    pub fn generation(
        &mut self,
        ev: &mut dyn Evaluator,
        generation: u64,
        steps: &mut StepCounts,
        snapshot: bool,
    ) -> anyhow::Result<Outcome> {
        match self {
            Algorithm::PopulationSac(a) => a.generation(ev, generation, steps, snapshot),
            Algorithm::Sac(a) => a.generation(ev, steps),
            Algorithm::Population(a) => a.generation(ev, generation, steps, snapshot),
        }
    }

    /// The SAC component, where the mode has one.
    pub fn sac(&self) -> Option<&SacLearner> {
        match self {
            Algorithm::PopulationSac(a) => Some(&a.sac),
            Algorithm::Sac(a) => Some(&a.sac),
            Algorithm::Population(_) => None,
        }
    }

    /// The SAC component, mutably.
    pub fn sac_mut(&mut self) -> Option<&mut SacLearner> {
        match self {
            Algorithm::PopulationSac(a) => Some(&mut a.sac),
            Algorithm::Sac(a) => Some(&mut a.sac),
            Algorithm::Population(_) => None,
        }
    }

    /// The population component, where the mode has one.
    pub fn population(&self) -> Option<&Population> {
        match self {
            Algorithm::PopulationSac(a) => Some(&a.population),
            Algorithm::Population(a) => Some(&a.population),
            Algorithm::Sac(_) => None,
        }
    }

    /// `RL_Flag` now (0 without the adaptive module).
    pub fn rl_flag(&self) -> u32 {
        match self {
            Algorithm::PopulationSac(a) => a.control.rl_flag(),
            _ => 0,
        }
    }

    /// The ES mean, where the population evolves one (not in the replay-matched controls).
    pub fn es_mean(&self) -> Option<&[f32]> {
        match self {
            Algorithm::PopulationSac(a) if a.variant.evolves() => Some(&a.population.mean),
            Algorithm::Population(a) => Some(&a.population.mean),
            _ => None,
        }
    }
}

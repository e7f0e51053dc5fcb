//! The AESAC generation loop (paper Algorithm 2), driving an [`Evaluator`]:
//!
//! 1. compose the population: `N_RL` RL individuals (SAC actor + noise), `N_CX` crossover
//!    individuals (crossover(elite_k, ES mean) + noise), the rest ES individuals (mean + noise),
//!    noise in mirrored pairs;
//! 2. evaluate them (one deterministic episode each) and rank them;
//! 3. the adaptive module: `N_RL` of the next generation (Eq. 6) and, with `RL_Flag`, whether a
//!    SAC phase runs; a phase = exploration episodes, then updates whose first `direction_steps`
//!    carry the policy direction towards `phi_best` (Eq. 9);
//! 4. the ES update (centered ranks, Adam), the elites, the mutation rate (Eq. 13 or AMT);
//! 5. one metrics row.
//!
//! The `sac` preset skips the population (exploration, updates, evaluation of the actor); the
//! `es` preset skips SAC.

use std::path::{Path, PathBuf};
use std::time::Instant;

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::{NoiseRng, derive_seed};
use aerl_proto::recipe::MAX_RECIPE_STEPS;
use aerl_worker::{EnvId, Mode, Rollout};
use anyhow::Context;

use crate::algo::adam::Adam;
use crate::algo::adaptive::Adaptive;
use crate::algo::es::{Member, NoiseTable, centered_ranks, gradient};
use crate::algo::population::{Kind, ranks};
use crate::algo::replay::{Replay, Source};
use crate::algo::sac::networks::uniform_init;
use crate::algo::sac::{Sac, SacParams};
use crate::algo::schedule::mutation_rate;
use crate::config::{Config, CrossoverPartner, EsGradientOver, MutationSchedule, ReplaySource};
use crate::learner::LearnerDevice;
use crate::outputs::metrics::{Metrics, Row};
use crate::runtime::evaluator::{Base, Batch, EvalTask, Evaluator};

mod actor_steps;
mod checkpoint;
mod compose;
mod sac_phase;

pub use self::checkpoint::TrainerState;
use self::compose::Composed;
use self::sac_phase::PhaseStats;

/// Streams of the run seed (`derive_seed(seed, stream)`), one per use, so that adding draws to
/// one never shifts another.
mod stream {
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

/// The learner's whole state and the loop.
pub struct Trainer<E: Evaluator> {
    cfg: Config,
    layout: PolicyLayout,
    evaluator: E,
    sac: Option<Sac>,
    replay: Option<Replay>,
    /// `phi_ES`, the ES mean, and its Adam state.
    mean: Vec<f32>,
    es_adam: Adam,
    /// The previous generation's top `N_CX` individuals: their exact parameters, and how
    /// workers rebuild them (their base's recipe and their mutation).
    elites: Vec<Base>,
    n_rl: usize,
    rl_flag: u32,
    lambda: f64,
    generation: u64,
    env_steps: u64,
    eval_steps: u64,
    noise_rng: NoiseRng,
    env_rng: NoiseRng,
    cx_rng: NoiseRng,
    /// Seeds of the SAC exploration episodes.
    explore_rng: NoiseRng,
    /// The next generation, composed and partly submitted while SAC trained.
    pending: Option<Composed>,
    /// The best individual seen so far and its fitness.
    best: Option<(f64, Vec<f32>)>,
    /// The best individual of the latest generation.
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
        let sac = if cfg.uses_sac() {
            let params = SacParams {
                lr: cfg.beta_rl,
                gamma: cfg.gamma,
                tau: cfg.tau,
                direction: cfg.direction,
                kappa: cfg.kappa,
                squash_epsilon: cfg.squash_epsilon as f32,
            };
            Some(Sac::new(layout, params, device, derive_seed(cfg.seed, stream::NETWORKS))?)
        } else {
            None
        };
        let replay = sac.as_ref().map(|_| {
            Replay::new(cfg.replay_capacity, layout.obs_dim, layout.act_dim, derive_seed(cfg.seed, stream::REPLAY))
        });
        // The ES mean starts where the SAC actor starts (same individual), or from its own draw for `es`.
        let mean = match &sac {
            Some(s) => s.actor_blob()[..layout.individual_len()].to_vec(),
            None => {
                let mut rng = NoiseRng::new(derive_seed(cfg.seed, stream::ES_INIT));
                let mut m = vec![0f32; layout.individual_len()];
                for l in layout.individual_layers() {
                    uniform_init(&mut rng, l.inputs, &mut m[l.offset..l.end()]);
                }
                m
            }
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
            es_adam: Adam::new(layout.individual_len(), cfg.beta_es),
            last_best: mean.clone(),
            mean,
            sac,
            replay,
            elites: Vec::new(),
            // The replay-matched controls' population is all copies of the actor.
            n_rl: if cfg.mode.evolves() { cfg.n_rl } else { cfg.n_all },
            rl_flag: 0,
            lambda: cfg.lambda_start,
            generation: 0,
            env_steps: 0,
            eval_steps: 0,
            noise_rng: NoiseRng::new(derive_seed(cfg.seed, stream::NOISE)),
            env_rng: NoiseRng::new(derive_seed(cfg.seed, stream::ENV)),
            cx_rng: NoiseRng::new(derive_seed(cfg.seed, stream::CROSSOVER)),
            explore_rng: NoiseRng::new(derive_seed(cfg.seed, stream::EXPLORE)),
            pending: None,
            best: None,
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
        self.sac.as_ref()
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
        self.cfg.finished(self.generation, self.sac.as_ref().map_or(0, |s| s.updates))
    }

    /// Runs until [`Trainer::finished`], checkpointing every `checkpoint_every` generations and
    /// at the end, then writes the policies. Returns `false` if SIGINT/SIGTERM stopped it
    /// (after a checkpoint).
    pub fn run(&mut self, mut on_row: impl FnMut(&Row)) -> anyhow::Result<bool> {
        while !self.finished() {
            let row = self.step()?;
            on_row(&row);
            let every = self.cfg.checkpoint_every;
            if aerl_worker::signals::stop_requested() {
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

    /// One generation.
    pub fn step(&mut self) -> anyhow::Result<Row> {
        let lambda = self.lambda;
        let mut row = if self.cfg.uses_population() { self.population_generation()? } else { self.sac_generation()? };
        row.lambda = lambda;
        row.wall_time_s = self.started.elapsed().as_secs_f64();
        if let (Some(m), Some(dir)) = (self.metrics.as_mut(), &self.run_dir) {
            m.write(&row).map_err(|e| crate::outputs::metrics::explain_io(e, dir))?;
        }
        self.generation += 1;
        Ok(row)
    }

    /// Collects `batch`, counts its steps and feeds the replay with the transitions it keeps,
    /// rollout `i`'s as coming from `source(i)`.
    fn collect(&mut self, batch: Batch, source: impl Fn(usize) -> Source) -> anyhow::Result<Vec<Rollout>> {
        let out = self.evaluator.collect(batch)?;
        Ok(self.feed(out, source))
    }

    /// Counts the steps of collected rollouts and feeds the replay with the transitions it keeps,
    /// rollout `i`'s as coming from `source(i)`.
    fn feed(&mut self, out: Vec<Rollout>, source: impl Fn(usize) -> Source) -> Vec<Rollout> {
        for (i, r) in out.iter().enumerate() {
            self.env_steps += r.steps as u64;
            let source = source(i);
            let keep = source == Source::Exploration || self.cfg.replay_source == ReplaySource::All;
            if let (Some(replay), Some(tr), true) = (self.replay.as_mut(), r.transitions.as_ref(), keep) {
                replay.push(tr, source);
            }
        }
        out
    }

    /// Submits, every `every` generations, one deterministic episode of `policy` (unmutated) on
    /// an episode seed of `stream` for this generation; nothing it returns reaches the replay or
    /// the ranking.
    fn submit_eval(&mut self, every: u64, stream: u64, policy: Base) -> anyhow::Result<Option<Batch>> {
        if every == 0 || !self.generation.is_multiple_of(every) {
            return Ok(None);
        }
        let env_seed = derive_seed(derive_seed(self.cfg.seed, stream), self.generation);
        let task = EvalTask::unmutated(policy, Mode::Deterministic, env_seed, false);
        Ok(Some(self.evaluator.submit(vec![task])?))
    }

    /// Counts collected evaluation episodes' steps as evaluation steps.
    fn count_eval(&mut self, out: Vec<Rollout>) -> Vec<Rollout> {
        let steps: u64 = out.iter().map(|r| r.steps as u64).sum();
        self.env_steps += steps;
        self.eval_steps += steps;
        out
    }

    fn population_generation(&mut self) -> anyhow::Result<Row> {
        let Composed { comp, slots, mut tasks, rest, held, .. } = match self.pending.take() {
            Some(p) => p,
            None => self.compose()?,
        };
        let n = self.layout.individual_len();
        // The RL individuals: the SAC actor as the previous phase left it. The whole actor blob
        // (its log-std head too, which a deterministic rollout ignores) is the blob this phase's
        // exploration episodes run, so workers fetch it once per generation, not twice.
        let actor = self.sac.as_ref().map(|sac| Base::from(sac.actor_blob()));
        if let Some(actor) = &actor {
            tasks[..comp.rl].iter_mut().for_each(|t| t.blob = actor.clone());
        }
        let rl = self.evaluator.submit(tasks[..comp.rl].to_vec())?;
        // CEM-RL's individuals, stepped through the critics as the last phase left them.
        let steps = self.take_actor_steps(&held, &mut tasks);
        let held_batch = if held.is_empty() {
            None
        } else {
            Some(self.evaluator.submit(held.iter().map(|&i| tasks[i].clone()).collect())?)
        };
        // The mean these ES individuals were mutated from, before this generation's ES update,
        // and the actor the RL individuals were (its log-std head unused: deterministic).
        let mean_eval =
            self.submit_eval(self.cfg.mean_eval_every, stream::MEAN_EVAL, Base::from(self.mean.as_slice()))?;
        let actor_eval = match actor {
            Some(actor) => self.submit_eval(self.cfg.actor_eval_every, stream::ACTOR_EVAL, actor)?,
            None => None,
        };
        // eps of every individual, made while the workers run them: the ES gradient and the
        // elites need them once the results are in.
        let noise = NoiseTable::new(tasks.iter().map(|t| t.episode.noise_seed), n);
        // The generation's batches together: none is delivered (ranked, or fed to the replay)
        // while a worker could still be caught giving a wrong result in another.
        let (has_held, has_mean, has_actor) = (held_batch.is_some(), mean_eval.is_some(), actor_eval.is_some());
        let group = [Some(rl), Some(rest), held_batch, mean_eval, actor_eval].into_iter().flatten().collect();
        let mut out = self.evaluator.collect_all(group)?.into_iter();
        let mut next = || out.next().expect("one result list per batch");
        let (rl_out, rest_out) = (next(), next());
        let held_out = has_held.then(&mut next);
        let (mean_out, actor_out) = (has_mean.then(&mut next), has_actor.then(&mut next));
        // The batches' rollouts in task order, fed to the replay in that order.
        let (mut rest_out, mut held_out) = (rest_out.into_iter(), held_out.unwrap_or_default().into_iter());
        let rollouts = rl_out
            .into_iter()
            .chain((comp.rl..tasks.len()).map(|i| {
                let out = if held.contains(&i) { &mut held_out } else { &mut rest_out };
                out.next().expect("one rollout per task")
            }))
            .collect();
        let rollouts = self.feed(rollouts, |i| slots[i].kind.into());
        let mean_return = mean_out.and_then(|o| self.count_eval(o).first().map(|r| r.fitness));
        let actor_return = actor_out.and_then(|o| self.count_eval(o).first().map(|r| r.fitness));
        let results_in = Instant::now();
        let fitness: Vec<f64> = rollouts.iter().map(|r| r.fitness).collect();
        let rank = ranks(&fitness);
        // Exact parameters of an individual: its base plus its mutation.
        let exact = |i: usize| {
            let mut theta = vec![0f32; n];
            let e = tasks[i].episode;
            noise.perturb(&tasks[i].blob[..n], e.noise_seed, e.sign * e.lambda, &mut theta);
            theta
        };
        let every = self.cfg.diversity_every;
        if let (Some(dir), true) = (&self.run_dir, every > 0 && self.generation.is_multiple_of(every)) {
            let fc1 = self.layout.fc1();
            let kinds: Vec<&str> = slots.iter().map(|s| s.kind.label()).collect();
            let rows: Vec<Vec<f32>> =
                (0..tasks.len()).map(|i| exact(i)[fc1.offset..fc1.bias_offset()].to_vec()).collect();
            crate::outputs::diversity::write(dir, self.generation, &kinds, &rows)?;
        }
        let mut order: Vec<usize> = (0..fitness.len()).collect();
        order.sort_by_key(|&i| rank[i]);
        let best_i = order[0];
        self.last_best = exact(best_i);
        if self.best.as_ref().is_none_or(|(f, _)| fitness[best_i] > *f) {
            self.best = Some((fitness[best_i], self.last_best.clone()));
        }

        // The adaptive module: Eq. 6, then the external control with RL_Flag. A phase owes the
        // updates of every generation since the last one: RL_Flag of them were skipped, plus this one.
        let generations_owed = self.rl_flag as u64 + 1;
        let rl_ranks: Vec<usize> = (0..comp.rl).map(|i| rank[i]).collect();
        let (n_rl_next, sac_phase) = if self.sac.is_none() {
            (0, false)
        } else if self.cfg.adaptive {
            let a = Adaptive {
                n_all: self.cfg.n_all,
                chi: self.cfg.chi,
                l_min: self.cfg.l_min,
                l_max: self.cfg.l_max,
                v_b: self.cfg.v_b,
                v_max: self.cfg.v_max,
            };
            let next = a.next_n_rl(&rl_ranks);
            let (phase, flag) = a.control(next, self.rl_flag);
            self.rl_flag = flag;
            (next, phase)
        } else {
            (self.n_rl, true)
        };
        // ES update over the complete mirrored pairs of all individuals (or of the ES ones only):
        // a lone individual has no mirror, so its `u eps` would measure its base, not a slope.
        let members: Vec<usize> = (0..tasks.len())
            .filter(|&i| slots[i].paired && (self.cfg.es_gradient == EsGradientOver::All || slots[i].kind == Kind::Es))
            .collect();
        let u = centered_ranks(&members.iter().map(|&i| fitness[i]).collect::<Vec<_>>());
        let members: Vec<Member> = members
            .iter()
            .zip(&u)
            .map(|(&i, &utility)| Member {
                seed: tasks[i].episode.noise_seed,
                sign: tasks[i].episode.sign,
                utility,
                moved: steps.moved[i].as_deref(),
            })
            .collect();
        // The replay-matched controls have no ES mean to update.
        if !members.is_empty() && self.cfg.mode.evolves() {
            let g = gradient(&members, self.lambda, &noise);
            self.es_adam.ascend(&mut self.mean, &g);
        }
        // The elites: the top individuals, one per crossover child of the next generation, each
        // described as its base mutated, unless its child's recipe would grow too long (a child
        // holds its elite, its partner and one step: the mean is one step, an elite up to this).
        let elite_steps = match self.cfg.crossover_partner {
            CrossoverPartner::Mean => MAX_RECIPE_STEPS - 2,
            CrossoverPartner::Elite => (MAX_RECIPE_STEPS - 1) / 2,
        };
        self.elites = order
            .iter()
            .take(comp.groups(Kind::Crossover))
            .map(|&i| {
                let (task, scale) = (&tasks[i], tasks[i].episode.sign * tasks[i].episode.lambda);
                // A stepped individual is its blob, unmutated.
                if scale == 0.0 {
                    task.blob.clone()
                } else {
                    task.blob.mutated(task.episode.noise_seed, scale, exact(i), elite_steps)
                }
            })
            .collect();
        self.update_lambda(&u);
        let row_n_rl = self.n_rl;
        self.n_rl = n_rl_next;

        // The SAC phase last: its exploration episodes go out first, then the next generation's
        // ES and crossover individuals, which the workers run while SAC trains.
        let explore = if sac_phase { Some(self.explore()?) } else { None };
        if self.generation + 1 < self.cfg.generations {
            self.pending = Some(self.compose()?);
        }
        let learner_s = results_in.elapsed().as_secs_f64();
        let stats = match explore {
            Some(batch) => self.train(batch, if self.cfg.sac_catch_up { generations_owed } else { 1 })?,
            None => PhaseStats::default(),
        };
        let label = |i: usize| slots[i].kind.label();
        let stepped = if held.is_empty() { Vec::new() } else { steps.moved.iter().map(Option::is_some).collect() };
        Ok(Row {
            stepped,
            actor_steps_s: steps.seconds,
            actor_steps_q_gain: steps.q_gain,
            learner_s,
            kinds: (0..slots.len()).map(label).collect(),
            paired: slots.iter().map(|s| s.paired).collect(),
            best_kind: label(best_i),
            elite_kinds: order.iter().take(comp.groups(Kind::Crossover)).map(|&i| label(i)).collect(),
            mean_return,
            actor_return,
            ..self.row(fitness, rank, row_n_rl, sac_phase, stats)
        })
    }

    /// The `sac` preset's generation: exploration episodes, updates, then deterministic
    /// evaluation of the actor.
    fn sac_generation(&mut self) -> anyhow::Result<Row> {
        let batch = self.explore()?;
        let stats = self.train(batch, 1)?;
        let base = Base::from(&self.sac.as_ref().unwrap().actor_blob()[..self.layout.individual_len()]);
        let tasks: Vec<EvalTask> = (0..self.cfg.eval_episodes)
            .map(|_| EvalTask::unmutated(base.clone(), Mode::Deterministic, self.env_rng.next_u64(), false))
            .collect();
        let batch = self.evaluator.submit(tasks)?;
        let out = self.evaluator.collect(batch)?;
        let out = self.count_eval(out);
        let fitness: Vec<f64> = out.iter().map(|r| r.fitness).collect();
        self.last_best = base.to_vec();
        let mean = fitness.iter().sum::<f64>() / fitness.len().max(1) as f64;
        if !fitness.is_empty() && self.best.as_ref().is_none_or(|(f, _)| mean > *f) {
            self.best = Some((mean, base.to_vec()));
        }
        let rank = ranks(&fitness);
        let n = fitness.len();
        Ok(Row {
            learner_s: stats.seconds,
            kinds: vec!["actor"; n],
            paired: vec![false; n],
            best_kind: "actor",
            ..self.row(fitness, rank, 0, true, stats)
        })
    }

    /// Eq. 13, or ESAC's AMT every `amt_every` generations.
    fn update_lambda(&mut self, u: &[f32]) {
        let cfg = &self.cfg;
        match cfg.mutation_schedule {
            MutationSchedule::Decay => {
                let n_decay = if cfg.n_decay > 0 { cfg.n_decay } else { cfg.generations };
                self.lambda = mutation_rate(self.generation + 1, n_decay, cfg.lambda_start, cfg.lambda_final)
            }
            MutationSchedule::Amt => {
                if (self.generation + 1).is_multiple_of(cfg.amt_every) && !u.is_empty() {
                    let max = u.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
                    let mean = u.iter().map(|&v| v as f64).sum::<f64>() / u.len() as f64;
                    let d = (max - mean).abs();
                    let smooth_l1 = if d < 1.0 { 0.5 * d * d } else { d - 0.5 };
                    let step = cfg.beta_es / (cfg.n_all as f64 * self.lambda) * smooth_l1;
                    self.lambda += step.clamp(0.0, cfg.amt_clip);
                }
            }
        }
    }

    /// The row's fields every preset has; the population's own (kinds, elites, the ES mean's
    /// return) are left empty for the caller.
    fn row(&self, fitness: Vec<f64>, ranks: Vec<usize>, n_rl: usize, sac_phase: bool, s: PhaseStats) -> Row {
        let [replay_exploration, replay_rl, replay_es, replay_cx] =
            self.replay.as_ref().map_or([0.0; 4], Replay::shares);
        let best = fitness.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let worst = fitness.iter().cloned().fold(f64::INFINITY, f64::min);
        let mean = fitness.iter().sum::<f64>() / fitness.len().max(1) as f64;
        Row {
            generation: self.generation,
            env_steps: self.env_steps,
            eval_steps: self.eval_steps,
            sac_updates: self.sac.as_ref().map_or(0, |s| s.updates),
            best_fitness: best,
            worst_fitness: worst,
            mean_fitness: mean,
            fitness,
            ranks,
            kinds: Vec::new(),
            paired: Vec::new(),
            best_kind: "",
            elite_kinds: Vec::new(),
            mean_return: None,
            actor_return: None,
            replay_exploration,
            replay_rl,
            replay_es,
            replay_cx,
            n_rl,
            rl_flag: self.rl_flag,
            sac_phase,
            lambda: self.lambda,
            alpha: self.sac.as_ref().map_or(0.0, Sac::alpha),
            phase_updates: s.updates,
            critic_loss: s.mean(s.critic),
            actor_loss: s.mean(s.actor),
            alpha_loss: s.mean(s.alpha),
            direction: if s.directed == 0 { 0.0 } else { s.direction / s.directed as f64 },
            directed_updates: s.directed,
            wall_time_s: 0.0,
            learner_s: 0.0,
            stepped: Vec::new(),
            actor_steps_s: None,
            actor_steps_q_gain: None,
            workers: self.evaluator.slots(),
            wire: self.evaluator.counters(),
            caught_workers: self.evaluator.caught(),
        }
    }
}

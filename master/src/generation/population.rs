//! The population of Algorithm 2 as one component: the ES mean `phi_ES` and its Adam, the
//! elites, `N_RL`, the mutation rate lambda (Eq. 13 or ESAC's AMT) and the random streams of
//! the mutations, the episodes and the crossover masks. It composes a generation, ranks what
//! came back ([`Evaluated`]) and updates itself from the ranking.

use aerl_proto::layout::PolicyLayout;
use aerl_proto::messages::Episode;
use aerl_proto::messages::Mode;
use aerl_proto::noise::NoiseRng;
use aerl_proto::recipe::MAX_RECIPE_STEPS;
use aerl_proto::rollout::Rollout;

use super::variants::Variant;
use crate::algo::adam::Adam;
use crate::algo::es::{Member, NoiseTable, centered_ranks, gradient};
use crate::algo::population::{Composition, Kind, Slot, ranks};
use crate::algo::schedule::mutation_rate;
use crate::config::{Config, CrossoverPartner, EsGradientOver, MutationSchedule};
use crate::runtime::evaluator::{Base, Batch, EvalTask, Evaluator};

/// The keys of the config the population reads.
#[derive(Clone, Debug)]
struct Settings {
    n_all: usize,
    crossover_fraction: f64,
    crossover_partner: CrossoverPartner,
    shared_episode_seed: bool,
    es_gradient: EsGradientOver,
    beta_es: f64,
    mutation_schedule: MutationSchedule,
    /// Eq. 13's horizon: `n_decay`, or `generations` where it is 0.
    n_decay: u64,
    lambda_start: f64,
    lambda_final: f64,
    amt_every: u64,
    amt_clip: f64,
    /// Whether its episodes return their transitions (for a replay that keeps them).
    record: bool,
    /// The run's generations: the last composes none ahead.
    generations: u64,
}

/// The population component.
pub struct Population {
    layout: PolicyLayout,
    settings: Settings,
    /// `phi_ES`, the ES mean, and its Adam state.
    pub(crate) mean: Vec<f32>,
    pub(crate) es_adam: Adam,
    /// The previous generation's top `N_CX` individuals: their exact parameters, and how
    /// workers rebuild them (their base's recipe and their mutation).
    pub(crate) elites: Vec<Base>,
    /// `N_RL` of the coming generation.
    pub(crate) n_rl: usize,
    /// lambda of the coming generation.
    pub(crate) lambda: f64,
    pub(crate) noise_rng: NoiseRng,
    pub(crate) env_rng: NoiseRng,
    pub(crate) cx_rng: NoiseRng,
    /// The next generation, composed and partly submitted while the last one finished.
    pub(crate) pending: Option<Composed>,
}

impl Population {
    /// The population of `cfg` around the ES mean `mean`, with `n_rl` RL individuals in its first
    /// generation and its streams (mutation noise, episodes, crossover masks) from these seeds.
    pub fn new(cfg: &Config, layout: PolicyLayout, mean: Vec<f32>, n_rl: usize, seeds: [u64; 3], record: bool) -> Self {
        let settings = Settings {
            n_all: cfg.n_all,
            crossover_fraction: cfg.crossover_fraction,
            crossover_partner: cfg.crossover_partner,
            shared_episode_seed: cfg.shared_episode_seed,
            es_gradient: cfg.es_gradient,
            beta_es: cfg.beta_es,
            mutation_schedule: cfg.mutation_schedule,
            n_decay: if cfg.n_decay > 0 { cfg.n_decay } else { cfg.generations },
            lambda_start: cfg.lambda_start,
            lambda_final: cfg.lambda_final,
            amt_every: cfg.amt_every,
            amt_clip: cfg.amt_clip,
            record,
            generations: cfg.generations,
        };
        Population {
            layout,
            es_adam: Adam::new(layout.individual_len(), cfg.beta_es),
            mean,
            elites: Vec::new(),
            n_rl,
            lambda: cfg.lambda_start,
            noise_rng: NoiseRng::new(seeds[0]),
            env_rng: NoiseRng::new(seeds[1]),
            cx_rng: NoiseRng::new(seeds[2]),
            pending: None,
            settings,
        }
    }

    /// The generation to run now: the one composed ahead, or one composed now.
    pub fn next(&mut self, ev: &mut dyn Evaluator, variant: &dyn Variant) -> anyhow::Result<Composed> {
        match self.pending.take() {
            Some(composed) => Ok(composed),
            None => self.compose(ev, variant),
        }
    }

    /// Composes the generation after `generation` ahead (its ES and crossover individuals go
    /// out at once), unless `generation` is the run's last.
    pub fn compose_ahead(
        &mut self,
        ev: &mut dyn Evaluator,
        variant: &dyn Variant,
        generation: u64,
    ) -> anyhow::Result<()> {
        if generation + 1 < self.settings.generations {
            self.pending = Some(self.compose(ev, variant)?);
        }
        Ok(())
    }

    /// The random streams as a checkpoint stores them: as they were before the generation
    /// composed ahead, so that resuming composes it again, the same.
    pub fn streams_before(&self) -> [NoiseRng; 3] {
        match &self.pending {
            Some(composed) => composed.streams_before.clone(),
            None => [self.noise_rng.clone(), self.env_rng.clone(), self.cx_rng.clone()],
        }
    }

    /// Composes the coming generation (`N_RL` as decided, the elites and ES mean as updated)
    /// and submits its ES and crossover individuals at once: they do not depend on the SAC
    /// phase. The RL individuals get the actor's parameters when the generation starts
    /// ([`Composed::submit_rl`]); those `variant` holds back wait too.
    ///
    /// Each mirrored group (see [`Composition::slots`]) has one base vector, one noise seed and
    /// (with `shared_episode_seed`) one episode seed, so that a pair's `(u+ - u-) eps` is a
    /// finite difference around its base. Crossover group `j` is `crossover(elite_j, ES mean)`
    /// (or the next elite, with `crossover_partner = "elite"`) with the mask of one seed from the
    /// crossover stream; its task names it by that recipe.
    fn compose(&mut self, ev: &mut dyn Evaluator, variant: &dyn Variant) -> anyhow::Result<Composed> {
        let streams_before = [self.noise_rng.clone(), self.env_rng.clone(), self.cx_rng.clone()];
        let s = &self.settings;
        let comp = Composition::new(s.n_all, self.n_rl, s.crossover_fraction)?;
        // The groups of each kind: base (the RL ones are filled in later), noise seed, episode seed.
        let mean = Base::from(self.mean.as_slice());
        let n_elites = self.elites.len();
        let partner = |j: usize| match s.crossover_partner {
            CrossoverPartner::Elite if n_elites >= 2 => &self.elites[(j + 1) % n_elites],
            _ => &mean,
        };
        let mut groups: Vec<Vec<(Base, u64, u64)>> = Vec::with_capacity(3);
        for kind in Kind::ALL {
            let mut of_kind = Vec::with_capacity(comp.groups(kind));
            for j in 0..comp.groups(kind) {
                let base = match (kind, self.elites.get(j)) {
                    (Kind::Crossover, Some(elite)) => {
                        Base::crossover(elite, partner(j), self.cx_rng.next_u64(), &self.layout)
                    }
                    // Generation 0 has no elites yet: its crossover individuals start from the mean.
                    _ => mean.clone(),
                };
                of_kind.push((base, self.noise_rng.next_u64(), self.env_rng.next_u64()));
            }
            groups.push(of_kind);
        }
        let slots = comp.slots();
        let tasks: Vec<EvalTask> = slots
            .iter()
            .map(|slot| {
                let (blob, noise_seed, pair_env_seed) = &groups[slot.kind as usize][slot.group];
                // Without a shared episode seed, the `-eps` half of a pair draws its own.
                let own = !s.shared_episode_seed && slot.sign < 0.0;
                let mut episode = Episode {
                    noise_seed: *noise_seed,
                    sign: slot.sign,
                    lambda: self.lambda as f32,
                    mode: Mode::Deterministic,
                    env_seed: if own { self.env_rng.next_u64() } else { *pair_env_seed },
                    record: s.record,
                };
                variant.shape(&mut episode);
                EvalTask { blob: blob.clone(), episode }
            })
            .collect();
        let held = variant.hold(&slots[comp.rl..]).into_iter().map(|i| i + comp.rl).collect::<Vec<_>>();
        let rest = (comp.rl..tasks.len()).filter(|i| !held.contains(i)).map(|i| tasks[i].clone()).collect();
        let rest = ev.submit(rest)?;
        Ok(Composed { comp, slots, tasks, rest: Some(rest), held, streams_before })
    }

    /// Step 4 of Algorithm 2 from the ranked generation `e`: the ES update (centered ranks,
    /// Adam at `beta_ES`) over the complete mirrored pairs, where the population evolves; the
    /// elites for the next generation's crossover; lambda (Eq. 13 or AMT); and `N_RL` of the
    /// next generation.
    pub fn update(
        &mut self,
        e: &Evaluated,
        moved: &[Option<Vec<f32>>],
        evolves: bool,
        n_rl_next: usize,
        generation: u64,
    ) {
        let s = &self.settings;
        // A lone individual has no mirror, so its `u eps` would measure its base, not a slope.
        let members: Vec<usize> = (0..e.tasks.len())
            .filter(|&i| e.slots[i].paired && (s.es_gradient == EsGradientOver::All || e.slots[i].kind == Kind::Es))
            .collect();
        let u = centered_ranks(&members.iter().map(|&i| e.fitness[i]).collect::<Vec<_>>());
        let terms: Vec<Member> = members
            .iter()
            .zip(&u)
            .map(|(&i, &utility)| Member {
                seed: e.tasks[i].episode.noise_seed,
                sign: e.tasks[i].episode.sign,
                utility,
                moved: moved[i].as_deref(),
            })
            .collect();
        // The replay-matched controls have no ES mean to update.
        if !terms.is_empty() && evolves {
            let g = gradient(&terms, self.lambda, &e.noise);
            self.es_adam.ascend(&mut self.mean, &g);
        }
        self.elites = self.elites_of(e);
        self.update_lambda(&u, generation);
        self.n_rl = n_rl_next;
    }

    /// The top individuals, one per crossover child of the next generation, each described as
    /// its base mutated, unless its child's recipe would grow too long (a child holds its elite,
    /// its partner and one step: the mean is one step, an elite up to this).
    fn elites_of(&self, e: &Evaluated) -> Vec<Base> {
        let elite_steps = match self.settings.crossover_partner {
            CrossoverPartner::Mean => MAX_RECIPE_STEPS - 2,
            CrossoverPartner::Elite => (MAX_RECIPE_STEPS - 1) / 2,
        };
        e.order
            .iter()
            .take(e.comp.groups(Kind::Crossover))
            .map(|&i| {
                let (task, scale) = (&e.tasks[i], e.tasks[i].episode.sign * e.tasks[i].episode.lambda);
                // A stepped individual is its blob, unmutated.
                if scale == 0.0 {
                    task.blob.clone()
                } else {
                    task.blob.mutated(task.episode.noise_seed, scale, e.exact(i), elite_steps)
                }
            })
            .collect()
    }

    /// Eq. 13, or ESAC's AMT every `amt_every` generations, for the generation after `generation`.
    fn update_lambda(&mut self, u: &[f32], generation: u64) {
        let s = &self.settings;
        match s.mutation_schedule {
            MutationSchedule::Decay => {
                self.lambda = mutation_rate(generation + 1, s.n_decay, s.lambda_start, s.lambda_final)
            }
            MutationSchedule::Amt => {
                if (generation + 1).is_multiple_of(s.amt_every) && !u.is_empty() {
                    let max = u.iter().cloned().fold(f32::NEG_INFINITY, f32::max) as f64;
                    let mean = u.iter().map(|&v| v as f64).sum::<f64>() / u.len() as f64;
                    let d = (max - mean).abs();
                    let smooth_l1 = if d < 1.0 { 0.5 * d * d } else { d - 0.5 };
                    let step = s.beta_es / (s.n_all as f64 * self.lambda) * smooth_l1;
                    self.lambda += step.clamp(0.0, s.amt_clip);
                }
            }
        }
    }
}

/// A generation composed ahead: its tasks (the RL ones still without the actor), the batch of
/// its ES and crossover tasks but those its variant held back (`held`, task indices), and the
/// random streams as they were before it was composed (what a checkpoint stores: resuming
/// composes it again, the same).
pub struct Composed {
    pub comp: Composition,
    pub slots: Vec<Slot>,
    pub tasks: Vec<EvalTask>,
    pub held: Vec<usize>,
    pub streams_before: [NoiseRng; 3],
    /// The batch of the tasks submitted when it was composed, until it is collected.
    rest: Option<Batch>,
}

impl Composed {
    /// Gives the RL individuals the actor `actor` (the whole blob: its log-std head too, which
    /// a deterministic rollout ignores, so that workers fetch the blob the phase's exploration
    /// episodes run once per generation) and submits them.
    pub fn submit_rl(&mut self, ev: &mut dyn Evaluator, actor: &Base) -> anyhow::Result<Batch> {
        let rl = self.comp.rl;
        self.tasks[..rl].iter_mut().for_each(|t| t.blob = actor.clone());
        ev.submit(self.tasks[..rl].to_vec())
    }

    /// Submits the held-back tasks, as they are now.
    pub fn submit_held(&self, ev: &mut dyn Evaluator) -> anyhow::Result<Option<Batch>> {
        if self.held.is_empty() {
            return Ok(None);
        }
        Ok(Some(ev.submit(self.held.iter().map(|&i| self.tasks[i].clone()).collect())?))
    }

    /// Collects the generation's batches (`rl`, the rest, `held`) and the evaluations `evals`
    /// beside it together: none is delivered (ranked, or fed to the replay) while a worker
    /// could still be caught giving a wrong result in another. Returns the generation's
    /// rollouts in task order and the evaluations' results.
    pub fn collect<const N: usize>(
        &mut self,
        ev: &mut dyn Evaluator,
        rl: Batch,
        held: Option<Batch>,
        evals: [Option<Batch>; N],
    ) -> anyhow::Result<Collected<N>> {
        let rest = self.rest.take().expect("a generation is collected once");
        let has: Vec<bool> = evals.iter().map(Option::is_some).collect();
        let has_held = held.is_some();
        let group = [Some(rl), Some(rest), held].into_iter().chain(evals).flatten().collect();
        let mut out = ev.collect_all(group)?.into_iter();
        let mut next = || out.next().expect("one result list per batch");
        let (rl, rest) = (next(), next());
        let held = if has_held { next() } else { Vec::new() };
        let evals = std::array::from_fn(|i| has[i].then(&mut next));
        let (mut rest, mut held) = (rest.into_iter(), held.into_iter());
        let rollouts = rl
            .into_iter()
            .chain((self.comp.rl..self.tasks.len()).map(|i| {
                let out = if self.held.contains(&i) { &mut held } else { &mut rest };
                out.next().expect("one rollout per task")
            }))
            .collect();
        Ok((rollouts, evals))
    }

    /// `eps` of every individual, made while the workers run them: the ES gradient and the
    /// elites need them once the results are in.
    pub fn noise(&self, individual_len: usize) -> NoiseTable {
        NoiseTable::new(self.tasks.iter().map(|t| t.episode.noise_seed), individual_len)
    }

    /// The generation ranked by `fitness` (task order), with its `noise`.
    pub fn ranked(self, fitness: Vec<f64>, noise: NoiseTable) -> Evaluated {
        let rank = ranks(&fitness);
        let mut order: Vec<usize> = (0..fitness.len()).collect();
        order.sort_by_key(|&i| rank[i]);
        Evaluated { comp: self.comp, slots: self.slots, tasks: self.tasks, fitness, rank, order, noise }
    }
}

/// A generation's rollouts in task order, and the results of the `N` evaluations beside it.
pub type Collected<const N: usize> = (Vec<Rollout>, [Option<Vec<Rollout>>; N]);

/// A generation evaluated and ranked.
pub struct Evaluated {
    pub comp: Composition,
    pub slots: Vec<Slot>,
    pub tasks: Vec<EvalTask>,
    pub fitness: Vec<f64>,
    /// Rank of each individual, 1 = best.
    pub rank: Vec<usize>,
    /// Task indices, best first.
    pub order: Vec<usize>,
    pub noise: NoiseTable,
}

impl Evaluated {
    /// The exact parameters of individual `i`: its base plus its mutation.
    pub fn exact(&self, i: usize) -> Vec<f32> {
        let n = self.noise.dim();
        let mut theta = vec![0f32; n];
        let e = self.tasks[i].episode;
        self.noise.perturb(&self.tasks[i].blob[..n], e.noise_seed, e.sign * e.lambda, &mut theta);
        theta
    }

    /// The task index of the best individual.
    pub fn best(&self) -> usize {
        self.order[0]
    }

    /// Each individual's kind, as rows write it.
    pub fn kinds(&self) -> Vec<&'static str> {
        self.slots.iter().map(|s| s.kind.label()).collect()
    }

    /// The kinds of the elites, best first.
    pub fn elite_kinds(&self) -> Vec<&'static str> {
        self.order.iter().take(self.comp.groups(Kind::Crossover)).map(|&i| self.slots[i].kind.label()).collect()
    }
}

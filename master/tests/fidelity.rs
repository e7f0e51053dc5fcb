//! The ES gradient is a gradient and SAC gets the paper's budget:
//! - every mirrored pair `(+eps, -eps)` sits on one base vector (crossover children too) and
//!   runs on one episode seed;
//! - for every `N_RL` the adaptive module can choose, the ES update takes complete pairs only:
//!   a lone individual is ranked and may become an elite, but adds no term to the gradient;
//! - a triggered SAC phase runs the updates of every generation since the previous phase;
//! - the temperature's loss is logged;
//! - every task's base, rebuilt from its recipe over published blobs alone (as a worker does),
//!   is bit for bit the base the learner ranks and mutates.
//!
//! A recording evaluator sees every task the trainer submits and every result, and the test
//! recomputes what the trainer must have done from them.

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

use aerl_master::algo::adam::Adam;
use aerl_master::algo::es::{Member, NoiseTable, centered_ranks, gradient};
use aerl_master::algo::schedule::mutation_rate;
use aerl_master::config::{Config, CrossoverPartner, EsGradientOver, ReplaySource};
use aerl_master::outputs::metrics::Row;
use aerl_master::runtime::evaluator::{Batch, EvalTask, Evaluator, InProcess};
use aerl_master::trainer::Trainer;
use aerl_worker::{EnvId, Mode, Rollout};

fn assets() -> std::path::PathBuf {
    std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("run through scripts/test.sh"))
}

/// Every collected batch: its tasks and their results, in collection order.
type Log = Rc<RefCell<Vec<(Vec<EvalTask>, Vec<Rollout>)>>>;

/// An in-process evaluator that records what passes through it.
struct Recording {
    inner: InProcess,
    submitted: HashMap<u64, Vec<EvalTask>>,
    log: Log,
}

impl Evaluator for Recording {
    fn submit(&mut self, tasks: Vec<EvalTask>) -> anyhow::Result<Batch> {
        let b = self.inner.submit(tasks.clone())?;
        self.submitted.insert(b.0, tasks);
        Ok(b)
    }
    fn collect(&mut self, batch: Batch) -> anyhow::Result<Vec<Rollout>> {
        let tasks = self.submitted.remove(&batch.0).unwrap();
        let out = self.inner.collect(batch)?;
        self.log.borrow_mut().push((tasks, out.clone()));
        Ok(out)
    }
    fn slots(&self) -> usize {
        self.inner.slots()
    }
}

fn small(preset: &str) -> Config {
    let mut c = Config::preset(preset).unwrap();
    c.env = EnvId::Hopper.id().into();
    c.hidden = 16;
    c.start_steps = 100;
    c.batch_size = 16;
    c.sac_updates_per_phase = 5;
    c.direction_steps = 2;
    c.generations = 4;
    c
}

fn trainer(cfg: &Config) -> (Trainer<Recording>, Log) {
    let log: Log = Rc::default();
    let ev = Recording {
        inner: InProcess::new(cfg.env_id().unwrap(), cfg.layout().unwrap(), &assets(), 2).unwrap(),
        submitted: HashMap::new(),
        log: log.clone(),
    };
    (Trainer::new(cfg.clone(), aerl_master::learner::prepare("cpu").unwrap(), ev, None).unwrap(), log)
}

/// The population of the generation just stepped: its tasks in task order (RL first, then ES
/// and crossover; exploration episodes are not deterministic and are left out) and results.
fn population(log: &Log) -> (Vec<EvalTask>, Vec<Rollout>) {
    let mut tasks = Vec::new();
    let mut out = Vec::new();
    for (t, r) in log.borrow_mut().drain(..) {
        if t.iter().all(|t| t.episode.mode == Mode::Deterministic && t.episode.lambda > 0.0) {
            tasks.extend(t);
            out.extend(r);
        }
    }
    (tasks, out)
}

/// The members of a generation's tasks whose noise seed occurs exactly twice, with opposite signs.
fn complete_pairs(tasks: &[EvalTask]) -> Vec<usize> {
    (0..tasks.len())
        .filter(|&i| {
            let mates: Vec<usize> =
                (0..tasks.len()).filter(|&j| tasks[j].episode.noise_seed == tasks[i].episode.noise_seed).collect();
            mates.len() == 2 && tasks[mates[0]].episode.sign == -tasks[mates[1]].episode.sign
        })
        .collect()
}

#[test]
fn mirrored_pairs_share_their_base_and_their_episode_seed() {
    for shared in [true, false] {
        let mut cfg = small("aesac");
        cfg.shared_episode_seed = shared;
        let (mut t, log) = trainer(&cfg);
        for g in 0..cfg.generations {
            t.step().unwrap();
            let (tasks, _) = population(&log);
            assert_eq!(tasks.len(), cfg.n_all);
            let pairs = complete_pairs(&tasks);
            // N_ALL = 10 with N_CX = 4: at least the crossover pairs and one ES pair.
            assert!(pairs.len() >= 6, "generation {g}: only {} individuals in complete pairs", pairs.len());
            for &i in &pairs {
                let j = *pairs
                    .iter()
                    .find(|&&j| j != i && tasks[j].episode.noise_seed == tasks[i].episode.noise_seed)
                    .unwrap();
                assert_eq!(
                    tasks[i].blob[..],
                    tasks[j].blob[..],
                    "generation {g}: the pair {i}, {j} mutates two different bases"
                );
                assert_eq!(
                    tasks[i].episode.env_seed == tasks[j].episode.env_seed,
                    shared,
                    "generation {g}: the pair {i}, {j} with shared_episode_seed = {shared}"
                );
            }
            // From generation 1 the crossover children are real children: two pairs, two bases.
            if g > 0 {
                let n_rl = tasks.iter().take_while(|t| t.blob[..] == tasks[0].blob[..]).count();
                let cx = &tasks[n_rl..n_rl + 4];
                assert!(cx[0].blob[..] != cx[2].blob[..], "generation {g}: both crossover pairs on one child");
            }
        }
    }
}

/// What a worker is sent: the ES mean and the actor as blobs, and every other base (crossover
/// children, with elites of any kind as parents) as a recipe over earlier blobs. Rebuilt from
/// the recipe alone, each is the learner's base bit for bit, and so is every individual.
#[test]
fn seed_described_bases_rebuild_the_learners_exact_parameters() {
    for partner in [CrossoverPartner::Mean, CrossoverPartner::Elite] {
        rebuild_every_base(partner);
    }
}

fn rebuild_every_base(partner: CrossoverPartner) {
    let mut cfg = small("aesac");
    cfg.generations = 10;
    cfg.crossover_partner = partner;
    let layout = cfg.layout().unwrap();
    let n = layout.individual_len();
    let (mut t, log) = trainer(&cfg);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
    let mut published: Vec<Vec<u32>> = Vec::new();
    let mut crossover_recipes = 0;
    // The individuals of the previous generation: an elite whose recipe would grow too long
    // goes out as a blob of its exact parameters.
    let mut previous: Vec<Vec<u32>> = Vec::new();
    for g in 0..cfg.generations {
        t.step().unwrap();
        let (tasks, _) = population(&log);
        for task in &tasks {
            if let Some(blob) = task.blob.recipe.as_blob() {
                published.push(bits(blob));
            }
        }
        published.append(&mut previous);
        for (i, task) in tasks.iter().enumerate() {
            let recipe = &task.blob.recipe;
            assert!(
                recipe.steps.len() <= aerl_proto::recipe::MAX_RECIPE_STEPS,
                "generation {g}, task {i}: {} steps",
                recipe.steps.len()
            );
            if recipe.as_blob().is_some() {
                continue;
            }
            for leaf in recipe.blobs() {
                assert!(
                    published.contains(&bits(leaf)),
                    "generation {g}, task {i}: its recipe reads a blob that is no mean, actor or elite"
                );
            }
            crossover_recipes += 1;
            let mut exact = vec![0f32; n];
            aerl_proto::noise::perturb(
                &task.blob[..n],
                task.episode.noise_seed,
                task.episode.sign * task.episode.lambda,
                &mut exact,
            );
            previous.push(bits(&exact));
            let rebuilt = recipe.build(&layout).unwrap();
            assert_eq!(
                bits(&rebuilt),
                bits(&task.blob),
                "generation {g}, task {i}: the rebuilt base differs from the learner's"
            );
            // The individual itself, as a worker mutates it and as the learner ranks it.
            let mut worker = vec![0f32; n];
            aerl_proto::noise::perturb(
                &rebuilt[..n],
                task.episode.noise_seed,
                task.episode.sign * task.episode.lambda,
                &mut worker,
            );
            let mut learner = vec![0f32; n];
            NoiseTable::new([task.episode.noise_seed], n).perturb(
                &task.blob[..n],
                task.episode.noise_seed,
                task.episode.sign * task.episode.lambda,
                &mut learner,
            );
            assert_eq!(bits(&worker), bits(&learner), "generation {g}, task {i}: the individuals differ");
        }
    }
    // Four crossover individuals per generation from generation 1 on.
    assert_eq!(crossover_recipes, 4 * (cfg.generations as usize - 1));
}

/// Eq. 13 decays over `n_decay` generations where it is set, over `generations` where it is 0.
#[test]
fn the_mutation_rate_decays_over_n_decay() {
    for n_decay in [0, 3, 40] {
        let mut cfg = small("aesac");
        cfg.n_decay = n_decay;
        let horizon = if n_decay > 0 { n_decay } else { cfg.generations };
        let (mut t, _log) = trainer(&cfg);
        for g in 0..2 {
            t.step().unwrap();
            let want = mutation_rate(g + 1, horizon, cfg.lambda_start, cfg.lambda_final);
            assert_eq!(t.state().lambda, want, "n_decay = {n_decay}, after generation {g}");
        }
    }
}

/// A crossover child takes each output unit (weight row and bias) from one of its two parents,
/// and from both: elite `j` and the ES mean (the paper), or elite `j` and elite `j + 1` with
/// `crossover_partner = "elite"`.
#[test]
fn crossover_children_take_each_unit_from_elite_and_partner() {
    for partner in [CrossoverPartner::Mean, CrossoverPartner::Elite] {
        let mut cfg = small("aesac");
        cfg.crossover_partner = partner;
        cfg.generations = 3;
        let layout = cfg.layout().unwrap();
        let (mut t, log) = trainer(&cfg);
        t.step().unwrap();
        population(&log);
        // What generation 1 is composed from: the elites and ES mean after generation 0.
        let before = t.state();
        assert_eq!(before.elites.len(), 2);
        t.step().unwrap();
        let (tasks, _) = population(&log);
        for j in 0..2 {
            let child = &tasks[before.n_rl + 2 * j].blob;
            let elite = &before.elites[j];
            let other = match partner {
                CrossoverPartner::Mean => &before.mean,
                CrossoverPartner::Elite => &before.elites[(j + 1) % 2],
            };
            let (mut from_elite, mut from_other) = (0, 0);
            for layer in layout.individual_layers() {
                for o in 0..layer.outputs {
                    let (row, b) = (layer.offset + o * layer.inputs, layer.bias_offset() + o);
                    let unit = |v: &[f32]| {
                        let mut u = v[row..row + layer.inputs].to_vec();
                        u.push(v[b]);
                        u
                    };
                    let got = unit(child);
                    if got == unit(elite) {
                        from_elite += 1;
                    } else if got == unit(other) {
                        from_other += 1;
                    } else {
                        panic!("{partner:?}: child {j}'s unit {o} at {row} is from neither of its parents");
                    }
                }
            }
            assert!(from_elite > 0 && from_other > 0, "{partner:?}: child {j} has {from_elite} / {from_other} units");
        }
    }
}

/// For every `N_RL` in `[l_min N_ALL, l_max N_ALL]` and both gradient options: the ES mean moves
/// by one Adam step on the gradient of the complete pairs (none if there is none); every
/// individual is ranked; the elites are the best individuals' exact parameters.
#[test]
fn the_es_update_takes_complete_pairs_only_for_every_n_rl() {
    let base = small("esac");
    let lo = (base.l_min * base.n_all as f64).round() as usize;
    let hi = (base.l_max * base.n_all as f64).round() as usize;
    assert_eq!((lo, hi), (2, 5));
    for n_rl in lo..=hi {
        for over in [EsGradientOver::All, EsGradientOver::Es] {
            let mut cfg = base.clone();
            cfg.n_rl = n_rl;
            cfg.es_gradient = over;
            cfg.generations = 2;
            let (mut t, log) = trainer(&cfg);
            let before = t.state();
            let row: Row = t.step().unwrap();
            let after = t.state();
            let (tasks, out) = population(&log);
            let n_cx = 4;
            let members: Vec<usize> = complete_pairs(&tasks)
                .into_iter()
                .filter(|&i| over == EsGradientOver::All || i >= n_rl + n_cx)
                .collect();
            let label = format!("N_RL = {n_rl}, es_gradient = {over:?}");
            let lone = (n_rl % 2) + ((cfg.n_all - n_rl - n_cx) % 2);
            assert_eq!(
                complete_pairs(&tasks).len(),
                cfg.n_all - lone,
                "{label}: the odd kinds hold one lone individual each"
            );

            let dim = before.mean.len();
            let noise = NoiseTable::new(tasks.iter().map(|t| t.episode.noise_seed), dim);
            let mut want = before.mean.clone();
            let mut adam = Adam::new(dim, cfg.beta_es);
            if !members.is_empty() {
                let u = centered_ranks(&members.iter().map(|&i| out[i].fitness).collect::<Vec<_>>());
                let m: Vec<Member> = members
                    .iter()
                    .zip(&u)
                    .map(|(&i, &utility)| Member {
                        seed: tasks[i].episode.noise_seed,
                        sign: tasks[i].episode.sign,
                        utility,
                        moved: None,
                    })
                    .collect();
                adam.ascend(&mut want, &gradient(&m, cfg.lambda_start, &noise));
            }
            assert!(after.mean == want, "{label}: the ES mean is not one Adam step on the complete pairs' gradient");
            assert_eq!(after.es_adam.t, adam.t, "{label}: an ES step without a complete pair");

            // Every individual, lone or not, is ranked; the elites are the top ones, exactly.
            let mut ranks = row.ranks.clone();
            ranks.sort();
            assert_eq!(ranks, (1..=cfg.n_all).collect::<Vec<_>>(), "{label}");
            let mut order: Vec<usize> = (0..tasks.len()).collect();
            order.sort_by_key(|&i| row.ranks[i]);
            assert_eq!(after.elites.len(), 2, "{label}: one elite per crossover child");
            for (k, elite) in after.elites.iter().enumerate() {
                let i = order[k];
                let mut exact = vec![0f32; dim];
                noise.perturb(
                    &tasks[i].blob[..dim],
                    tasks[i].episode.noise_seed,
                    tasks[i].episode.sign * tasks[i].episode.lambda,
                    &mut exact,
                );
                assert!(*elite == exact, "{label}: elite {k} is not individual {i}'s exact parameters");
            }
        }
    }
}

/// With `v_b = 1` no generation triggers SAC by its `N_RL`, so `RL_Flag` alone does: with
/// `v_max = 0.2` every third generation. Each phase runs the updates of the generations since the
/// previous one, unless `sac_catch_up` is off; every phase logs the temperature's loss.
#[test]
fn a_triggered_phase_runs_the_updates_of_every_generation_since_the_last() {
    for catch_up in [true, false] {
        let mut cfg = small("aesac");
        cfg.v_b = 1.0;
        cfg.v_max = 0.2;
        cfg.generations = 9;
        cfg.sac_catch_up = catch_up;
        let (mut t, _) = trainer(&cfg);
        let mut phases = 0;
        for g in 0..cfg.generations {
            let row = t.step().unwrap();
            assert_eq!(row.sac_phase, g % 3 == 2, "generation {g}: RL_Flag {}", row.rl_flag);
            if row.sac_phase {
                phases += 1;
                let per = cfg.sac_updates_per_phase;
                let want = if catch_up { (g + 1) * per } else { phases * per };
                assert_eq!(row.sac_updates, want, "generation {g}, catch-up {catch_up}");
                assert_eq!(row.phase_updates, if catch_up { 3 * per } else { per });
                assert_eq!(
                    row.directed_updates, cfg.direction_steps,
                    "the direction term stays on the phase's first updates"
                );
                assert!(row.alpha_loss != 0.0 && row.alpha_loss.is_finite(), "alpha_loss {}", row.alpha_loss);
            } else {
                assert_eq!((row.phase_updates, row.alpha_loss), (0, 0.0));
            }
        }
    }
}

/// With only the exploration episodes in the replay, the SAC phase's one random episode is all
/// a phase adds, so the first phase makes no update. `start_steps_at_once` takes SAC's random
/// start steps in that phase: random episodes, all into the replay, until it holds
/// `start_steps`; then the phase updates.
#[test]
fn start_steps_at_once_fills_the_replay_in_the_first_phase() {
    for at_once in [false, true] {
        let mut cfg = small("esac");
        cfg.replay_source = ReplaySource::Exploration;
        cfg.start_steps = 500;
        cfg.start_steps_at_once = at_once;
        cfg.generations = 1;
        let (mut t, log) = trainer(&cfg);
        let row = t.step().unwrap();
        assert!(row.sac_phase);
        let random: Vec<usize> = log
            .borrow()
            .iter()
            .filter(|(tasks, _)| tasks.iter().all(|t| t.episode.mode == Mode::Random))
            .flat_map(|(_, out)| out.iter().map(|r| r.steps as usize))
            .collect();
        let steps: usize = random.iter().sum();
        assert_eq!(row.replay_exploration, 1.0, "at_once {at_once}: only exploration episodes in the replay");
        if at_once {
            assert!(steps >= cfg.start_steps, "{steps} random steps, start_steps {}", cfg.start_steps);
            assert!(random.len() > 1, "{} random episodes", random.len());
            assert_eq!(row.phase_updates, cfg.sac_updates_per_phase);
        } else {
            assert_eq!(random.len(), cfg.sac_explore_episodes);
            assert!(steps < cfg.start_steps, "one random Hopper episode of {steps} steps");
            assert_eq!(row.phase_updates, 0);
        }
    }
}

#[test]
fn the_presets_catch_up_as_the_paper_says() {
    for (p, on) in [
        ("aesac", true),
        ("aesac-l1", true),
        ("esac-adaptive", true),
        ("esac", false),
        ("esac-l2", false),
        ("sac", false),
        ("es", false),
    ] {
        assert_eq!(Config::preset(p).unwrap().sac_catch_up, on, "{p}");
        assert!(Config::preset(p).unwrap().shared_episode_seed, "{p}");
    }
}

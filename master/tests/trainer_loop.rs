//! The generation loop's bookkeeping: composition and accounting in the metrics rows, the
//! direction term limited to the first `direction_steps` updates of a phase, reproducibility;
//! the replay-matched controls (`sac-more-data`, `sac-perturbed`) and CEM-RL's actor steps
//! (`cem_rl_steps`), which change only the individuals they name.

use aerl_master::config::Config;
use aerl_master::outputs::metrics::Row;
use aerl_master::runtime::evaluator::InProcess;
use aerl_master::trainer::Trainer;
use aerl_worker::EnvId;

fn assets() -> std::path::PathBuf {
    std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("run through scripts/test.sh"))
}

fn small(preset: &str) -> Config {
    let mut c = Config::preset(preset).unwrap();
    c.env = EnvId::Hopper.id().into();
    c.hidden = 32;
    c.start_steps = 200;
    c.batch_size = 32;
    c.sac_updates_per_phase = 10;
    c.direction_steps = 4;
    c.generations = 8;
    c
}

/// Position of a kind in task order.
fn order(kind: &str) -> usize {
    ["rl", "cx", "es"].iter().position(|&k| k == kind).unwrap()
}

fn trainer(cfg: &Config) -> Trainer<InProcess> {
    let ev = InProcess::new(cfg.env_id().unwrap(), cfg.layout().unwrap(), &assets(), 2).unwrap();
    Trainer::new(cfg.clone(), aerl_master::learner::prepare("cpu").unwrap(), ev, None).unwrap()
}

fn rows(cfg: Config) -> Vec<Row> {
    let mut t = trainer(&cfg);
    (0..cfg.generations).map(|_| t.step().unwrap()).collect()
}

#[test]
fn rows_account_for_every_step_update_and_individual() {
    let r = rows(small("aesac"));
    let mut steps = 0;
    for (g, row) in r.iter().enumerate() {
        assert_eq!(row.generation, g as u64);
        assert_eq!(row.fitness.len(), 10);
        assert!(row.env_steps > steps, "env steps must grow");
        steps = row.env_steps;
        let mut ranks = row.ranks.clone();
        ranks.sort();
        assert_eq!(ranks, (1..=10).collect::<Vec<_>>());
        assert!((2..=5).contains(&row.n_rl), "N_RL {} outside [l_min, l_max] * N_ALL", row.n_rl);
        assert_eq!(row.best_fitness, row.fitness.iter().cloned().fold(f64::MIN, f64::max));
        // Every individual labelled: N_RL RL, N_CX = 4 crossover, the rest ES, in task order;
        // pairs complete but for one lone individual per odd kind.
        let count = |k: &str| row.kinds.iter().filter(|&&x| x == k).count();
        assert_eq!((count("rl"), count("cx"), count("es")), (row.n_rl, 4, 6 - row.n_rl), "{:?}", row.kinds);
        assert!(row.kinds.windows(2).all(|w| order(w[0]) <= order(w[1])), "kinds out of task order: {:?}", row.kinds);
        let lone = row.paired.iter().filter(|&&p| !p).count();
        assert_eq!(lone, row.n_rl % 2 + (6 - row.n_rl) % 2, "{:?} {:?}", row.kinds, row.paired);
        let best = row.ranks.iter().position(|&r| r == 1).unwrap();
        assert_eq!(row.best_kind, row.kinds[best]);
        let mut by_rank: Vec<usize> = (0..10).collect();
        by_rank.sort_by_key(|&i| row.ranks[i]);
        assert_eq!(row.elite_kinds, by_rank[..2].iter().map(|&i| row.kinds[i]).collect::<Vec<_>>());
        // The replay holds the population's and the exploration episodes' transitions.
        let shares = [row.replay_exploration, row.replay_rl, row.replay_es, row.replay_cx];
        assert!((shares.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{shares:?}");
        assert!(shares.iter().skip(1).all(|&s| s > 0.0), "{shares:?}");
        assert_eq!(row.mean_return.is_some(), g % 5 == 0, "the ES mean runs every mean_eval_every = 5 generations");
        assert_eq!(row.actor_return.is_some(), g % 5 == 0, "the actor runs every actor_eval_every = 5 generations");
    }
    // Updates only once the replay holds start_steps, then sac_updates_per_phase for each
    // generation the phase owes (a phase after skipped ones catches up; tests/fidelity.rs checks
    // how many it owes).
    let mut updates = 0;
    for row in &r {
        let grew = row.sac_updates - updates;
        assert!(
            grew % 10 == 0 && grew == row.phase_updates,
            "a phase ran {grew} updates, its row says {}",
            row.phase_updates
        );
        if grew > 0 {
            assert!(row.sac_phase);
            // The direction term is on for the first direction_steps = 4 updates only.
            assert_eq!(row.directed_updates, 4);
            assert!(row.direction > 0.0);
        }
        updates = row.sac_updates;
    }
    assert!(updates > 0, "no SAC phase ran updates");
}

#[test]
fn no_direction_without_it_and_fixed_n_rl_for_esac() {
    for row in rows(small("esac")) {
        assert_eq!(row.directed_updates, 0);
        assert_eq!(row.n_rl, 4);
        assert!(row.sac_phase, "esac runs a SAC phase every generation");
    }
}

#[test]
fn same_seed_same_fitness_other_seed_other_fitness() {
    let a = rows(small("aesac"));
    let b = rows(small("aesac"));
    let fa: Vec<Vec<f64>> = a.iter().map(|r| r.fitness.clone()).collect();
    let fb: Vec<Vec<f64>> = b.iter().map(|r| r.fitness.clone()).collect();
    assert_eq!(fa, fb, "the same seed must give bit-identical fitness");
    let mut other = small("aesac");
    other.seed = 1;
    assert_ne!(rows(other)[0].fitness, fa[0]);
}

/// The evaluation episodes of the ES mean and of the SAC actor, and the rows' labels, draw nothing
/// from the run's streams: with and without them, a run's fitness, ranks, decisions, updates and
/// losses are the same bits.
#[test]
fn evaluating_the_es_mean_and_the_actor_changes_nothing_else() {
    let run = |every: u64, source: &str| {
        let mut c = small("aesac");
        c.mean_eval_every = every;
        c.actor_eval_every = if every == 0 { 0 } else { every + 1 };
        c.set(&format!("replay_source={source}")).unwrap();
        rows(c)
    };
    let (with, without) = (run(2, "all"), run(0, "all"));
    for (a, b) in with.iter().zip(&without) {
        let g = a.generation;
        assert_eq!(a.fitness, b.fitness, "generation {g}: fitness");
        assert_eq!(a.ranks, b.ranks, "generation {g}: ranks");
        assert_eq!(
            (a.n_rl, a.rl_flag, a.sac_phase),
            (b.n_rl, b.rl_flag, b.sac_phase),
            "generation {g}: the adaptive module"
        );
        assert_eq!(
            (a.sac_updates, a.phase_updates, a.directed_updates),
            (b.sac_updates, b.phase_updates, b.directed_updates)
        );
        let losses =
            |r: &Row| [r.critic_loss, r.actor_loss, r.alpha_loss, r.alpha, r.direction, r.lambda].map(f64::to_bits);
        assert_eq!(losses(a), losses(b), "generation {g}: the SAC phase");
        assert_eq!(
            [a.replay_exploration, a.replay_rl, a.replay_es, a.replay_cx],
            [b.replay_exploration, b.replay_rl, b.replay_es, b.replay_cx]
        );
        assert_eq!(a.env_steps - a.eval_steps, b.env_steps - b.eval_steps, "generation {g}: steps besides evaluation");
        assert_eq!(a.mean_return.is_some(), g % 2 == 0);
        assert_eq!(a.actor_return.is_some(), g % 3 == 0);
        assert!(b.mean_return.is_none() && b.actor_return.is_none() && b.eval_steps == 0);
    }
    assert!(with.last().unwrap().eval_steps > 0);
    // The first generation's ES mean is the untrained actor's individual: both returns are real.
    assert!(with[0].mean_return.unwrap().is_finite() && with[0].actor_return.unwrap().is_finite());
    // The actor's evaluation follows its training: the actor of the last generation evaluated
    // differs from the first's.
    let evaluated: Vec<f64> = with.iter().filter_map(|r| r.actor_return).collect();
    assert!(evaluated.len() >= 3 && evaluated.iter().any(|&r| r != evaluated[0]), "{evaluated:?}");
    // Without the population's data, the replay holds exploration episodes alone.
    for r in run(0, "exploration") {
        assert_eq!([r.replay_exploration, r.replay_rl, r.replay_es, r.replay_cx], [1.0, 0.0, 0.0, 0.0]);
    }
}

/// `max_sac_updates` ends a run with the generation whose phase reaches it, whatever
/// `generations` says (the budget of `sac` on a task whose episodes end early), and that phase
/// stops at the budget: `sac`'s phase of one episode's steps and `esac`'s of 10 updates both
/// overshoot a budget of 295 otherwise.
#[test]
fn a_budget_of_updates_ends_the_run_at_the_budget() {
    for preset in ["sac", "esac"] {
        let mut cfg = small(preset);
        cfg.generations = 100_000;
        cfg.max_sac_updates = 295;
        let ev = InProcess::new(cfg.env_id().unwrap(), cfg.layout().unwrap(), &assets(), 1).unwrap();
        let mut t = Trainer::new(cfg, aerl_master::learner::prepare("cpu").unwrap(), ev, None).unwrap();
        let mut rows = Vec::new();
        assert!(
            t.run(&aerl_node::signals::Stop::new(), |r| rows.push(r.clone())).unwrap(),
            "{preset}: the run ends by its budget"
        );
        let (last, before) = (&rows[rows.len() - 1], &rows[rows.len() - 2]);
        assert!(before.sac_updates < 295, "{preset}: {} before the last generation", before.sac_updates);
        assert_eq!(last.sac_updates, 295, "{preset}: the last phase stops at the budget");
        assert_eq!(t.generation(), rows.len() as u64);
        if preset == "esac" {
            assert_eq!(last.phase_updates, 5, "esac: the last phase makes the 5 updates left of its 10");
        } else {
            assert!(
                rows.iter().all(|r| r.kinds == vec!["actor"; r.fitness.len()]),
                "sac's rows label its evaluation episodes"
            );
        }
    }
}

/// Every generation of a control: `N_ALL` copies of the actor (labelled `rl`), no elites, no ES
/// mean, a SAC phase of `sac_updates_per_phase` updates once the replay is full enough; the best
/// individual is the actor itself (`sac-more-data`: unmutated, its actions sampled) or the actor
/// moved by one mutation of size `lambda` (`sac-perturbed`).
#[test]
fn the_controls_put_no_es_or_crossover_individual_in_the_population() {
    for preset in ["sac-more-data", "sac-perturbed"] {
        let cfg = small(preset);
        let mut t = trainer(&cfg);
        let n = cfg.layout().unwrap().individual_len();
        let mut updating = false;
        for g in 0..cfg.generations {
            let actor = t.sac().unwrap().actor_blob()[..n].to_vec();
            let row: Row = t.step().unwrap();
            assert_eq!(row.kinds, vec!["rl"; 10], "{preset} generation {g}");
            assert_eq!(row.n_rl, 10);
            assert!(row.elite_kinds.is_empty() && row.mean_return.is_none(), "{preset}: no elites, no ES mean");
            assert_eq!(row.replay_es + row.replay_cx, 0.0, "{preset}: no ES or crossover episodes in the replay");
            assert!(row.sac_phase, "{preset}: a SAC phase every generation");
            updating |= row.phase_updates > 0;
            assert_eq!(row.phase_updates, if updating { 10 } else { 0 }, "{preset} generation {g}");
            let diff = t.last_best().iter().zip(&actor).map(|(b, a)| ((b - a) as f64).powi(2)).sum::<f64>();
            let rms = (diff / n as f64).sqrt();
            let distinct = row.fitness.iter().map(|f| f.to_bits()).collect::<std::collections::BTreeSet<_>>().len();
            if preset == "sac-more-data" {
                assert_eq!(rms, 0.0, "generation {g}: the best individual is the actor, unmutated");
                assert_eq!(distinct, 10, "generation {g}: ten episodes of their own: {:?}", row.fitness);
            } else {
                assert!(
                    (0.5 * row.lambda..1.5 * row.lambda).contains(&rms),
                    "generation {g}: rms {rms} at lambda {}",
                    row.lambda
                );
                assert!(distinct > 1, "generation {g}: the mutants differ: {:?}", row.fitness);
            }
        }
        assert!(updating, "{preset}: SAC never updated");
    }
}

/// With `cem_rl_steps`, the `+eps` half of every crossover and ES pair (and a lone one) takes
/// actor steps once SAC has updated, and raises the critics' value of its actions; every other
/// individual of that generation runs as it would without them, and so does every generation
/// before the first update.
#[test]
fn cem_rl_steps_change_only_the_individuals_they_name() {
    let mut plain = small("aesac");
    plain.adaptive = false; // N_RL = 4: pairs of RL, crossover and ES individuals.
    let mut stepped = plain.clone();
    stepped.cem_rl_steps = 20;
    let (mut a, mut b) = (trainer(&plain), trainer(&stepped));
    let mut first_steps = None;
    for g in 0..plain.generations {
        let (ra, rb) = (a.step().unwrap(), b.step().unwrap());
        if rb.stepped.is_empty() || !rb.stepped.iter().any(|&s| s) {
            assert!(rb.actor_steps_s.is_none(), "generation {g}");
            assert_eq!(ra.fitness, rb.fitness, "generation {g}: nothing stepped, nothing changed");
            continue;
        }
        // Exactly the + halves of the crossover and ES pairs.
        let want: Vec<bool> = rb.kinds.iter().zip(0..).map(|(&k, i)| k != "rl" && i % 2 == 0).collect();
        assert_eq!(rb.stepped, want, "generation {g}: {:?}", rb.kinds);
        assert!(rb.actor_steps_q_gain.unwrap() > 0.0, "generation {g}: the steps raise min Q");
        assert!(ra.stepped.is_empty() && ra.actor_steps_s.is_none());
        if first_steps.is_none() {
            first_steps = Some(g);
            for i in 0..10 {
                if rb.stepped[i] {
                    continue;
                }
                assert_eq!(
                    ra.fitness[i], rb.fitness[i],
                    "generation {g}: individual {i} ({}) is not named",
                    rb.kinds[i]
                );
            }
            let moved = (0..10).filter(|&i| rb.stepped[i] && ra.fitness[i] != rb.fitness[i]).count();
            assert!(moved > 0, "generation {g}: no stepped individual ran differently");
        }
    }
    assert!(first_steps.is_some(), "no generation took actor steps");
}

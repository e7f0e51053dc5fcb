//! The generation loop's bookkeeping: composition and accounting in the metrics rows, the
//! direction term limited to the first `direction_steps` updates of a phase, reproducibility.

use aerl_master::config::Config;
use aerl_master::runtime::evaluator::InProcess;
use aerl_master::algo::trainer::Trainer;
use aerl_master::outputs::metrics::Row;
use aerl_worker::Task;

fn assets() -> std::path::PathBuf {
    std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("run through scripts/test.sh"))
}

fn small(preset: &str) -> Config {
    let mut c = Config::preset(preset).unwrap();
    c.env = Task::Hopper.id().into();
    c.hidden = 32;
    c.start_steps = 200;
    c.batch_size = 32;
    c.sac_updates_per_phase = 10;
    c.direction_steps = 4;
    c.generations = 8;
    c
}

fn rows(cfg: Config) -> Vec<Row> {
    let ev = InProcess::new(cfg.task().unwrap(), cfg.layout().unwrap(), &assets(), 2).unwrap();
    let mut t = Trainer::new(cfg.clone(), ev, None).unwrap();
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
    }
    // Updates only once the replay holds start_steps, then sac_updates_per_phase for each
    // generation the phase owes (a phase after skipped ones catches up; tests/fidelity.rs checks
    // how many it owes).
    let mut updates = 0;
    for row in &r {
        let grew = row.sac_updates - updates;
        assert!(grew % 10 == 0 && grew == row.phase_updates, "a phase ran {grew} updates, its row says {}", row.phase_updates);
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

//! Learning smoke tests on InvertedPendulum-v5 that finish in CI.
//!
//! Budget and its reasons: the networks are 64 wide instead of the paper's 256 (the update
//! costs ~4x less on a 2-core CPU and InvertedPendulum needs no more), `start_steps` is 1,000
//! instead of 10,000 (the pendulum's random episodes are ~6 steps long); everything else is the
//! preset's. SB3's SAC (256 wide) needed more than 12,000 steps to pass a return of 160 on
//! this task here, and our `sac` first reached 1,000 after ~20,000 updates, so `sac` gets 60,000
//! updates; `aesac`, whose RL individuals balance from ~35 generations on here, gets 100
//! generations; `es` (ten 64-wide individuals) took ~280 generations (4 s) to a population mean
//! of 600 here, and must at least double its population mean in 300.
//! "Solved" is Gymnasium's threshold: the run's final policy (for `aesac` the latest
//! generation's best individual) has a mean deterministic return >= 950 over 5 fresh episodes.

use std::sync::Arc;

use aerl_master::config::Config;
use aerl_master::runtime::evaluator::{EvalTask, Evaluator, InProcess};
use aerl_master::trainer::Trainer;
use aerl_worker::{EnvId, Mode};

fn config(preset: &str, seed: u64) -> Config {
    let mut c = Config::preset(preset).unwrap();
    c.env = EnvId::InvertedPendulum.id().into();
    c.seed = seed;
    c.hidden = 64;
    c.start_steps = 1000;
    c.generations = 1_000_000; // the tests stop on their own budgets
    c
}

fn trainer(cfg: Config) -> Trainer<InProcess> {
    let assets = std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("run through scripts/test.sh"));
    let evaluator = InProcess::new(cfg.env_id().unwrap(), cfg.layout().unwrap(), &assets, 0).unwrap();
    Trainer::new(cfg, aerl_master::learner::prepare("cpu").unwrap(), evaluator, None).unwrap()
}

/// Mean deterministic return of `individual` over 5 episodes never used in training.
fn mean_return(cfg: &Config, individual: &[f32]) -> f64 {
    let assets = std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").unwrap());
    let mut ev = InProcess::new(cfg.env_id().unwrap(), cfg.layout().unwrap(), &assets, 0).unwrap();
    let blob: Arc<[f32]> = Arc::from(individual);
    let tasks: Vec<EvalTask> =
        (0..5).map(|k| EvalTask::unmutated(blob.clone().into(), Mode::Deterministic, 0xe7a1 + k, false)).collect();
    ev.evaluate(tasks).unwrap().iter().map(|r| r.fitness).sum::<f64>() / 5.0
}

#[test]
fn sac_solves_inverted_pendulum() {
    let cfg = config("sac", 3);
    let mut t = trainer(cfg.clone());
    let mut last = 0.0;
    while t.sac().unwrap().updates < 60_000 {
        let row = t.step().unwrap();
        if row.best_fitness >= 950.0 {
            let actor = t.sac().unwrap().actor_blob();
            last = mean_return(&cfg, &actor[..cfg.layout().unwrap().individual_len()]);
            if last >= 950.0 {
                eprintln!(
                    "sac solved InvertedPendulum-v5 after {} updates, {} env steps: mean return {last}",
                    row.sac_updates, row.env_steps
                );
                return;
            }
        }
    }
    panic!("sac did not solve InvertedPendulum-v5 in 60,000 updates (last confirmed mean return {last})");
}

#[test]
fn aesac_solves_inverted_pendulum() {
    let cfg = config("aesac", 4);
    let mut t = trainer(cfg.clone());
    let mut last = 0.0;
    for _ in 0..100 {
        let row = t.step().unwrap();
        if row.best_fitness >= 950.0 {
            last = mean_return(&cfg, t.last_best());
            if last >= 950.0 {
                eprintln!(
                    "aesac solved InvertedPendulum-v5 at generation {}, {} env steps: mean return {last}",
                    row.generation, row.env_steps
                );
                return;
            }
        }
    }
    panic!("aesac did not solve InvertedPendulum-v5 in 100 generations (last confirmed mean return {last})");
}

#[test]
fn es_improves_inverted_pendulum() {
    let cfg = config("es", 5);
    let mut t = trainer(cfg);
    let rows: Vec<_> = (0..300).map(|_| t.step().unwrap()).collect();
    let first = rows[..20].iter().map(|r| r.mean_fitness).sum::<f64>() / 20.0;
    let last = rows[280..].iter().map(|r| r.mean_fitness).sum::<f64>() / 20.0;
    assert!(rows.iter().all(|r| r.sac_updates == 0 && !r.sac_phase), "es must not run SAC");
    assert!(last > 2.0 * first && last > first + 20.0, "es did not improve: population mean {first:.1} -> {last:.1}");
}

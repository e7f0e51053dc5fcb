//! Learning benchmark: the `sac` preset against Stable-Baselines3's SAC on the same task at the
//! same number of environment steps (default HalfCheetah-v5, 50,000 steps), per seed, each
//! final policy scored by its mean deterministic return over 10 episodes.
//!
//! Run: `scripts/bench.sh learning [--env E] [--steps N] [--seeds 0,1,2] [--threads T] [--only aerl|sb3]`.

use std::process::Command;
use std::sync::Arc;

use aerl_master::config::Config;
use aerl_master::runtime::evaluator::{EvalTask, Evaluator, InProcess};
use aerl_master::trainer::Trainer;
use aerl_worker::Mode;

fn arg(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.to_string())
}

fn main() -> anyhow::Result<()> {
    let env = arg("--env", "HalfCheetah-v5");
    let steps: u64 = arg("--steps", "50000").parse()?;
    let threads: i32 = arg("--threads", "2").parse()?;
    let only = arg("--only", "both");
    let seeds: Vec<u64> = arg("--seeds", "0,1,2").split(',').map(|s| s.trim().parse()).collect::<Result<_, _>>()?;
    // Our learner: torch single-threaded, its update on up to two threads of its own.
    let device = aerl_master::learner::prepare("cpu")?;
    let assets = std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("run scripts/bench.sh learning"));
    let python = std::env::var_os("AERL_PYTHON").expect("run scripts/bench.sh learning");
    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    for &seed in &seeds {
        if only != "sb3" {
            let mut cfg = Config::preset("sac")?;
            cfg.env = env.clone();
            cfg.seed = seed;
            cfg.eval_episodes = 0; // score once at the end, outside the step budget
            let ev = InProcess::new(cfg.env_id()?, cfg.layout()?, &assets, 1)?;
            let mut t = Trainer::new(cfg.clone(), device, ev, None)?;
            let t0 = std::time::Instant::now();
            let mut last = None;
            while last.as_ref().is_none_or(|r: &aerl_master::outputs::metrics::Row| r.env_steps < steps) {
                last = Some(t.step()?);
            }
            let actor = t.sac().unwrap().actor_blob();
            let n = cfg.layout()?.individual_len();
            let mut ev = InProcess::new(cfg.env_id()?, cfg.layout()?, &assets, 0)?;
            let blob: Arc<[f32]> = Arc::from(&actor[..n]);
            let tasks: Vec<EvalTask> = (0..10)
                .map(|k| EvalTask::unmutated(blob.clone().into(), Mode::Deterministic, 1_000_000 + k, false))
                .collect();
            let r = ev.evaluate(tasks)?.iter().map(|r| r.fitness).sum::<f64>() / 10.0;
            let row = last.unwrap();
            println!(
                "aerl sac  seed {seed}: return {r:>8.1} after {} env steps, {} updates, {:.0} s",
                row.env_steps,
                row.sac_updates,
                t0.elapsed().as_secs_f64()
            );
            ours.push(r);
        }
        if only != "aerl" {
            let peer = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/sb3_learning.py");
            let out = Command::new(&python)
                .args([peer, &env, &steps.to_string(), &seed.to_string(), &threads.to_string()])
                .output()?;
            anyhow::ensure!(out.status.success(), "sb3_learning.py failed: {}", String::from_utf8_lossy(&out.stderr));
            let text = String::from_utf8_lossy(&out.stdout).trim().to_string();
            let mut parts = text.split_whitespace();
            let r: f64 = parts.next().unwrap_or("nan").parse()?;
            println!(
                "sb3 sac   seed {seed}: return {r:>8.1} after {steps} env steps, {:.0} s",
                parts.next().unwrap_or("nan").parse::<f64>()?
            );
            theirs.push(r);
        }
    }
    let stats = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
        let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len().max(2) - 1) as f64).sqrt();
        (m, sd)
    };
    if !ours.is_empty() {
        let (m, sd) = stats(&ours);
        println!("aerl sac  mean {m:.1} (sd {sd:.1}) over seeds {seeds:?}");
    }
    if !theirs.is_empty() {
        let (m, sd) = stats(&theirs);
        println!("sb3 sac   mean {m:.1} (sd {sd:.1}) over seeds {seeds:?}");
    }
    if !ours.is_empty() && !theirs.is_empty() {
        println!("ratio of means {:.2}", stats(&ours).0 / stats(&theirs).0);
    }
    Ok(())
}

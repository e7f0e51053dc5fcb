//! `aerl eval`: deterministic returns of a saved policy, or of every policy of a run directory,
//! over fresh episodes; for a run directory they also go to its `eval.json`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;

use crate::outputs::evaluation::{self, POLICIES, Returns, RunEvaluation};
use crate::outputs::policy_file::{self, PolicyFile};
use crate::outputs::video;
use crate::runtime::evaluator::{EvalTask, Evaluator, InProcess};

use super::assets_dir;

#[derive(clap::Args)]
pub struct EvalArgs {
    /// A policy file, or a run directory (then each of its actor, mean, best and final policies).
    pub policy: PathBuf,
    /// Environment (default: the task the policy was trained on; another task is refused).
    #[arg(long)]
    pub env: Option<String>,
    /// Episodes to run per policy.
    #[arg(long, default_value_t = 10)]
    pub episodes: u64,
    #[command(flatten)]
    pub fresh: super::FreshEpisodes,
    /// Instead of the returns: a GIF of one deterministic episode (reset seed --seed), rendered
    /// offscreen by MuJoCo; of a run directory, its SAC actor's (else its best individual's).
    #[arg(long, value_name = "FILE.gif")]
    pub video: Option<PathBuf>,
    /// Seconds of the episode the video shows, from its start.
    #[arg(long, default_value_t = 10.0, requires = "video")]
    pub video_seconds: f64,
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let assets = assets_dir(&args.fresh.assets)?;
    let check_env = |policy: &PolicyFile, path: &Path| -> anyhow::Result<()> {
        if let Some(env) = &args.env {
            let env: aerl_worker::EnvId = env.parse()?;
            anyhow::ensure!(env == policy.env, "{} was trained on {}, not {env}", path.display(), policy.env);
        }
        Ok(())
    };
    if let Some(out) = &args.video {
        let path = if args.policy.is_dir() {
            ["actor_policy.safetensors", "best_policy.safetensors"]
                .map(|f| args.policy.join(f))
                .into_iter()
                .find(|p| p.is_file())
                .with_context(|| {
                    format!(
                        "{} holds neither actor_policy.safetensors nor best_policy.safetensors",
                        args.policy.display()
                    )
                })?
        } else {
            args.policy.clone()
        };
        let policy = policy_file::read(&path)?;
        check_env(&policy, &path)?;
        let trajectory = video::record(&policy, args.fresh.seed, &assets)?;
        let look = video::Look { width: 320, height: 240, fps: 30.0, seconds: args.video_seconds };
        let frames = video::render(&trajectory, &assets, out, look)?;
        println!(
            "{}: {frames} frames of {} on reset seed {} (return {:.2} over {} steps) in {}",
            path.display(),
            policy.env,
            args.fresh.seed,
            trajectory.fitness,
            trajectory.qpos.len() - 1,
            out.display()
        );
        return Ok(());
    }
    if args.policy.is_dir() {
        let ev = evaluate_run(&args.policy, args.episodes, args.fresh.seed, &assets)?;
        println!(
            "{:<8} {:>10} {:>9} {:>10} {:>10}  over {} episodes (seeds {}..)",
            "policy", "mean", "sd", "min", "max", ev.episodes, ev.seed
        );
        for (name, r) in &ev.policies {
            println!("{name:<8} {:>10.2} {:>9.2} {:>10.2} {:>10.2}", r.mean, r.sd, r.min, r.max);
        }
        eprintln!("aerl eval: written to {}", args.policy.join(evaluation::FILE).display());
        return Ok(());
    }
    let policy = policy_file::read(&args.policy)?;
    check_env(&policy, &args.policy)?;
    let (r, rollouts) = returns(&policy, args.episodes, args.fresh.seed, &assets)?;
    for (k, o) in rollouts.iter().enumerate() {
        println!(
            "episode {k:>3}  return {:>10.2}  steps {:>4}{}",
            o.fitness,
            o.steps,
            if o.terminated { "  terminated" } else { "" }
        );
    }
    println!(
        "{}: mean {:.2}  sd {:.2}  min {:.2}  max {:.2}  over {} episodes",
        policy.env,
        r.mean,
        r.sd,
        r.min,
        r.max,
        r.returns.len()
    );
    Ok(())
}

/// `episodes` deterministic episodes of `policy` (reset seeds `seed`, `seed + 1`, ...) on this
/// machine's cores: their returns, and the rollouts.
pub fn returns(
    policy: &PolicyFile,
    episodes: u64,
    seed: u64,
    assets: &Path,
) -> anyhow::Result<(Returns, Vec<aerl_proto::rollout::Rollout>)> {
    let mut ev = InProcess::new(policy.env, policy.layout, assets, 0)?;
    let blob: Arc<[f32]> = policy.individual.clone().into();
    let tasks: Vec<EvalTask> = (0..episodes)
        .map(|k| EvalTask::unmutated(blob.clone().into(), aerl_proto::messages::Mode::Deterministic, seed + k, false))
        .collect();
    let out = ev.evaluate(tasks)?;
    let r = Returns::new(out.iter().map(|o| o.fitness).collect(), out.iter().map(|o| o.steps as u64).sum());
    Ok((r, out))
}

/// Evaluates every policy file of the run in `dir` ([`POLICIES`]) and writes `eval.json`.
pub fn evaluate_run(dir: &Path, episodes: u64, seed: u64, assets: &Path) -> anyhow::Result<RunEvaluation> {
    let generations = crate::outputs::metrics::read_rows(dir)?.len() as u64;
    let mut policies = std::collections::BTreeMap::new();
    for (name, file) in POLICIES {
        let path = dir.join(file);
        if path.is_file() {
            let (r, _) = returns(&policy_file::read(&path)?, episodes, seed, assets)?;
            policies.insert(name.to_string(), r);
        }
    }
    anyhow::ensure!(
        !policies.is_empty(),
        "{} holds no policy file ({})",
        dir.display(),
        POLICIES.map(|p| p.1).join(", ")
    );
    let ev = RunEvaluation { generations, episodes, seed, policies };
    evaluation::write(dir, &ev)?;
    Ok(ev)
}

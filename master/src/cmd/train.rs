//! `aerl train`: a new run of a preset (or config file) with overrides, on local or remote workers.

use std::path::PathBuf;

use anyhow::Context;

use super::{Failed, WorkerArgs, assets_dir, evaluator, finish, progress, resolve_settings, start_session};
use crate::config::Config;
use crate::trainer::Trainer;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Algorithm preset: aesac, aesac-l1, esac, esac-adaptive, esac-l1, esac-l2, sac, es, and the
    /// replay-matched controls sac-more-data, sac-perturbed (`aerl presets` says what each runs).
    #[arg(long)]
    pub preset: Option<String>,
    /// Environment: HalfCheetah-v5, Hopper-v5, Walker2d-v5, Swimmer-v5, InvertedPendulum-v5, Ant-v5.
    #[arg(long)]
    pub env: Option<String>,
    /// Seed of the run.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Generations to run.
    #[arg(long)]
    pub generations: Option<u64>,
    /// Learner device: auto (CUDA if present), cpu or cuda (same as --set device=...).
    #[arg(long, env = "AERL_DEVICE")]
    pub device: Option<String>,
    /// TOML file of settings (any key of the resolved config.toml a run writes).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one setting, e.g. --set n_all=20 --set direction=l1 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    #[command(flatten)]
    pub workers: WorkerArgs,
    /// Run directory (default: runs/PRESET-ENV-sSEED-UNIXTIME).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Directory of the MJCF assets (default: $AERL_ASSETS, which scripts/setup.sh sets).
    #[arg(long)]
    pub assets: Option<PathBuf>,
}

pub fn resolve(args: &TrainArgs) -> anyhow::Result<Config> {
    let mut overrides = args.overrides.clone();
    if let Some(d) = &args.device {
        // A flag: it applies before every --set (settings apply as: flags, then --set).
        overrides.insert(0, format!("device={d}"));
    }
    resolve_settings(&args.config, &args.preset, &args.env, args.seed, args.generations, &overrides)
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let cfg = resolve(&args)?;
    let assets = assets_dir(&args.assets)?;
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        PathBuf::from("runs").join(format!("{}-{}-s{}-{now}", cfg.preset, cfg.env, cfg.seed))
    });
    if run_dir.join("metrics.jsonl").exists() {
        anyhow::bail!(
            "{} already holds a run; continue it with `aerl resume {}`, or pass another --run-dir",
            run_dir.display(),
            run_dir.display()
        );
    }
    let device = crate::learner::prepare(&cfg.device)?;
    // From here a SIGTERM stops the run at its next generation's end, after a checkpoint.
    let stop = aerl_node::signals::install()?;
    super::check_door(&args.workers)?;
    std::fs::create_dir_all(&run_dir).with_context(|| format!("cannot create run directory {}", run_dir.display()))?;
    let (session, _workers) = start_session(&args.workers, &assets, &run_dir.join("workers"))?;
    let evaluator = evaluator(&session, &cfg, &assets, &stop)?;
    let (generations, max_updates) = (cfg.generations, cfg.max_sac_updates);
    eprintln!(
        "aerl train: {} on {} (seed {}), {generations} generations -> {}",
        cfg.preset,
        cfg.env,
        cfg.seed,
        run_dir.display()
    );
    let mut trainer = Trainer::new(cfg, device, evaluator, Some(&run_dir))?;
    let done = trainer.run(&stop, progress(generations, max_updates, 0)).context(Failed)?;
    finish(done, &run_dir);
    Ok(())
}

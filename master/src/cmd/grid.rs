//! `aerl grid`: presets x tasks x seeds into one directory, one run after another on one set
//! of workers; finished cells are skipped and an interrupted one resumed.

use std::path::PathBuf;

use anyhow::Context;

use super::{Failed, WorkerArgs, assets_dir, evaluator, progress, resolve_settings, start_session};
use crate::trainer::Trainer;

#[derive(clap::Args)]
pub struct GridArgs {
    /// The grid's directory: one run directory per cell, PRESET-ENV-sSEED.
    pub out: PathBuf,
    /// Presets, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "aesac,esac")]
    pub presets: Vec<String>,
    /// Environments, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "HalfCheetah-v5")]
    pub envs: Vec<String>,
    /// Seeds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    pub seeds: Vec<u64>,
    /// Generations of every run (default: the preset's or the config file's).
    #[arg(long)]
    pub generations: Option<u64>,
    /// Override one setting in every run whose mode reads it (repeatable); a key that no run's
    /// mode reads is refused.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    #[command(flatten)]
    pub workers: WorkerArgs,
    /// Directory of the MJCF assets (default: $AERL_ASSETS).
    #[arg(long)]
    pub assets: Option<PathBuf>,
}

/// Runs every preset x task x seed into `out/PRESET-ENV-sSEED`, one after another on one Zenoh
/// session and one set of workers; finished runs are skipped, interrupted ones resumed.
pub fn run(args: GridArgs) -> anyhow::Result<()> {
    let assets = assets_dir(&args.assets)?;
    // Each override goes to the cells whose mode reads its key, and the others say so.
    let key = |o: &String| o.split_once('=').map_or(o.clone(), |(k, _)| k.trim().to_string());
    let modes: Vec<(String, crate::config::Mode)> = args
        .presets
        .iter()
        .map(|p| Ok((p.clone(), crate::config::Config::preset(p)?.mode)))
        .collect::<anyhow::Result<_>>()?;
    for o in &args.overrides {
        let (reading, not): (Vec<_>, Vec<_>) = modes.iter().partition(|(_, m)| m.reads(&key(o)));
        anyhow::ensure!(
            !reading.is_empty() || modes.is_empty(),
            "--set {o}: no preset of this grid reads {} ({})",
            key(o),
            args.presets.join(", ")
        );
        if !not.is_empty() {
            let names =
                |v: &[&(String, crate::config::Mode)]| v.iter().map(|(p, _)| p.as_str()).collect::<Vec<_>>().join(", ");
            eprintln!("aerl grid: --set {o} applies to {} only; {} do(es) not read it", names(&reading), names(&not));
        }
    }
    let mut plan = Vec::new();
    for (preset, mode) in &modes {
        let overrides: Vec<String> = args.overrides.iter().filter(|o| mode.reads(&key(o))).cloned().collect();
        for env in &args.envs {
            for &seed in &args.seeds {
                let cfg = resolve_settings(
                    &None,
                    &Some(preset.clone()),
                    &Some(env.clone()),
                    Some(seed),
                    args.generations,
                    &overrides,
                )
                .with_context(|| format!("grid cell {preset} x {env} x seed {seed}"))?;
                plan.push(cfg);
            }
        }
    }
    anyhow::ensure!(!plan.is_empty(), "the grid has no cells: give --presets, --envs and --seeds");
    // Every cell has the same settings but preset, task and seed: one device for all.
    let device = crate::learner::prepare(&plan[0].device)?;
    let stop = aerl_node::signals::install()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let (session, _workers) = start_session(&args.workers, &assets, &args.out.join("workers"))?;
    let total = plan.len();
    for (k, cfg) in plan.into_iter().enumerate() {
        let dir = args.out.join(format!("{}-{}-s{}", cfg.preset, cfg.env, cfg.seed));
        let text = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap_or_default();
        let rows = text.lines().count() as u64;
        // The SAC updates after the last row (a line cut short by a crash counts as none).
        let last = text.lines().last().and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok());
        let updates = last.and_then(|r| r.get("sac_updates")?.as_u64()).unwrap_or(0);
        let label = format!("[{}/{total}] {} {} seed {}", k + 1, cfg.preset, cfg.env, cfg.seed);
        let (generations, max_updates) = (cfg.generations, cfg.max_sac_updates);
        let mut trainer = if cfg.finished(rows, updates) {
            eprintln!("aerl grid: {label}: done already");
            continue;
        } else if let Some(ckpt) = crate::outputs::checkpoint::list(&dir).first().cloned() {
            let (on_disk, hash) = crate::outputs::run_config(&dir)?;
            let state = crate::outputs::checkpoint::read(&ckpt, hash)?;
            eprintln!("aerl grid: {label}: resuming from {}", ckpt.display());
            Trainer::resume(device, evaluator(&session, &on_disk, &assets, &stop)?, &dir, state, &ckpt)?
        } else {
            anyhow::ensure!(
                rows == 0,
                "{} holds {rows} generations but no checkpoint; remove it to run the cell again",
                dir.display()
            );
            eprintln!("aerl grid: {label} -> {}", dir.display());
            let ev = evaluator(&session, &cfg, &assets, &stop)?;
            Trainer::new(cfg, device, ev, Some(&dir))?
        };
        let from = trainer.generation();
        if !trainer.run(&stop, progress(generations, max_updates, from)).context(Failed)? {
            eprintln!("aerl grid: stopped by signal after a checkpoint; run the same command again to continue");
            return Ok(());
        }
    }
    eprintln!("aerl grid: all {total} runs done; tables: aerl report {0}; figures: aerl plot {0}", args.out.display());
    Ok(())
}

//! `aerl resume`: continues a run exactly from its newest (or a chosen) checkpoint.

use std::path::PathBuf;

use anyhow::Context;

use super::{Failed, WorkerArgs, assets_dir, evaluator, finish, progress, start_session};
use crate::trainer::Trainer;

#[derive(clap::Args)]
pub struct ResumeArgs {
    /// The run directory (holds config.toml, metrics.jsonl, checkpoint-*.ckpt).
    pub run_dir: PathBuf,
    /// The checkpoint to continue from (default: the newest in the run directory).
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    #[command(flatten)]
    pub workers: WorkerArgs,
    /// Directory of the MJCF assets (default: $AERL_ASSETS).
    #[arg(long)]
    pub assets: Option<PathBuf>,
}

pub fn run(args: ResumeArgs) -> anyhow::Result<()> {
    let (cfg, hash) = crate::outputs::run_config(&args.run_dir)?;
    let available = crate::outputs::checkpoint::list(&args.run_dir);
    let chosen = match &args.checkpoint {
        Some(c) => c.clone(),
        None => available
            .first()
            .cloned()
            .with_context(|| format!("{} holds no checkpoint to resume from", args.run_dir.display()))?,
    };
    // The checkpoint is checked before anything starts (or writes into the run directory).
    let state = match crate::outputs::checkpoint::read::<crate::trainer::TrainerState>(&chosen, hash) {
        Ok(s) => s,
        Err(e) => {
            let e = anyhow::Error::from(e);
            // Offer the newest other checkpoint that reads back intact.
            let good = available
                .iter()
                .filter(|p| **p != chosen)
                .find(|p| crate::outputs::checkpoint::read::<crate::trainer::TrainerState>(p, hash).is_ok());
            return Err(match good {
                Some(p) => e.context(format!(
                    "cannot resume from {}; the previous checkpoint is intact: aerl resume {} --checkpoint {}",
                    chosen.display(),
                    args.run_dir.display(),
                    p.display()
                )),
                None => {
                    e.context(format!("cannot resume from {}, and no other checkpoint is intact", chosen.display()))
                }
            });
        }
    };
    let assets = assets_dir(&args.assets)?;
    let device = crate::learner::prepare(&cfg.device)?;
    let stop = aerl_node::signals::install()?;
    let (session, _workers) = start_session(&args.workers, &assets, &args.run_dir.join("workers"))?;
    let evaluator = evaluator(&session, &cfg, &assets, &stop)?;
    let mut trainer = Trainer::resume(device, evaluator, &args.run_dir, state, &chosen)?;
    eprintln!(
        "aerl resume: {} from generation {} -> {}",
        args.run_dir.display(),
        trainer.generation(),
        cfg.generations
    );
    let done =
        trainer.run(&stop, progress(cfg.generations, cfg.max_sac_updates, trainer.generation())).context(Failed)?;
    finish(done, &args.run_dir);
    Ok(())
}

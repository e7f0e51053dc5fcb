//! `aerl`: the learner's command line; each subcommand lives in [`aerl_master::cmd`].

use std::process::ExitCode;

use aerl_master::cmd::{Failed, credentials, eval, grid, plot, presets, report, resume, train};
use clap::{Parser, Subcommand};

/// AERL: Adaptive Evolutionary Soft Actor-Critic on MuJoCo.
#[derive(Parser)]
#[command(
    version,
    about,
    after_help = "Exit status: 0 done, or stopped by SIGTERM/SIGINT after a checkpoint; 1 a run failed while \
                  training (resume it from its newest checkpoint); 2 refused before anything started: bad \
                  arguments, settings or files (the message says which); 130 a second SIGTERM/SIGINT during \
                  training ended it at once (resume from the newest checkpoint)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Log as JSON lines instead of human-readable text.
    #[arg(long, global = true)]
    log_json: bool,
}

#[derive(Subcommand)]
enum Command {
    /// Train a policy. Settings apply in order: the preset's defaults, the config file, the flags, --set.
    Train(train::TrainArgs),
    /// Continue a run from its newest checkpoint (or --checkpoint FILE), exactly where it was.
    Resume(resume::ResumeArgs),
    /// Deterministic returns of a saved policy (a run's final_policy.safetensors or best_policy.safetensors).
    Eval(eval::EvalArgs),
    /// Run presets x tasks x seeds (the paper's grid) into one directory, one run after another on
    /// one set of workers; run it again to continue an interrupted grid.
    Grid(grid::GridArgs),
    /// Figures of runs as PNG and SVG: return against env steps, SAC updates and wall time (mean,
    /// min-max band over seeds), the population's best/mean/worst, N_RL, RL_Flag, lambda, alpha.
    Plot(plot::PlotArgs),
    /// The paper's Table 2 (final return, min/max/mean over seeds), Table 3 (wall time, env steps,
    /// SAC updates, ratio to esac) and the unbiased returns of each run's SAC actor, ES mean and
    /// best individual over fresh episodes, as Markdown on stdout and CSV files.
    Report(report::ReportArgs),
    /// Make worker credentials for a cluster: the learner's dictionary (`aerl train --credentials`)
    /// and one file per worker identity (`aerl-worker --credentials`).
    Credentials(credentials::CredentialsArgs),
    /// The presets, one line each: what each runs (their files: master/src/config/presets/).
    Presets,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    aerl_node::session::init_logs(cli.log_json);
    let result = match cli.command {
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Resume(args) => resume::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Grid(args) => grid::run(args),
        Command::Report(args) => report::run(args),
        Command::Credentials(args) => credentials::run(args),
        Command::Presets => presets::run(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("aerl: {e:#}");
            ExitCode::from(if e.downcast_ref::<Failed>().is_some() { 1 } else { 2 })
        }
    }
}

//! `aerl-worker`: a stateless rollout worker. It connects to a learner's Zenoh router, runs the
//! MuJoCo episodes it is handed and answers with fitness values (and transitions).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use aerl_worker::serve::{Options, serve};
use aerl_worker::session::{Role, config};
use clap::Parser;

#[derive(Parser)]
#[command(
    version,
    about = "AERL rollout worker: runs the MuJoCo episodes any learner on its Zenoh router hands it, and answers with fitness values and transitions."
)]
struct Args {
    /// The router to connect to, e.g. tcp/10.0.0.5:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Zenoh config file (clusters: TLS and access control, see deploy/); --connect overrides its endpoints.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Rollouts run at once, one thread each (default: one per core).
    #[arg(long)]
    slots: Option<usize>,
    /// Directory of the MJCF assets (default: $AERL_ASSETS, which scripts/setup.sh sets).
    #[arg(long)]
    assets: Option<PathBuf>,
    /// Benchmarks only: sleep this many microseconds per environment step (a slow simulator).
    #[arg(long, default_value_t = 0, value_name = "US")]
    step_sleep_us: u64,
    /// Log as JSON lines instead of human-readable text.
    #[arg(long)]
    log_json: bool,
}

fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(
        !args.connect.is_empty() || args.zenoh_config.is_some(),
        "nowhere to connect: pass --connect tcp/HOST:PORT (the learner's router) or --zenoh-config FILE"
    );
    let assets = match args.assets {
        Some(a) => a,
        None => std::env::var_os("AERL_ASSETS")
            .map(PathBuf::from)
            .ok_or_else(|| anyhow::anyhow!("no MJCF asset directory: pass --assets DIR or set AERL_ASSETS (scripts/setup.sh does)"))?,
    };
    anyhow::ensure!(assets.is_dir(), "asset directory {} does not exist", assets.display());
    let slots = args.slots.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    anyhow::ensure!((1..=1024).contains(&slots), "--slots must be in 1..=1024, got {slots}");
    let zenoh = config(args.zenoh_config.as_deref(), Role::Client, &args.connect, &[])?;
    aerl_worker::signals::install()?;
    serve(Options { zenoh, slots, assets, step_sleep: Duration::from_micros(args.step_sleep_us) })
}

fn main() -> ExitCode {
    let args = Args::parse();
    aerl_worker::session::init_logs(args.log_json);
    aerl_worker::mujoco_log::install();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("aerl-worker: {e:#}");
            ExitCode::from(2)
        }
    }
}

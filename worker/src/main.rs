//! `aerl-worker`: a stateless rollout worker. It connects to a learner's Zenoh router, runs the
//! MuJoCo episodes it is handed and answers with fitness values (and transitions).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use aerl_node::credentials::Credential;
use aerl_node::session::{Role, config};
use aerl_node::signals::Stop;
use aerl_worker::serve::{Options, serve};
use clap::Parser;

#[derive(Parser)]
#[command(
    version,
    about = "AERL rollout worker: runs the MuJoCo episodes any learner on its Zenoh router hands it, and answers with fitness values and transitions.",
    after_help = "It waits (and says so) until the router answers, and logs when it loses and regains it.\n\n\
                  Exit status: 0 stopped by SIGTERM/SIGINT (its running episodes finished and answered); \
                  1 failed while serving (restarting it is right); 2 refused to start: bad arguments, \
                  asset directory or Zenoh config (restarting it will not help); 130 a second SIGTERM/SIGINT \
                  ended it at once."
)]
struct Args {
    /// The router to connect to, e.g. tcp/10.0.0.5:7447 (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Zenoh config file (clusters: TLS and access control, see deploy/); --connect overrides its endpoints.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// This worker's credential, one `user:password` line (made by `aerl credentials`; the learner
    /// holds it in its --credentials dictionary), `-` for standard input. Its user name is the
    /// worker's identity.
    #[arg(long, value_name = "FILE", env = "AERL_CREDENTIALS")]
    credentials: Option<PathBuf>,
    /// Rollouts run at once, one thread each (default: the CPUs this process may use: its
    /// affinity mask capped by its cgroup's CPU quota, e.g. a container's --cpus).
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

/// The worker's options from its arguments; an error here is a refusal to start (exit status 2).
fn options(args: Args, stop: Stop) -> anyhow::Result<Options> {
    anyhow::ensure!(
        !args.connect.is_empty() || args.zenoh_config.is_some(),
        "nowhere to connect: pass --connect tcp/HOST:PORT (the learner's router) or --zenoh-config FILE"
    );
    let assets = match args.assets {
        Some(a) => a,
        None => std::env::var_os("AERL_ASSETS").map(PathBuf::from).ok_or_else(|| {
            anyhow::anyhow!("no MJCF asset directory: pass --assets DIR or set AERL_ASSETS (scripts/setup.sh does)")
        })?,
    };
    anyhow::ensure!(assets.is_dir(), "asset directory {} does not exist", assets.display());
    let slots = args.slots.unwrap_or_else(aerl_node::cpus::usable);
    anyhow::ensure!((1..=1024).contains(&slots), "--slots must be in 1..=1024, got {slots}");
    let mut zenoh = config(args.zenoh_config.as_deref(), Role::Client, &args.connect, &[])?;
    let credential = args.credentials.as_deref().map(Credential::read).transpose()?;
    if let Some(c) = &credential {
        c.present(&mut zenoh)?;
    }
    let router = match (&args.connect[..], &args.zenoh_config) {
        ([], Some(file)) => format!("the endpoints of {}", file.display()),
        (endpoints, _) => endpoints.join(", "),
    };
    Ok(Options {
        zenoh,
        router,
        slots,
        assets,
        step_sleep: Duration::from_micros(args.step_sleep_us),
        user: credential.map(|c| c.user),
        stop,
    })
}

fn main() -> ExitCode {
    // First of all, so that a SIGTERM at any moment after start stops the worker with status 0.
    let signals = aerl_node::signals::install();
    let args = Args::parse();
    aerl_node::session::init_logs(args.log_json);
    aerl_worker::mujoco_log::install();
    let opts = match signals.map_err(anyhow::Error::from).and_then(|stop| options(args, stop)) {
        Ok(o) => o,
        Err(e) => {
            tracing::error!("aerl-worker: {e:#}");
            return ExitCode::from(2);
        }
    };
    match serve(opts) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("aerl-worker: {e:#}");
            ExitCode::from(1)
        }
    }
}

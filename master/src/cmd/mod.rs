//! The `aerl` subcommands, one module each, and what they share: where rollouts run
//! ([`WorkerArgs`], [`start_session`]), settings in order ([`resolve_settings`]), progress lines.

pub mod credentials;
pub mod eval;
pub mod grid;
pub mod plot;
pub mod presets;
pub mod report;
pub mod resume;
pub mod train;

use std::path::PathBuf;

use aerl_node::session::{self, Role};
use anyhow::Context;

use crate::config::Config;
use crate::outputs::metrics::Row;
use crate::runtime::cluster::{self, Cluster};
use crate::runtime::door::{self, Door};
use crate::runtime::local_workers::{self, LocalWorkers};

/// Where rollouts run: local worker processes, remote workers, or both. Each may also come from
/// the environment (a container image sets them once, so `aerl resume RUN_DIR` there serves the
/// same workers as the `aerl train` before it).
#[derive(clap::Args)]
pub struct WorkerArgs {
    /// aerl-worker processes to start on this machine, connected over loopback (default: one per
    /// core but one; 0 when --listen or --zenoh-config is given).
    #[arg(long, value_name = "N", env = "AERL_LOCAL_WORKERS")]
    pub local_workers: Option<usize>,
    /// Let remote workers in: the learner's router also listens here, e.g. tcp/0.0.0.0:7447
    /// (repeatable, or comma-separated).
    #[arg(long, value_name = "ENDPOINT", env = "AERL_LISTEN", value_delimiter = ',')]
    pub listen: Vec<String>,
    /// Zenoh config of the learner's session (clusters: TLS and access control, see deploy/); it
    /// then decides who gets in.
    #[arg(long, value_name = "FILE", env = "AERL_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// The remote workers' credentials the learner's router lets in: the dictionary that `aerl
    /// credentials` makes (each worker presents its own file). Local workers get credentials of
    /// their own, made per run; without this no other client gets in.
    #[arg(long, value_name = "FILE", env = "AERL_LEARNER_CREDENTIALS")]
    pub credentials: Option<PathBuf>,
    /// Let every client that reaches --listen in, with no credential: any of them can then answer
    /// tasks, and so change the run. Only for a network on which every host is yours.
    #[arg(long, env = "AERL_TRUST_NETWORK_WITHOUT_AUTH")]
    pub trust_network_without_auth: bool,
    /// Benchmarks only: local workers sleep this many microseconds per environment step.
    #[arg(long, default_value_t = 0, value_name = "US", hide = true)]
    pub worker_step_sleep_us: u64,
}

/// Settings in order: the preset's defaults (or the config file's), the flags, each --set.
pub fn resolve_settings(
    config: &Option<PathBuf>,
    preset: &Option<String>,
    env: &Option<String>,
    seed: Option<u64>,
    generations: Option<u64>,
    overrides: &[String],
) -> anyhow::Result<Config> {
    let mut cfg = match (config, preset) {
        (Some(path), _) => Config::from_file(path)?,
        (None, Some(p)) => Config::preset(p)?,
        (None, None) => Config::preset("aesac")?,
    };
    if let (Some(_), Some(p)) = (config, preset)
        && *p != cfg.preset
    {
        anyhow::bail!("--preset {p} contradicts preset = {:?} in the config file; give one of them", cfg.preset);
    }
    if let Some(e) = env {
        cfg.env = e.clone();
    }
    if let Some(s) = seed {
        cfg.seed = s;
    }
    if let Some(g) = generations {
        cfg.generations = g;
    }
    for o in overrides {
        cfg.set(o)?;
    }
    cfg.validate()?;
    cfg.refuse_unused()?;
    Ok(cfg)
}

/// The fresh episodes a policy is evaluated on (`aerl eval`, `aerl report`): their reset seeds
/// and the task's assets.
#[derive(clap::Args)]
pub struct FreshEpisodes {
    /// Reset seed of the first evaluation episode (episode k uses seed + k).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Directory of the MJCF assets (default: $AERL_ASSETS).
    #[arg(long)]
    pub assets: Option<PathBuf>,
}

pub fn assets_dir(given: &Option<PathBuf>) -> anyhow::Result<PathBuf> {
    match given {
        Some(a) => Ok(a.clone()),
        None => std::env::var_os("AERL_ASSETS")
            .map(PathBuf::from)
            .context("no MJCF asset directory: pass --assets DIR or set AERL_ASSETS (scripts/setup.sh does)"),
    }
}

/// Progress: a bar with rate and ETA on a terminal, a plain line per generation otherwise. The
/// line's ETA is the nearer of the run's two ends: `generations`, and `max_updates` SAC updates
/// (0 = none) at the rate updates have come since the first row.
pub fn progress(generations: u64, max_updates: u64, from: u64) -> impl FnMut(&Row) {
    use std::io::IsTerminal;
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(generations).with_position(from);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] gen {pos}/{len}  {per_sec}  ETA {eta}  {msg}",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        b.reset_eta();
        b
    });
    let started = std::time::Instant::now();
    let mut first: Option<(std::time::Instant, u64)> = None;
    move |r: &Row| {
        if let Some(b) = &bar {
            b.set_position(r.generation + 1);
            b.set_message(format!(
                "best {:.1}  mean {:.1}  N_RL {}  steps {}  updates {}",
                r.best_fitness, r.mean_fitness, r.n_rl, r.env_steps, r.sac_updates
            ));
            if r.generation + 1 >= generations {
                b.finish();
            }
            return;
        }
        let done = r.generation + 1 - from;
        let rate = done as f64 / started.elapsed().as_secs_f64().max(1e-9);
        let mut eta = (generations - r.generation - 1) as f64 / rate.max(1e-9);
        let (t0, u0) = *first.get_or_insert((std::time::Instant::now(), r.sac_updates));
        let update_rate = (r.sac_updates - u0) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
        if max_updates > 0 && update_rate > 0.0 {
            eta = eta.min(max_updates.saturating_sub(r.sac_updates) as f64 / update_rate);
        }
        eprintln!(
            "gen {:>5}/{generations}  steps {:>9}  updates {:>8}  best {:>9.1}  mean {:>9.1}  N_RL {}  RL_Flag {}  sac {}  lambda {:.4}  alpha {:.3}  {:.0}s  {rate:.3} gen/s  ETA {eta:.0}s",
            r.generation + 1,
            r.env_steps,
            r.sac_updates,
            r.best_fitness,
            r.mean_fitness,
            r.n_rl,
            r.rl_flag,
            if r.sac_phase { "y" } else { "n" },
            r.lambda,
            r.alpha,
            r.wall_time_s,
        );
    }
}

/// The last words of `aerl train` and `aerl resume`: what the run made and the commands that
/// read it, or how to continue a run a signal stopped. The commands are spelled as the user
/// calls `aerl` (`AERL_COMMAND`, which `scripts/aerl` sets; else `aerl`).
pub fn finish(done: bool, run_dir: &std::path::Path) {
    let aerl = std::env::var("AERL_COMMAND").unwrap_or_else(|_| "aerl".into());
    let run = run_dir.display();
    if !done {
        eprintln!("aerl: stopped by signal after a checkpoint; continue with: {aerl} resume {run}");
        return;
    }
    let policies: Vec<String> = ["actor_policy", "best_policy", "mean_policy", "final_policy"]
        .iter()
        .map(|p| format!("{p}.safetensors"))
        .filter(|f| run_dir.join(f).exists())
        .collect();
    let last = std::fs::read_to_string(run_dir.join("metrics.jsonl"))
        .ok()
        .and_then(|m| m.lines().last().and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok()));
    let actor = last.as_ref().and_then(|r| r["actor_return"].as_f64());
    let returned = actor.map_or(String::new(), |a| format!(" (the SAC actor's last evaluation returned {a:.1})"));
    eprintln!("aerl: done{returned}; the run is in {run}:");
    eprintln!("  settings     config.toml");
    eprintln!("  metrics      metrics.jsonl, metrics.csv (one row a generation), tensorboard/");
    if !policies.is_empty() {
        eprintln!("  policies     {}", policies.join(", "));
    }
    eprintln!("  evaluate it  {aerl} eval {run} --episodes 10");
    eprintln!("  watch it     {aerl} eval {run} --video {run}/episode.gif");
    eprintln!("  plot it      {aerl} plot {run}    (figures into {run}/plots/)");
}

/// Who may get into the learner's router, refused before anything starts where it makes no sense:
/// `true` where clients need worker credentials (the learner's own router, unless the network is
/// trusted), `false` where a Zenoh config file decides or the network is trusted.
pub fn check_door(w: &WorkerArgs) -> anyhow::Result<bool> {
    let zenoh_config = w.zenoh_config.as_deref().filter(|p| !p.as_os_str().is_empty());
    let guarded = zenoh_config.is_none() && !w.trust_network_without_auth;
    if let Some(dict) = &w.credentials {
        anyhow::ensure!(
            guarded,
            "--credentials {} cannot go with {}: drop one",
            dict.display(),
            if zenoh_config.is_some() {
                "--zenoh-config (its access control decides who gets in)"
            } else {
                "--trust-network-without-auth"
            }
        );
    }
    if guarded
        && w.credentials.is_none()
        && let Some(open) = w.listen.iter().find(|l| !l.is_empty() && !door::is_loopback(l))
    {
        anyhow::bail!(
            "--listen {open} opens the learner to other hosts, and no worker credentials were given: make them with \
             `aerl credentials DIR --workers N`, then pass --credentials DIR/learner.dict here and --credentials \
             DIR/workerK.cred to each aerl-worker (or, only where every host that reaches {open} is yours, \
             --trust-network-without-auth)"
        );
    }
    Ok(guarded)
}

/// The learner's Zenoh session and, unless told otherwise, local workers connected to it
/// (their logs in `log_dir`). Declare the workers after whatever uses the session, so that they
/// stop first.
pub fn start_session(
    w: &WorkerArgs,
    assets: &std::path::Path,
    log_dir: &std::path::Path,
) -> anyhow::Result<(zenoh::Session, Option<LocalWorkers>)> {
    // From the environment, an empty value means none.
    let zenoh_config = w.zenoh_config.as_deref().filter(|p| !p.as_os_str().is_empty());
    let given: Vec<String> = w.listen.iter().filter(|l| !l.is_empty()).cloned().collect();
    let remote = zenoh_config.is_some() || !given.is_empty();
    let local = w.local_workers.unwrap_or(if remote { 0 } else { local_workers::fitting() });
    anyhow::ensure!(
        local > 0 || remote,
        "--local-workers 0 leaves no way for a worker to join: add --listen ENDPOINT or --zenoh-config FILE"
    );
    let guarded = check_door(w)?;
    let mut listen = given;
    if zenoh_config.is_none() {
        // Loopback for the local workers, any free port.
        listen.push("tcp/127.0.0.1:0".into());
    }
    let mut config = session::config(zenoh_config, Role::Router, &[], &listen)?;
    let door = if guarded { Some(Door::new(local, w.credentials.as_deref())?) } else { None };
    if let Some(d) = &door {
        d.guard(&mut config)?;
    } else if zenoh_config.is_none() {
        tracing::warn!(
            "--trust-network-without-auth: any client that reaches {} can join and answer tasks",
            listen.join(", ")
        );
    }
    let session = cluster::open(config)?;
    if let Some(d) = &door {
        d.opened();
    }
    let locators = cluster::locators(&session);
    if remote {
        eprintln!("aerl: workers may connect to {}", locators.join(", "));
    }
    if local == 0 {
        return Ok((session, None));
    }
    let endpoint = locators
        .iter()
        .find(|l| l.starts_with("tcp/"))
        .with_context(|| format!("local workers need a tcp/ endpoint on the learner; it listens on {locators:?}"))?
        .clone();
    let mut extra = Vec::new();
    if w.worker_step_sleep_us > 0 {
        extra.extend(["--step-sleep-us".to_string(), w.worker_step_sleep_us.to_string()]);
    }
    let credentials = door.map_or_else(Vec::new, |d| d.local.clone());
    let workers = LocalWorkers::spawn(local, &endpoint, assets, log_dir, &extra, &credentials)?;
    eprintln!("aerl: {local} local worker(s) on {endpoint} (logs in {})", log_dir.display());
    Ok((session, Some(workers)))
}

/// The Zenoh evaluator of one run of `cfg` on `session`; when `stop` is asked for with no
/// worker connected, it finishes the generation in flight here.
pub fn evaluator(
    session: &zenoh::Session,
    cfg: &Config,
    assets: &std::path::Path,
    stop: &aerl_node::signals::Stop,
) -> anyhow::Result<Cluster> {
    Cluster::on_session(
        session,
        cfg.env_id()?,
        cfg.layout()?,
        std::time::Duration::from_secs_f64(cfg.task_timeout_s),
        cfg.verify_fraction,
        Some(crate::runtime::cluster::FinishAlone { assets: assets.to_path_buf(), stop: stop.clone() }),
    )
}

/// Marks an error that stopped a run that had started (exit status 1: resuming may be right),
/// as opposed to a refusal before anything started (exit status 2: the input must change).
#[derive(Debug)]
pub struct Failed;

impl std::fmt::Display for Failed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the run failed (its newest checkpoint is intact: aerl resume RUN_DIR continues it)")
    }
}

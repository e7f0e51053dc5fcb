//! `aerl`: the learner's command line.

use std::path::PathBuf;
use std::process::ExitCode;

use aerl_master::config::{Config, PRESETS};
use aerl_master::cluster::{self, Cluster};
use aerl_master::evaluator::InProcess;
use aerl_master::local_workers::{self, LocalWorkers};
use aerl_worker::session::{self, Role};
use aerl_master::trainer::{Row, Trainer};
use anyhow::Context;
use clap::{Parser, Subcommand};

/// AERL: Adaptive Evolutionary Soft Actor-Critic on MuJoCo.
#[derive(Parser)]
#[command(version, about)]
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
    Train(TrainArgs),
    /// Continue a run from its newest checkpoint (or --checkpoint FILE), exactly where it was.
    Resume(ResumeArgs),
    /// Deterministic returns of a saved policy (a run's final_policy.safetensors or best_policy.safetensors).
    Eval(EvalArgs),
    /// Run presets x tasks x seeds (the paper's grid) into one directory, one run after another on
    /// one set of workers; run it again to continue an interrupted grid.
    Grid(GridArgs),
    /// Figures of runs as PNG and SVG: return against env steps and wall time (mean, min-max band
    /// over seeds), the population's best/mean/worst, N_RL, RL_Flag, lambda, alpha.
    Plot(PlotArgs),
    /// The paper's Table 2 (final return, min/max/mean over seeds) and Table 3 (wall time, env
    /// steps, SAC updates, ratio to esac) of runs, as Markdown on stdout and CSV files.
    Report(ReportArgs),
}

#[derive(clap::Args)]
struct GridArgs {
    /// The grid's directory: one run directory per cell, PRESET-ENV-sSEED.
    out: PathBuf,
    /// Presets, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "aesac,esac")]
    presets: Vec<String>,
    /// Environments, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "HalfCheetah-v5")]
    envs: Vec<String>,
    /// Seeds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,1,2")]
    seeds: Vec<u64>,
    /// Generations of every run (default: the preset's or the config file's).
    #[arg(long)]
    generations: Option<u64>,
    /// Override one setting in every run (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    #[command(flatten)]
    workers: WorkerArgs,
    /// Directory of the MJCF assets (default: $AERL_ASSETS).
    #[arg(long)]
    assets: Option<PathBuf>,
}

#[derive(clap::Args)]
struct PlotArgs {
    /// Run directories, or directories holding runs (searched recursively).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Where the figures go (default: plots/ in the first directory given).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also the parameter-diversity figure of each run: t-SNE of its first-layer snapshots.
    #[arg(long)]
    diversity: bool,
}

#[derive(clap::Args)]
struct ReportArgs {
    /// Run directories, or directories holding runs (searched recursively).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Where table2.csv, table3.csv and report.md go (default: the first directory given).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args)]
struct ResumeArgs {
    /// The run directory (holds config.toml, metrics.jsonl, checkpoint-*.ckpt).
    run_dir: PathBuf,
    /// The checkpoint to continue from (default: the newest in the run directory).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[command(flatten)]
    workers: WorkerArgs,
    /// Directory of the MJCF assets (default: $AERL_ASSETS).
    #[arg(long)]
    assets: Option<PathBuf>,
}

/// Where rollouts run: local worker processes, remote workers, or both.
#[derive(clap::Args)]
struct WorkerArgs {
    /// aerl-worker processes to start on this machine, connected over loopback (default: one per
    /// core but one; 0 when --listen or --zenoh-config is given).
    #[arg(long, value_name = "N")]
    local_workers: Option<usize>,
    /// Let remote workers in: the learner's router also listens here, e.g. tcp/0.0.0.0:7447.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh config of the learner's session (clusters: TLS and access control, see deploy/).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Benchmarks only: local workers sleep this many microseconds per environment step.
    #[arg(long, default_value_t = 0, value_name = "US", hide = true)]
    worker_step_sleep_us: u64,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// The policy file.
    policy: PathBuf,
    /// Environment (default: the task the policy was trained on; another task is refused).
    #[arg(long)]
    env: Option<String>,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    episodes: u64,
    /// Seed of the first episode's reset noise (episode k uses seed + k).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Directory of the MJCF assets (default: $AERL_ASSETS).
    #[arg(long)]
    assets: Option<PathBuf>,
}

#[derive(clap::Args)]
struct TrainArgs {
    /// Algorithm preset: aesac, aesac-l1, esac, esac-adaptive, esac-l1, esac-l2, sac, es.
    #[arg(long)]
    preset: Option<String>,
    /// Environment: HalfCheetah-v5, Hopper-v5, Walker2d-v5, Swimmer-v5, InvertedPendulum-v5, Ant-v5.
    #[arg(long)]
    env: Option<String>,
    /// Seed of the run.
    #[arg(long)]
    seed: Option<u64>,
    /// Generations to run.
    #[arg(long)]
    generations: Option<u64>,
    /// TOML file of settings (any key of the resolved config.toml a run writes).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one setting, e.g. --set n_all=20 --set direction=l1 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    #[command(flatten)]
    workers: WorkerArgs,
    /// Run directory (default: runs/PRESET-ENV-sSEED-UNIXTIME).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Directory of the MJCF assets (default: $AERL_ASSETS, which scripts/setup.sh sets).
    #[arg(long)]
    assets: Option<PathBuf>,
}

fn resolve(args: &TrainArgs) -> anyhow::Result<Config> {
    resolve_settings(&args.config, &args.preset, &args.env, args.seed, args.generations, &args.overrides)
}

/// Settings in order: the preset's defaults (or the config file's), the flags, each --set.
fn resolve_settings(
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
    if let (Some(_), Some(p)) = (config, preset) {
        if *p != cfg.preset {
            anyhow::bail!("--preset {p} contradicts preset = {:?} in the config file; give one of them", cfg.preset);
        }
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
    Ok(cfg)
}

/// Runs every preset x task x seed into `out/PRESET-ENV-sSEED`, one after another on one Zenoh
/// session and one set of workers; finished runs are skipped, interrupted ones resumed.
fn grid(args: GridArgs) -> anyhow::Result<()> {
    let assets = assets_dir(&args.assets)?;
    let mut plan = Vec::new();
    for preset in &args.presets {
        for env in &args.envs {
            for &seed in &args.seeds {
                let cfg = resolve_settings(&None, &Some(preset.clone()), &Some(env.clone()), Some(seed), args.generations, &args.overrides)
                    .with_context(|| format!("grid cell {preset} x {env} x seed {seed}"))?;
                plan.push(cfg);
            }
        }
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let (session, _workers) = start_session(&args.workers, &assets, &args.out.join("workers"))?;
    aerl_worker::signals::install()?;
    let total = plan.len();
    for (k, cfg) in plan.into_iter().enumerate() {
        let dir = args.out.join(format!("{}-{}-s{}", cfg.preset, cfg.env, cfg.seed));
        let rows = std::fs::read_to_string(dir.join("metrics.jsonl")).map_or(0, |t| t.lines().count() as u64);
        let label = format!("[{}/{total}] {} {} seed {}", k + 1, cfg.preset, cfg.env, cfg.seed);
        let generations = cfg.generations;
        let mut trainer = if rows >= generations {
            eprintln!("aerl grid: {label}: done already");
            continue;
        } else if let Some(ckpt) = aerl_master::checkpoint::list(&dir).first().cloned() {
            let (on_disk, hash) = aerl_master::trainer::run_config(&dir)?;
            let state = aerl_master::checkpoint::read(&ckpt, hash)?;
            eprintln!("aerl grid: {label}: resuming from {}", ckpt.display());
            Trainer::resume(evaluator(&session, &on_disk)?, &dir, state, &ckpt)?
        } else {
            anyhow::ensure!(rows == 0, "{} holds {rows} generations but no checkpoint; remove it to run the cell again", dir.display());
            eprintln!("aerl grid: {label} -> {}", dir.display());
            let ev = evaluator(&session, &cfg)?;
            Trainer::new(cfg, ev, Some(&dir))?
        };
        let from = trainer.generation();
        if !trainer.run(progress(generations, from))? {
            eprintln!("aerl grid: stopped by signal after a checkpoint; run the same command again to continue");
            return Ok(());
        }
    }
    eprintln!("aerl grid: all {total} runs done; tables: aerl report {0}; figures: aerl plot {0}", args.out.display());
    Ok(())
}

fn assets_dir(given: &Option<PathBuf>) -> anyhow::Result<PathBuf> {
    match given {
        Some(a) => Ok(a.clone()),
        None => std::env::var_os("AERL_ASSETS")
            .map(PathBuf::from)
            .context("no MJCF asset directory: pass --assets DIR or set AERL_ASSETS (scripts/setup.sh does)"),
    }
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let policy = aerl_master::policy_file::read(&args.policy)?;
    if let Some(env) = &args.env {
        let task: aerl_worker::Task = env.parse()?;
        anyhow::ensure!(task == policy.task, "{} was trained on {}, not {task}", args.policy.display(), policy.task);
    }
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let mut ev = InProcess::new(policy.task, policy.layout, &assets_dir(&args.assets)?, 0)?;
    let blob: std::sync::Arc<[f32]> = policy.individual.into();
    let tasks: Vec<aerl_master::evaluator::EvalTask> = (0..args.episodes)
        .map(|k| aerl_master::evaluator::EvalTask {
            blob: blob.clone(),
            noise_seed: 0,
            sign: 1.0,
            lambda: 0.0,
            mode: aerl_worker::Mode::Deterministic,
            env_seed: args.seed + k,
            record: false,
        })
        .collect();
    use aerl_master::evaluator::Evaluator;
    let out = ev.evaluate(tasks)?;
    for (k, r) in out.iter().enumerate() {
        println!("episode {k:>3}  return {:>10.2}  steps {:>4}{}", r.fitness, r.steps, if r.terminated { "  terminated" } else { "" });
    }
    let f: Vec<f64> = out.iter().map(|r| r.fitness).collect();
    let mean = f.iter().sum::<f64>() / f.len() as f64;
    let sd = (f.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / f.len() as f64).sqrt();
    let (min, max) = (f.iter().cloned().fold(f64::INFINITY, f64::min), f.iter().cloned().fold(f64::NEG_INFINITY, f64::max));
    println!("{}: mean {mean:.2}  sd {sd:.2}  min {min:.2}  max {max:.2}  over {} episodes", policy.task, f.len());
    Ok(())
}

fn plot(args: PlotArgs) -> anyhow::Result<()> {
    let runs = aerl_master::report::find_runs(&args.runs)?;
    let out = args.out.unwrap_or_else(|| args.runs[0].join("plots"));
    let mut files = aerl_master::plot::plot(&runs, &out)?;
    if args.diversity {
        files.extend(aerl_master::plot::diversity(&runs, &out)?);
    }
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}

fn report(args: ReportArgs) -> anyhow::Result<()> {
    use aerl_master::report;
    let runs: Vec<report::RunSummary> = report::find_runs(&args.runs)?.iter().map(|d| report::summarize(d)).collect::<anyhow::Result<_>>()?;
    let (md, t2, t3) = report::tables(&report::cells(&runs));
    let out = args.out.unwrap_or_else(|| args.runs[0].clone());
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    for (name, text) in [("report.md", &md), ("table2.csv", &t2), ("table3.csv", &t3)] {
        std::fs::write(out.join(name), text).with_context(|| format!("cannot write {}", out.join(name).display()))?;
    }
    print!("{md}");
    eprintln!("aerl report: {} runs; report.md, table2.csv, table3.csv in {}", runs.len(), out.display());
    Ok(())
}

/// Progress: a bar with rate and ETA on a terminal, a plain line per generation otherwise.
fn progress(generations: u64, from: u64) -> impl FnMut(&Row) {
    use std::io::IsTerminal;
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(generations).with_position(from);
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] gen {pos}/{len}  {per_sec}  ETA {eta}  {msg}")
                .expect("a valid template")
                .progress_chars("=> "),
        );
        b.reset_eta();
        b
    });
    let started = std::time::Instant::now();
    move |r: &Row| {
        if let Some(b) = &bar {
            b.set_position(r.generation + 1);
            b.set_message(format!("best {:.1}  mean {:.1}  N_RL {}  steps {}  updates {}", r.best_fitness, r.mean_fitness, r.n_rl, r.env_steps, r.sac_updates));
            if r.generation + 1 >= generations {
                b.finish();
            }
            return;
        }
        let done = r.generation + 1 - from;
        let rate = done as f64 / started.elapsed().as_secs_f64().max(1e-9);
        let eta = (generations - r.generation - 1) as f64 / rate.max(1e-9);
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

fn finish(done: bool, run_dir: &std::path::Path) {
    if done {
        eprintln!("aerl: done; metrics.jsonl, config.toml, checkpoints and the policies are in {}", run_dir.display());
    } else {
        eprintln!("aerl: stopped by signal after a checkpoint; continue with: aerl resume {}", run_dir.display());
    }
}

fn resume(args: ResumeArgs) -> anyhow::Result<()> {
    let (cfg, hash) = aerl_master::trainer::run_config(&args.run_dir)?;
    let available = aerl_master::checkpoint::list(&args.run_dir);
    let chosen = match &args.checkpoint {
        Some(c) => c.clone(),
        None => available.first().cloned().with_context(|| format!("{} holds no checkpoint to resume from", args.run_dir.display()))?,
    };
    // The checkpoint is checked before anything starts (or writes into the run directory).
    let state = match aerl_master::checkpoint::read::<aerl_master::trainer::TrainerState>(&chosen, hash) {
        Ok(s) => s,
        Err(e) => {
            let e = anyhow::Error::from(e);
            // Offer the newest other checkpoint that reads back intact.
            let good = available
                .iter()
                .filter(|p| **p != chosen)
                .find(|p| aerl_master::checkpoint::read::<aerl_master::trainer::TrainerState>(p, hash).is_ok());
            return Err(match good {
                Some(p) => e.context(format!(
                    "cannot resume from {}; the previous checkpoint is intact: aerl resume {} --checkpoint {}",
                    chosen.display(),
                    args.run_dir.display(),
                    p.display()
                )),
                None => e.context(format!("cannot resume from {}, and no other checkpoint is intact", chosen.display())),
            });
        }
    };
    let (session, _workers) = start_session(&args.workers, &assets_dir(&args.assets)?, &args.run_dir.join("workers"))?;
    let evaluator = evaluator(&session, &cfg)?;
    let mut trainer = Trainer::resume(evaluator, &args.run_dir, state, &chosen)?;
    aerl_worker::signals::install()?;
    eprintln!("aerl resume: {} from generation {} -> {}", args.run_dir.display(), trainer.generation(), cfg.generations);
    let done = trainer.run(progress(cfg.generations, trainer.generation()))?;
    finish(done, &args.run_dir);
    Ok(())
}

/// The learner's Zenoh session and, unless told otherwise, local workers connected to it
/// (their logs in `log_dir`). Declare the workers after whatever uses the session, so that they
/// stop first.
fn start_session(w: &WorkerArgs, assets: &std::path::Path, log_dir: &std::path::Path) -> anyhow::Result<(zenoh::Session, Option<LocalWorkers>)> {
    let remote = w.zenoh_config.is_some() || !w.listen.is_empty();
    let local = w.local_workers.unwrap_or(if remote { 0 } else { local_workers::fitting() });
    anyhow::ensure!(
        local > 0 || remote,
        "--local-workers 0 leaves no way for a worker to join: add --listen ENDPOINT or --zenoh-config FILE"
    );
    let mut listen = w.listen.clone();
    if w.zenoh_config.is_none() {
        // Loopback for the local workers, any free port.
        listen.push("tcp/127.0.0.1:0".into());
    }
    aerl_master::sac::use_every_core();
    let session = cluster::open(session::config(w.zenoh_config.as_deref(), Role::Router, &[], &listen)?)?;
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
    let workers = LocalWorkers::spawn(local, &endpoint, assets, log_dir, &extra)?;
    eprintln!("aerl: {local} local worker(s) on {endpoint} (logs in {})", log_dir.display());
    Ok((session, Some(workers)))
}

/// The Zenoh evaluator of one run of `cfg` on `session`.
fn evaluator(session: &zenoh::Session, cfg: &Config) -> anyhow::Result<Cluster> {
    Cluster::on_session(session, cfg.task()?, cfg.layout()?, std::time::Duration::from_secs_f64(cfg.task_timeout_s))
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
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
    std::fs::create_dir_all(&run_dir).with_context(|| format!("cannot create run directory {}", run_dir.display()))?;
    let (session, _workers) = start_session(&args.workers, &assets, &run_dir.join("workers"))?;
    let evaluator = evaluator(&session, &cfg)?;
    let generations = cfg.generations;
    eprintln!("aerl train: {} on {} (seed {}), {generations} generations -> {}", cfg.preset, cfg.env, cfg.seed, run_dir.display());
    let mut trainer = Trainer::new(cfg, evaluator, Some(&run_dir))?;
    aerl_worker::signals::install()?;
    let done = trainer.run(progress(generations, 0))?;
    finish(done, &run_dir);
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    aerl_worker::session::init_logs(cli.log_json);
    let result = match cli.command {
        Command::Train(args) => train(args),
        Command::Eval(args) => eval(args),
        Command::Resume(args) => resume(args),
        Command::Plot(args) => plot(args),
        Command::Grid(args) => grid(args),
        Command::Report(args) => report(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("aerl: {e:#}");
            if format!("{e:#}").contains("unknown preset") {
                eprintln!("presets: {}", PRESETS.join(", "));
            }
            ExitCode::from(2)
        }
    }
}

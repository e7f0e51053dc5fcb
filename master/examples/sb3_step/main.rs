//! Our SAC update against Stable-Baselines3's, step for step ([`harness`]): N updates from SB3's
//! initial networks on the same minibatches and Gaussian draws, then two tables of the largest
//! relative drift per tensor and loss after each recorded count: ours against SB3 (float32), and
//! SB3 float32 against its own float64 run (what float32 rounding alone does), and the verdict.
//!
//! Run: `scripts/bench.sh sb3-step [--updates 2000] [--record 1,10,100,2000] [--seed 0]
//! [--device cpu|cuda]`. Exit status: 0 within rounding (ours drifts from the float64 run by at
//! most [`harness::ROUNDING`] times SB3 float32's own drift, or both by less than
//! [`harness::FLOOR`]), 1 beyond it, 2 bad arguments or SB3 missing.
//!
//! `sb3_step --serve --obs O --act A [--batch 256] [--seed S]` is the other use: our learner
//! answering SB3's `train()` inside SB3's own loop ([`serve`]), started by
//! `master/benches/sb3_learning.py --ours`.

mod harness;
mod serve;

use std::process::ExitCode;

fn arg(name: &str) -> Option<String> {
    std::env::args().skip_while(|a| a != name).nth(1)
}

/// `--serve`: our learner for SB3's loop, at the `sac` preset's SAC (SB3's hyperparameters and
/// the exact squash correction, `squash_epsilon = 0`).
fn serve_main() -> ExitCode {
    let run = || -> anyhow::Result<()> {
        let size = |name: &str| -> anyhow::Result<usize> {
            let v = arg(name).ok_or_else(|| anyhow::anyhow!("--serve needs {name} N"))?;
            let n: usize = v.parse().map_err(|_| anyhow::anyhow!("{name} takes a count, got '{v}'"))?;
            anyhow::ensure!(n >= 1, "{name} takes a count of at least 1");
            Ok(n)
        };
        let (obs, act) = (size("--obs")?, size("--act")?);
        let batch = if arg("--batch").is_some() { size("--batch")? } else { 256 };
        let seed: u64 = arg("--seed").map_or(Ok(0), |v| v.parse())?;
        let params = aerl_master::algo::sac::SacParams { squash_epsilon: 0.0, ..harness::sb3_params() };
        let learner = aerl_master::learner::prepare("cpu")?;
        let layout = aerl_proto::layout::PolicyLayout::paper(obs, act);
        let output = std::io::BufWriter::new(std::io::stdout().lock());
        serve::serve(layout, params, learner, seed, batch, std::io::stdin().lock(), output)
    };
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sb3_step --serve: {e:#}\nusage: sb3_step --serve --obs O --act A [--batch 256] [--seed S]");
            ExitCode::from(2)
        }
    }
}

fn main() -> ExitCode {
    aerl_node::session::init_logs(false);
    if std::env::args().any(|a| a == "--serve") {
        return serve_main();
    }
    let parsed = (|| -> anyhow::Result<_> {
        let updates: usize = arg("--updates").map_or(Ok(2000), |v| v.parse())?;
        anyhow::ensure!(updates >= 1, "--updates takes a count of at least 1");
        let record: Vec<usize> = match arg("--record") {
            Some(r) => r.split(',').map(str::parse).collect::<Result<_, _>>()?,
            None => [1, 10, 100, updates].into_iter().filter(|&k| k <= updates).collect(),
        };
        anyhow::ensure!(
            record.iter().all(|&k| (1..=updates).contains(&k)),
            "--record takes counts from 1 to --updates ({updates})"
        );
        let mut record = record;
        record.sort_unstable();
        record.dedup();
        let seed: u64 = arg("--seed").map_or(Ok(0), |v| v.parse())?;
        Ok((updates, record, seed, arg("--device").unwrap_or_else(|| "cpu".into())))
    })();
    let (updates, record, seed, device) = match parsed {
        Ok(p) => p,
        Err(e) => {
            eprintln!(
                "sb3_step: {e:#}\nusage: sb3_step [--updates N] [--record 1,10,...] [--seed S] [--device cpu|cuda]"
            );
            return ExitCode::from(2);
        }
    };
    let dir = std::env::temp_dir().join(format!("aerl-sb3-step-{}", std::process::id()));
    let result = harness::harness(&dir, updates, &record, seed, &device);
    let _ = std::fs::remove_dir_all(&dir);
    let report = match result {
        Ok(report) => report,
        Err(e) => {
            eprintln!("sb3_step: {e:#}");
            return ExitCode::from(2);
        }
    };
    println!("SAC update, ours against SB3 2.9's train(gradient_steps=1), HalfCheetah-v5 sizes, seed {seed}, {device}");
    let header = record.iter().map(|k| format!(" {k} |")).collect::<String>();
    let rule = record.iter().map(|_| " --- |").collect::<String>();
    let table = |title: &str, lines: &[harness::Line], cell: &dyn Fn(&(f64, f64, f64)) -> String| {
        println!("\n{title}\n\n| |{header}\n| --- |{rule}");
        for line in lines {
            println!("| {} |{}", line.name, line.at.iter().map(|d| format!(" {} |", cell(d))).collect::<String>());
        }
    };
    table("Largest relative drift per tensor, ours vs SB3 (float32), after N updates", &report.tensors, &|d| {
        format!("{:.1e}", d.0)
    });
    table(
        "Drift from SB3's float64 run, ours / SB3 float32's own (networks: L2; losses: RMS over the updates so far)",
        &report.pooled,
        &|d| format!("{:.1e} / {:.1e}", d.1, d.2),
    );
    let verdict = harness::verdict(&report, &record);
    println!("\n{verdict}");
    if verdict.within { ExitCode::SUCCESS } else { ExitCode::from(1) }
}

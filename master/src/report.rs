//! `aerl report`: the paper's tables from run directories.
//!
//! - Table 2: the final return per task and preset over seeds, as min / max / mean. A run's final
//!   return is its last generation's `best_fitness` (the population's best individual; for `sac`,
//!   the actor's evaluation return).
//! - Table 3: the cost of a run, mean over seeds: wall time, environment steps, SAC updates, and
//!   each as a ratio to `esac` on the same task (where `esac` runs are given).

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::Value;

use crate::config::Config;

/// What a report needs of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSummary {
    pub dir: PathBuf,
    pub preset: String,
    pub env: String,
    pub seed: u64,
    pub generations: u64,
    pub final_return: f64,
    pub wall_time_s: f64,
    pub env_steps: f64,
    pub sac_updates: f64,
}

/// The run directories at or below `paths` (a run directory holds `config.toml` and
/// `metrics.jsonl`), in path order.
pub fn find_runs(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    fn walk(p: &Path, out: &mut Vec<PathBuf>) -> anyhow::Result<()> {
        if p.join("metrics.jsonl").is_file() && p.join("config.toml").is_file() {
            out.push(p.to_path_buf());
            return Ok(());
        }
        if p.is_dir() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("cannot read {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|e| e.is_dir())
                .collect();
            entries.sort();
            for e in entries {
                walk(&e, out)?;
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for p in paths {
        anyhow::ensure!(p.exists(), "{} does not exist", p.display());
        walk(p, &mut out)?;
    }
    anyhow::ensure!(!out.is_empty(), "no run directories (with config.toml and metrics.jsonl) under {paths:?}");
    Ok(out)
}

/// The rows of a run's `metrics.jsonl`.
pub fn read_rows(dir: &Path) -> anyhow::Result<Vec<serde_json::Map<String, Value>>> {
    read_first_rows(dir, usize::MAX)
}

/// The first `n` rows of a run's `metrics.jsonl` (the lines after them are not read).
pub fn read_first_rows(dir: &Path, n: usize) -> anyhow::Result<Vec<serde_json::Map<String, Value>>> {
    let path = dir.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    text.lines()
        .take(n)
        .enumerate()
        .map(|(i, l)| match serde_json::from_str::<Value>(l) {
            Ok(Value::Object(m)) => Ok(m),
            _ => Err(anyhow::anyhow!("{} line {} is not a metrics row", path.display(), i + 1)),
        })
        .collect()
}

/// A number field of a metrics row.
pub fn field(row: &serde_json::Map<String, Value>, key: &str) -> anyhow::Result<f64> {
    row.get(key).and_then(Value::as_f64).with_context(|| format!("metrics row without a number {key:?}"))
}

/// Reads one run.
pub fn summarize(dir: &Path) -> anyhow::Result<RunSummary> {
    let cfg = Config::from_file(&dir.join("config.toml"))?;
    let rows = read_rows(dir)?;
    let last = rows.last().with_context(|| format!("{} has no metrics rows yet", dir.display()))?;
    Ok(RunSummary {
        dir: dir.to_path_buf(),
        preset: cfg.preset,
        env: cfg.env,
        seed: cfg.seed,
        generations: rows.len() as u64,
        final_return: field(last, "best_fitness")?,
        wall_time_s: field(last, "wall_time_s")?,
        env_steps: field(last, "env_steps")?,
        sac_updates: field(last, "sac_updates")?,
    })
}

/// One cell of the tables: a task and preset over its seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    pub env: String,
    pub preset: String,
    pub seeds: usize,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    pub wall_time_s: f64,
    pub env_steps: f64,
    pub sac_updates: f64,
}

/// Groups runs by (task, preset).
pub fn cells(runs: &[RunSummary]) -> Vec<Cell> {
    let mut groups: BTreeMap<(String, String), Vec<&RunSummary>> = BTreeMap::new();
    for r in runs {
        groups.entry((r.env.clone(), r.preset.clone())).or_default().push(r);
    }
    groups
        .into_iter()
        .map(|((env, preset), rs)| {
            let n = rs.len() as f64;
            let mean = |f: fn(&RunSummary) -> f64| rs.iter().map(|r| f(r)).sum::<f64>() / n;
            Cell {
                env,
                preset,
                seeds: rs.len(),
                min: rs.iter().map(|r| r.final_return).fold(f64::INFINITY, f64::min),
                max: rs.iter().map(|r| r.final_return).fold(f64::NEG_INFINITY, f64::max),
                mean: mean(|r| r.final_return),
                wall_time_s: mean(|r| r.wall_time_s),
                env_steps: mean(|r| r.env_steps),
                sac_updates: mean(|r| r.sac_updates),
            }
        })
        .collect()
}

/// `a / b`, or empty where there is no `b`.
fn ratio(a: f64, b: Option<f64>) -> String {
    match b {
        Some(b) if b != 0.0 => format!("{:.2}", a / b),
        _ => String::new(),
    }
}

/// The tables as Markdown, and as CSV (Table 2 first, then Table 3).
pub fn tables(cells: &[Cell]) -> (String, String, String) {
    let mut md = String::new();
    let presets: Vec<&str> = {
        let mut p: Vec<&str> = cells.iter().map(|c| c.preset.as_str()).collect();
        p.sort();
        p.dedup();
        p
    };
    let envs: Vec<&str> = {
        let mut e: Vec<&str> = cells.iter().map(|c| c.env.as_str()).collect();
        e.sort();
        e.dedup();
        e
    };
    let get = |env: &str, preset: &str| cells.iter().find(|c| c.env == env && c.preset == preset);
    writeln!(md, "Table 2: final return over seeds, mean [min, max] (seeds)\n").unwrap();
    writeln!(md, "| task | {} |", presets.join(" | ")).unwrap();
    writeln!(md, "|---|{}", "---|".repeat(presets.len())).unwrap();
    for env in &envs {
        let row: Vec<String> = presets
            .iter()
            .map(|p| get(env, p).map_or("".into(), |c| format!("{:.1} [{:.1}, {:.1}] ({})", c.mean, c.min, c.max, c.seeds)))
            .collect();
        writeln!(md, "| {env} | {} |", row.join(" | ")).unwrap();
    }
    writeln!(md, "\nTable 3: cost per run, mean over seeds, and its ratio to esac on the same task\n").unwrap();
    writeln!(md, "| task | preset | seeds | wall time (s) | env steps | SAC updates | time / esac | steps / esac | updates / esac |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|---|").unwrap();
    let mut t2 = String::from("task,preset,seeds,min,max,mean\n");
    let mut t3 = String::from("task,preset,seeds,wall_time_s,env_steps,sac_updates,time_ratio_esac,steps_ratio_esac,updates_ratio_esac\n");
    for c in cells {
        let esac = get(&c.env, "esac");
        let (rt, rs, ru) = (
            ratio(c.wall_time_s, esac.map(|e| e.wall_time_s)),
            ratio(c.env_steps, esac.map(|e| e.env_steps)),
            ratio(c.sac_updates, esac.map(|e| e.sac_updates)),
        );
        writeln!(
            md,
            "| {} | {} | {} | {:.1} | {:.0} | {:.0} | {rt} | {rs} | {ru} |",
            c.env, c.preset, c.seeds, c.wall_time_s, c.env_steps, c.sac_updates
        )
        .unwrap();
        writeln!(t2, "{},{},{},{},{},{}", c.env, c.preset, c.seeds, c.min, c.max, c.mean).unwrap();
        writeln!(t3, "{},{},{},{},{},{},{rt},{rs},{ru}", c.env, c.preset, c.seeds, c.wall_time_s, c.env_steps, c.sac_updates).unwrap();
    }
    (md, t2, t3)
}

//! `aerl report`: the paper's tables from run directories.
//!
//! - Table 2: the final return per task and preset over seeds, as min / max / mean. A run's final
//!   return is its last generation's `best_fitness` (the population's best individual; for `sac`,
//!   the actor's evaluation return).
//! - Table 3: the cost of a run, mean over seeds: wall time, environment steps, SAC updates, and
//!   each as a ratio to `esac` on the same task (where `esac` runs are given).
//! - Unbiased returns: each run's SAC actor, ES mean and best individual over fresh episodes
//!   (`eval.json`, see [`crate::outputs::evaluation`]), mean [min, max] over seeds, beside the
//!   environment steps and SAC updates behind them.

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::config::Config;
use crate::outputs::evaluation::{self, RunEvaluation};
use crate::outputs::metrics::{field, read_rows};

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
    /// The run's `eval.json`, if it covers every generation the run has.
    pub evaluation: Option<RunEvaluation>,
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
        evaluation: evaluation::read(dir)?.filter(|e| e.generations == rows.len() as u64),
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
    /// Per evaluated policy (`actor`, `mean`, `best`, `final`): (min, max, mean) over the seeds
    /// of each run's mean return, and how many seeds had it.
    pub evaluated: BTreeMap<String, (f64, f64, f64, usize)>,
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
                evaluated: {
                    let mut by: BTreeMap<String, Vec<f64>> = BTreeMap::new();
                    for e in rs.iter().filter_map(|r| r.evaluation.as_ref()) {
                        for (name, ret) in &e.policies {
                            by.entry(name.clone()).or_default().push(ret.mean);
                        }
                    }
                    by.into_iter()
                        .map(|(name, v)| {
                            let stats = (
                                v.iter().cloned().fold(f64::INFINITY, f64::min),
                                v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
                                v.iter().sum::<f64>() / v.len() as f64,
                                v.len(),
                            );
                            (name, stats)
                        })
                        .collect()
                },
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

/// The tables of [`tables`]: all of them as Markdown, and each as CSV.
pub struct Tables {
    pub markdown: String,
    pub table2: String,
    pub table3: String,
    /// The unbiased returns (policies over fresh episodes).
    pub evaluated: String,
}

/// The report's tables.
pub fn tables(cells: &[Cell]) -> Tables {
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
            .map(|p| {
                get(env, p).map_or("".into(), |c| format!("{:.1} [{:.1}, {:.1}] ({})", c.mean, c.min, c.max, c.seeds))
            })
            .collect();
        writeln!(md, "| {env} | {} |", row.join(" | ")).unwrap();
    }
    writeln!(md, "\nTable 3: cost per run, mean over seeds, and its ratio to esac on the same task\n").unwrap();
    writeln!(md, "| task | preset | seeds | wall time (s) | env steps | SAC updates | time / esac | steps / esac | updates / esac |").unwrap();
    writeln!(md, "|---|---|---|---|---|---|---|---|---|").unwrap();
    let mut t2 = String::from("task,preset,seeds,min,max,mean\n");
    let mut t3 = String::from(
        "task,preset,seeds,wall_time_s,env_steps,sac_updates,time_ratio_esac,steps_ratio_esac,updates_ratio_esac\n",
    );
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
        writeln!(
            t3,
            "{},{},{},{},{},{},{rt},{rs},{ru}",
            c.env, c.preset, c.seeds, c.wall_time_s, c.env_steps, c.sac_updates
        )
        .unwrap();
    }
    let names =
        [("actor", "SAC actor"), ("mean", "ES mean"), ("best", "best individual"), ("final", "final individual")];
    writeln!(
        md,
        "\nUnbiased returns: each run's policies over fresh episodes (`eval.json`), mean [min, max] over seeds, \
         with the paper's figure (last generation's best single episode) beside them\n"
    )
    .unwrap();
    writeln!(
        md,
        "| task | preset | seeds | env steps | SAC updates | last-gen best | {} |",
        names.map(|n| n.1).join(" | ")
    )
    .unwrap();
    writeln!(md, "|---|---|---|---|---|---|{}", "---|".repeat(names.len())).unwrap();
    let mut te = String::from(
        "task,preset,seeds,env_steps,sac_updates,last_gen_best_mean,policy,evaluated_seeds,min,max,mean\n",
    );
    for c in cells {
        let cols: Vec<String> = names
            .iter()
            .map(|(k, _)| {
                c.evaluated
                    .get(*k)
                    .map_or(String::new(), |(min, max, mean, n)| format!("{mean:.1} [{min:.1}, {max:.1}] ({n})"))
            })
            .collect();
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {:.1} [{:.1}, {:.1}] | {} |",
            c.env,
            c.preset,
            c.seeds,
            si(c.env_steps),
            si(c.sac_updates),
            c.mean,
            c.min,
            c.max,
            cols.join(" | ")
        )
        .unwrap();
        for (k, (min, max, mean, n)) in &c.evaluated {
            writeln!(
                te,
                "{},{},{},{},{},{},{k},{n},{min},{max},{mean}",
                c.env, c.preset, c.seeds, c.env_steps, c.sac_updates, c.mean
            )
            .unwrap();
        }
    }
    Tables { markdown: md, table2: t2, table3: t3, evaluated: te }
}

/// A count with an SI suffix: `950`, `12.5k`, `1.1M`.
pub fn si(v: f64) -> String {
    let a = v.abs();
    let (x, suffix) = if a >= 1e9 {
        (v / 1e9, "G")
    } else if a >= 1e6 {
        (v / 1e6, "M")
    } else if a >= 1e3 {
        (v / 1e3, "k")
    } else {
        (v, "")
    };
    let text = if suffix.is_empty() || x.abs() >= 100.0 { format!("{x:.0}") } else { format!("{x:.1}") };
    format!("{}{suffix}", text.strip_suffix(".0").unwrap_or(&text))
}

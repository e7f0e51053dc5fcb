//! Where the per-generation rows go: `metrics.jsonl` (every field, the reference),
//! `metrics.csv` (the scalar fields, for spreadsheets) and TensorBoard event files under
//! `tensorboard/` (the scalars, by tag, step = generation). Each row is flushed as it is written,
//! so a crash loses at most the generation in progress.
//!
//! On resume the three are rebuilt from the JSONL rows the checkpoint covers, so no sink ever
//! holds a generation twice.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde_json::Value;
use syntaxdot_summary::SummaryWriter;

use crate::trainer::Row;

/// Scalars written to TensorBoard: `(tag, row field)`.
pub const TENSORBOARD_TAGS: [(&str, &str); 16] = [
    ("fitness/best", "best_fitness"),
    ("fitness/mean", "mean_fitness"),
    ("fitness/worst", "worst_fitness"),
    ("adaptive/n_rl", "n_rl"),
    ("adaptive/rl_flag", "rl_flag"),
    ("adaptive/sac_phase", "sac_phase"),
    ("es/lambda", "lambda"),
    ("sac/alpha", "alpha"),
    ("sac/critic_loss", "critic_loss"),
    ("sac/actor_loss", "actor_loss"),
    ("sac/direction", "direction"),
    ("progress/env_steps", "env_steps"),
    ("progress/sac_updates", "sac_updates"),
    ("progress/wall_time_s", "wall_time_s"),
    ("runtime/learner_s", "learner_s"),
    ("runtime/workers", "workers"),
];

/// The three sinks of one run directory.
pub struct Metrics {
    jsonl: BufWriter<File>,
    csv: BufWriter<File>,
    csv_columns: Option<Vec<String>>,
    tensorboard: SummaryWriter<File>,
}

/// A row field as a number (booleans as 0/1), if it is a scalar.
fn scalar(v: &Value) -> Option<f64> {
    match v {
        Value::Number(n) => n.as_f64(),
        Value::Bool(b) => Some(*b as u8 as f64),
        _ => None,
    }
}

impl Metrics {
    /// Fresh sinks in `dir` holding the rows `kept` (JSON objects, as `metrics.jsonl` has them).
    fn create(dir: &Path, kept: &[serde_json::Map<String, Value>]) -> anyhow::Result<Self> {
        let tb_dir = dir.join("tensorboard");
        if tb_dir.exists() {
            std::fs::remove_dir_all(&tb_dir).with_context(|| format!("cannot clear {}", tb_dir.display()))?;
        }
        std::fs::create_dir_all(&tb_dir).with_context(|| format!("cannot create {}", tb_dir.display()))?;
        let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let tb_path = tb_dir.join(format!("events.out.tfevents.{stamp}.aerl"));
        let tb = File::create(&tb_path).with_context(|| format!("cannot create {}", tb_path.display()))?;
        let open = |name: &str| -> anyhow::Result<BufWriter<File>> {
            let p: PathBuf = dir.join(name);
            Ok(BufWriter::new(File::create(&p).with_context(|| format!("cannot create {}", p.display()))?))
        };
        let mut m = Metrics {
            jsonl: open("metrics.jsonl")?,
            csv: open("metrics.csv")?,
            csv_columns: None,
            tensorboard: SummaryWriter::new(tb).context("cannot start the TensorBoard event file")?,
        };
        for row in kept {
            m.write_value(row)?;
        }
        Ok(m)
    }

    /// New sinks for a new run in `dir`.
    pub fn new(dir: &Path) -> anyhow::Result<Self> {
        Metrics::create(dir, &[])
    }

    /// Sinks of a resumed run: the first `generations` rows of `metrics.jsonl` are kept, the
    /// rest (computed after the checkpoint) dropped, and CSV and TensorBoard rebuilt from them.
    pub fn resume(dir: &Path, generations: u64) -> anyhow::Result<Self> {
        let path = dir.join("metrics.jsonl");
        // Only the kept rows are parsed: a line cut short by a crash lies beyond them.
        let kept = crate::report::read_first_rows(dir, generations as usize)?;
        anyhow::ensure!(
            kept.len() as u64 == generations,
            "{} holds {} rows but the checkpoint is at generation {generations}",
            path.display(),
            kept.len()
        );
        Metrics::create(dir, &kept)
    }

    /// Appends one generation's row to every sink and flushes them.
    pub fn write(&mut self, row: &Row) -> anyhow::Result<()> {
        match serde_json::to_value(row)? {
            Value::Object(m) => self.write_value(&m),
            _ => unreachable!("a row serialises to an object"),
        }
    }

    fn write_value(&mut self, row: &serde_json::Map<String, Value>) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.jsonl, row)?;
        self.jsonl.write_all(b"\n")?;
        self.jsonl.flush()?;

        let columns = self.csv_columns.get_or_insert_with(|| row.iter().filter(|(_, v)| scalar(v).is_some()).map(|(k, _)| k.clone()).collect());
        if self.csv.get_ref().metadata()?.len() == 0 && self.csv.buffer().is_empty() {
            writeln!(self.csv, "{}", columns.join(","))?;
        }
        let cells: Vec<String> = columns.iter().map(|k| row.get(k).and_then(scalar).map_or(String::new(), |v| v.to_string())).collect();
        writeln!(self.csv, "{}", cells.join(","))?;
        self.csv.flush()?;

        let step = row.get("generation").and_then(Value::as_i64).context("a metrics row without its generation")?;
        for (tag, field) in TENSORBOARD_TAGS {
            if let Some(v) = row.get(field).and_then(scalar) {
                self.tensorboard.write_scalar(tag, step, v as f32).context("cannot write the TensorBoard event file")?;
            }
        }
        Ok(())
    }
}

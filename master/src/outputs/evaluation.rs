//! `eval.json` of a run directory: the deterministic returns of the run's policies over fresh
//! episodes (`aerl eval RUN_DIR`, `aerl report`). A run's training fitness is one episode per
//! individual, and the best of ten single episodes is biased upward; these are not.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// The policies a run writes, by the name `eval.json` and the reports give them, with their files.
pub const POLICIES: [(&str, &str); 4] = [
    ("actor", "actor_policy.safetensors"),
    ("mean", "mean_policy.safetensors"),
    ("best", "best_policy.safetensors"),
    ("final", "final_policy.safetensors"),
];

/// One policy's returns over the evaluation episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Returns {
    /// Return of every episode, in episode order (episode k has reset seed `seed + k`).
    pub returns: Vec<f64>,
    /// Environment steps of all the episodes.
    pub steps: u64,
    pub mean: f64,
    /// Standard deviation over the episodes (population form).
    pub sd: f64,
    pub min: f64,
    pub max: f64,
}

impl Returns {
    /// The statistics of `returns`.
    pub fn new(returns: Vec<f64>, steps: u64) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let sd = (returns.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let min = returns.iter().cloned().fold(f64::INFINITY, f64::min);
        let max = returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        Returns { returns, steps, mean, sd, min, max }
    }
}

/// What `eval.json` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunEvaluation {
    /// Generations the run had done when its policies were evaluated.
    pub generations: u64,
    /// Episodes per policy, and the reset seed of the first.
    pub episodes: u64,
    pub seed: u64,
    /// By policy name ([`POLICIES`]); a preset without SAC has no `actor`, `sac` has no `mean`.
    pub policies: BTreeMap<String, Returns>,
}

/// The file in a run directory.
pub const FILE: &str = "eval.json";

/// `eval.json` of `run_dir`, if there is one.
pub fn read(run_dir: &Path) -> anyhow::Result<Option<RunEvaluation>> {
    let path = run_dir.join(FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .with_context(|| format!("{} is not an AERL evaluation", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("cannot read {}", path.display())),
    }
}

/// Writes `eval.json` into `run_dir`.
pub fn write(run_dir: &Path, evaluation: &RunEvaluation) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(evaluation)? + "\n";
    super::write_atomic(&run_dir.join(FILE), text.as_bytes())
}

//! The floor plan holds: the algorithm (`master/src/algo/`) imports neither the runtime, nor the
//! outputs, nor what stands above them (the generation, the trainer, the commands, the figures);
//! the generation (`master/src/generation/`) writes nothing (no outputs) and knows nothing of the
//! trainer, the commands or the figures; the trainer (`master/src/trainer/`) is the one place
//! that ties the algorithm to the runtime and the outputs; and the learner uses the worker crate
//! only to name tasks and, where it runs episodes itself, for the environments.

use std::path::{Path, PathBuf};

/// Every `.rs` file under `dir`.
fn sources(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            out.extend(sources(&path));
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    out
}

/// The lines of the files under `master/src/DIR` (at least `min` files) that name `crate::M` for
/// a module `M` of `above`.
fn reaches(dir: &str, min: usize, above: &[&str]) -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src").join(dir);
    let files = sources(&root);
    assert!(files.len() >= min, "found only {} files under {}", files.len(), root.display());
    let mut found = Vec::new();
    for f in &files {
        for (n, line) in std::fs::read_to_string(f).unwrap().lines().enumerate() {
            // Paths that climb out of the folder by name: `crate::X` (in code or in a doc link).
            if above.iter().any(|m| line.contains(&format!("crate::{m}"))) {
                found.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
            }
        }
    }
    found
}

#[test]
fn the_algorithm_imports_neither_the_runtime_nor_the_outputs() {
    let found = reaches("algo", 10, &["runtime", "outputs", "generation", "trainer", "cmd", "figures"]);
    assert!(found.is_empty(), "algo/ reaches above itself:\n{}", found.join("\n"));
}

#[test]
fn the_generation_writes_nothing_and_knows_not_who_runs_it() {
    let found = reaches("generation", 8, &["outputs", "trainer", "cmd", "figures"]);
    assert!(found.is_empty(), "generation/ reaches the outputs or above itself:\n{}", found.join("\n"));
}

/// The learner uses the worker crate for the task's id (`EnvId`, `env_set_id`: which tasks,
/// their dimensions) and, where it runs episodes itself, for the environments and rollers: the
/// in-process evaluator and the videos. Sessions, credentials and stopping come from the node
/// crate, rollouts' requests and results from proto.
#[test]
fn the_learner_uses_the_worker_crate_only_to_name_tasks_and_run_episodes() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let runs_episodes = ["runtime/evaluator.rs", "outputs/video.rs"];
    let mut found = Vec::new();
    for f in sources(&root) {
        let rel = f.strip_prefix(&root).unwrap().to_string_lossy().into_owned();
        if runs_episodes.contains(&rel.as_str()) {
            continue;
        }
        for (n, line) in std::fs::read_to_string(&f).unwrap().lines().enumerate() {
            let Some(at) = line.find("aerl_worker::") else { continue };
            let rest = line[at + "aerl_worker::".len()..].replace("envs::env_set_id", "").replace("EnvId", "");
            if rest.trim_start_matches(['{', '}', ',', ' ']).chars().next().is_some_and(|c| c.is_alphabetic()) {
                found.push(format!("{rel}:{}: {}", n + 1, line.trim()));
            }
        }
    }
    assert!(found.is_empty(), "the learner reaches into the worker crate:\n{}", found.join("\n"));
}

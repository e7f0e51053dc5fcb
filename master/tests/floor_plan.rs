//! The floor plan holds: the algorithm (`master/src/algo/`) imports neither the runtime, nor the
//! outputs, nor what stands above them (the generation loop, the commands, the figures); the
//! generation loop (`master/src/trainer/`) is the one place that ties them together.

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

#[test]
fn the_algorithm_imports_neither_the_runtime_nor_the_outputs() {
    let algo = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/algo");
    let files = sources(&algo);
    assert!(files.len() >= 10, "found only {} files under {}", files.len(), algo.display());
    let above = ["runtime", "outputs", "trainer", "cmd", "figures"];
    let mut found = Vec::new();
    for f in &files {
        for (n, line) in std::fs::read_to_string(f).unwrap().lines().enumerate() {
            // Paths that climb out of `algo` by name: `crate::X` (in code or in a doc link).
            if above.iter().any(|m| line.contains(&format!("crate::{m}"))) {
                found.push(format!("{}:{}: {}", f.display(), n + 1, line.trim()));
            }
        }
    }
    assert!(found.is_empty(), "algo/ reaches above itself:\n{}", found.join("\n"));
}

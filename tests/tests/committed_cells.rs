//! At its defaults, today's code repeats runs of the code before its newest keys bit for bit:
//! the first generations of the `aesac` and `sac` HalfCheetah-v5 seed-0 cells of
//! `docs/results/current/`, made by 3039d02 (before `cem_rl_steps` and the replay-matched
//! presets), rerun from their own `config.toml`, give the same rows: fitness, ranks, kinds,
//! losses, alpha, replay counts, everything but the clock and the wire counters. A new key whose
//! default changes a run, or any drift in the SAC, the ES or the rollouts, fails here.
//!
//! The rollouts and the ES are the same bits on every x86-64 machine; the SAC update is not:
//! libtorch's matrix products take a per-CPU path (MKL's AVX2 or AVX-512 kernels), and their
//! rounding differs from the first update on. So the expected rows are kept per float path, in
//! `tests/fixtures/repeat/PATH/` (`machine.txt`: the `/proc/cpuinfo` fields a machine must match;
//! `CELL/metrics.jsonl`: the rows 3039d02 wrote there). On a machine that matches none, the rows made before the first
//! SAC update are compared, and the test says so.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use aerl_tests::{algorithm_rows, runs, scratch};

/// The repository's root.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The fields of a generation's row that its population's rollouts set before its SAC phase.
const POPULATION_FIELDS: [&str; 7] =
    ["fitness", "kinds", "ranks", "best_fitness", "mean_fitness", "worst_fitness", "generation"];

/// This machine's `/proc/cpuinfo` fields (of its first processor), read once; `avx512f` is
/// added as `yes` or `no`.
fn cpu() -> &'static HashMap<String, String> {
    static CPU: OnceLock<HashMap<String, String>> = OnceLock::new();
    CPU.get_or_init(|| {
        let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let mut fields: HashMap<String, String> = info
            .split("\n\n")
            .next()
            .unwrap_or_default()
            .lines()
            .filter_map(|l| l.split_once(':'))
            .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
            .collect();
        let has = fields.get("flags").is_some_and(|f| f.split_whitespace().any(|f| f == "avx512f"));
        fields.insert("avx512f".into(), if has { "yes" } else { "no" }.into());
        fields
    })
}

/// The fixture folder whose `machine.txt` this machine matches (every `key = value` line), if any.
fn float_path() -> Option<PathBuf> {
    let dir = root().join("tests/fixtures/repeat");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    paths.sort();
    paths.into_iter().find(|p| {
        let text = std::fs::read_to_string(p.join("machine.txt")).unwrap();
        text.lines().filter(|l| !l.trim().is_empty() && !l.starts_with('#')).all(|l| {
            let (k, v) = l.split_once('=').unwrap_or_else(|| panic!("{}: bad line {l:?}", p.display()));
            cpu().get(k.trim()).map(String::as_str) == Some(v.trim())
        })
    })
}

/// Reruns `name`'s first generations from its committed config (on the CPU, as it was made) and
/// compares every algorithm field of every row with the rows the code before wrote on this
/// machine's float path; on an unknown path, those of the rows before the first SAC update.
fn repeats(name: &str) {
    let path = float_path();
    let cell = root().join("docs/results/current").join(name);
    let expected_dir = path.as_ref().map_or_else(|| cell.clone(), |p| p.join(name));
    let mut expected = algorithm_rows(&expected_dir);
    if path.is_none() {
        // `aesac` updates in its first generation, after its population ran: keep that part.
        let first = expected[0].clone();
        expected.retain(|r| r["sac_updates"] == 0);
        if expected.is_empty() {
            expected.push(first.into_iter().filter(|(k, _)| POPULATION_FIELDS.contains(&k.as_str())).collect());
        }
        eprintln!(
            "{name}: no float path in tests/fixtures/repeat matches this CPU ({} family {} model {}, avx512f {}): \
             comparing only what ran before the first SAC update ({} rows)",
            cpu().get("vendor_id").map_or("?", String::as_str),
            cpu().get("cpu family").map_or("?", String::as_str),
            cpu().get("model").map_or("?", String::as_str),
            cpu().get("avx512f").map_or("?", String::as_str),
            expected.len()
        );
    }
    let generations = expected.len() as u64;
    assert!(generations > 0, "{}: no rows to compare", expected_dir.display());

    let dir = scratch(&format!("cells-{name}"));
    let config = std::fs::read_to_string(cell.join("config.toml")).unwrap();
    let mut keys: Vec<String> = config
        .lines()
        .filter(|l| !l.starts_with("generations") && !l.starts_with("device"))
        .map(String::from)
        .collect();
    keys.push(format!("generations = {generations}"));
    keys.push("device = \"cpu\"".into());
    let cfg = dir.join("config.toml");
    std::fs::write(&cfg, keys.join("\n") + "\n").unwrap();

    let rows = algorithm_rows(&runs::run_local(&dir, &cfg, "run", 1));
    assert_eq!(rows.len() as u64, generations, "{name}: one row per generation");
    for (g, (now, then)) in rows.iter().zip(&expected).enumerate() {
        // Fields added to the rows since have no expected value; every old one must be the same.
        for (k, v) in then {
            assert_eq!(
                now.get(k),
                Some(v),
                "{name}, generation {g}: field {k} differs from {}",
                expected_dir.display()
            );
        }
    }
}

/// Three `aesac` generations: SAC phases, the direction steps, ES, crossover, mutation and the
/// adaptive module all run (an `aesac` generation is about 7 s on 2 cores).
#[test]
fn aesac_at_its_defaults_repeats_the_code_before_its_keys() {
    repeats("aesac-HalfCheetah-v5-s0");
}

/// Eleven `sac` generations: nine of random start steps, then two with SAC updates.
#[test]
fn sac_at_its_defaults_repeats_the_code_before_its_keys() {
    repeats("sac-HalfCheetah-v5-s0");
}

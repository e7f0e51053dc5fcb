//! The shell scripts a user runs parse, and the benchmarks' entry point knows every benchmark:
//! `bash -n` over every script, `scripts/bench.sh --help` naming each one, each scripted
//! benchmark's own `--help` printing its usage, an unknown name refused with exit status 2.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

#[test]
fn every_script_parses_and_bench_sh_names_every_benchmark() {
    let root = repo();
    let mut scripts: Vec<PathBuf> = ["scripts", "scripts/bench", "deploy"]
        .iter()
        .flat_map(|d| std::fs::read_dir(root.join(d)).unwrap().map(|e| e.unwrap().path()))
        .filter(|p| p.extension().is_some_and(|e| e == "sh"))
        .collect();
    scripts.extend([root.join("scripts/aerl"), root.join(".ci/run")]);
    assert!(scripts.len() >= 15, "found only {} scripts", scripts.len());
    for s in &scripts {
        let out = Command::new("bash").arg("-n").arg(s).output().unwrap();
        assert!(out.status.success(), "{} does not parse: {}", s.display(), String::from_utf8_lossy(&out.stderr));
    }
    let bench = root.join("scripts/bench.sh");
    let help = Command::new("bash").arg(&bench).arg("--help").output().unwrap();
    assert!(help.status.success());
    let text = String::from_utf8_lossy(&help.stdout);
    for name in ["sac", "sb3-step", "rollout", "esac", "cluster", "paper", "sb3-cells", "learning"] {
        assert!(
            text.lines().any(|l| l.trim_start().starts_with(&format!("{name} "))),
            "--help does not list {name}:\n{text}"
        );
    }
    for name in ["paper", "beyond-replay", "sb3-cells"] {
        let out = Command::new("bash").arg(&bench).args([name, "--help"]).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && text.contains(&format!("Usage: scripts/bench.sh {name}")),
            "bench.sh {name} --help did not print its usage: {text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let unknown = Command::new("bash").arg(&bench).arg("no-such-benchmark").output().unwrap();
    assert_eq!(unknown.status.code(), Some(2), "an unknown benchmark was not refused");
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("no benchmark named 'no-such-benchmark'"));
}

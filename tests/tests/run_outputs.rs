//! What a run leaves for people to read: TensorBoard events and CSV that hold the JSONL rows'
//! values (also after a resume rewrote the tail), `aerl plot` figures that decode as PNG and SVG,
//! and `aerl report` tables that are right on runs with known metrics.

use std::path::Path;
use std::process::Command;

use aerl_tests::{bin, metrics, scratch};
use serde_json::Value;

fn aerl(args: &[&str], dir: &Path) -> String {
    let out = Command::new(bin("aerl")).args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "aerl {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// The set-up's Python running `script` with `args`; its stdout.
fn python(script: &str, args: &[&str]) -> String {
    let py = std::env::var("AERL_PYTHON").expect("AERL_PYTHON is not set: run the tests through scripts/test.sh");
    let out = Command::new(py).arg(script).args(args).output().unwrap();
    assert!(out.status.success(), "{script} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn tensorboard_and_csv_hold_the_jsonl_values_also_after_resume() {
    let dir = scratch("outputs");
    let run = dir.join("run");
    let run_s = run.to_str().unwrap();
    aerl(
        &[
            "train",
            "--preset",
            "aesac",
            "--env",
            "Hopper-v5",
            "--generations",
            "5",
            "--set",
            "hidden=16",
            "--set",
            "start_steps=200",
            "--set",
            "batch_size=32",
            "--set",
            "sac_updates_per_phase=10",
            "--set",
            "checkpoint_every=2",
            "--run-dir",
            run_s,
        ],
        &dir,
    );
    // Resume from generation 4 (the newest checkpoints are 4 and 5): row 4 is recomputed and
    // every sink must still hold each generation once.
    aerl(&["resume", run_s, "--checkpoint", run.join("checkpoint-00000004.ckpt").to_str().unwrap()], &dir);
    let rows = metrics(&run);
    assert_eq!(rows.len(), 5);

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_tensorboard.py");
    let tb: Value =
        serde_json::from_str(&python(script.to_str().unwrap(), &[run.join("tensorboard").to_str().unwrap()])).unwrap();
    for (tag, key) in aerl_master::outputs::metrics::TENSORBOARD_TAGS {
        let points = tb[tag].as_array().unwrap_or_else(|| panic!("TensorBoard has no {tag}: {tb}"));
        // One point per generation that has the value (the ES mean's return is null between its
        // evaluations).
        let valued: Vec<&serde_json::Map<String, Value>> = rows.iter().filter(|r| !r[key].is_null()).collect();
        assert!(!valued.is_empty(), "{tag}: no row has {key}");
        assert_eq!(points.len(), valued.len(), "{tag}: one point per generation with a value");
        for (p, r) in points.iter().zip(valued) {
            let want = match &r[key] {
                Value::Bool(b) => *b as u8 as f64,
                v => v.as_f64().unwrap(),
            };
            assert_eq!(p[0].as_u64(), r["generation"].as_u64(), "{tag}: steps are generations");
            assert_eq!(p[1].as_f64().unwrap() as f32, want as f32, "{tag} at generation {}", r["generation"]);
        }
    }

    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let body: Vec<&str> = lines.collect();
    assert_eq!(body.len(), rows.len());
    for (line, r) in body.iter().zip(&rows) {
        for (k, cell) in header.iter().zip(line.split(',')) {
            let want = match &r[*k] {
                Value::Null => {
                    assert_eq!(cell, "", "metrics.csv column {k}: an empty cell for null");
                    continue;
                }
                Value::Bool(b) => *b as u8 as f64,
                v => v.as_f64().unwrap(),
            };
            assert_eq!(cell.parse::<f64>().unwrap(), want, "metrics.csv column {k}");
        }
    }
    for k in [
        "generation",
        "env_steps",
        "best_fitness",
        "n_rl",
        "rl_flag",
        "lambda",
        "alpha",
        "wall_time_s",
        "mean_return",
        "replay_rl",
    ] {
        assert!(header.contains(&k), "metrics.csv lacks {k}");
    }

    // The figures of this run decode.
    let figures = dir.join("figures");
    let listed = aerl(&["plot", run_s, "--out", figures.to_str().unwrap()], &dir);
    let check = r#"
import sys, xml.etree.ElementTree as ET, imageio.v3 as iio
for path in sys.argv[1:]:
    if path.endswith(".png"):
        img = iio.imread(path)
        assert img.ndim == 3 and img.shape[0] >= 300 and img.shape[1] >= 500, (path, img.shape)
        assert img.std() > 5, path + " is blank"
    else:
        root = ET.parse(path).getroot()
        assert root.tag.endswith("svg"), path
        assert sum(1 for e in root.iter() if e.tag.endswith(("polyline", "path", "line"))) > 3, path + " has no lines"
print("ok")
"#;
    let files: Vec<&str> = listed.lines().collect();
    assert_eq!(files.len(), 12, "plot should list 6 figures x 2 formats: {listed}");
    assert!(files.iter().any(|f| f.ends_with("kinds.png")), "no kinds figure: {listed}");
    let script = dir.join("check_figures.py");
    std::fs::write(&script, check).unwrap();
    let mut args = vec![];
    args.extend(files.iter().copied());
    assert_eq!(python(script.to_str().unwrap(), &args).trim(), "ok");
}

/// A fake run directory whose last row holds `(return, wall time, env steps, SAC updates)`.
fn fake_run(
    root: &Path,
    preset: &str,
    env: &str,
    seed: u64,
    (final_return, wall, steps, updates): (f64, f64, u64, u64),
) {
    let dir = root.join(format!("{preset}-{env}-s{seed}"));
    std::fs::create_dir_all(&dir).unwrap();
    let mut cfg = aerl_master::config::Config::preset(preset).unwrap();
    cfg.env = env.into();
    cfg.seed = seed;
    std::fs::write(dir.join("config.toml"), cfg.to_toml()).unwrap();
    let rows = [
        serde_json::json!({"generation": 0, "best_fitness": -5.0, "wall_time_s": 1.0, "env_steps": 10, "sac_updates": 0}),
        serde_json::json!({"generation": 1, "best_fitness": final_return, "wall_time_s": wall, "env_steps": steps, "sac_updates": updates}),
    ];
    std::fs::write(dir.join("metrics.jsonl"), rows.iter().map(|r| format!("{r}\n")).collect::<String>()).unwrap();
}

/// An `eval.json` for a fake run: its policies' returns over two episodes.
fn fake_eval(root: &Path, cell: &str, generations: u64, policies: &[(&str, [f64; 2])]) {
    let policies: serde_json::Map<String, Value> = policies
        .iter()
        .map(|(name, r)| {
            let mean = (r[0] + r[1]) / 2.0;
            let v = serde_json::json!({"returns": r, "steps": 20, "mean": mean, "sd": (r[0] - mean).abs(), "min": r[0].min(r[1]), "max": r[0].max(r[1])});
            (name.to_string(), v)
        })
        .collect();
    let e = serde_json::json!({"generations": generations, "episodes": 2, "seed": 0, "policies": policies});
    std::fs::write(root.join(cell).join("eval.json"), e.to_string()).unwrap();
}

#[test]
fn report_gives_the_papers_tables_of_known_runs() {
    let dir = scratch("report");
    let grid = dir.join("grid");
    fake_run(&grid, "aesac", "Hopper-v5", 0, (100.0, 50.0, 1000, 400));
    fake_run(&grid, "aesac", "Hopper-v5", 1, (300.0, 70.0, 3000, 800));
    fake_run(&grid, "esac", "Hopper-v5", 0, (50.0, 100.0, 2000, 1000));
    fake_run(&grid, "esac", "Hopper-v5", 1, (70.0, 140.0, 2000, 1000));
    fake_run(&grid, "esac", "Swimmer-v5", 4, (30.0, 10.0, 500, 100));
    // The unbiased returns of the aesac runs; the second seed's eval.json is older than its run
    // (one generation of two) and must not be used.
    fake_eval(
        &grid,
        "aesac-Hopper-v5-s0",
        2,
        &[("actor", [90.0, 110.0]), ("mean", [40.0, 60.0]), ("best", [70.0, 70.0])],
    );
    fake_eval(&grid, "aesac-Hopper-v5-s1", 1, &[("actor", [1.0, 1.0])]);
    let md = aerl(&["report", grid.to_str().unwrap(), "--episodes", "2"], &dir);
    let te = std::fs::read_to_string(grid.join("evaluated.csv")).unwrap();
    assert_eq!(
        te,
        "task,preset,seeds,env_steps,sac_updates,last_gen_best_mean,policy,evaluated_seeds,min,max,mean\n\
         Hopper-v5,aesac,2,2000,600,200,actor,1,100,100,100\n\
         Hopper-v5,aesac,2,2000,600,200,best,1,70,70,70\n\
         Hopper-v5,aesac,2,2000,600,200,mean,1,50,50,50\n"
    );
    assert!(md.contains("| Hopper-v5 | aesac | 2 | 2k | 600 | 200.0 [100.0, 300.0] | 100.0 [100.0, 100.0] (1) | 50.0 [50.0, 50.0] (1) | 70.0 [70.0, 70.0] (1) |  |"), "{md}");
    let t2 = std::fs::read_to_string(grid.join("table2.csv")).unwrap();
    assert_eq!(
        t2,
        "task,preset,seeds,min,max,mean\nHopper-v5,aesac,2,100,300,200\nHopper-v5,esac,2,50,70,60\nSwimmer-v5,esac,1,30,30,30\n"
    );
    let t3 = std::fs::read_to_string(grid.join("table3.csv")).unwrap();
    let lines: Vec<&str> = t3.lines().collect();
    // aesac on Hopper: wall 60 s vs esac 120 s, steps 2000 vs 2000, updates 600 vs 1000.
    assert_eq!(lines[1], "Hopper-v5,aesac,2,60,2000,600,0.50,1.00,0.60");
    assert_eq!(lines[2], "Hopper-v5,esac,2,120,2000,1000,1.00,1.00,1.00");
    assert_eq!(lines[3], "Swimmer-v5,esac,1,10,500,100,1.00,1.00,1.00");
    assert!(md.contains("| Hopper-v5 | 200.0 [100.0, 300.0] (2) | 60.0 [50.0, 70.0] (2) |"), "{md}");
    assert!(md.contains("| Swimmer-v5 |  | 30.0 [30.0, 30.0] (1) |"), "{md}");
    // Nothing to report is an error that says so.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = Command::new(bin("aerl")).args(["report"]).arg(&empty).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("no run directories"));
}

#[test]
fn a_grid_runs_every_cell_on_one_worker_pool_and_feeds_report() {
    let dir = scratch("grid");
    let grid = dir.join("grid");
    let args = [
        "grid",
        grid.to_str().unwrap(),
        "--presets",
        "es,esac",
        "--envs",
        "Swimmer-v5",
        "--seeds",
        "0,1",
        "--generations",
        "2",
        "--set",
        "hidden=16",
        "--set",
        "start_steps=100",
        "--set",
        "batch_size=16",
        "--set",
        "sac_updates_per_phase=5",
    ];
    aerl(&args, &dir);
    for cell in ["es-Swimmer-v5-s0", "es-Swimmer-v5-s1", "esac-Swimmer-v5-s0", "esac-Swimmer-v5-s1"] {
        assert_eq!(metrics(&grid.join(cell)).len(), 2, "{cell}");
    }
    // One pool: a single worker log directory for the whole grid.
    assert_eq!(std::fs::read_dir(grid.join("workers")).unwrap().count(), 1);
    // Run again: nothing is redone.
    let before = std::fs::read(grid.join("es-Swimmer-v5-s1/metrics.jsonl")).unwrap();
    aerl(&args, &dir);
    assert_eq!(std::fs::read(grid.join("es-Swimmer-v5-s1/metrics.jsonl")).unwrap(), before);
    // The report scores every cell's policies over fresh episodes: es has no actor, esac both.
    let md = aerl(&["report", grid.to_str().unwrap(), "--episodes", "2"], &dir);
    assert!(md.contains("| task | es | esac |") && md.contains("(2) | "), "{md}");
    let te = std::fs::read_to_string(grid.join("evaluated.csv")).unwrap();
    let policies = |preset: &str| -> Vec<String> {
        te.lines()
            .filter(|l| l.starts_with(&format!("Swimmer-v5,{preset},")))
            .map(|l| l.split(',').nth(6).unwrap().to_string())
            .collect()
    };
    assert_eq!(policies("es"), ["best", "final", "mean"], "{te}");
    assert_eq!(policies("esac"), ["actor", "best", "final", "mean"], "{te}");
    for cell in ["es-Swimmer-v5-s0", "esac-Swimmer-v5-s1"] {
        let e: Value =
            serde_json::from_str(&std::fs::read_to_string(grid.join(cell).join("eval.json")).unwrap()).unwrap();
        assert_eq!((e["generations"].as_u64(), e["episodes"].as_u64()), (Some(2), Some(2)), "{cell}: {e}");
    }
}

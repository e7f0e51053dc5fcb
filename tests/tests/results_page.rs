//! `scripts/results-page.py`: the results page's tables are what its committed cells say. The
//! committed page agrees with `docs/results/`; on a few copied cells a table is rebuilt with
//! the means of their evaluation episodes and the stamp of their provenance, a changed cell
//! makes `--check` name the stale table, and a page asking for a table no builder makes is
//! refused by name.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

fn page_script(args: &[&std::ffi::OsStr]) -> Output {
    let python = std::env::var_os("AERL_PYTHON").unwrap_or_else(|| "python3".into());
    Command::new(python).arg(repo().join("scripts/results-page.py")).args(args).output().unwrap()
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// The mean of an evaluated policy's episode returns, from its `returns` list.
fn episodes_mean(eval: &serde_json::Value, policy: &str) -> f64 {
    let returns: Vec<f64> =
        eval["policies"][policy]["returns"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    returns.iter().sum::<f64>() / returns.len() as f64
}

/// The cells of one table row (`| task | preset | ...`), without Markdown bold.
fn row(page: &str, task: &str, preset: &str) -> Vec<String> {
    let line = page
        .lines()
        .find(|l| l.starts_with(&format!("| {task} | {preset} |")))
        .unwrap_or_else(|| panic!("no row for {task} {preset} in:\n{page}"));
    line.trim_matches('|').split('|').map(|c| c.trim().replace("**", "")).collect()
}

/// "mean [min, max]" as three numbers (the page writes a true minus sign).
fn spread(cell: &str) -> [f64; 3] {
    let nums: Vec<f64> = cell
        .replace('−', "-")
        .split(['[', ']', ',', ' '])
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap_or_else(|_| panic!("not a number in {cell:?}")))
        .collect();
    [nums[0], nums[1], nums[2]]
}

#[test]
fn the_committed_page_agrees_with_its_cells() {
    let out = page_script(&["--check".as_ref()]);
    assert!(out.status.success(), "docs/results.md differs from docs/results/:\n{}", text(&out));
}

#[test]
fn a_table_is_rebuilt_from_its_cells_and_a_stale_one_is_named() {
    let tmp = std::env::temp_dir().join(format!("aerl-results-page-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let results = tmp.join("results");
    // Hopper-v5's cells of the three presets, two seeds each.
    for preset in ["aesac", "esac", "sac"] {
        for seed in [0, 1] {
            let name = format!("{preset}-Hopper-v5-s{seed}");
            let (from, to) = (repo().join("docs/results/paper").join(&name), results.join("paper").join(&name));
            std::fs::create_dir_all(&to).unwrap();
            for f in ["config.toml", "metrics.jsonl", "eval.json"] {
                std::fs::copy(from.join(f), to.join(f)).unwrap();
            }
        }
    }
    std::fs::write(
        results.join("paper/esac-Hopper-v5-s1/provenance.json"),
        r#"{"code": "abc1234", "machine": "Intel(R) Xeon(R) Processor @ 2.00GHz (4 cores)"}"#,
    )
    .unwrap();
    let page = tmp.join("page.md");
    std::fs::write(&page, "# A page\n\nBefore.\n\n<!-- table table2 -->\n<!-- /table -->\n\nAfter.\n").unwrap();
    let args = |check: bool| {
        let mut a: Vec<std::ffi::OsString> = vec!["--results".into(), results.clone().into()];
        if check {
            a.push("--check".into());
        }
        a.push(page.clone().into());
        a
    };
    let run = |check: bool| page_script(&args(check).iter().map(|a| a.as_os_str()).collect::<Vec<_>>());

    let out = run(true);
    assert_eq!(out.status.code(), Some(1), "an empty table block passed --check:\n{}", text(&out));
    let out = run(false);
    assert!(out.status.success(), "{}", text(&out));
    let written = std::fs::read_to_string(&page).unwrap();
    assert!(
        written.starts_with("# A page\n\nBefore.\n\n<!-- table table2 -->\n| task |")
            && written.ends_with("<!-- /table -->\n\nAfter.\n")
    );
    for preset in ["aesac", "esac", "sac"] {
        let means: Vec<f64> = [0, 1]
            .iter()
            .map(|s| {
                let eval =
                    std::fs::read_to_string(results.join(format!("paper/{preset}-Hopper-v5-s{s}/eval.json"))).unwrap();
                episodes_mean(&serde_json::from_str(&eval).unwrap(), "actor")
            })
            .collect();
        let cells = row(&written, "Hopper-v5", preset);
        assert_eq!(cells[2], "2", "the seeds column of {preset}");
        let [mean, lo, hi] = spread(&cells[6]);
        let want = [(means[0] + means[1]) / 2.0, means[0].min(means[1]), means[0].max(means[1])];
        for (got, want) in [mean, lo, hi].iter().zip(want) {
            assert!(
                (got - want).abs() <= 0.051,
                "{preset}'s actor column {:?} against the episodes' {want:.2}",
                cells[6]
            );
        }
    }
    assert!(
        written.contains("abc1234 on Intel Xeon (4 cores): 1"),
        "the stamp does not name the cell's provenance, its CPU by kind:\n{written}"
    );
    assert!(written.contains("provenance unrecorded: 5"), "the other cells' provenance is not unrecorded:\n{written}");
    assert!(!written.contains("HalfCheetah-v5 |"), "a task without cells got rows");
    let out = run(true);
    assert!(out.status.success(), "a freshly rebuilt page failed --check:\n{}", text(&out));

    // One cell's actor evaluated anew: the table is stale until rebuilt, then shows it.
    let path = results.join("paper/sac-Hopper-v5-s0/eval.json");
    let mut eval: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let actor = &mut eval["policies"]["actor"];
    let n = actor["returns"].as_array().unwrap().len();
    actor["returns"] = serde_json::json!(vec![5000.0; n]);
    actor["mean"] = serde_json::json!(5000.0);
    std::fs::write(&path, serde_json::to_string(&eval).unwrap()).unwrap();
    let before = std::fs::read_to_string(&page).unwrap();
    let out = run(true);
    assert_eq!(out.status.code(), Some(1), "a changed cell passed --check:\n{}", text(&out));
    assert!(text(&out).contains("page.md: table2"), "--check did not name the stale table:\n{}", text(&out));
    assert_eq!(std::fs::read_to_string(&page).unwrap(), before, "--check wrote the page");
    assert!(run(false).status.success());
    let [_, _, hi] = spread(&row(&std::fs::read_to_string(&page).unwrap(), "Hopper-v5", "sac")[6]);
    assert_eq!(hi, 5000.0, "the rebuilt table does not show the re-evaluated actor");

    std::fs::write(&page, "<!-- table no-such-table -->\n<!-- /table -->\n").unwrap();
    let out = run(false);
    assert!(!out.status.success());
    assert!(text(&out).contains("'no-such-table'") && text(&out).contains("table2"), "{}", text(&out));
    let _ = std::fs::remove_dir_all(&tmp);
}

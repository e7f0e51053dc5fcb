//! `scripts/results-page.py`: the results page's tables are what its committed cells say. The
//! committed page agrees with `docs/results/`; on a few copied cells a table is rebuilt with
//! the means of their evaluation episodes and the stamp of their provenance, a changed cell
//! makes `--check` name the stale table, a page asking for a table no builder makes is
//! refused by name, and a variant's cell past seed 2 widens the "Beyond the replay" table by
//! that seed.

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

/// The cells of the table row that starts `| first | ...`, without Markdown bold.
fn row_of(page: &str, first: &str) -> Vec<String> {
    let line = page
        .lines()
        .find(|l| l.starts_with(&format!("| {first} |")))
        .unwrap_or_else(|| panic!("no row for {first} in:\n{page}"));
    line.trim_matches('|').split('|').map(|c| c.trim().replace("**", "")).collect()
}

/// The cells of one Table 2 row (`| task | preset | ...`).
fn row(page: &str, task: &str, preset: &str) -> Vec<String> {
    row_of(page, &format!("{task} | {preset}"))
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
            let name = format!("paper/{preset}-Hopper-v5-s{seed}");
            copy_cell(&name, &results.join(&name));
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

/// Copies the small outputs of the committed cell `from` (under docs/results/) to `to`.
fn copy_cell(from: &str, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in ["config.toml", "metrics.jsonl", "eval.json"] {
        std::fs::copy(repo().join("docs/results").join(from).join(f), to.join(f)).unwrap();
    }
}

#[test]
fn a_variant_cell_past_seed_two_widens_the_beyond_replay_table() {
    let tmp = std::env::temp_dir().join(format!("aerl-results-page-seeds-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let results = tmp.join("results");
    let perturbed = "beyond-replay/perturbed/sac-perturbed-Walker2d-v5";
    copy_cell(&format!("{perturbed}-s0"), &results.join(format!("{perturbed}-s0")));
    // Seed 1's cell stands in as seed 3, with seed 2 missing between them.
    copy_cell(&format!("{perturbed}-s1"), &results.join(format!("{perturbed}-s3")));
    copy_cell("paper/sac-Walker2d-v5-s0", &results.join("paper/sac-Walker2d-v5-s0"));
    let page = tmp.join("page.md");
    let rebuild = || {
        std::fs::write(&page, "<!-- table beyond-replay-walker2d -->\n<!-- /table -->\n").unwrap();
        let out = page_script(&["--results".as_ref(), results.as_os_str(), page.as_os_str()]);
        assert!(out.status.success(), "{}", text(&out));
        std::fs::read_to_string(&page).unwrap()
    };
    let row = |page: &str, run: &str| row_of(page, &format!("`{run}`"));
    let actor_mean = |cell: &str| {
        let eval = std::fs::read_to_string(repo().join("docs/results").join(cell).join("eval.json")).unwrap();
        episodes_mean(&serde_json::from_str(&eval).unwrap(), "actor")
    };

    let written = rebuild();
    assert!(
        written.contains("| run | SAC actor, seed 0 / 1 / 2 / 3 | mean (seeds) |"),
        "the header has no seed 3:\n{written}"
    );
    let actors: Vec<String> = row(&written, "sac-perturbed")[1].split(" / ").map(str::to_string).collect();
    assert_eq!(actors.len(), 4, "{actors:?}");
    assert_eq!((actors[1].as_str(), actors[2].as_str()), ("·", "·"), "seeds 1 and 2 have no cell: {actors:?}");
    for (shown_text, cell) in [(&actors[0], format!("{perturbed}-s0")), (&actors[3], format!("{perturbed}-s1"))] {
        let shown: f64 = shown_text.replace('−', "-").parse().unwrap();
        assert!((shown - actor_mean(&cell)).abs() <= 0.051, "{shown_text} against {cell}'s episodes");
    }
    assert!(row(&written, "sac-perturbed")[2].ends_with(" (2)"), "the mean is not over the two cells");
    assert!(row(&written, "sac")[1].ends_with(" / · / · / ·"), "sac's row is not widened with the rest");

    // Without a variant's cell past seed 2 the table keeps its three seeds, whatever else has more.
    std::fs::remove_dir_all(results.join(format!("{perturbed}-s3"))).unwrap();
    copy_cell("paper/sac-Walker2d-v5-s0", &results.join("paper/sac-Walker2d-v5-s4"));
    let written = rebuild();
    assert!(written.contains("| run | SAC actor, seed 0 / 1 / 2 | mean (seeds) |"), "{written}");
    let _ = std::fs::remove_dir_all(&tmp);
}

//! `scripts/results-page.py`: the results pages are their templates rendered over the committed
//! cells. The committed pages agree with `docs/results/` and `docs/templates/`; on a few copied
//! cells a placeholder renders the mean of their evaluation episodes, a changed cell makes
//! `--check` name the stale page, a name no builder makes is refused by name, a cell past the
//! existing seeds shows in the rendered numbers, and no template's own prose holds a number
//! typed by hand (checked here independently of the script's own check).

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

fn actor_mean(results: &Path, cell: &str) -> f64 {
    let eval = std::fs::read_to_string(results.join(cell).join("eval.json")).unwrap();
    episodes_mean(&serde_json::from_str(&eval).unwrap(), "actor")
}

/// Copies the small outputs of the committed cell `from` (under docs/results/) to `to`.
fn copy_cell(from: &str, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for f in ["config.toml", "metrics.jsonl", "eval.json"] {
        std::fs::copy(repo().join("docs/results").join(from).join(f), to.join(f)).unwrap();
    }
}

/// A scratch results folder, templates folder and output folder, with one template `page.md`.
struct Scratch {
    root: PathBuf,
}

impl Scratch {
    fn new(name: &str, template: &str) -> Scratch {
        let root = std::env::temp_dir().join(format!("aerl-results-page-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("templates")).unwrap();
        std::fs::create_dir_all(root.join("out/docs")).unwrap();
        std::fs::create_dir_all(root.join("results")).unwrap();
        let s = Scratch { root };
        s.template(template);
        s
    }

    fn results(&self) -> PathBuf {
        self.root.join("results")
    }

    fn template(&self, text: &str) {
        std::fs::write(self.root.join("templates/page.md"), text).unwrap();
    }

    fn page(&self) -> String {
        std::fs::read_to_string(self.root.join("out/docs/page.md")).unwrap()
    }

    fn run(&self, check: bool) -> Output {
        let mut a: Vec<std::ffi::OsString> = vec![
            "--results".into(),
            self.results().into(),
            "--templates".into(),
            self.root.join("templates").into(),
            "--out".into(),
            self.root.join("out").into(),
        ];
        if check {
            a.push("--check".into());
        }
        page_script(&a.iter().map(|a| a.as_os_str()).collect::<Vec<_>>())
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

/// The number after `label` in a rendered page (the page writes a true minus sign).
fn number_after(page: &str, label: &str) -> f64 {
    let at = page.find(label).unwrap_or_else(|| panic!("no {label:?} in:\n{page}")) + label.len();
    let word: String = page[at..].chars().take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '−').collect();
    word.replace('−', "-").parse().unwrap_or_else(|_| panic!("no number after {label:?} in:\n{page}"))
}

#[test]
fn the_committed_pages_agree_with_their_cells() {
    let out = page_script(&["--check".as_ref()]);
    assert!(out.status.success(), "the results pages differ from docs/results/ and docs/templates/:\n{}", text(&out));
    let page = std::fs::read_to_string(repo().join("docs/results.md")).unwrap();
    assert!(page.starts_with("<!-- Rendered by scripts/results-page.py from docs/templates/results.md"), "{page}");
    assert!(page.lines().count() <= 220, "docs/results.md has {} lines", page.lines().count());
}

const TEMPLATE: &str = "# A page\n\nMean {{g.sac.Hopper.actor.mean}} over {{g.sac.Hopper.actor.nword}} seeds \
({{g.sac.Hopper.actor.seeds}}).\n\n{{t.summary}}\n";

#[test]
fn a_page_is_rendered_from_its_cells_and_a_stale_one_is_named() {
    let s = Scratch::new("stale", TEMPLATE);
    for seed in [0, 1] {
        let name = format!("paper/sac-Hopper-v5-s{seed}");
        copy_cell(&name, &s.results().join(&name));
    }
    let out = s.run(true);
    assert_eq!(out.status.code(), Some(1), "a page not rendered yet passed --check:\n{}", text(&out));
    let out = s.run(false);
    assert!(out.status.success(), "{}", text(&out));
    let page = s.page();
    let want =
        (actor_mean(&s.results(), "paper/sac-Hopper-v5-s0") + actor_mean(&s.results(), "paper/sac-Hopper-v5-s1")) / 2.0;
    let shown = number_after(&page, "Mean ");
    assert!((shown - want).abs() <= 0.51, "the page shows {shown} for the episodes' {want:.2}:\n{page}");
    assert!(page.contains("over two seeds (0 and 1)"), "{page}");
    assert!(page.contains("| Hopper-v5 | `sac` |"), "the summary has no row of the cells:\n{page}");
    assert!(!page.contains("HalfCheetah-v5 |"), "a task without cells got rows:\n{page}");
    let out = s.run(true);
    assert!(out.status.success(), "a freshly rendered page failed --check:\n{}", text(&out));

    // One cell's actor evaluated anew: the page is stale until rendered again, then shows it.
    let path = s.results().join("paper/sac-Hopper-v5-s0/eval.json");
    let mut eval: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let actor = &mut eval["policies"]["actor"];
    let n = actor["returns"].as_array().unwrap().len();
    actor["returns"] = serde_json::json!(vec![5000.0; n]);
    actor["mean"] = serde_json::json!(5000.0);
    std::fs::write(&path, serde_json::to_string(&eval).unwrap()).unwrap();
    let before = s.page();
    let out = s.run(true);
    assert_eq!(out.status.code(), Some(1), "a changed cell passed --check:\n{}", text(&out));
    assert!(text(&out).contains("docs/page.md"), "--check did not name the stale page:\n{}", text(&out));
    assert_eq!(s.page(), before, "--check wrote the page");
    assert!(s.run(false).status.success());
    let want = (5000.0 + actor_mean(&s.results(), "paper/sac-Hopper-v5-s1")) / 2.0;
    assert!((number_after(&s.page(), "Mean ") - want).abs() <= 0.51, "{}", s.page());
}

#[test]
fn a_name_no_builder_makes_is_refused_by_name() {
    let s = Scratch::new("unknown", "Fine.\n\n{{t.no-such-table}}\n");
    copy_cell("paper/sac-Hopper-v5-s0", &s.results().join("paper/sac-Hopper-v5-s0"));
    let out = s.run(false);
    assert!(!out.status.success(), "an unknown table rendered:\n{}", text(&out));
    let said = text(&out);
    assert!(said.contains("page.md:3") && said.contains("'t.no-such-table'") && said.contains("summary"), "{said}");
    s.template("{{g.no-such-group.Hopper.actor.mean}}\n");
    let said = text(&s.run(false));
    assert!(
        said.contains("'g.no-such-group.Hopper.actor.mean'") && said.contains("no group 'no-such-group'"),
        "{said}"
    );
    s.template("{{g.sac.Hopper.actor.no-such-stat}}\n");
    let said = text(&s.run(false));
    assert!(said.contains("no group statistic 'no-such-stat'"), "{said}");
}

#[test]
fn a_cell_past_the_seeds_shows_in_the_numbers() {
    let s = Scratch::new("seeds", TEMPLATE);
    for seed in [0, 1] {
        let name = format!("paper/sac-Hopper-v5-s{seed}");
        copy_cell(&name, &s.results().join(&name));
    }
    assert!(s.run(false).status.success());
    assert!(s.page().contains("over two seeds (0 and 1)"), "{}", s.page());
    // Seed 0's cell stands in as seed 5, past the seeds there are.
    copy_cell("paper/sac-Hopper-v5-s0", &s.results().join("paper/sac-Hopper-v5-s5"));
    let out = s.run(false);
    assert!(out.status.success(), "{}", text(&out));
    let page = s.page();
    assert!(page.contains("over three seeds (0, 1 and 5)"), "the new seed is not counted:\n{page}");
    let (m0, m1) =
        (actor_mean(&s.results(), "paper/sac-Hopper-v5-s0"), actor_mean(&s.results(), "paper/sac-Hopper-v5-s1"));
    let want = (2.0 * m0 + m1) / 3.0;
    assert!((number_after(&page, "Mean ") - want).abs() <= 0.51, "the mean is not over the three cells:\n{page}");
    assert!(page.contains("| 3 (0, 1 and 5) |"), "the summary's seeds column:\n{page}");
}

#[test]
fn a_number_typed_into_a_template_is_refused() {
    let s = Scratch::new("typed", "The actor returns 6342 on {{g.sac.Hopper.actor.nword}} seeds.\n");
    copy_cell("paper/sac-Hopper-v5-s0", &s.results().join("paper/sac-Hopper-v5-s0"));
    let out = s.run(false);
    assert!(!out.status.success(), "a typed number rendered:\n{}", text(&out));
    assert!(text(&out).contains("page.md:1: '6342' is typed by hand"), "{}", text(&out));
    // In code, in a link target or as the name of the paper's table it is no result.
    s.template("Run `--seeds 0,1,2` as in Table 2, see [this](../results/paper/x-s0).\n");
    let out = s.run(false);
    assert!(out.status.success(), "{}", text(&out));
}

/// A template's own prose: its placeholders, code, comments and link targets blanked out.
fn own_prose(template: &str) -> String {
    let mut prose = template.to_string();
    for (open, close) in [("```", "```"), ("<!--", "-->"), ("{{", "}}"), ("`", "`"), ("](", ")")] {
        let mut out = String::new();
        let mut rest = prose.as_str();
        while let Some(at) = rest.find(open) {
            let Some(len) = rest[at + open.len()..].find(close) else { break };
            let end = at + open.len() + len + close.len();
            out.push_str(&rest[..at]);
            out.extend(rest[at..end].chars().map(|c| if c == '\n' { '\n' } else { ' ' }));
            rest = &rest[end..];
        }
        out.push_str(rest);
        prose = out;
    }
    prose
}

#[test]
fn no_committed_template_holds_a_number_typed_by_hand() {
    // Every digit of a rendered page outside code comes from a placeholder: the pages are their
    // templates rendered (the first test), and no template's own prose has a word that starts
    // with a digit, but for the names of the paper's parts (Table 2, Fig. 4, Eq. 13).
    let mut templates = vec![];
    let mut dirs = vec![repo().join("docs/templates")];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                dirs.push(path);
            } else if path.extension().is_some_and(|e| e == "md") {
                templates.push(path);
            }
        }
    }
    assert!(templates.len() >= 7, "the results page, the README's paragraph and the studies: {templates:?}");
    let mut typed = vec![];
    for path in &templates {
        let prose = own_prose(&std::fs::read_to_string(path).unwrap());
        for (n, line) in prose.lines().enumerate() {
            let words: Vec<&str> = line.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_' || c == '.')).collect();
            for (i, word) in words.iter().enumerate() {
                let word = word.trim_matches('.');
                let named = i > 0 && ["Table", "Fig", "Eq"].contains(&words[i - 1].trim_end_matches('.'));
                if word.starts_with(|c: char| c.is_ascii_digit()) && !named {
                    typed.push(format!("{}:{}: {word}", path.display(), n + 1));
                }
            }
        }
    }
    assert!(typed.is_empty(), "numbers typed by hand into templates:\n{}", typed.join("\n"));
}

#!/usr/bin/env python3
"""Rebuilds every table of docs/results.md (and docs/notebook.md) from the committed cells under
docs/results/, and with --figures every figure, so that the page says what its cells say.

Usage: scripts/results-page.py [--check] [--figures] [--results DIR] [PAGE...]

A table stands on its page between `<!-- table NAME -->` and `<!-- /table -->`; this script writes
what lies between from the cells named in NAME's builder below, and stamps it with the code
version and the kind of machine of every cell it read (a cell's provenance.json, written by
scripts/bench/paper.sh, or else its row in DIR/provenance.csv). Prose around a table is the
author's: a number that moves in a table has to be moved in its prose by hand.

--check   write nothing; exit 1 naming each table whose text differs from what the cells give
          (the tests run this, so a cell committed without rebuilding the page fails them).
--figures also redraw the figures (`aerl plot` of the cells; the SB3 signals with
          scripts/sb3-signals.py), which needs the built aerl (scripts/aerl) and the set-up's
          Python ($AERL_PYTHON). The videos need trained policies, which the cells do not keep:
          `aerl eval RUN --video FILE` makes them.
--results the cells' folder (default docs/results next to the pages).
PAGE      the pages to rebuild (default docs/results.md and docs/notebook.md).
"""

import argparse
import csv
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import tomllib

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
TASKS = ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Swimmer-v5"]
SEEDS = [0, 1, 2]
NOT_RUN = "·"  # a cell not run yet, inside a "seed 0 / 1 / 2" list

# The paper's own Table 2 means (its v2 tasks, 1M environment steps, five seeds).
PAPER_TABLE2 = {
    ("HalfCheetah-v5", "aesac"): 11806.6, ("HalfCheetah-v5", "esac"): 9771.0, ("HalfCheetah-v5", "sac"): 10837.6,
    ("Hopper-v5", "aesac"): 3629.5, ("Hopper-v5", "esac"): 3360.9, ("Hopper-v5", "sac"): 3250.0,
    ("Walker2d-v5", "aesac"): 4882.8, ("Walker2d-v5", "esac"): 4408.6, ("Walker2d-v5", "sac"): 4156.6,
    ("Swimmer-v5", "aesac"): 141.9, ("Swimmer-v5", "esac"): 96.0, ("Swimmer-v5", "sac"): 75.5,
}


class Cells:
    """The committed cells under one results folder, read once each."""

    def __init__(self, results):
        self.results = results
        self.cache = {}
        self.used = []
        self.provenance = {}
        path = os.path.join(results, "provenance.csv")
        if os.path.exists(path):
            for row in csv.DictReader(open(path, encoding="utf-8")):
                self.provenance[row["cell"]] = (row["code"], row["machine"])

    def get(self, name):
        """The cell at results/NAME (a run's config, rows and eval.json, or an SB3 result), or None."""
        if name not in self.cache:
            self.cache[name] = self._load(name)
        cell = self.cache[name]
        if cell is not None and name not in self.used:
            self.used.append(name)
        return cell

    def _load(self, name):
        path = os.path.join(self.results, name)
        if not os.path.isdir(path):
            return None
        cell = {"name": name, "path": path}
        if os.path.exists(os.path.join(path, "metrics.jsonl")):
            with open(os.path.join(path, "config.toml"), "rb") as f:
                cell["config"] = tomllib.load(f)
            cell["rows"] = [json.loads(line) for line in open(os.path.join(path, "metrics.jsonl")) if line.strip()]
            if not cell["rows"]:
                sys.exit(f"results-page: {path}/metrics.jsonl holds no rows")
            ev = os.path.join(path, "eval.json")
            cell["policies"] = json.load(open(ev))["policies"] if os.path.exists(ev) else {}
        for extra in ("result.json", "curve.jsonl"):
            p = os.path.join(path, extra)
            if os.path.exists(p):
                key = extra.split(".")[0]
                cell[key] = json.load(open(p)) if extra.endswith(".json") else [json.loads(l) for l in open(p) if l.strip()]
        prov = os.path.join(path, "provenance.json")
        if os.path.exists(prov):
            p = json.load(open(prov))
            cell["provenance"] = (p["code"], short_machine(p["machine"]))
        else:
            cell["provenance"] = self.provenance.get(name, ("unrecorded", "unrecorded"))
        return cell

    def stamp(self):
        """One line naming the code versions and machines of the cells read since the last stamp."""
        groups = {}
        for name in self.used:
            code, machine = self.cache[name]["provenance"]
            groups.setdefault((code, machine), []).append(name)
        self.used = []
        parts = [(f"{code} on {machine}" if machine != "unrecorded" else f"{code}, machine unrecorded" if code != "unrecorded"
                  else "provenance unrecorded") + f": {len(names)}"
                 for (code, machine), names in sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0]))]
        return "<sub>Cells by code and machine: " + "; ".join(parts) + ". Rebuilt by `scripts/results-page.py`.</sub>"


# ---- numbers as the page writes them ----

def num(x, digits=1):
    """x with `digits` decimals and a true minus sign; — for None."""
    if x is None:
        return "—"
    text = f"{x:.{digits}f}"
    if re.fullmatch(r"-0\.?0*", text):
        text = text[1:]
    return text.replace("-", "−")


def signed(x):
    """A difference to whole units with its sign: +23, −942."""
    return f"{'+' if x >= 0 else ''}{num(x, 0)}"


def sig(x):
    """x in two significant figures of scientific notation (1.2e-3)."""
    mantissa, exp = f"{x:.1e}".split("e")
    return f"{mantissa}e{int(exp)}"


def steps(x):
    """An environment-step count: 1.10M, 218k."""
    return f"{x / 1e6:.2f}M" if x >= 1e6 else f"{x / 1e3:.0f}k"


def spread(values, digits=1, bold=False):
    """mean [min, max] of the values present, the mean in bold if asked."""
    values = [v for v in values if v is not None]
    if not values:
        return "—"
    mean = num(statistics.mean(values), digits)
    return f"{f'**{mean}**' if bold else mean} [{num(min(values), digits)}, {num(max(values), digits)}]"


def bold_max(texts, values):
    """The texts, with the largest of the values present in bold."""
    present = [v for v in values if v is not None]
    if not present:
        return texts
    top = max(present)
    return [f"**{t}**" if v == top else t for t, v in zip(texts, values)]


def table(header, rows):
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


# ---- what a cell says ----

def policy(cell, name):
    """The mean return of one of the cell's evaluated policies (actor, mean, best, final), or None.
    A preset without an ES mean writes no mean_policy: its eval.json's `mean` is not a result."""
    if cell is None:
        return None
    if name == "mean" and cell["config"].get("mode", cell["config"].get("preset")) in ("sac", "sac-more-data", "sac-perturbed"):
        return None
    p = cell["policies"].get(name)
    return p["mean"] if p else None


def last(cell, key):
    return cell["rows"][-1].get(key) if cell else None


def kind_counts(cell):
    """How many generations' best individual was RL / crossover / ES, or None before kinds were logged."""
    rows = cell["rows"]
    if "best_kind" not in rows[0]:
        return None
    return [sum(r["best_kind"] == k for r in rows) for k in ("rl", "cx", "es")]


def best_of_kind(cell, kind, generations=10):
    """The mean over the last `generations` rows of the best fitness of individuals of one kind."""
    values = []
    for r in cell["rows"][-generations:]:
        of_kind = [f for f, k in zip(r["fitness"], r.get("kinds", [])) if k == kind]
        if of_kind:
            values.append(max(of_kind))
    return statistics.mean(values) if values else None


def generation_seconds(cell):
    """The median wall seconds between a run's rows: a generation's time (other work on the
    machine shows in it)."""
    rows = cell["rows"]
    gaps = [b["wall_time_s"] - a["wall_time_s"] for a, b in zip(rows, rows[1:])]
    return statistics.median(gaps) if gaps else None


def phase_seconds(cell):
    """The median wall seconds of a generation that made a whole phase (1000 SAC updates)."""
    rows = cell["rows"]
    gaps = [b["wall_time_s"] - a["wall_time_s"] for a, b in zip(rows, rows[1:]) if b["sac_updates"] - a["sac_updates"] == 1000]
    return statistics.median(gaps) if gaps else None


def per_seed(cells, value, digits=1, bold=None):
    """ "v0 / v1 / v2" of value(cell) over the seeds' cells (· where a cell is not run)."""
    texts = [NOT_RUN if c is None else num(value(c), digits) for c in cells]
    if all(t in ("—", NOT_RUN) for t in texts) and "—" in texts:
        return "—"
    if bold is not None:
        texts = [f"**{t}**" if b else t for t, b in zip(texts, bold)]
    return " / ".join(texts)


# ---- the tables ----

BUILDERS = {}


def builder(name):
    def register(fn):
        BUILDERS[name] = fn
        return fn
    return register


@builder("table2")
def table2(cells):
    rows = []
    for task in TASKS:
        block = []
        for preset in ("aesac", "esac", "sac"):
            runs = [cells.get(f"paper/{preset}-{task}-s{s}") for s in SEEDS]
            runs = [r for r in runs if r is not None]
            actor = [policy(r, "actor") for r in runs]
            best = [policy(r, "best") for r in runs]
            if runs:
                block.append((preset, runs, actor, best))
        if not block:
            continue
        top_actor = max(statistics.mean(a) for _, _, a, _ in block)
        top_best = max(statistics.mean(b) for _, _, _, b in block)
        actor_text = [spread(a, bold=statistics.mean(a) == top_actor) for _, _, a, _ in block]
        best_text = [spread(b, bold=statistics.mean(b) == top_best) for _, _, _, b in block]
        for (preset, runs, _, _), a, b in zip(block, actor_text, best_text):
            rows.append([task, preset, len(runs), steps(statistics.mean(last(r, "env_steps") for r in runs)),
                         f"{statistics.mean(last(r, 'sac_updates') for r in runs) / 1000:.0f}k",
                         spread([last(r, "best_fitness") for r in runs]), a,
                         spread([policy(r, "mean") for r in runs]), b, num(PAPER_TABLE2[(task, preset)])])
    sb3 = [cells.get(f"sb3/HalfCheetah-v5-s{s}") for s in SEEDS]
    sb3 = [c["result"] for c in sb3 if c is not None]
    if sb3:
        rows.append(["HalfCheetah-v5", "SB3 SAC (peer)", len(sb3), steps(sb3[0]["steps"]),
                     f"{round(sb3[0].get('sac_updates', sb3[0]['steps'] - 10000) / 1000)}k", "—",
                     spread([r["return"] for r in sb3]), "—", "—", "—"])
    return table(["task", "preset", "seeds", "env steps", "SAC updates", "last-gen best (paper's form)", "SAC actor",
                  "ES mean", "best individual", "paper (mean, 1M steps)"], rows)


def top(matrix, i, j):
    """Whether row i holds the largest value present in column j (one seed) of a table."""
    column = [row[j] for row in matrix if row[j] is not None]
    return matrix[i][j] is not None and matrix[i][j] == max(column)


def seed_rows(cells, rows_spec, with_what=True, seeds=SEEDS):
    """A row per (label, what differs, [seed cells]) of the ablation tables: the actor, its mean,
    the best individual and the ES mean per seed (the cells of `seeds`, in order), the env steps;
    per seed the best actor and best individual in bold."""
    actors = [[policy(c, "actor") for c in spec[2]] for spec in rows_spec]
    bests = [[policy(c, "best") for c in spec[2]] for spec in rows_spec]

    means = [statistics.mean([a for a in row if a is not None]) if any(a is not None for a in row) else None for row in actors]
    mean_text = bold_max([num(m) for m in means], means)
    out = []
    for i, (label, what, runs) in enumerate(rows_spec):
        present = [c for c in runs if c is not None]
        n = len(present)
        row = [label] + ([what] if with_what else [])
        row += [per_seed(runs, lambda c: policy(c, "actor"), bold=[top(actors, i, j) for j in range(len(runs))]),
                f"{mean_text[i]} ({n})",
                per_seed(runs, lambda c: policy(c, "best"), bold=[top(bests, i, j) for j in range(len(runs))]),
                per_seed(runs, lambda c: policy(c, "mean")),
                steps(statistics.mean(last(c, "env_steps") for c in present)) if present else "—"]
        out.append(row)
    seed_list = "seed " + " / ".join(map(str, seeds))
    header = ["run"] + (["what differs from `aesac`"] if with_what else []) + [
        f"SAC actor, {seed_list}", "mean (seeds)", f"best individual, {seed_list}", f"ES mean, {seed_list}",
        "env steps (mean)"]
    return table(header, out)


def ablation_rows(cells, task, baseline_s0, exploration_label):
    def seeds(prefix, preset):
        return [cells.get(f"{prefix}/{preset}-{task}-s{s}") for s in SEEDS]
    aesac = seeds("paper", "aesac")
    if baseline_s0:
        aesac[0] = cells.get(baseline_s0)
    return [
        ("`aesac`", "—", aesac),
        (exploration_label, "the replay holds only SAC's exploration episodes", seeds("ablations/replay-exploration", "aesac")),
        ("`aesac`, `direction=none`", "no policy direction term (Eq. 8)", seeds("ablations/direction-none", "aesac")),
        ("`esac-adaptive`", "ESAC plus the adaptive module (no direction term)", seeds("ablations/presets", "esac-adaptive")),
        ("`esac-l2`", "ESAC plus the L2 direction term (no adaptive module)", seeds("ablations/presets", "esac-l2")),
        ("`esac`", "neither: fixed `N_RL = 4`, AMT, no direction term", seeds("paper", "esac")),
        ("`sac`", "no population", seeds("paper", "sac")),
    ]


@builder("ablations-halfcheetah")
def ablations_halfcheetah(cells):
    # Seed 0's aesac is the ablations' baseline on their own binaries (results/current).
    return seed_rows(cells, ablation_rows(cells, "HalfCheetah-v5", "current/aesac-HalfCheetah-v5-s0",
                                          "`aesac`, `replay_source=exploration`"))


@builder("ablations-walker2d")
def ablations_walker2d(cells):
    return seed_rows(cells, ablation_rows(cells, "Walker2d-v5", None,
                                          "`aesac`, `replay_source=exploration`, `start_steps_at_once=true`"))


BEYOND_REPLAY = [
    ("`sac-more-data`", "beyond-replay/more-data", "sac-more-data"),
    ("`sac-perturbed`", "beyond-replay/perturbed", "sac-perturbed"),
    ("`aesac`, `cem_rl_steps=200`", "beyond-replay/cem-rl", "aesac"),
    ("`aesac`", "paper", "aesac"),
    ("`esac`", "paper", "esac"),
    ("`sac`", "paper", "sac"),
]
# (folder, preset) of the variants themselves, without the peers from the paper grid.
BEYOND_REPLAY_VARIANTS = [(folder, preset) for _, folder, preset in BEYOND_REPLAY if folder.startswith("beyond-replay/")]


def beyond_replay(cells, task):
    """The variants beside aesac, esac and sac on one task, over seeds 0-2 and any further seed
    that one of the variants has a cell of (seeds 3-4 are run where a difference sits inside the
    spread)."""
    def cell(folder, preset, s):
        return cells.get(f"{folder}/{preset}-{task}-s{s}")
    seeds = list(SEEDS)
    while any(cell(folder, preset, seeds[-1] + 1) for folder, preset in BEYOND_REPLAY_VARIANTS):
        seeds.append(seeds[-1] + 1)
    spec = [(label, None, [cell(folder, preset, s) for s in seeds]) for label, folder, preset in BEYOND_REPLAY]
    return seed_rows(cells, spec, with_what=False, seeds=seeds)


@builder("beyond-replay-halfcheetah")
def beyond_replay_halfcheetah(cells):
    return beyond_replay(cells, "HalfCheetah-v5")


@builder("beyond-replay-walker2d")
def beyond_replay_walker2d(cells):
    return beyond_replay(cells, "Walker2d-v5")


@builder("beyond-replay-swimmer")
def beyond_replay_swimmer(cells):
    return beyond_replay(cells, "Swimmer-v5")


def sb3_step_tables(cells, which):
    """The seed files' own tables of scripts/bench.sh sb3-step, by network."""
    out = []
    for seed in (0, 1):
        path = os.path.join(cells.results, "sb3-step", f"seed-{seed}.md")
        cells.used.append(f"sb3-step/seed-{seed}")
        cells.cache.setdefault(f"sb3-step/seed-{seed}", {"provenance": cells.provenance.get(f"sb3-step/seed-{seed}", ("unrecorded", "unrecorded"))})
        text = open(path).read().splitlines()
        rows = [line.split("|")[1:-1] for line in text if line.startswith("| ") and not line.startswith("| |")]
        rows = [[c.strip() for c in r] for r in rows if not r[0].strip().startswith("---")]
        if which == "l2":
            for name, label in (("actor", "actor"), ("critic", "critics"), ("critic_target", "target critics")):
                row = next(r for r in rows if r[0] == name)
                out.append([seed, label] + row[1:])
        else:
            tensors = [r for r in rows if "." in r[0]]
            for prefix, label in (("actor.", "actor"), ("critic.", "critics"), ("critic_target.", "target critics")):
                mine = [r for r in tensors if r[0].startswith(prefix)]
                out.append([seed, label] + [sig(max(float(r[k]) for r in mine)) for k in range(1, 5)])
    return table(["seed", "network", "after 1", "10", "100", "2000"], out)


@builder("sb3-step-l2")
def sb3_step_l2(cells):
    return sb3_step_tables(cells, "l2")


@builder("sb3-step-tensors")
def sb3_step_tensors(cells):
    return sb3_step_tables(cells, "tensors")


def sb3_return(cell):
    return None if cell is None else cell["result"]["return"]


@builder("sb3-halfcheetah")
def sb3_halfcheetah(cells):
    rows = []
    for seed in range(5):
        ours = policy(cells.get(f"paper/sac-HalfCheetah-v5-s{seed}"), "actor")
        sb3 = sb3_return(cells.get(f"sb3/HalfCheetah-v5-s{seed}"))
        if ours is None and sb3 is None:
            continue
        gap = "" if ours is None or sb3 is None else signed(ours - sb3)
        rows.append([seed, num(ours) if ours is not None else "not run yet", num(sb3) if sb3 is not None else "not run yet", gap])
    return table(["seed", "our `sac`", "SB3's SAC", "ours − SB3"], rows)


@builder("sb3-other-tasks")
def sb3_other_tasks(cells):
    rows = []
    for task in ("Hopper-v5", "Walker2d-v5"):
        for seed in range(5):
            sb3 = cells.get(f"sb3/{task}-s{seed}")
            if sb3 is None:
                continue
            ours = policy(cells.get(f"paper/sac-{task}-s{seed}"), "actor")
            r = sb3["result"]
            rows.append([task, seed, num(ours), f"{num(r['return'])} (sd {num(r['sd'])})",
                         signed(ours - r["return"])])
    return table(["task", "seed", "our `sac`", "SB3's SAC", "ours − SB3"], rows)


@builder("sb3-order")
def sb3_order(cells):
    """SB3 in our order (`sb3-cells --order episode`) beside SB3 in its own and our `sac`: final
    actor, then the late curve's mean ("not run yet" where SB3's own order has no cell)."""
    rows = []
    folder = os.path.join(cells.results, "sb3-episode")
    for name in os.listdir(folder) if os.path.isdir(folder) else []:
        episode = cells.get(f"sb3-episode/{name}")
        if episode is None or "result" not in episode:
            continue
        task, seed = episode["result"]["task"], episode["result"]["seed"]
        ours, step = cells.get(f"paper/sac-{task}-s{seed}"), cells.get(f"sb3/{task}-s{seed}")
        rows.append([task, seed, final_and_late(ours, policy(ours, "actor")), final_and_late(step, sb3_return(step)),
                     final_and_late(episode, sb3_return(episode))])
    rows.sort(key=lambda r: (r[0], r[1]))
    return table(["task", "seed", "our `sac`", "SB3's SAC, its order", "SB3's SAC, our order (`--order episode`)"], rows)


@builder("sb3-late-curve")
def sb3_late_curve(cells):
    """The learning curves' evaluation episodes over the last 30k of the 109k env steps: ours one
    deterministic episode a generation, SB3's one every 1000 steps."""
    rows = []
    for task in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"):
        for seed in range(5):
            sb3 = cells.get(f"sb3/{task}-s{seed}")
            if sb3 is None or "curve" not in sb3:
                continue
            mine, theirs = late_curve(cells.get(f"paper/sac-{task}-s{seed}")), late_curve(sb3)
            rows.append([task, seed, f"{num(statistics.mean(mine), 0)} ({len(mine)})", f"{num(statistics.mean(theirs), 0)} ({len(theirs)})",
                         signed(statistics.mean(mine) - statistics.mean(theirs))])
    return table(["task", "seed", "our `sac` (episodes)", "SB3's SAC (episodes)", "ours − SB3"], rows)


def late_curve(cell):
    """The actor's evaluation returns over the last 30k of the 109k training env steps."""
    return [r for s, _, r in actor_curve(cell) if 79000 <= s <= 109000]


def final_and_late(cell, final):
    """`final / late-curve mean` of a cell ("—" for a cell without a curve), or "not run yet"."""
    if cell is None:
        return "not run yet"
    late = late_curve(cell) if "curve" in cell or "rows" in cell else []
    return f"{num(final)} / {num(statistics.mean(late), 0) if late else '—'}"


@builder("ours-in-sb3")
def ours_in_sb3(cells):
    """Our update inside SB3's loop (`sb3-cells --learner ours`) beside SB3's own update in the
    same loop and order and beside our `sac`: final actor, then the late curve's mean."""
    rows = []
    for order, suffix in (("SB3's (`step`)", ""), ("ours (`episode`)", "-episode")):
        folder = os.path.join(cells.results, f"ours-in-sb3{suffix}")
        for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
            hybrid = cells.get(f"ours-in-sb3{suffix}/{name}")
            if hybrid is None or "result" not in hybrid:
                continue
            task, seed = hybrid["result"]["task"], hybrid["result"]["seed"]
            sb3 = cells.get(f"sb3{suffix}/{task}-s{seed}")
            ours = cells.get(f"paper/sac-{task}-s{seed}")
            rows.append([task, seed, order, final_and_late(ours, policy(ours, "actor")),
                         final_and_late(sb3, sb3_return(sb3)), final_and_late(hybrid, sb3_return(hybrid))])
    return table(["task", "seed", "order", "our `sac`", "SB3's update in SB3's loop", "our update in SB3's loop"], rows)


@builder("sb3-signals")
def sb3_signals(cells):
    rows = []
    for task in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"):
        ours, sb3 = cells.get(f"paper/sac-{task}-s0"), cells.get(f"sb3/{task}-s0")
        if ours is None or sb3 is None:
            continue
        for k in (1, 10, 20, 50, 90):
            at = k * 1000
            mine = min(ours["rows"], key=lambda r: abs(r["sac_updates"] - at))
            theirs = min((r for r in sb3["curve"] if r.get("critic_loss") is not None), key=lambda r: abs(r["sac_updates"] - at))
            rows.append([task, f"{k}k", f"{mine['alpha']:.3f} / {theirs['alpha']:.3f}",
                         f"{num(mine['critic_loss'])} / {num(theirs['critic_loss'])}",
                         f"{num(mine['actor_loss'])} / {num(theirs['actor_loss'])}"])
    return table(["task", "updates", "alpha", "critic loss", "actor loss"], rows)


@builder("squash-epsilon")
def squash_epsilon(cells):
    exact = [policy(cells.get(f"paper/sac-HalfCheetah-v5-s{s}"), "actor") for s in SEEDS]
    squash = [policy(cells.get(f"sac-squash-epsilon/sac-HalfCheetah-v5-s{s}"), "actor") for s in SEEDS]
    sb3 = [sb3_return(cells.get(f"sb3/HalfCheetah-v5-s{s}")) for s in SEEDS]
    rows = [[s, num(e), num(q), num(b)] for s, e, q, b in zip(SEEDS, exact, squash, sb3)]
    rows.append(["mean", num(statistics.mean(exact)), num(statistics.mean(squash)), num(statistics.mean(sb3))])
    return table(["seed", "our `sac`, exact `log(1 - tanh(u)^2)`", "our `sac`, `squash_epsilon=1e-6`", "SB3's SAC"], rows)


def actor_curve(cell):
    """[(training env steps, wall seconds, return)] of a run's actor evaluations or an SB3 curve."""
    if "curve" in cell:
        return [(r["env_steps"], r["wall_time_s"], r["return"]) for r in cell["curve"]]
    # sac: a generation's one episode is the actor's evaluation; the others evaluate it apart.
    key = "best_fitness" if cell["config"]["preset"] == "sac" else "actor_return"
    return [(r["env_steps"] - r.get("eval_steps", 0), r["wall_time_s"], r[key]) for r in cell["rows"] if r.get(key) is not None]


@builder("time-to-return")
def time_to_return(cells):
    runs = [("`aesac` actor, seed 0", "current/aesac-HalfCheetah-v5-s0"), ("`sac`, seed 0", "current/sac-HalfCheetah-v5-s0"),
            ("SB3's SAC, seed 1", "sb3/HalfCheetah-v5-s1"), ("SB3's SAC, seed 2", "sb3/HalfCheetah-v5-s2")]
    rows = []
    for label, name in runs:
        cell = cells.get(name)
        if cell is None:
            continue
        row = [label]
        for threshold in (3000, 5000):
            hit = next(((s, w) for s, w, r in actor_curve(cell) if r >= threshold), None)
            row += [f"{hit[1]:.0f} s", f"{hit[0] / 1000:.0f}k"] if hit else ["never", "never"]
        rows.append(row)
    return table(["run", "to 3000: wall time", "training env steps", "to 5000: wall time", "training env steps"], rows)


@builder("returns-by-updates")
def returns_by_updates(cells):
    rows = []
    for preset in ("aesac", "esac", "sac"):
        runs = [cells.get(f"paper/{preset}-HalfCheetah-v5-s{s}") for s in SEEDS]
        row = [preset]
        for k in (25, 50, 75, 100):
            values = []
            for r in runs:
                hit = next((x for x in r["rows"] if x["sac_updates"] >= k * 1000), r["rows"][-1])
                values.append(num(hit["best_fitness"], 0))
            row.append(" / ".join(values))
        rows.append(row)
    return table(["updates", "25k", "50k", "75k", "100k"], rows)


@builder("cost")
def cost(cells):
    rows = []
    for preset in ("aesac", "esac", "sac"):
        runs = [cells.get(f"paper/{preset}-HalfCheetah-v5-s{s}") for s in SEEDS]
        rows.append([preset, len(runs[0]["rows"]), " / ".join(f"{last(r, 'wall_time_s'):.0f} s" for r in runs),
                     " / ".join(num(generation_seconds(r), 2) for r in runs),
                     steps(statistics.mean(last(r, "env_steps") for r in runs)),
                     f"{statistics.mean(last(r, 'sac_updates') for r in runs) / 1000:.0f}k"])
    return table(["HalfCheetah-v5", "generations", "wall time, seed 0 / 1 / 2", "s / generation (median), seed 0 / 1 / 2",
                  "env steps", "SAC updates"], rows)


def kinds_text(runs, fn):
    return ", ".join("—" if v is None else fn(v) for v in runs)


@builder("population-size")
def population_size(cells):
    sizes = [("10 (4)", ["current/aesac-HalfCheetah-v5-s0", "paper/aesac-HalfCheetah-v5-s1", "paper/aesac-HalfCheetah-v5-s2"]),
             ("40 (16)", [f"population/n_all-40/aesac-HalfCheetah-v5-s{s}" for s in SEEDS]),
             ("80 (32)", [f"population/n_all-80/aesac-HalfCheetah-v5-s{s}" for s in SEEDS])]
    spec = [(label, None, [cells.get(n) for n in names]) for label, names in sizes]
    lines = seed_rows(cells, spec, with_what=False)
    header, rule, body = lines[0], lines[1], lines[2:]
    header = header.replace("| run |", "| `n_all` (`n_rl`) |").rstrip(" |")
    header += " | best is RL / crossover / ES, seed 0 / 1 / 2 | last 10 generations' best crossover / ES child, seed 0 / 1 / 2 |"
    out = [header, rule + "---|---|"]
    for (label, _, runs), line in zip(spec, body):
        counts = kinds_text([kind_counts(r) for r in runs], lambda c: " / ".join(map(str, c)))
        children = kinds_text([r if "kinds" in r["rows"][0] else None for r in runs],
                              lambda r: f"{num(best_of_kind(r, 'cx'), 0)} / {num(best_of_kind(r, 'es'), 0)}")
        out.append(line + f" {counts} | {children} |")
    return out


@builder("generation-seconds")
def generation_seconds_by_size(cells):
    runs = [("`sac`, 1000 updates (`aerl train --preset sac --seed 1 --generations 40 --local-workers 1`)", ["population/sac-timing/sac-HalfCheetah-v5-s1"]),
            ("`aesac`, `n_all=10` (the `direction=none` cell, seed 2)", ["ablations/direction-none/aesac-HalfCheetah-v5-s2"]),
            ("`aesac`, `n_all=40`, seed 1", ["population/n_all-40/aesac-HalfCheetah-v5-s1"]),
            ("`aesac`, `n_all=80`, seeds 0 / 1", [f"population/n_all-80/aesac-HalfCheetah-v5-s{s}" for s in (0, 1)]),
            ("`aesac`, `n_all=10`, seed 2 (`aerl train --preset aesac --seed 2 --generations 20 --local-workers 1`)", ["population/aesac-timing/aesac-HalfCheetah-v5-s2"]),
            ("`aesac`, `n_all=40`, seed 2", ["population/n_all-40/aesac-HalfCheetah-v5-s2"]),
            ("`aesac`, `n_all=80`, seed 2", ["population/n_all-80/aesac-HalfCheetah-v5-s2"])]
    rows = []
    for label, names in runs:
        got = [cells.get(n) for n in names]
        if any(c is None for c in got):
            continue
        machine = " / ".join(sorted({c["provenance"][1] for c in got}))
        rows.append([label, machine, " / ".join(num(phase_seconds(c), 2) for c in got),
                     " / ".join(f"{100 * last(c, 'worker_busy_s') / last(c, 'wall_time_s'):.0f}%" for c in got)])
    return table(["run", "machine", "s / generation of 1000 updates (median)", "worker busy"], rows)


@builder("crossover-partner")
def crossover_partner(cells):
    spec = [("the ES mean (the paper's)", ["current/aesac-HalfCheetah-v5-s0", "paper/aesac-HalfCheetah-v5-s1"]),
            ("the next elite", [f"population/crossover-elite/aesac-HalfCheetah-v5-s{s}" for s in (0, 1)])]
    groups = [(label, [cells.get(n) for n in names]) for label, names in spec]
    actors = [[policy(c, "actor") for c in runs] for _, runs in groups]
    bests = [[policy(c, "best") for c in runs] for _, runs in groups]
    cx = [[best_of_kind(c, "cx") if "kinds" in c["rows"][0] else None for c in runs] for _, runs in groups]
    popmean = [[statistics.mean(r["mean_fitness"] for r in c["rows"][-10:]) for c in runs] for _, runs in groups]

    def seedwise(matrix, digits=1):
        return [" / ".join(f"**{num(v, digits)}**" if top(matrix, i, j) else num(v, digits) for j, v in enumerate(row))
                for i, row in enumerate(matrix)]

    a, b, c, p = seedwise(actors), seedwise(bests), seedwise(cx, 0), seedwise(popmean, 0)
    rows = []
    for i, (label, runs) in enumerate(groups):
        counts = kinds_text([kind_counts(r) for r in runs], lambda k: " / ".join(map(str, k)))
        rows.append([label, a[i], b[i], " / ".join(num(policy(r, "mean")) for r in runs), counts, c[i].replace(" / —", ", —"), p[i]])
    return table(["crossover partner", "SAC actor, seed 0 / 1", "best individual, seed 0 / 1", "ES mean, seed 0 / 1",
                  "best is RL / crossover / ES, seed 0 / 1", "last 10 generations' best crossover child, seed 0 / 1",
                  "population's mean fitness, last 10 generations, seed 0 / 1"], rows)


@builder("fitness-by-kind")
def fitness_by_kind(cells):
    rows = []
    names = [(f"{p} {t} s{s}", f"paper/{p}-{t}-s{s}") for t in ("Hopper-v5", "Walker2d-v5", "Swimmer-v5") for p in ("aesac", "esac") for s in SEEDS]
    names.append(("aesac HalfCheetah-v5 (`results/current`)", "current/aesac-HalfCheetah-v5-s0"))
    for label, name in names:
        cell = cells.get(name)
        if cell is None or "kinds" not in cell["rows"][0]:
            continue
        counts = kind_counts(cell)
        n = len(cell["rows"])
        means = [r["mean_return"] for r in cell["rows"] if r.get("mean_return") is not None]
        share = cell["rows"][-1]
        replay = [share.get(k, 0.0) for k in ("replay_exploration", "replay_rl", "replay_es", "replay_cx")]
        rows.append([label, " / ".join(map(str, counts)) + ("" if n == 100 else f" (of {n})"),
                     " / ".join(num(best_of_kind(cell, k), 0) for k in ("rl", "cx", "es")),
                     f"{num(means[0], 0)} / {num(means[-1], 0)}" if means else "—",
                     " / ".join(f"{100 * v:.0f}%" for v in replay)])
    return table(["run", "best is RL / crossover / ES (generations of 100)", "last 10 generations' best, RL / crossover / ES",
                  "ES mean, first / last", "replay: exploration / RL / ES / crossover"], rows)


@builder("fix-before-after")
def fix_before_after(cells):
    rows = []
    for label, name in (("before the fixes", "fix-before-after/before"), ("after the fixes", "fix-before-after/after")):
        c = cells.get(name)
        p = c["policies"]
        actor = p.get("actor")
        rows.append([label, f"{last(c, 'sac_updates'):,}", steps(last(c, "env_steps")),
                     f"{num(p['mean']['mean'], 2)} (sd {num(p['mean']['sd'], 2)})", num(p["best"]["mean"]), num(last(c, "best_fitness")),
                     f"{num(actor['mean'])} (sd {num(actor['sd'], 0)})" if actor else "(not written then)"])
    return table(["", "SAC updates", "env steps", "ES mean (10 episodes)", "best individual", "last-gen best", "SAC actor"], rows)


def short_machine(model):
    """A CPU's model name as the stamps write it: "Intel(R) Xeon(R) Processor @ 2.00GHz (2 cores)"
    is "Intel Xeon (2 cores)", the kind of machine and not its marketing."""
    model = re.sub(r"\((R|TM)\)|\b(CPU|Processor)\b|@ *[0-9.]+ *GHz", "", model)
    return re.sub(r"\s+", " ", model).replace("( ", "(").strip()


# ---- the figures ----

# (cells, what `aerl plot` draws of them, where each goes under docs/figures)
FIGURES = [
    ([f"paper/{p}-{t}-s{s}" for p in ("aesac", "esac", "sac") for t in TASKS for s in SEEDS],
     ["return_vs_steps", "return_vs_updates", "return_vs_time", "population", "adaptive"], "paper"),
    ([f"paper/{p}-{t}-s{s}" for p in ("aesac", "esac") for t in ("Hopper-v5", "Walker2d-v5", "Swimmer-v5") for s in SEEDS],
     ["kinds"], "paper"),
] + [([f"population/n_all-{n}/aesac-HalfCheetah-v5-s{s}" for s in SEEDS], ["kinds"], f"population/n_all-{n}") for n in (40, 80)]


def draw_figures(cells, figures):
    """Redraws the figures from the cells: aerl plot into a scratch folder, the wanted files copied."""
    results = cells.results
    aerl = os.path.join(ROOT, "scripts", "aerl")
    python = os.environ.get("AERL_PYTHON", sys.executable)
    jobs = list(FIGURES)
    for variant_folder, _ in BEYOND_REPLAY_VARIANTS:
        variant = os.path.basename(variant_folder)
        folder = os.path.join(results, variant_folder)
        if not os.path.isdir(folder):
            continue
        for task in TASKS:
            names = sorted(f"{variant_folder}/{d}" for d in os.listdir(folder) if f"-{task}-s" in d)
            jobs.append((names, [("kinds", f"{variant}-{task}-kinds")], "beyond-replay"))
    for names, wanted, dest in jobs:
        runs = [os.path.join(results, n) for n in names if os.path.isdir(os.path.join(results, n))]
        if not runs:
            continue
        with tempfile.TemporaryDirectory() as scratch:
            subprocess.run([aerl, "plot", *runs, "--out", scratch], check=True, stdout=subprocess.DEVNULL)
            os.makedirs(os.path.join(figures, dest), exist_ok=True)
            for w in wanted:
                src, dst = w if isinstance(w, tuple) else (w, w)
                for ext in ("png", "svg"):
                    made = os.path.join(scratch, f"{src}.{ext}")
                    target = os.path.join(figures, dest, f"{dst}.{ext}")
                    if os.path.exists(made) and (ext == "png" or os.path.exists(target)):
                        shutil.copyfile(made, target)
    for task in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"):
        seeds = [s for s in range(5) if logs_signals(cells.get(f"sb3/{task}-s{s}"))][:3]
        if seeds:
            subprocess.run([python, os.path.join(ROOT, "scripts", "sb3-signals.py"), os.path.join(figures, "sb3", f"{task}.png"),
                            task, *map(str, seeds)], check=True)


def logs_signals(cell):
    """Whether an SB3 cell's curve logs its learning signals (the earliest cells kept returns only)."""
    return cell is not None and any("alpha" in row for row in cell.get("curve", []))


# ---- the pages ----

BLOCK = re.compile(r"(<!-- table ([a-z0-9-]+) -->\n)(.*?)(<!-- /table -->)", re.S)


def rebuild(text, cells):
    """The page's text with every table block rebuilt; the names of the blocks that changed."""
    changed = []

    def one(match):
        name = match.group(2)
        if name not in BUILDERS:
            sys.exit(f"results-page: the page names a table '{name}' that no builder makes (known: {', '.join(sorted(BUILDERS))})")
        cells.used = []
        body = "\n".join(BUILDERS[name](cells)) + "\n\n" + cells.stamp() + "\n"
        if body != match.group(3):
            changed.append(name)
        return match.group(1) + body + match.group(4)

    return BLOCK.sub(one, text), changed


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]))
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a table differs from its cells")
    ap.add_argument("--figures", action="store_true", help="also redraw the figures (needs the built aerl)")
    ap.add_argument("--results", default=os.path.join(ROOT, "docs", "results"), help="the cells' folder")
    ap.add_argument("pages", nargs="*", help="pages to rebuild (default docs/results.md docs/notebook.md)")
    args = ap.parse_args()
    pages = args.pages or [os.path.relpath(os.path.join(ROOT, "docs", p)) for p in ("results.md", "notebook.md")]
    if not os.path.isdir(args.results):
        sys.exit(f"results-page: no results folder {args.results} (give --results DIR)")
    cells = Cells(args.results)
    stale = []
    for page in pages:
        if not os.path.exists(page):
            sys.exit(f"results-page: no page {page}")
        text = open(page, encoding="utf-8").read()
        new, changed = rebuild(text, cells)
        stale += [f"{page}: {name}" for name in changed]
        if not args.check and new != text:
            open(page, "w", encoding="utf-8").write(new)
    if args.figures and not args.check:
        try:
            draw_figures(cells, os.path.join(os.path.dirname(pages[0]), "figures"))
        except subprocess.CalledProcessError as e:
            sys.exit(f"results-page: the tables are rebuilt, but drawing a figure failed ({' '.join(os.path.basename(str(a)) for a in e.cmd[:2])}, "
                     f"exit status {e.returncode}; its message is above)")
    if args.check and stale:
        print("results-page: these tables differ from what their cells give (run scripts/results-page.py):", file=sys.stderr)
        for s in stale:
            print(f"  {s}", file=sys.stderr)
        sys.exit(1)
    for s in stale:
        print(f"rebuilt {s}")


if __name__ == "__main__":
    main()

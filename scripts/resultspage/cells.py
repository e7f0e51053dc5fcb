"""The committed cells: one folder per run under docs/results/, read once each.

A run cell holds config.toml, metrics.jsonl (one row a generation) and eval.json (each policy
over fresh episodes); an SB3 cell holds result.json and curve.jsonl. Provenance is a cell's
provenance.json or its row in provenance.csv."""

import csv
import json
import os
import re
import statistics
import sys
import tomllib

TASKS = ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Swimmer-v5"]
# Presets without an ES mean write an eval.json `mean` that is not a result.
NO_ES_MEAN = ("sac", "sac-more-data", "sac-perturbed")
LATE_WINDOW = (79000, 109000)  # the last 30k of the SAC-vs-SB3 runs' 109k training env steps


def fail(message):
    """Stops the builder with a message that names what is wrong."""
    sys.exit(f"results-page: {message}")


def short_machine(model):
    """A CPU's model name by kind: "Intel(R) Xeon(R) Processor @ 2.00GHz (2 cores)" is
    "Intel Xeon (2 cores)"."""
    model = re.sub(r"\((R|TM)\)|\b(CPU|Processor)\b|@ *[0-9.]+ *GHz", "", model)
    return re.sub(r"\s+", " ", model).replace("( ", "(").strip()


class Cells:
    """The cells under one results folder; `used` collects the names read since it was cleared."""

    def __init__(self, results):
        self.results = results
        self.cache = {}
        self.used = []
        self.provenance = {}
        path = os.path.join(results, "provenance.csv")
        if os.path.exists(path):
            with open(path, encoding="utf-8") as f:
                for row in csv.DictReader(f):
                    self.provenance[row["cell"]] = (row["code"], row["machine"])

    def get(self, name):
        """The cell at results/NAME, or None where it is not committed (not run yet)."""
        if name not in self.cache:
            self.cache[name] = self._load(name)
        cell = self.cache[name]
        if cell is not None and name not in self.used:
            self.used.append(name)
        return cell

    def listing(self, folder):
        """The names of the entries of results/FOLDER ([] where there is none)."""
        path = os.path.join(self.results, folder)
        return sorted(os.listdir(path)) if os.path.isdir(path) else []

    def seeds(self, folder, prefix):
        """The seeds N of the cells results/FOLDER/PREFIXsN, in order."""
        found = []
        for name in self.listing(folder):
            m = re.fullmatch(re.escape(prefix) + r"s(\d+)", name)
            if m and os.path.isdir(os.path.join(self.results, folder, name)):
                found.append(int(m.group(1)))
        return sorted(found)

    def _load(self, name):
        path = os.path.join(self.results, name)
        if not os.path.isdir(path):
            return None
        cell = {"name": name, "path": path}
        try:
            if os.path.exists(os.path.join(path, "metrics.jsonl")):
                with open(os.path.join(path, "config.toml"), "rb") as f:
                    cell["config"] = tomllib.load(f)
                cell["rows"] = read_lines(os.path.join(path, "metrics.jsonl"))
                if not cell["rows"]:
                    fail(f"{path}/metrics.jsonl holds no rows")
                ev = os.path.join(path, "eval.json")
                cell["policies"] = read_json(ev)["policies"] if os.path.exists(ev) else {}
            if os.path.exists(os.path.join(path, "result.json")):
                cell["result"] = read_json(os.path.join(path, "result.json"))
            if os.path.exists(os.path.join(path, "curve.jsonl")):
                cell["curve"] = read_lines(os.path.join(path, "curve.jsonl"))
        except (ValueError, KeyError, tomllib.TOMLDecodeError) as e:
            fail(f"the cell {name} cannot be read ({type(e).__name__}: {e})")
        prov = os.path.join(path, "provenance.json")
        if os.path.exists(prov):
            p = read_json(prov)
            cell["provenance"] = (p["code"], short_machine(p["machine"]))
        else:
            cell["provenance"] = self.provenance.get(name, ("unrecorded", "unrecorded"))
        return cell


def read_json(path):
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def read_lines(path):
    with open(path, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


# ---- what a cell says ----

def policy(cell, name):
    """The mean return of one evaluated policy (actor, mean, best, final) of a run cell, or None."""
    if cell is None or "policies" not in cell:
        return None
    if name == "mean" and cell["config"].get("mode", cell["config"].get("preset")) in NO_ES_MEAN:
        return None
    p = cell["policies"].get(name)
    return p["mean"] if p else None


def final_return(cell):
    """The final SAC actor's mean return over its fresh episodes: a run's eval.json actor, an SB3
    cell's result."""
    if cell is None:
        return None
    if "result" in cell:
        return cell["result"]["return"]
    return policy(cell, "actor")


def last(cell, key):
    return cell["rows"][-1].get(key) if cell else None


def training_steps(cell):
    """Environment steps of training (evaluation episodes not counted)."""
    if "result" in cell:
        return cell["result"]["steps"]
    return last(cell, "env_steps") - (last(cell, "eval_steps") or 0)


def sac_updates(cell):
    if "result" in cell:
        return cell["result"].get("sac_updates", cell["result"]["steps"] - 10000)
    return last(cell, "sac_updates")


def actor_curve(cell):
    """[(training env steps, SAC updates, wall seconds, return)] of a run's actor evaluations or
    an SB3 curve. A `sac` generation's one episode is its actor's evaluation."""
    if "curve" in cell:
        return [(r["env_steps"], r.get("sac_updates"), r["wall_time_s"], r["return"]) for r in cell["curve"]]
    if "rows" not in cell:
        return []
    key = "best_fitness" if cell["config"]["preset"] == "sac" else "actor_return"
    return [(r["env_steps"] - r.get("eval_steps", 0), r["sac_updates"], r["wall_time_s"], r[key])
            for r in cell["rows"] if r.get(key) is not None]


def late_curve(cell):
    """The mean of the actor's evaluation returns over the late window of training env steps."""
    if cell is None:
        return None
    lo, hi = LATE_WINDOW
    values = [r for s, _, _, r in actor_curve(cell) if lo <= s <= hi]
    return statistics.mean(values) if values else None


def kind_counts(cell):
    """How many generations' best individual was RL / crossover / ES, or None before kinds were logged."""
    rows = cell["rows"]
    if "best_kind" not in rows[0]:
        return None
    return [sum(r["best_kind"] == k for r in rows) for k in ("rl", "cx", "es")]


def best_of_kind(cell, kind, generations=10):
    """The mean over the last generations of the best fitness of the individuals of one kind."""
    values = []
    for r in cell["rows"][-generations:]:
        of_kind = [f for f, k in zip(r["fitness"], r.get("kinds", [])) if k == kind]
        if of_kind:
            values.append(max(of_kind))
    return statistics.mean(values) if values else None


def generation_seconds(cell):
    """The median wall seconds between a run's rows (other work on the machine shows in it)."""
    rows = cell["rows"]
    gaps = [b["wall_time_s"] - a["wall_time_s"] for a, b in zip(rows, rows[1:])]
    return statistics.median(gaps) if gaps else None


def phase_seconds(cell):
    """The median wall seconds of a generation that made a whole phase (1000 SAC updates)."""
    rows = cell["rows"]
    gaps = [b["wall_time_s"] - a["wall_time_s"] for a, b in zip(rows, rows[1:])
            if b["sac_updates"] - a["sac_updates"] == 1000]
    return statistics.median(gaps) if gaps else None


def config_difference(a, b, ignore=("preset", "seed", "env")):
    """The config keys whose values differ between two run cells, sorted."""
    ca, cb = a["config"], b["config"]
    return sorted(k for k in set(ca) | set(cb) if k not in ignore and ca.get(k) != cb.get(k))

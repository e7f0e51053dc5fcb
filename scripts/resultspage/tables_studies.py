"""The studies' tables: the ablations (with the decay attribution), beyond the replay, the
population's size and crossover partner, fitness by kind, and the notebook's tables."""

import statistics

from . import fmt
from .cells import best_of_kind, config_difference, kind_counts, last, phase_seconds, policy, training_steps
from .groups import cell_names
from .registry import table


def top(matrix, i, j):
    """Whether row i holds the largest value present in column j (one seed) of a table."""
    column = [row[j] for row in matrix if j < len(row) and row[j] is not None]
    return matrix[i][j] is not None and matrix[i][j] == max(column)


def per_seed(runs, value, digits, bold=None):
    """'v0 / v1 / v2' of value(cell) over the seeds' cells (· where a cell is not run yet)."""
    texts = [fmt.NOT_RUN if c is None else fmt.num(value(c), digits) for c in runs]
    if all(t in ("—", fmt.NOT_RUN) for t in texts) and "—" in texts:
        return "—"
    if bold is not None:
        texts = [f"**{t}**" if b else t for t, b in zip(texts, bold)]
    return " / ".join(texts)


def seed_rows(spec, seeds, digits, with_what=True, first="run"):
    """A row per (label, what differs, [cell per seed]): the actor per seed and its mean, the best
    individual and the ES mean per seed, the env steps; per seed the best actor and best
    individual in bold."""
    actors = [[policy(c, "actor") for c in runs] for _, _, runs in spec]
    bests = [[policy(c, "best") for c in runs] for _, _, runs in spec]
    means = [statistics.mean([a for a in row if a is not None]) if any(a is not None for a in row) else None for row in actors]
    mean_text = fmt.bold_max([fmt.num(m, digits) for m in means], means)
    out = []
    for i, (label, what, runs) in enumerate(spec):
        present = [c for c in runs if c is not None]
        row = [label] + ([what] if with_what else [])
        row += [per_seed(runs, lambda c: policy(c, "actor"), digits, [top(actors, i, j) for j in range(len(runs))]),
                f"{mean_text[i]} ({len(present)})",
                per_seed(runs, lambda c: policy(c, "best"), digits, [top(bests, i, j) for j in range(len(runs))]),
                per_seed(runs, lambda c: policy(c, "mean"), digits),
                fmt.steps(statistics.mean(training_steps(c) for c in present)) if present else "—"]
        out.append(row)
    seed_text = "seed " + " / ".join(map(str, seeds))
    header = [first] + (["what differs from `aesac`"] if with_what else []) + [
        f"SAC actor, {seed_text}", "mean (seeds)", f"best individual, {seed_text}", f"ES mean, {seed_text}",
        "env steps (training, mean)"]
    return fmt.table(header, out)


def seeds_of(cells, aliases, task, at_least=3):
    """Seeds 0.. up to the last seed any of the groups has, and at least `at_least` of them."""
    top_seed = max([at_least - 1] + [s for a in aliases for s in cell_names(cells, a, task)])
    return list(range(top_seed + 1))


def group_cells(cells, alias, task, seeds):
    names = cell_names(cells, alias, task)
    return [cells.get(names[s]) if s in names else None for s in seeds]


ABLATIONS = [
    ("aesac-abl", "`aesac`", "—"),
    ("replay-exploration", "`aesac`, `replay_source=exploration`", "the replay holds only SAC's exploration episodes"),
    ("direction-none", "`aesac`, `direction=none`", "no policy direction term (Eq. 8)"),
    ("esac-adaptive", "`esac-adaptive`", "ESAC plus the adaptive module (no direction term)"),
    ("esac-l2", "`esac-l2`", "ESAC plus the L2 direction term (no adaptive module)"),
    ("esac-decay", "`esac`, `mutation_schedule=decay`", "ESAC with the paper's decay of lambda (Eq. 13) for AMT"),
    ("esac", "`esac`", "neither: fixed `N_RL`, AMT, no direction term"),
    ("sac", "`sac`", "no population"),
]


def ablations(cells, task):
    seeds = [0, 1, 2]
    spec = [(label, what, group_cells(cells, alias, task, seeds)) for alias, label, what in ABLATIONS]
    if task == "Walker2d-v5":
        spec[1] = (spec[1][0] + ", `start_steps_at_once=true`",) + spec[1][1:]
    return seed_rows(spec, seeds, 0)


@table("ablations-halfcheetah")
def ablations_halfcheetah(cells):
    return ablations(cells, "HalfCheetah-v5")


@table("ablations-walker2d")
def ablations_walker2d(cells):
    return ablations(cells, "Walker2d-v5")


@table("mutation-schedule")
def mutation_schedule(cells):
    """The pairs of presets whose configs differ in the mutation schedule alone, seed by seed."""
    rows = []
    for task in ("HalfCheetah-v5", "Walker2d-v5"):
        for decay, amt in (("direction-none", "esac-adaptive"), ("esac-decay", "esac")):
            a, b = cell_names(cells, decay, task), cell_names(cells, amt, task)
            for s in sorted(set(a) | set(b)):
                ca, cb = cells.get(a[s]) if s in a else None, cells.get(b[s]) if s in b else None
                if ca is None or cb is None:
                    rows.append([task, f"`{decay}` − `{amt}`", s, "not run yet", "", ""])
                    continue
                keys = ", ".join(f"`{k}`" for k in config_difference(ca, cb)) or "none"
                va, vb = policy(ca, "actor"), policy(cb, "actor")
                rows.append([task, f"`{decay}` − `{amt}`", s, keys, f"{fmt.num(va, 0)} − {fmt.num(vb, 0)}", fmt.signed(va - vb)])
    return fmt.table(["task", "pair (decay − AMT)", "seed", "config keys that differ", "final actors", "difference"], rows)


BEYOND = [("more-data", "`sac-more-data`"), ("perturbed", "`sac-perturbed`"), ("cem-rl", "`aesac`, `cem_rl_steps=200`"),
          ("aesac", "`aesac`"), ("esac", "`esac`"), ("sac", "`sac`")]


def beyond_replay(cells, task):
    seeds = seeds_of(cells, ["more-data", "perturbed", "cem-rl"], task)
    spec = [(label, None, group_cells(cells, alias, task, seeds)) for alias, label in BEYOND]
    return seed_rows(spec, seeds, fmt.digits_for(task), with_what=False)


@table("beyond-replay-halfcheetah")
def beyond_halfcheetah(cells):
    return beyond_replay(cells, "HalfCheetah-v5")


@table("beyond-replay-walker2d")
def beyond_walker2d(cells):
    return beyond_replay(cells, "Walker2d-v5")


@table("beyond-replay-swimmer")
def beyond_swimmer(cells):
    return beyond_replay(cells, "Swimmer-v5")


def kinds_text(values, fn):
    return ", ".join("—" if v is None else fn(v) for v in values)


@table("population-size")
def population_size(cells):
    seeds = [0, 1, 2]
    spec = [(f"{n} ({r})", None, group_cells(cells, alias, "HalfCheetah-v5", seeds))
            for n, r, alias in ((10, 4, "n10"), (40, 16, "n40"), (80, 32, "n80"))]
    lines = seed_rows(spec, seeds, 0, with_what=False, first="`n_all` (`n_rl`)").split("\n")
    lines[0] += " best is RL / crossover / ES, seed 0 / 1 / 2 | last 10 generations' best crossover / ES child, seed 0 / 1 / 2 |"
    lines[1] += "---|---|"
    for i, (_, _, runs) in enumerate(spec):
        counts = kinds_text([kind_counts(r) if r else None for r in runs], lambda c: " / ".join(map(str, c)))
        children = kinds_text([r if r and "kinds" in r["rows"][0] else None for r in runs],
                              lambda r: f"{fmt.num(best_of_kind(r, 'cx'), 0)} / {fmt.num(best_of_kind(r, 'es'), 0)}")
        lines[2 + i] += f" {counts} | {children} |"
    return "\n".join(lines)


GENERATION_RUNS = [
    ("`sac`, seed 1 (`aerl train --preset sac --seed 1 --generations 40 --local-workers 1`)", ["population/sac-timing/sac-HalfCheetah-v5-s1"]),
    ("`aesac`, `n_all=10` (the `direction=none` cell, seed 2)", ["ablations/direction-none/aesac-HalfCheetah-v5-s2"]),
    ("`aesac`, `n_all=40`, seed 1", ["population/n_all-40/aesac-HalfCheetah-v5-s1"]),
    ("`aesac`, `n_all=80`, seeds 0 / 1", [f"population/n_all-80/aesac-HalfCheetah-v5-s{s}" for s in (0, 1)]),
    ("`aesac`, `n_all=10`, seed 2 (`aerl train --preset aesac --seed 2 --generations 20 --local-workers 1`)", ["population/aesac-timing/aesac-HalfCheetah-v5-s2"]),
    ("`aesac`, `n_all=40`, seed 2", ["population/n_all-40/aesac-HalfCheetah-v5-s2"]),
    ("`aesac`, `n_all=80`, seed 2", ["population/n_all-80/aesac-HalfCheetah-v5-s2"]),
]


@table("generation-seconds")
def generation_seconds_by_size(cells):
    rows = []
    for label, names in GENERATION_RUNS:
        got = [cells.get(n) for n in names]
        if any(c is None for c in got):
            continue
        machine = " / ".join(sorted({c["provenance"][1] for c in got}))
        rows.append([label, machine, " / ".join(fmt.num(phase_seconds(c), 2) for c in got),
                     " / ".join(f"{100 * last(c, 'worker_busy_s') / last(c, 'wall_time_s'):.0f}%" for c in got)])
    return fmt.table(["run", "machine", "s a generation of 1000 updates (median)", "worker busy"], rows)


@table("crossover-partner")
def crossover_partner(cells):
    seeds = [0, 1]
    groups = [("the ES mean (the paper's)", group_cells(cells, "n10", "HalfCheetah-v5", seeds)),
              ("the next elite", group_cells(cells, "crossover-elite", "HalfCheetah-v5", seeds))]
    actors = [[policy(c, "actor") for c in runs] for _, runs in groups]
    bests = [[policy(c, "best") for c in runs] for _, runs in groups]
    cx = [[best_of_kind(c, "cx") if c and "kinds" in c["rows"][0] else None for c in runs] for _, runs in groups]
    popmean = [[statistics.mean(r["mean_fitness"] for r in c["rows"][-10:]) for c in runs] for _, runs in groups]

    def seedwise(matrix, digits=0):
        return [" / ".join(f"**{fmt.num(v, digits)}**" if top(matrix, i, j) else fmt.num(v, digits) for j, v in enumerate(row))
                for i, row in enumerate(matrix)]

    a, b, c, p = seedwise(actors), seedwise(bests), seedwise(cx), seedwise(popmean)
    rows = []
    for i, (label, runs) in enumerate(groups):
        counts = kinds_text([kind_counts(r) for r in runs], lambda k: " / ".join(map(str, k)))
        rows.append([label, a[i], b[i], " / ".join(fmt.num(policy(r, "mean"), 0) for r in runs), counts,
                     c[i].replace(" / —", ", —"), p[i]])
    return fmt.table(["crossover partner", "SAC actor, seed 0 / 1", "best individual, seed 0 / 1", "ES mean, seed 0 / 1",
                      "best is RL / crossover / ES, seed 0 / 1", "last 10 generations' best crossover child, seed 0 / 1",
                      "population's mean fitness, last 10 generations, seed 0 / 1"], rows)


@table("fitness-by-kind")
def fitness_by_kind(cells):
    rows = []
    names = [(f"`{p}` {t} s{s}", n) for t in ("Hopper-v5", "Walker2d-v5", "Swimmer-v5") for p in ("aesac", "esac")
             for s, n in cell_names(cells, p, t).items() if s <= 2]
    names.append(("`aesac` HalfCheetah-v5 s0 (`results/current`)", "current/aesac-HalfCheetah-v5-s0"))
    for label, name in names:
        cell = cells.get(name)
        if cell is None or "kinds" not in cell["rows"][0]:
            continue
        n = len(cell["rows"])
        means = [r["mean_return"] for r in cell["rows"] if r.get("mean_return") is not None]
        share = cell["rows"][-1]
        replay = [share.get(k, 0.0) for k in ("replay_exploration", "replay_rl", "replay_es", "replay_cx")]
        rows.append([label, " / ".join(map(str, kind_counts(cell))) + f" (of {n})",
                     " / ".join(fmt.num(best_of_kind(cell, k), 0) for k in ("rl", "cx", "es")),
                     f"{fmt.num(means[0], 0)} / {fmt.num(means[-1], 0)}" if means else "—",
                     " / ".join(f"{100 * v:.0f}%" for v in replay)])
    return fmt.table(["run", "best is RL / crossover / ES (generations)", "last 10 generations' best, RL / crossover / ES",
                      "ES mean, first / last", "replay: exploration / RL / ES / crossover"], rows)


@table("fix-before-after")
def fix_before_after(cells):
    rows = []
    for label, name in (("before the fixes", "fix-before-after/before"), ("after the fixes", "fix-before-after/after")):
        c = cells.get(name)
        p = c["policies"]
        actor = p.get("actor")
        rows.append([label, f"{last(c, 'sac_updates'):,}", fmt.steps(last(c, "env_steps")),
                     f"{fmt.num(p['mean']['mean'], 2)} (sd {fmt.num(p['mean']['sd'], 2)})", fmt.num(p["best"]["mean"]),
                     fmt.num(last(c, "best_fitness")),
                     f"{fmt.num(actor['mean'])} (sd {fmt.num(actor['sd'], 0)})" if actor else "(not written then)"])
    return fmt.table(["", "SAC updates", "env steps", "ES mean (10 episodes)", "best individual", "last-gen best", "SAC actor"], rows)


@table("provenance")
def provenance(cells):
    """Every committed cell's code version and machine kind, by folder (the notebook's table)."""
    import os
    rows = {}
    for root, dirs, files in os.walk(cells.results):
        if any(f in files for f in ("metrics.jsonl", "result.json")):
            rel = os.path.relpath(root, cells.results)
            cell = cells.get(rel)
            folder = os.path.dirname(rel) or "."
            rows.setdefault(folder, {}).setdefault(cell["provenance"], []).append(rel)
            dirs[:] = []
    out = []
    for folder in sorted(rows):
        parts = [f"{code} on {machine}: {len(names)}" if machine != "unrecorded" else f"{code}, machine unrecorded: {len(names)}"
                 for (code, machine), names in sorted(rows[folder].items(), key=lambda kv: (-len(kv[1]), kv[0]))]
        out.append([f"`{folder}/`", "; ".join(parts)])
    return fmt.table(["cells under `docs/results/`", "code version on machine kind: cells"], out)

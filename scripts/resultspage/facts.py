"""The facts a template quotes that are no single group or comparison: ratios, config
differences, the decay attribution, the cells not run yet with their commands, and the
constants (the statistics' settings and the paper's figures)."""

import os
import re

from . import fmt, paper, stats
from .cells import LATE_WINDOW, TASKS, actor_curve, config_difference, training_steps
from .groups import Comparison, cell_names, task_name
from .registry import fact

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))

# The cells the studies plan, by group: the tasks, the seeds, and the command that runs them.
PLANNED = [
    ("esac-decay", ["HalfCheetah-v5", "Walker2d-v5"], range(5),
     "scripts/bench.sh paper --presets esac --envs {task} --seeds {seeds} --set mutation_schedule=decay "
     "--out runs/ablation-esac-decay --results docs/results/ablations/esac-decay"),
    ("sb3", ["Walker2d-v5"], range(5), "scripts/bench.sh sb3-cells {task}:{seeds}"),
    ("sb3-episode", ["Walker2d-v5"], range(5), "scripts/bench.sh sb3-cells --order episode {task}:{seeds}"),
    ("ours-in-sb3", ["Walker2d-v5"], range(5), "scripts/bench.sh sb3-cells --learner ours {task}:{seeds}"),
    ("sb3", ["HalfCheetah-v5"], range(10), "scripts/bench.sh sb3-cells {task}:{seeds}"),
    ("ours-in-sb3-episode", ["HalfCheetah-v5"], range(10), "scripts/bench.sh sb3-cells --order episode --learner ours {task}:{seeds}"),
    ("more-data", ["Swimmer-v5"], range(5), "scripts/bench.sh beyond-replay --envs {task} --seeds {seeds}"),
    ("perturbed", ["Swimmer-v5"], range(5), "scripts/bench.sh beyond-replay --envs {task} --seeds {seeds}"),
    ("cem-rl", ["Swimmer-v5"], range(5), "scripts/bench.sh beyond-replay --envs {task} --seeds {seeds}"),
]


def missing(cells, alias, task, seeds):
    have = cell_names(cells, alias, task)
    return [s for s in seeds if s not in have]


@fact("not-run")
def not_run(cells, only=None):
    """A bullet per planned group with seeds not committed yet, and the command that runs them;
    f.not-run.ALIAS for one group's."""
    lines = []
    for alias, tasks, seeds, command in PLANNED:
        if only is not None and alias != only:
            continue
        for task in tasks:
            gone = missing(cells, alias, task, seeds)
            if gone:
                lines.append(f"- `{alias}` on {task}, {fmt.seeds_phrase(gone)}: "
                             f"`{command.format(task=task, seeds=','.join(map(str, gone)))}`")
    return "\n".join(lines) if lines else "- nothing: every planned cell is committed."


@fact("steps-ratio")
def steps_ratio(cells, task="HalfCheetah"):
    """How many times `sac`'s training environment steps `aesac`'s are, at the same updates."""
    task = task_name(task)
    mean = lambda alias: sum(training_steps(cells.get(n)) for n in cell_names(cells, alias, task).values()) / \
        len(cell_names(cells, alias, task))
    return f"{mean('aesac') / mean('sac'):.0f}x"


@fact("config-diff")
def config_diff(cells, spec="direction-none:esac-adaptive:HalfCheetah"):
    """The config keys that differ between two groups' cells of the same seed on a task, over
    every seed both have (f.config-diff.A:B:TASK)."""
    a, b, task = spec.split(":")
    task = task_name(task)
    keys = set()
    na, nb = cell_names(cells, a, task), cell_names(cells, b, task)
    for s in set(na) & set(nb):
        keys |= set(config_difference(cells.get(na[s]), cells.get(nb[s])))
    if not set(na) & set(nb):
        return "(no seed of both is run yet)"
    return fmt.and_list([f"`{k}`" for k in sorted(keys)]) if keys else "no key"


@fact("decay")
def decay(cells, task):
    """The decay attribution on a task: ESAC with the paper's decay alone against ESAC, or what is
    not run yet."""
    task = task_name(task)
    c = Comparison(cells, "esac-decay", "esac", task, "actor")
    gone = missing(cells, "esac-decay", task, range(5))
    run = f"`{PLANNED[0][3].format(task=task, seeds=','.join(map(str, gone)))}`"
    if not c.seeds:
        return f"ESAC with the decay alone is not run yet on {task} ({run})"
    on = f"seed {c.stat('seeds')}" if len(c.seeds) == 1 else f"seeds {c.stat('seeds')}"
    text = f"ESAC with the decay alone minus ESAC is {c.stat('per_seed_diff')} on {on} ({c.stat('read')})"
    if gone:
        text += f"; {fmt.seeds_phrase(gone)} {'is' if len(gone) == 1 else 'are'} not run yet ({run})"
    return text


@fact("curve-seeds")
def curve_seeds(cells):
    """Which seeds the learning-curve figure leaves out (cells that did not evaluate their actor
    along the run)."""
    parts = []
    for task in TASKS:
        for alias in ("aesac", "esac", "sac"):
            names = cell_names(cells, alias, task)
            left = [s for s, n in names.items() if not actor_curve(cells.get(n))]
            if left:
                parts.append(f"`{alias}` on {task} {fmt.seeds_phrase(left)}")
    if not parts:
        return "every seed is drawn"
    return "left out, as they predate the actor's evaluations along the run: " + "; ".join(parts)


@fact("separated")
def separated(cells, tasks="Hopper:Walker2d:Swimmer"):
    """Which pairs of the presets' final actors separate (their paired interval excludes zero) on
    some tasks (f.separated.A:B:C), as a clause."""
    found = []
    for task in tasks.split(":"):
        for a, b in (("aesac", "esac"), ("aesac", "sac"), ("esac", "sac")):
            c = Comparison(cells, a, b, task, "actor")
            if c.interval is not None and (c.interval[1] > 0 or c.interval[2] < 0):
                found.append(f"`{a}` is {c.stat('relation')} `{b}` on {task_name(task)} ({c.stat('interval')})")
    return "no preset's final actor separates from another's" if not found else "only " + fmt.and_list(found)


TIME_RUNS = {"aesac": "current/aesac-HalfCheetah-v5-s0", "sac": "current/sac-HalfCheetah-v5-s0",
             "sb3-s1": "sb3/HalfCheetah-v5-s1", "sb3-s2": "sb3/HalfCheetah-v5-s2"}


@fact("time-to")
def time_to(cells, spec):
    """f.time-to.RUN@RETURN: the wall time and training env steps to a return's first evaluation."""
    from .tables_paper import first_at
    run, threshold = spec.split("@")
    hit = first_at(cells.get(TIME_RUNS[run]), float(threshold))
    return f"{hit[1]:.0f} s and {fmt.thousands(hit[0])} steps" if hit else "never"


@fact("walker-ours")
def walker_ours(cells):
    """Our update inside SB3's step loop on Walker2d-v5 against SB3's own update there, or the
    command that runs it."""
    c = Comparison(cells, "ours-in-sb3", "sb3", "Walker2d-v5", "actor")
    gone = missing(cells, "ours-in-sb3", "Walker2d-v5", range(5))
    run = f"`scripts/bench.sh sb3-cells --learner ours Walker2d-v5:{','.join(map(str, gone))}`"
    if not c.seeds:
        return f"our update inside SB3's step loop is not run yet on Walker2d-v5 ({run})"
    text = f"our update inside SB3's step loop minus SB3's own update there is {c.stat('read')} over seeds {c.stat('seeds')}"
    return text + (f" ({fmt.seeds_phrase(gone)} not run yet: {run})" if gone else "")


@fact("cells")
def cells_count(cells):
    """How many cells are committed."""
    n = 0
    for root, dirs, files in os.walk(cells.results):
        if "metrics.jsonl" in files or "result.json" in files:
            n += 1
            dirs[:] = []
    return f"{n:,}"


def pins():
    """The pinned versions of scripts/requirements.txt, by package."""
    out = {}
    with open(os.path.join(ROOT, "scripts", "requirements.txt"), encoding="utf-8") as f:
        for line in f:
            m = re.match(r"\s*([A-Za-z0-9_.-]+)\s*(?:==|>=)\s*([0-9][^,\s#]*)", line)
            if m:
                out[m.group(1).lower()] = m.group(2)
    return out


def constants():
    """k.NAME: the statistics' settings, the pinned libraries and the paper's figures."""
    p = pins()
    inferred = paper.TABLE3_EPISODES * paper.EPISODE_STEPS
    gains = [paper.table2_gain(t) for t in TASKS if t != "HalfCheetah-v5"]
    return {
        "video-seed": "0",
        "threshold-high": "5000",  # f.time-to's return in the time-to-return study
        "sb3-time-seed": "1",      # SB3's first seed with a curve
        "alone-seed": "1",         # the grid's HalfCheetah-v5 seed whose population cells ran alone (the notebook)  # the videos' runs and episode (docs/figures/videos/*-s0.gif)
        "confidence": f"{100 * stats.CONFIDENCE:.0f}%",
        "reps": f"{stats.REPS:,}",
        "bootstrap-seed": str(stats.SEED),
        "rliable": p.get("rliable", "unpinned"),
        "scipy": p.get("scipy", "unpinned"),
        "tasks": fmt.word(len(TASKS)),
        "paper-seeds": fmt.word(paper.SEEDS),
        "paper-episodes": f"{paper.TABLE3_EPISODES:,}",
        "episode-steps": f"{paper.EPISODE_STEPS:,}",
        "paper-budget": fmt.steps(inferred).replace(".00M", "M"),
        "paper-n-all": str(paper.N_ALL),
        "late-from": fmt.thousands(LATE_WINDOW[0]),
        "late-to": fmt.thousands(LATE_WINDOW[1]),
        "paper-gains-others": f"{fmt.pct(min(gains))} to {fmt.pct(max(gains))}",
        "table3-ratio": f"{100 * (paper.TABLE3_HOURS['aesac'] / paper.TABLE3_HOURS['esac'] - 1):.0f}%",
    }

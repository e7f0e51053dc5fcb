"""Groups of cells (one method on one task over its seeds) and comparisons between two groups,
as the templates name them:

    g.GROUP.TASK.METRIC.STAT         e.g. g.aesac.HalfCheetah.actor.mean_ci
    c.GROUP.GROUP.TASK.METRIC.STAT   e.g. c.more-data.aesac.Walker2d.actor.interval

GROUP is an alias of GROUPS, optionally with seeds: sac[5-9]. TASK is a task with or without
its -v5. METRIC is what a seed contributes (METRICS). A comparison pairs the seeds both groups
have: the first minus the second, seed by seed."""

import re

from . import fmt, stats
from .cells import TASKS, final_return, generation_seconds, last, late_curve, policy, sac_updates, training_steps

# alias: (folder under docs/results, cell name before sN with {task}, {seed: cell} overrides)
GROUPS = {
    "aesac": ("paper", "aesac-{task}-", {}),
    "esac": ("paper", "esac-{task}-", {}),
    "sac": ("paper", "sac-{task}-", {}),
    # The ablations' own baseline: seed 0 on the ablations' binaries (results/current).
    "aesac-abl": ("paper", "aesac-{task}-", {0: "current/aesac-{task}-s0"}),
    "sb3": ("sb3", "{task}-", {}),
    "sb3-episode": ("sb3-episode", "{task}-", {}),
    "ours-in-sb3": ("ours-in-sb3", "{task}-", {}),
    "ours-in-sb3-episode": ("ours-in-sb3-episode", "{task}-", {}),
    "more-data": ("beyond-replay/more-data", "sac-more-data-{task}-", {}),
    "perturbed": ("beyond-replay/perturbed", "sac-perturbed-{task}-", {}),
    "cem-rl": ("beyond-replay/cem-rl", "aesac-{task}-", {}),
    "replay-exploration": ("ablations/replay-exploration", "aesac-{task}-", {}),
    "direction-none": ("ablations/direction-none", "aesac-{task}-", {}),
    "esac-adaptive": ("ablations/presets", "esac-adaptive-{task}-", {}),
    "esac-l2": ("ablations/presets", "esac-l2-{task}-", {}),
    "esac-decay": ("ablations/esac-decay", "esac-{task}-", {}),
    "n40": ("population/n_all-40", "aesac-{task}-", {}),
    "n80": ("population/n_all-80", "aesac-{task}-", {}),
    "n10": ("paper", "aesac-{task}-", {0: "current/aesac-{task}-s0"}),
    "crossover-elite": ("population/crossover-elite", "aesac-{task}-", {}),
    "squash": ("sac-squash-epsilon", "sac-{task}-", {}),
}

METRICS = {
    "actor": final_return,                           # the final SAC actor over fresh episodes
    "best": lambda c: policy(c, "best"),             # the best individual ever seen, over fresh episodes
    "es": lambda c: policy(c, "mean"),               # the ES mean over fresh episodes
    "lastgen": lambda c: last(c, "best_fitness"),    # the paper's form: the last generation's best
    "late": late_curve,                              # the actor's evaluations over the late window
    "gen_s": lambda c: generation_seconds(c) if c and "rows" in c else None,  # wall s a generation (median)
}


# Decimals of a metric that is no return (returns take their task's: fmt.digits_for).
METRIC_DIGITS = {"gen_s": 2}


def digits(task, metric):
    return METRIC_DIGITS.get(metric, fmt.digits_for(task))


def task_name(short):
    for t in TASKS:
        if short in (t, t.split("-")[0]):
            return t
    raise KeyError(f"no task '{short}' (known: {', '.join(TASKS)})")


def parse_group(text):
    """'sac[5-9]' -> ('sac', [5..9]); 'aesac' -> ('aesac', None)."""
    m = re.fullmatch(r"([a-z0-9-]+)(?:\[([0-9,\-]+)\])?", text)
    if not m or m.group(1) not in GROUPS:
        raise KeyError(f"no group '{text}' (known: {', '.join(GROUPS)})")
    seeds = None
    if m.group(2):
        seeds = []
        for part in m.group(2).split(","):
            lo, _, hi = part.partition("-")
            seeds += list(range(int(lo), int(hi or lo) + 1))
    return m.group(1), seeds


def cell_names(cells, alias, task, only=None):
    """{seed: cell name} of a group on a task, the committed cells only."""
    folder, prefix, overrides = GROUPS[alias]
    prefix = prefix.format(task=task)
    names = {s: f"{folder}/{prefix}s{s}" for s in cells.seeds(folder, prefix)}
    for s, name in overrides.items():
        if s in names and cells.get(name.format(task=task)) is not None:
            names[s] = name.format(task=task)
    return {s: n for s, n in sorted(names.items()) if only is None or s in only}


def scores(cells, group, task, metric):
    """{seed: score} of a group's cells on a task (cells without the metric left out)."""
    alias, only = parse_group(group)
    if metric not in METRICS:
        raise KeyError(f"no metric '{metric}' (known: {', '.join(METRICS)})")
    out = {}
    for s, name in cell_names(cells, alias, task, only).items():
        v = METRICS[metric](cells.get(name))
        if v is not None:
            out[s] = v
    return out


def group_stat(cells, group, task, metric, stat):
    """One statistic of a group's scores, as the page writes it."""
    task = task_name(task)
    got = scores(cells, group, task, metric)
    values = list(got.values())
    r = lambda x: fmt.num(x, digits(task, metric))
    if stat in ("n", "nword", "seeds"):
        return {"n": str(len(values)), "nword": fmt.word(len(values)), "seeds": fmt.seed_list(got)}[stat]
    if not values:
        return "not run yet"
    if stat == "per_seed":
        return " / ".join(r(v) for v in values)
    if stat in ("min", "max"):
        return r(min(values) if stat == "min" else max(values))
    if stat in ("steps", "updates"):
        alias, only = parse_group(group)
        runs = [cells.get(n) for n in cell_names(cells, alias, task, only).values()]
        f = training_steps if stat == "steps" else sac_updates
        v = sum(f(c) for c in runs) / len(runs)
        return fmt.steps(v) if stat == "steps" else fmt.thousands(v)
    mean, mean_ci, iqm, iqm_ci = stats.mean_iqm(tuple(values))
    texts = {"mean": r(mean), "iqm": r(iqm), "mean_ci": f"{r(mean)} [{r(mean_ci[0])}, {r(mean_ci[1])}]",
             "iqm_ci": f"{r(iqm)} [{r(iqm_ci[0])}, {r(iqm_ci[1])}]"}
    if stat not in texts:
        raise KeyError(f"no group statistic '{stat}' (known: n, nword, seeds, per_seed, min, max, steps, updates, "
                       f"{', '.join(texts)})")
    return texts[stat]


class Comparison:
    """The first group minus the second on the seeds both have, seed by seed."""

    def __init__(self, cells, a, b, task, metric):
        self.task = task_name(task)
        self.digits = digits(self.task, metric)
        sa, sb = scores(cells, a, self.task, metric), scores(cells, b, self.task, metric)
        self.seeds = sorted(set(sa) & set(sb))
        self.x = tuple(sa[s] for s in self.seeds)
        self.y = tuple(sb[s] for s in self.seeds)
        self.diffs = [p - q for p, q in zip(self.x, self.y)]
        self.base = sum(self.y) / len(self.y) if self.y else None
        self.interval = stats.paired_difference(self.x, self.y) if self.seeds else None

    def shares(self):
        """(mean, lo, hi) of the difference as shares of the second group's mean."""
        return tuple(v / abs(self.base) for v in self.interval)

    def stat(self, name):
        r = lambda v: fmt.num(v, self.digits)
        n = len(self.seeds)
        ahead = [s for s, d in zip(self.seeds, self.diffs) if d > 0]
        behind = [s for s, d in zip(self.seeds, self.diffs) if d < 0]
        simple = {
            "n": str(n), "nword": fmt.word(n), "seeds": fmt.seed_list(self.seeds),
            "ahead_seeds": fmt.seed_list(ahead), "behind_seeds": fmt.seed_list(behind),
            "ahead": on_seeds(len(ahead), n), "behind": on_seeds(len(behind), n),
            "per_seed_diff": " / ".join(fmt.signed(d, self.digits) for d in self.diffs),
            "a_per_seed": " / ".join(r(v) for v in self.x), "b_per_seed": " / ".join(r(v) for v in self.y),
        }
        if name in simple:
            return simple[name]
        if not n:
            return "not run yet"
        if name in ("a_mean", "b_mean", "diff"):
            v = {"a_mean": sum(self.x) / n, "b_mean": self.base, "diff": sum(self.diffs) / n}[name]
            return fmt.signed(v, self.digits) if name == "diff" else r(v)
        if name == "poi":
            p, lo, hi = stats.probability_of_improvement(self.x, self.y)
            return f"{p:.2f} [{lo:.2f}, {hi:.2f}]"
        if self.interval is None:
            return "one seed: no interval yet"
        mean, lo, hi = self.interval
        m, slo, shi = self.shares()
        texts = {
            "pct": fmt.pct(m), "abs": f"{fmt.signed(lo, self.digits)} to {fmt.signed(hi, self.digits)}",
            "interval": f"{fmt.pct(slo)} to {fmt.pct(shi)}", "excludes": f"{100 * max(abs(slo), abs(shi)):.0f}%",
            "verdict": "ahead" if lo > 0 else "behind" if hi < 0 else "level",
            "relation": "ahead of" if lo > 0 else "behind" if hi < 0 else "level with",
            "read": reading(slo, shi),
        }
        if name not in texts:
            raise KeyError(f"no comparison statistic '{name}' (known: {', '.join(list(simple) + list(texts))}, "
                           "a_mean, b_mean, diff, poi)")
        return texts[name]


def on_seeds(k, n):
    """'on every seed', 'on no seed', 'on 3 of 5 seeds' (counting words)."""
    if n == 0:
        return "on no seed run yet"
    if k == n:
        return "on every seed" if n > 1 else "on its one seed"
    if k == 0:
        return "on no seed"
    return f"on {fmt.word(k)} of {fmt.word(n)} seeds"


def reading(lo, hi):
    """A difference interval (as shares) read: where it excludes zero, or the effects it excludes."""
    span = f"{fmt.pct(lo)} to {fmt.pct(hi)}"
    if lo > 0 or hi < 0:
        return f"{span}, which excludes zero"
    return f"{span}: it excludes effects beyond {100 * max(abs(lo), abs(hi)):.0f}%"

"""The paper's comparison: the summary table over seeds, the claims against the paper, Table 2
in the paper's form, and Table 3's cost and the time to a return."""

import statistics

from . import fmt, paper, stats
from .cells import (TASKS, actor_curve, generation_seconds, last, policy, sac_updates, short_machine,
                    training_steps)
from .groups import Comparison, cell_names, group_stat, scores
from .registry import table

METHODS = [("aesac", "`aesac`"), ("esac", "`esac`"), ("sac", "`sac`"), ("sb3", "SB3's SAC")]


def provenance_of(runs):
    """(code versions, machine kinds) of some cells, each list written once."""
    codes = sorted({c["provenance"][0] for c in runs})
    machines = sorted({c["provenance"][1] for c in runs})
    return ", ".join(codes), ", ".join(machines)


@table("summary")
def summary(cells):
    rows = []
    for task in TASKS:
        for alias, label in METHODS:
            names = cell_names(cells, alias, task)
            got = scores(cells, alias, task, "actor")
            if not got:
                continue
            runs = [cells.get(n) for s, n in names.items() if s in got]
            mean, mci, iqm, ici = stats.mean_iqm(tuple(got.values()))
            r = lambda x: fmt.ret(x, task)
            code, machine = provenance_of(runs)
            rows.append([task, label, f"{r(mean)} [{r(mci[0])}, {r(mci[1])}]", f"{r(iqm)} [{r(ici[0])}, {r(ici[1])}]",
                         f"{len(got)} ({fmt.seed_list(got)})",
                         fmt.steps(statistics.mean(training_steps(c) for c in runs)),
                         fmt.thousands(statistics.mean(sac_updates(c) for c in runs)), code, machine])
    ci = f"{100 * stats.CONFIDENCE:.0f}%"
    return fmt.table(["task", "method", f"final actor: mean [{ci} CI]", f"IQM [{ci} CI]", "seeds",
                      "env steps (training)", "SAC updates", "code", "machine"], rows)


def size_verdict(c, claimed):
    """supported / contradicted / untested for 'a beats b by about `claimed`' from a comparison."""
    if c.interval is None:
        return "untested (under two seeds)"
    _, lo, hi = c.shares()
    if hi < claimed:
        return "**contradicted**: the interval excludes the claimed gain"
    if lo > 0:
        return "**supported**"
    return f"untested: {fmt.word(len(c.seeds))} seeds hold both no gain and the claim"


def sign_verdict(c, sign):
    """supported / contradicted / untested for 'a is above (sign +1) or below (-1) b'."""
    if c.interval is None:
        return "untested (under two seeds)"
    _, lo, hi = c.shares()
    if (lo > 0 and sign > 0) or (hi < 0 and sign < 0):
        return "**supported**"
    if (hi < 0 and sign > 0) or (lo > 0 and sign < 0):
        return "**contradicted**"
    return f"untested: {fmt.word(len(c.seeds))} seeds hold both signs (effects beyond {c.stat('excludes')} excluded)"


def measured(c, a_label, b_label):
    """What a comparison measured, as the claims table writes it."""
    if c.interval is None:
        return "not run yet"
    return (f"{c.stat('pct')} ({c.stat('interval')}), {a_label} {c.stat('a_mean')} against {b_label} "
            f"{c.stat('b_mean')}, seeds {c.stat('seeds')} paired")


@table("claims")
def claims(cells):
    rows = []
    for task in TASKS:
        gain = paper.table2_gain(task)
        c = Comparison(cells, "aesac", "esac", task, "actor")
        rows.append([f"AESAC beats ESAC on {task} by {fmt.pct(gain)} (Table 2's means)",
                     measured(c, "`aesac`", "`esac`"), size_verdict(c, gain)])
    c = Comparison(cells, "esac", "sac", "HalfCheetah-v5", "actor")
    rows.append([f"ESAC falls behind SAC on HalfCheetah-v5 ({fmt.pct(paper.table2_gain('HalfCheetah-v5', 'esac', 'sac'))})",
                 measured(c, "`esac`", "`sac`"), sign_verdict(c, -1)])
    for alias, what, fig in (("esac-adaptive", "the adaptive module", "Fig. 4"), ("esac-l2", "the L2 policy direction", "Fig. 5")):
        c = Comparison(cells, alias, "esac", "HalfCheetah-v5", "actor")
        rows.append([f"{what[0].upper() + what[1:]} added to ESAC raises its return on HalfCheetah-v5 ({fig})",
                     measured(c, f"`{alias}`", "`esac`"), sign_verdict(c, +1)])
    c = Comparison(cells, "aesac-abl", "direction-none", "HalfCheetah-v5", "actor")
    rows.append(["The policy direction adds to the adaptive module on HalfCheetah-v5 (AESAC above ESAC with the adaptive "
                 "module, Fig. 4)", measured(c, "`aesac`", "`direction=none`"), sign_verdict(c, +1)])
    hours = paper.TABLE3_HOURS
    c = Comparison(cells, "aesac", "esac", "HalfCheetah-v5", "gen_s")
    rows.append([f"AESAC takes {100 * (hours['aesac'] / hours['esac'] - 1):.0f}% more time than ESAC (Table 3)",
                 measured(c, "`aesac`", "`esac`").replace(" against", " s a generation (median) against") +
                 " (shared machines: see the notebook)", "untested: the cells' machines were shared"])
    a = "aesac"
    rows.append([f"Table 2's returns ({fmt.ret(paper.TABLE2[('HalfCheetah-v5', a)], 'HalfCheetah-v5')} for AESAC on "
                 "HalfCheetah) at the paper's budget",
                 f"`aesac` {group_stat(cells, a, 'HalfCheetah', 'actor', 'mean')} at {group_stat(cells, a, 'HalfCheetah', 'actor', 'steps')} "
                 f"environment steps and {group_stat(cells, a, 'HalfCheetah', 'actor', 'updates')} SAC updates; the paper "
                 "states no budget for Table 2 (below)", "untested"])
    return fmt.table(["the paper's claim", "what we measured (difference of the final actors' means)", "verdict"], rows)


@table("table2")
def table2(cells):
    """The paper's form beside the unbiased policies, mean [min, max] over seeds."""
    rows = []
    for task in TASKS:
        for preset in ("aesac", "esac", "sac"):
            runs = [cells.get(n) for n in cell_names(cells, preset, task).values()]
            if not runs:
                continue
            spread = lambda vs: fmt_spread([v for v in vs if v is not None], task)
            rows.append([task, preset, len(runs), fmt.steps(statistics.mean(training_steps(r) for r in runs)),
                         spread([last(r, "best_fitness") for r in runs]), spread([policy(r, "actor") for r in runs]),
                         spread([policy(r, "mean") for r in runs]), spread([policy(r, "best") for r in runs]),
                         fmt.ret(paper.TABLE2[(task, preset)], task)])
    return fmt.table(["task", "preset", "seeds", "env steps (training)", "last generation's best (the paper's form)",
                      "SAC actor", "ES mean", "best individual", "the paper's mean"], rows)


def fmt_spread(values, task):
    if not values:
        return "—"
    return f"{fmt.ret(statistics.mean(values), task)} [{fmt.ret(min(values), task)}, {fmt.ret(max(values), task)}]"


@table("returns-by-updates")
def returns_by_updates(cells):
    rows = []
    for preset in ("aesac", "esac", "sac"):
        runs = [cells.get(n) for s, n in cell_names(cells, preset, "HalfCheetah-v5").items() if s <= 2]
        row = [f"`{preset}`"]
        for k in (25, 50, 75, 100):
            hits = [next((x for x in r["rows"] if x["sac_updates"] >= k * 1000), r["rows"][-1]) for r in runs]
            row.append(" / ".join(fmt.num(h["best_fitness"], 0) for h in hits))
        rows.append(row)
    return fmt.table(["HalfCheetah-v5, seed 0 / 1 / 2", "25k updates", "50k", "75k", "100k"], rows)


@table("cost")
def cost(cells):
    rows = []
    for preset in ("aesac", "esac", "sac"):
        runs = [cells.get(n) for s, n in cell_names(cells, preset, "HalfCheetah-v5").items() if s <= 2]
        rows.append([f"`{preset}`", len(runs[0]["rows"]), " / ".join(f"{last(r, 'wall_time_s'):.0f} s" for r in runs),
                     " / ".join(fmt.num(generation_seconds(r), 2) for r in runs),
                     fmt.steps(statistics.mean(training_steps(r) for r in runs)),
                     fmt.thousands(statistics.mean(last(r, "sac_updates") for r in runs))])
    return fmt.table(["HalfCheetah-v5", "generations", "wall time, seed 0 / 1 / 2", "s a generation (median), seed 0 / 1 / 2",
                      "env steps (training)", "SAC updates"], rows)


TIME_RUNS = [("`aesac` actor, seed 0", "current/aesac-HalfCheetah-v5-s0"), ("`sac`, seed 0", "current/sac-HalfCheetah-v5-s0"),
             ("SB3's SAC, seed 1", "sb3/HalfCheetah-v5-s1"), ("SB3's SAC, seed 2", "sb3/HalfCheetah-v5-s2")]
THRESHOLDS = (3000, 5000)


def first_at(cell, threshold):
    """(training env steps, wall seconds) of the first actor evaluation at or above a return."""
    return next(((s, w) for s, _, w, r in actor_curve(cell) if r >= threshold), None)


@table("time-to-return")
def time_to_return(cells):
    rows = []
    for label, name in TIME_RUNS:
        cell = cells.get(name)
        if cell is None:
            continue
        row = [label]
        for threshold in THRESHOLDS:
            hit = first_at(cell, threshold)
            row += [f"{hit[1]:.0f} s", fmt.thousands(hit[0])] if hit else ["never", "never"]
        rows.append(row)
    header = ["run"]
    for t in THRESHOLDS:
        header += [f"to {t}: wall time", "training env steps"]
    return fmt.table(header, rows)

"""Our SAC against Stable-Baselines3's: the update step for step, the final actors and late
curves at equal environment steps, the update order, our update inside SB3's loop, SB3's tanh
correction and the learning signals."""

import os

from . import fmt
from .cells import final_return, late_curve
from .fmt import sig
from .groups import cell_names
from .registry import table


def sb3_step_tables(cells, which):
    """The seed files' own tables of scripts/bench.sh sb3-step, by network."""
    out = []
    for seed in (0, 1):
        path = os.path.join(cells.results, "sb3-step", f"seed-{seed}.md")
        with open(path, encoding="utf-8") as f:
            text = f.read().splitlines()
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
    return fmt.table(["seed", "network", "after 1", "10", "100", "2000"], out)


@table("sb3-step-l2")
def sb3_step_l2(cells):
    return sb3_step_tables(cells, "l2")


@table("sb3-step-tensors")
def sb3_step_tensors(cells):
    return sb3_step_tables(cells, "tensors")


# (alias, column): the ways SAC ran at SB3's 109k environment steps.
SIDES = [("sac", "our `sac`"), ("sb3", "SB3, its order"), ("sb3-episode", "SB3, our order"),
         ("ours-in-sb3", "our update in SB3's loop, its order"), ("ours-in-sb3-episode", "our update in SB3's loop, our order")]


def final_and_late(cell, task):
    """'final / late-curve mean' of a cell, or 'not run yet'."""
    if cell is None:
        return "not run yet"
    late = late_curve(cell)
    return f"{fmt.ret(final_return(cell), task)} / {fmt.ret(late, task) if late is not None else '—'}"


def sides_table(cells, tasks, sides, all_seeds=False):
    """A row per task and seed that any SB3-side cell has: each side's final actor / late curve."""
    rows = []
    for task in tasks:
        names = {alias: cell_names(cells, alias, task) for alias, _ in sides}
        seeds = sorted({s for alias, _ in sides[1:] for s in names[alias]})
        if all_seeds:
            seeds = sorted(set(seeds) | set(range(5)))
        for s in seeds:
            rows.append([task, s] + [final_and_late(cells.get(names[a][s]) if s in names[a] else None, task) for a, _ in sides])
    return fmt.table(["task", "seed"] + [label for _, label in sides], rows)


@table("sb3-sides")
def sb3_sides(cells):
    """Every SB3-side cell beside our `sac` on the same task and seed."""
    return sides_table(cells, ["HalfCheetah-v5", "Hopper-v5"], SIDES)


@table("walker2d-question")
def walker2d_question(cells):
    """Walker2d-v5 seeds 0-4 of every side, 'not run yet' where a cell is missing."""
    return sides_table(cells, ["Walker2d-v5"], SIDES, all_seeds=True)


@table("sb3-signals")
def sb3_signals(cells):
    rows = []
    for task in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"):
        ours, sb3 = cells.get(f"paper/sac-{task}-s0"), cells.get(f"sb3/{task}-s0")
        if ours is None or sb3 is None or "curve" not in sb3:
            continue
        for k in (1, 10, 20, 50, 90):
            at = k * 1000
            mine = min(ours["rows"], key=lambda r: abs(r["sac_updates"] - at))
            theirs = min((r for r in sb3["curve"] if r.get("critic_loss") is not None), key=lambda r: abs(r["sac_updates"] - at))
            rows.append([task, f"{k}k", f"{mine['alpha']:.3f} / {theirs['alpha']:.3f}",
                         f"{fmt.num(mine['critic_loss'])} / {fmt.num(theirs['critic_loss'])}",
                         f"{fmt.num(mine['actor_loss'])} / {fmt.num(theirs['actor_loss'])}"])
    return fmt.table(["task (seed 0)", "updates", "alpha, ours / SB3's", "critic loss", "actor loss"], rows)


@table("squash-epsilon")
def squash_epsilon(cells):
    rows = []
    exact, squash, sb3 = (cell_names(cells, a, "HalfCheetah-v5") for a in ("sac", "squash", "sb3"))
    for s in sorted(squash):
        rows.append([s] + [fmt.num(final_return(cells.get(g[s])), 0) if s in g else "not run yet" for g in (exact, squash, sb3)])
    return fmt.table(["seed", "our `sac`, exact `log(1 - tanh(u)^2)`", "our `sac`, `squash_epsilon=1e-6`", "SB3's SAC"], rows)

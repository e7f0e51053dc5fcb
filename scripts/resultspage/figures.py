"""The figures: the learning curves of the results page, drawn here with matplotlib (with
rliable's pointwise bootstrap bands over seeds), and the studies' figures, which `aerl plot`
draws from the cells and scripts/sb3-signals.py from SB3's curves."""

import os
import shutil
import subprocess
import sys
import tempfile
import warnings

from . import stats
from .cells import TASKS, actor_curve, fail
from .groups import cell_names

ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
CURVES = [("aesac", "tab:blue"), ("esac", "tab:green"), ("sac", "tab:orange"), ("sb3", "tab:gray")]
BIN = 5000  # SAC updates a point of the curve averages over

# (groups' cells, what `aerl plot` draws of them, where under docs/figures)
PLOTS = [
    ("beyond-replay", [("more-data", "more-data"), ("perturbed", "perturbed"), ("cem-rl", "cem-rl")]),
    ("population", [("n40", "n_all-40"), ("n80", "n_all-80")]),
]


def binned(cell):
    """{bin: mean return} of a cell's actor evaluations, by SAC updates."""
    out = {}
    for _, updates, _, r in actor_curve(cell):
        if updates is not None:
            out.setdefault(int(updates // BIN), []).append(r)
    return {b: sum(v) / len(v) for b, v in out.items()}


def learning_curves(cells, path):
    """Each task's actor return against SAC updates: the mean over seeds and its 95% band."""
    import numpy as np
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    fig, axes = plt.subplots(1, len(TASKS), figsize=(4.2 * len(TASKS), 3.4))
    for ax, task in zip(axes, TASKS):
        for alias, colour in CURVES:
            curves = [binned(cells.get(n)) for n in cell_names(cells, alias, task).values()]
            curves = [c for c in curves if c]
            if not curves:
                continue
            bins = sorted(set.intersection(*(set(c) for c in curves)))
            scores = np.array([[c[b] for b in bins] for c in curves])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                point, ci = rly.get_interval_estimates({"x": scores}, lambda s: np.mean(s, axis=0), reps=stats.REPS,
                                                       confidence_interval_size=stats.CONFIDENCE, random_state=stats._state())
            x = [(b + 0.5) * BIN / 1000 for b in bins]
            ax.plot(x, point["x"], color=colour, label=f"{alias} ({len(curves)} seeds)")
            ax.fill_between(x, ci["x"][0], ci["x"][1], color=colour, alpha=0.2, linewidth=0)
        ax.set_title(task)
        ax.set_xlabel("SAC updates (thousands)")
        ax.legend(fontsize=7)
    axes[0].set_ylabel("actor's evaluation return")
    fig.tight_layout()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot(aerl, runs, wanted, dest):
    """`aerl plot` of some cells into a scratch folder, the wanted figures copied to dest."""
    with tempfile.TemporaryDirectory() as scratch:
        subprocess.run([aerl, "plot", *runs, "--out", scratch], check=True, stdout=subprocess.DEVNULL)
        os.makedirs(dest, exist_ok=True)
        for name in wanted:
            for ext in ("png", "svg"):
                made, target = os.path.join(scratch, f"{name}.{ext}"), os.path.join(dest, f"{name}.{ext}")
                if os.path.exists(made) and (ext == "png" or os.path.exists(target)):
                    shutil.copyfile(made, target)


def aerl_plots(cells, figures):
    """The studies' `aerl plot` figures from the cells (scripts/aerl builds aerl first)."""
    aerl = os.path.join(ROOT, "scripts", "aerl")
    grid = [os.path.join(cells.results, n) for p in ("aesac", "esac", "sac") for t in TASKS
            for s, n in cell_names(cells, p, t).items() if s <= 2]
    plot(aerl, grid, ["return_vs_steps", "return_vs_updates", "return_vs_time", "population", "adaptive"],
         os.path.join(figures, "paper"))
    kinds = [os.path.join(cells.results, n) for p in ("aesac", "esac") for t in ("Hopper-v5", "Walker2d-v5", "Swimmer-v5")
             for s, n in cell_names(cells, p, t).items() if s <= 2]
    plot(aerl, kinds, ["kinds"], os.path.join(figures, "paper"))
    for dest, groups in PLOTS:
        for alias, stem in groups:
            for task in TASKS:
                names = list(cell_names(cells, alias, task).values())
                if not names:
                    continue
                target = os.path.join(figures, dest, f"{stem}-{task}-kinds.png" if dest == "beyond-replay" else f"{stem}/kinds.png")
                with tempfile.TemporaryDirectory() as scratch:
                    subprocess.run([aerl, "plot", *[os.path.join(cells.results, n) for n in names], "--out", scratch],
                                   check=True, stdout=subprocess.DEVNULL)
                    os.makedirs(os.path.dirname(target), exist_ok=True)
                    shutil.copyfile(os.path.join(scratch, "kinds.png"), target)


def sb3_signals(cells, figures):
    python = os.environ.get("AERL_PYTHON", sys.executable)
    for task in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"):
        seeds = [s for s, n in cell_names(cells, "sb3", task).items()
                 if any("alpha" in row for row in cells.get(n).get("curve", []))][:3]
        if seeds:
            subprocess.run([python, os.path.join(ROOT, "scripts", "sb3-signals.py"), os.path.join(figures, "sb3", f"{task}.png"),
                            task, *map(str, seeds)], check=True)


def draw(cells, figures):
    """Every figure; the learning curves first, which need nothing but this Python."""
    learning_curves(cells, os.path.join(figures, "learning-curves.png"))
    print("drew docs/figures/learning-curves.png")
    try:
        aerl_plots(cells, figures)
        sb3_signals(cells, figures)
    except subprocess.CalledProcessError as e:
        fail(f"drawing a figure failed ({' '.join(os.path.basename(str(a)) for a in e.cmd[:2])}, exit status "
             f"{e.returncode}; its message is above)")

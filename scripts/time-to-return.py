#!/usr/bin/env python3
"""Time to a return: the wall seconds and training environment steps a run took until its policy
first returned at least each threshold in one deterministic episode.

Usage: scripts/time-to-return.py [--thresholds 3000,5000] RUN_OR_CURVE...

A RUN is a run directory (or its metrics.jsonl). Its curve is the SAC actor's own evaluation
episode: `actor_return` in the presets with a population (every `actor_eval_every` generations),
`best_fitness` in `sac` (its generation is one evaluation episode of the actor). Training steps
are `env_steps - eval_steps`, so evaluation episodes are not counted. A CURVE is a JSON-lines
file of {"env_steps", "wall_time_s", "return"} rows, as master/benches/sb3_learning.py writes
with AERL_SB3_CURVE (its env steps are training steps already). Prints one Markdown table.
"""

import argparse
import json
import os
import sys
import tomllib


def curve_of(path):
    """(label, [(training env steps, wall seconds, return)]) of a run directory or an SB3 curve."""
    if os.path.isdir(path):
        path = os.path.join(path, "metrics.jsonl")
    rows = [json.loads(line) for line in open(path) if line.strip()]
    if not rows:
        sys.exit(f"time-to-return: {path} holds no rows")
    run = os.path.dirname(os.path.abspath(path))
    label = os.path.join(os.path.basename(os.path.dirname(run)), os.path.basename(run))
    if "return" in rows[0]:  # an SB3 curve
        return label, [(r["env_steps"], r["wall_time_s"], r["return"]) for r in rows]
    config = os.path.join(os.path.dirname(path), "config.toml")
    with open(config, "rb") as f:
        preset = tomllib.load(f).get("preset")
    # sac: a generation's one episode is the actor's evaluation; the others evaluate it apart.
    key = "best_fitness" if preset == "sac" else "actor_return"
    points = [(r["env_steps"] - r.get("eval_steps", 0), r["wall_time_s"], r[key]) for r in rows if r.get(key) is not None]
    return label, points


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thresholds", default="3000,5000", help="comma-separated returns (default 3000,5000)")
    ap.add_argument("runs", nargs="+", help="run directories, metrics.jsonl files or SB3 curve files")
    args = ap.parse_args()
    try:
        thresholds = [float(t) for t in args.thresholds.split(",")]
    except ValueError:
        sys.exit(f"time-to-return: --thresholds must be numbers separated by commas, got {args.thresholds!r}")
    head = "| run | " + " | ".join(f"to {t:g}: wall time | env steps" for t in thresholds) + " |"
    print(head)
    print("|---" * (1 + 2 * len(thresholds)) + "|")
    for path in args.runs:
        label, points = curve_of(path)
        if not points:
            print(f"| {label} | " + " | ".join(["no actor curve"] * 2 * len(thresholds)) + " |")
            continue
        cells = []
        for t in thresholds:
            hit = next(((steps, wall) for steps, wall, ret in points if ret >= t), None)
            cells += [f"{hit[1]:.0f} s", f"{hit[0] / 1000:.0f}k"] if hit else ["never", "never"]
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()

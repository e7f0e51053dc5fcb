"""SAC's learning signals, ours beside Stable-Baselines3's, against SAC updates: alpha, the critic
loss and the actor loss, one panel each, one line per side and seed, from the committed cells
(docs/results/paper/sac-TASK-sSEED/metrics.jsonl, one row a generation; docs/results/sb3/TASK-sSEED/
curve.jsonl, one line every 1000 environment steps).

Usage: scripts/sb3-signals.py OUT.png TASK SEED [SEED ...]   (with the set-up's Python, which has
Pillow: "$AERL_PYTHON" scripts/sb3-signals.py docs/figures/sb3/Walker2d-v5.png Walker2d-v5 0 1)
"""

import json
import math
import os
import sys

try:
    from PIL import Image, ImageDraw, ImageFont
except ModuleNotFoundError:
    sys.exit(f"sb3-signals: {sys.executable} has no Pillow: run it with the set-up's Python "
             "(. scripts/setup.sh first, or set AERL_PYTHON=~/.cache/aerl/venv/bin/python)")

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
SIGNALS = [("alpha", "alpha (log scale)", True), ("critic_loss", "critic loss", False), ("actor_loss", "actor loss", False)]
# Ours in blues, SB3's in oranges, one shade per seed.
COLOURS = {"ours": [(31, 119, 180), (100, 160, 220), (20, 60, 120)], "SB3": [(230, 120, 20), (250, 180, 90), (160, 70, 0)]}
W, H, PAD = 420, 300, 50


def series(path, seed_label):
    """(updates, value) pairs of each signal in a metrics or curve file; rows without it skipped."""
    if not os.path.exists(path):
        sys.exit(f"sb3-signals: no {path} (run the cell first: scripts/bench.sh paper or sb3-cells)")
    rows = [json.loads(line) for line in open(path) if line.strip()]
    out = {}
    for key, _, _ in SIGNALS:
        pts = [(r["sac_updates"], r[key]) for r in rows if r.get(key) is not None and r.get("sac_updates")]
        if not pts:
            sys.exit(f"sb3-signals: {path} holds no {key} ({seed_label})")
        out[key] = pts
    return out


def panel(draw, x0, title, lines, log, font):
    """One signal's panel at x offset x0: axes, ticks, the lines."""
    vals = [v for _, pts in lines for _, v in pts]
    f = (lambda v: math.log10(max(v, 1e-6))) if log else (lambda v: v)
    lo, hi = min(map(f, vals)), max(map(f, vals))
    hi = hi if hi > lo else lo + 1
    umax = max(u for _, pts in lines for u, _ in pts)
    px = lambda u: x0 + PAD + (W - 2 * PAD) * u / umax
    py = lambda v: H - PAD - (H - 2 * PAD) * (f(v) - lo) / (hi - lo)
    draw.rectangle([x0 + PAD, PAD, x0 + W - PAD, H - PAD], outline=(0, 0, 0))
    draw.text((x0 + PAD, 15), title, fill=(0, 0, 0), font=font)
    for k in range(5):
        y = lo + (hi - lo) * k / 4
        label = f"{10 ** y:.3g}" if log else f"{y:.3g}"
        draw.text((x0 + 2, H - PAD - (H - 2 * PAD) * k / 4 - 6), label, fill=(80, 80, 80), font=font)
        u = umax * k / 4
        draw.text((px(u) - 12, H - PAD + 5), f"{u / 1000:.0f}k", fill=(80, 80, 80), font=font)
    for colour, pts in lines:
        draw.line([(px(u), py(v)) for u, v in pts], fill=colour, width=2)


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    out, task, seeds = sys.argv[1], sys.argv[2], sys.argv[3:]
    runs = []
    for i, seed in enumerate(seeds):
        ours = series(os.path.join(ROOT, f"docs/results/paper/sac-{task}-s{seed}/metrics.jsonl"), f"ours, seed {seed}")
        sb3 = series(os.path.join(ROOT, f"docs/results/sb3/{task}-s{seed}/curve.jsonl"), f"SB3, seed {seed}")
        runs += [("ours", i, seed, ours), ("SB3", i, seed, sb3)]
    font = ImageFont.load_default(13)
    img = Image.new("RGB", (W * len(SIGNALS), H + 30), "white")
    draw = ImageDraw.Draw(img)
    for j, (key, title, log) in enumerate(SIGNALS):
        lines = [(COLOURS[side][i % 3], s[key]) for side, i, _, s in runs]
        panel(draw, j * W, f"{task}: {title}, against SAC updates", lines, log, font)
    x = PAD
    for side, i, seed, _ in runs:
        draw.line([(x, H + 15), (x + 20, H + 15)], fill=COLOURS[side][i % 3], width=3)
        draw.text((x + 25, H + 8), f"{side}, seed {seed}", fill=(0, 0, 0), font=font)
        x += 130
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    img.save(out)
    print(out)


if __name__ == "__main__":
    main()

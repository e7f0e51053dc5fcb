#!/usr/bin/env bash
# Coordination benchmark of the distributed runtime, on this machine:
#   1. worker utilisation with 1, 8, 32 and 64 worker processes on a sleeping environment
#      (Swimmer-v5, every episode 1,000 steps, each step slowed by --sleep-us), preset `es`
#      with N_ALL = the smallest whole number of rounds of the workers >= 10: busy seconds the workers report / (slots x wall time);
#   2. learner overhead per generation (seconds from a generation's last result to the next
#      generation's first tasks) at N_ALL = 10 with the paper's 256x256 network;
#   3. bytes on the wire per generation against shipping every individual's parameters.
# Usage: scripts/bench.sh cluster [--sleep-us 5000] [--workers "1 8 32 64"] [--generations 4]
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
sleep_us=5000 workers="1 8 32 64" gens=4
while [ $# -gt 0 ]; do
    case "$1" in
        --sleep-us) sleep_us=$2; shift 2 ;;
        --workers) workers=$2; shift 2 ;;
        --generations) gens=$2; shift 2 ;;
        *) echo "usage: scripts/bench.sh cluster [--sleep-us US] [--workers \"1 8 32 64\"] [--generations G]" >&2; exit 2 ;;
    esac
done
# scripts/bench.sh set up, built the binaries and named them.
aerl=${AERL:?run this through scripts/bench.sh $(basename "$0" .sh)}
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT

summary() { # RUN_DIR LABEL N_ALL
    "$AERL_PYTHON" - "$@" <<'PY'
import json, sys
run, label, n_all = sys.argv[1], sys.argv[2], int(sys.argv[3])
rows = [json.loads(l) for l in open(f"{run}/metrics.jsonl")]
first, last = rows[0], rows[-1]   # generation 0 includes start-up: measure from its end
wall = last["wall_time_s"] - first["wall_time_s"]
busy = last["worker_busy_s"] - first["worker_busy_s"]
slots = last["workers"]
over = sorted(r["learner_s"] * 1e3 for r in rows[1:-1]) or [rows[-1]["learner_s"] * 1e3]
gens = len(rows) - 1
sent = (last["bytes_out"] - first["bytes_out"]) / gens
recv = (last["bytes_in"] - first["bytes_in"]) / gens
print(f"{label:<34} slots {slots:>3}  N_ALL {n_all:>3}  {wall / gens:7.2f} s/gen  utilisation {100 * busy / (slots * wall):5.1f}%  "
      f"learner overhead median {over[len(over) // 2]:6.2f} ms (max {over[-1]:6.2f})  sent {sent / 1e3:8.1f} kB/gen  received {recv / 1e3:8.1f} kB/gen")
PY
}

echo "== utilisation: es on Swimmer-v5 (1,000-step episodes), ${sleep_us} us sleep per step, hidden 16"
for w in $workers; do
    # A whole number of rounds of w tasks, at least 10 tasks (even: mirrored pairs).
    n=$(( (10 + w - 1) / w * w )); n=$(( (n + 1) / 2 * 2 ))
    "$aerl" train --preset es --env Swimmer-v5 --generations "$gens" --set n_all=$n --set hidden=16 \
        --set checkpoint_every=0 --local-workers "$w" --worker-step-sleep-us "$sleep_us" --run-dir "$out/u$w" 2>/dev/null
    summary "$out/u$w" "$w worker process(es)" "$n"
done

echo "== learner overhead and bytes: N_ALL = 10, the paper's (256, 256) network on HalfCheetah-v5, 1 worker"
for preset in es aesac; do
    "$aerl" train --preset "$preset" --env HalfCheetah-v5 --generations 12 --set checkpoint_every=0 \
        --local-workers 1 --run-dir "$out/o-$preset" 2>/dev/null
    summary "$out/o-$preset" "$preset, HalfCheetah-v5" 10
done
"$AERL_PYTHON" - "$out/o-es" "$out/o-aesac" <<'PY'
import json, sys
obs, act, h = 17, 6, 256
individual = (obs + 1) * h + (h + 1) * h + (h + 1) * act
naive = 10 * individual * 4          # every individual's parameters, f32, once per generation
for run in sys.argv[1:]:
    rows = [json.loads(l) for l in open(f"{run}/metrics.jsonl")]
    sent = (rows[-1]["bytes_out"] - rows[0]["bytes_out"]) / (len(rows) - 1)
    print(f"bytes out per generation ({run.rsplit('-', 1)[-1]}, HalfCheetah-v5, 1 worker): {sent / 1e3:.1f} kB; "
          f"shipping every individual: {naive / 1e3:.1f} kB; {naive / sent:.1f}x fewer")
PY

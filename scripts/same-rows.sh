#!/usr/bin/env bash
# Do two builds make the same runs? Runs short, small runs of every preset (and the variants
# switched on by a key) with the aerl binaries in BEFORE and in AFTER, then compares their
# metrics rows field by field, all but the runtime fields (clock, workers, wire counters:
# RUNTIME_FIELDS of master/src/outputs/metrics.rs). For refactors that must not change a run.
#
# Usage: scripts/same-rows.sh BEFORE_DIR AFTER_DIR [--out DIR] [--generations N]
#   BEFORE_DIR, AFTER_DIR: directories holding the aerl and aerl-worker binaries of each build
#   (for this working tree: "$CARGO_TARGET_DIR/release" after `cargo build --release`).
# Also compares the policy files and the diversity snapshots, tensor by tensor.
# Prints one line per run, `same` or the first field that differs, and exits 1 on any
# difference. Each run uses one local worker on Hopper-v5 (short early episodes, so every
# preset reaches its SAC updates within a few generations) and takes seconds to a minute.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
usage() { sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p;}' "$0"; }
[ "${1:-}" = -h ] || [ "${1:-}" = --help ] && { usage; exit 0; }
[ $# -ge 2 ] || { usage >&2; exit 2; }
before=$1 after=$2
shift 2
out="$(mktemp -d)" generations=6
while [ $# -gt 0 ]; do
    case "$1" in
        --out) out=$2; shift 2 ;;
        --generations) generations=$2; shift 2 ;;
        *) echo "same-rows.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
for b in "$before" "$after"; do
    [ -x "$b/aerl" ] && [ -x "$b/aerl-worker" ] || { echo "same-rows.sh: $b holds no aerl and aerl-worker binaries" >&2; exit 2; }
done
mkdir -p "$out"
cd "$root"
. scripts/setup.sh
# Every preset at small sizes (`sac` a generation per episode, so more of them; `es` has no SAC
# keys), then the variants a key switches on.
small=(--set hidden=32 --set checkpoint_every=0)
runs=("sac|--set generations=$((generations * 8))" "es|")
for p in aesac aesac-l1 esac esac-adaptive esac-l1 esac-l2 sac-more-data sac-perturbed; do runs+=("$p|"); done
runs+=("aesac|--set cem_rl_steps=2" "aesac|--set crossover_partner=elite" "esac|--set mutation_schedule=decay"
       "aesac|--set replay_source=exploration --set start_steps_at_once=true" "esac|--set shared_episode_seed=false")
status=0
for r in "${runs[@]}"; do
    preset=${r%%|*} extra=${r#*|}
    name="$preset${extra:+-$(echo "$extra" | sed 's/--set //g; s/ /+/g; s/=/-/g')}"
    for side in before after; do
        bin=$before
        [ $side = after ] && bin=$after
        sizes=("${small[@]}")
        [ "$preset" = es ] || sizes+=(--set start_steps=300)
        case $preset in es | sac) ;; *) sizes+=(--set sac_updates_per_phase=40) ;; esac
        # shellcheck disable=SC2086
        "$bin/aerl" train --preset "$preset" --env Hopper-v5 --generations "$generations" \
            --device cpu --local-workers 1 "${sizes[@]}" $extra --run-dir "$out/$side/$name" >"$out/$name-$side.log" 2>&1 ||
            { echo "$name: the $side build failed (log: $out/$name-$side.log)"; status=1; continue 2; }
    done
    "$AERL_PYTHON" - "$out/before/$name/metrics.jsonl" "$out/after/$name/metrics.jsonl" "$name" \
        "$(sed -n '/RUNTIME_FIELDS/,/];/p' master/src/outputs/metrics.rs | grep -o '"[a-z_]*"' | tr -d '"' | tr '\n' ,)" <<'PY' || status=1
import json, sys
before, after, name, runtime = sys.argv[1:5]
skip = set(filter(None, runtime.split(",")))
rows = [[json.loads(l) for l in open(p)] for p in (before, after)]
if len(rows[0]) != len(rows[1]):
    sys.exit(print(f"{name}: {len(rows[0])} rows before, {len(rows[1])} after") or 1)
for g, (a, b) in enumerate(zip(*rows)):
    for k in sorted((set(a) | set(b)) - skip):
        if a.get(k) != b.get(k):
            sys.exit(print(f"{name}: generation {g}: {k} differs: {a.get(k)!r} before, {b.get(k)!r} after") or 1)
# The policies and the diversity snapshots: the same tensors and metadata (their files' bytes
# are not compared: the metadata's key order varies from process to process).
import glob, os
import numpy as np
from safetensors import safe_open
run = [os.path.dirname(p) for p in (before, after)]
files = sorted(os.path.relpath(f, run[0]) for f in glob.glob(f"{run[0]}/**/*.safetensors", recursive=True))
for rel in files:
    a, b = (safe_open(os.path.join(r, rel), "np") for r in run)
    same = a.metadata() == b.metadata() and sorted(a.keys()) == sorted(b.keys())
    if not same or not all(np.array_equal(a.get_tensor(k), b.get_tensor(k)) for k in a.keys()):
        sys.exit(print(f"{name}: {rel} differs") or 1)
print(f"{name}: same ({len(rows[0])} rows, {sum(r.get('sac_updates', 0) > 0 for r in rows[0])} with SAC updates, {len(files)} policy and snapshot files)")
PY
done
exit $status

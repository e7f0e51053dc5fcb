#!/usr/bin/env bash
# Stable-Baselines3 SAC learning cells beside the `sac` preset's: for each TASK:SEED,
# master/benches/sb3_learning.py at 109,000 env steps (the `sac` preset cells reach 100k SAC
# updates at about 109k steps; SB3 makes one update per step after its 10,000 random ones, so
# 99,000), 1 torch thread, SB3's default order `step`, into docs/results/sb3/TASK-sSEED/:
# result.json (the 10 evaluation returns, their mean, versions, CPU, wall time) and curve.jsonl
# (one deterministic episode and SB3's learning signals every 1000 env steps; fields in the
# script's docstring). Cells run one after another. Each is written in a temporary directory
# (${AERL_SB3_TMP:-/tmp/aerl-sb3-cells}/LEARNER[-episode]/TASK-sSEED, its curve flushed row by row, so progress
# shows there) and moved into place only when complete; a cell whose result.json exists is
# skipped, so running this again resumes (a cell cut off midway starts over).
# A cell takes 15 minutes to an hour on one free core, by machine (45-120 env steps a second,
# each with its update, evaluations included).
#
# With --order episode SB3 updates as our `sac` does (after each episode, as many updates as it
# had steps), into docs/results/sb3-episode/TASK-sSEED/: what the order alone changes.
#
# With --learner ours SB3's train() is our SAC learner (the sb3_step example's --serve, built
# here, or AERL_BIN/sb3_step when AERL_BIN names frozen binaries): SB3 collects, ours updates,
# into docs/results/ours-in-sb3[-episode]/TASK-sSEED/. Beside
# SB3's own cells and our `sac` cells it says whether a gap lies in the update or in the data.
#
# Usage: scripts/bench.sh sb3-cells [--order step|episode] [--learner sb3|ours] [TASK:SEED[,SEED...]]...
#   default: Hopper-v5:0,1,2 Walker2d-v5:0,1,2 HalfCheetah-v5:3,4
# Env: AERL_PYTHON (default ~/.cache/aerl/venv/bin/python), AERL_SB3_STEPS (default 109000),
# AERL_SB3_RESULTS (default docs/results/sb3, sb3-episode, ours-in-sb3 or ours-in-sb3-episode),
# AERL_SB3_TMP (default /tmp/aerl-sb3-cells).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
python=${AERL_PYTHON:-$HOME/.cache/aerl/venv/bin/python}
steps=${AERL_SB3_STEPS:-109000}
order=step learner=sb3
while [ $# -gt 0 ]; do
    case $1 in
        --order) order=${2:-}; shift 2 || shift ;;
        --learner) learner=${2:-}; shift 2 || shift ;;
        # The header above is the help, printed as deploy/build-images.sh prints its own.
        -h|--help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p;}' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) break ;;
    esac
done
case $order in
    step) suffix= ;;
    episode) suffix=-episode ;;
    *) echo "sb3-cells: --order must be step or episode, got '$order'" >&2; exit 2 ;;
esac
ours=()
case $learner in
    sb3) results=${AERL_SB3_RESULTS:-$root/docs/results/sb3$suffix} ;;
    ours)
        results=${AERL_SB3_RESULTS:-$root/docs/results/ours-in-sb3$suffix}
        if [ -n "${AERL_BIN:-}" ]; then
            [ -x "$AERL_BIN/sb3_step" ] || { echo "sb3-cells: AERL_BIN=$AERL_BIN has no sb3_step (copy release/examples/sb3_step there)" >&2; exit 1; }
            ours=(--ours "$AERL_BIN/sb3_step")
        else
            # One set-up: build the example, then name where it went.
            bin=$(cd "$root" && . scripts/setup.sh >/dev/null &&
                cargo build -q --release --locked -p aerl-master --example sb3_step >&2 &&
                echo "$CARGO_TARGET_DIR/release/examples/sb3_step")
            ours=(--ours "$bin")
        fi
        ;;
    *) echo "sb3-cells: --learner must be sb3 or ours, got '$learner'" >&2; exit 2 ;;
esac
tmp_root=${AERL_SB3_TMP:-/tmp/aerl-sb3-cells}/$learner$suffix
[ -x "$python" ] || { echo "sb3-cells: no Python at $python (run scripts/setup.sh, or set AERL_PYTHON)" >&2; exit 1; }
"$python" -c 'import stable_baselines3' 2>/dev/null ||
    { echo "sb3-cells: $python has no stable_baselines3: run scripts/setup.sh (scripts/requirements.txt pins it)" >&2; exit 1; }

[ $# -gt 0 ] || set -- Hopper-v5:0,1,2 Walker2d-v5:0,1,2 HalfCheetah-v5:3,4
cells=()
for arg in "$@"; do
    case $arg in *:*) ;; *) echo "sb3-cells: $arg is not TASK:SEED[,SEED...]" >&2; exit 2 ;; esac
    task=${arg%%:*}
    IFS=, read -ra seeds <<< "${arg#*:}"
    for seed in "${seeds[@]}"; do
        [[ $seed =~ ^[0-9]+$ ]] || { echo "sb3-cells: bad seed '$seed' in $arg" >&2; exit 2; }
        cells+=("$task:$seed")
    done
done

. "$root/scripts/bench/provenance.sh"
mkdir -p "$results" "$tmp_root"
for cell in "${cells[@]}"; do
    task=${cell%%:*} seed=${cell#*:}
    name=$task-s$seed dest=$results/$task-s$seed tmp=$tmp_root/$task-s$seed
    if [ -f "$dest/result.json" ]; then
        echo "sb3-cells: $name done already ($dest/result.json), skipped"
        continue
    fi
    [ ! -e "$dest" ] || { echo "sb3-cells: $dest exists without result.json; move it away first" >&2; exit 1; }
    rm -rf "$tmp"
    echo "sb3-cells: $name: $steps env steps, 1 thread, order $order, learner $learner, into $tmp ($(date -u +%FT%TZ))"
    OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$python" "$root/master/benches/sb3_learning.py" \
        --out "$tmp" "${ours[@]}" "$task" "$steps" "$seed" 1 "$order"
    [ -f "$tmp/result.json" ] && [ -s "$tmp/curve.jsonl" ] || { echo "sb3-cells: $name left no result" >&2; exit 1; }
    provenance "$tmp"
    # The temporary directory may be on another file system: copy beside dest, then rename.
    rm -rf "$dest.incoming"
    cp -r "$tmp" "$dest.incoming"
    mv "$dest.incoming" "$dest"
    rm -rf "$tmp"
    echo "sb3-cells: $name done: $("$python" -c 'import json,sys; r=json.load(open(sys.argv[1])); print("return %.1f in %.0f s" % (r["return"], r["wall_time_s"]))' "$dest/result.json")"
done

#!/usr/bin/env bash
# Beyond the replay: does any form of the population beat "the same data, no evolution"? The
# replay-matched controls (sac-more-data, sac-perturbed) and CEM-RL's mechanism (aesac with
# cem_rl_steps), each to the same SAC updates as the committed aesac and sac cells, through
# the paper grid (scripts/bench/paper.sh), one variant per results folder. Resumable.
set -euo pipefail

usage() {
    cat <<'EOF_USAGE'
Usage: scripts/bench.sh beyond-replay [--variants more-data,perturbed,cem-rl]
                                      [--envs HalfCheetah-v5,Walker2d-v5] [--seeds 0,1,2]
                                      [--updates 100000] [--cem-rl-steps 200]

Runs, seed by seed, every variant on every task to --updates SAC updates:
  more-data  preset sac-more-data (N_ALL stochastic episodes of the actor, no evolution)
  perturbed  preset sac-perturbed (N_ALL mutated copies of the actor, no evolution)
  cem-rl     preset aesac with cem_rl_steps = --cem-rl-steps
Cells go to runs/beyond-replay/VARIANT and their small outputs to
docs/results/beyond-replay/VARIANT/PRESET-TASK-sN/ (config.toml, metrics.jsonl, eval.json).
Measured on 2 cores, two cells at a time: a more-data or perturbed cell takes 10-36 minutes, a
cem-rl cell 17-45, by task and machine (its actor steps are actor_steps_s in its metrics).

AERL_BIN=DIR runs fixed binaries (see scripts/bench.sh paper --help).
EOF_USAGE
}

root="$(cd "$(dirname "$0")/../.." && pwd)"
variants=more-data,perturbed,cem-rl envs=HalfCheetah-v5,Walker2d-v5 seeds=0,1,2 updates=100000 steps=200
while [ $# -gt 0 ]; do
    case "$1" in
        --variants) variants=$2; shift 2 ;;
        --envs) envs=$2; shift 2 ;;
        --seeds) seeds=$2; shift 2 ;;
        --updates) updates=$2; shift 2 ;;
        --cem-rl-steps) steps=$2; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "bench.sh beyond-replay: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
[[ $steps =~ ^[1-9][0-9]*$ ]] || { echo "bench.sh beyond-replay: --cem-rl-steps must be a whole number >= 1, got $steps" >&2; exit 2; }
IFS=, read -r -a seed_list <<<"$seeds"
IFS=, read -r -a variant_list <<<"$variants"
for seed in "${seed_list[@]}"; do
    for variant in "${variant_list[@]}"; do
        case "$variant" in
            more-data) grid=(--presets sac-more-data) ;;
            perturbed) grid=(--presets sac-perturbed) ;;
            cem-rl) grid=(--presets aesac --set "cem_rl_steps=$steps") ;;
            *) echo "bench.sh beyond-replay: no variant named '$variant' (more-data, perturbed, cem-rl)" >&2; exit 2 ;;
        esac
        "$root/scripts/bench/paper.sh" "${grid[@]}" --envs "$envs" --seeds "$seed" --updates "$updates" \
            --out "runs/beyond-replay/$variant" --results "docs/results/beyond-replay/$variant"
    done
done

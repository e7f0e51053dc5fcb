#!/usr/bin/env bash
# AERL's benchmarks, one entry point: scripts/bench.sh NAME [ARGUMENTS...]. Each sets itself up
# (scripts/setup.sh), builds what it runs in release and prints its figures against a peer
# measured in the same run. `scripts/bench.sh --help` lists them; `scripts/bench.sh NAME --help`
# (for the scripted ones) says more.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"

usage() {
    cat <<'EOF'
Usage: scripts/bench.sh NAME [ARGUMENTS...]

Minutes:
  sac        SAC updates/s against Stable-Baselines3's on the same shapes and threads
             [--env E] [--updates N] [--threads T] [--hidden H] [--device cpu|cuda]
  sb3-step   our SAC update against SB3's train() step for step: drift per tensor after 1, 10,
             100, 2000 updates, beside SB3 float32's own drift from its float64 run
             [--updates 2000] [--record 1,10,100,2000] [--seed 0] [--device cpu|cuda]
  rollout    env steps/s of a worker rollout against a bare mj_step loop and Gymnasium [STEPS]
  esac       the esac preset at the ESAC reference's workload against its proxy [--rounds N]
  cluster    worker utilisation, learner overhead and bytes per generation [--workers "1 8"]
Hours (resumable, their cells committed under docs/results/):
  paper      the paper's grid: aesac, esac, sac x tasks x seeds to 100,000 SAC updates (--help)
  beyond-replay  the replay-matched controls and CEM-RL's actor steps beside aesac and sac
             [--variants more-data,perturbed,cem-rl] [--envs ...] [--seeds 0,1,2] (--help)
  sb3-cells  SB3 SAC learning cells at 109k env steps beside the sac preset's [--order step|episode]
             [--learner sb3|ours: ours is our SAC update inside SB3's loop] [TASK:SEED,...] (--help)
  learning   the sac preset against SB3 SAC at equal env steps, one process per side
             [--env E] [--steps N] [--seeds 0,1,2] [--threads T] [--only aerl|sb3]
EOF
}

[ $# -ge 1 ] || { usage >&2; exit 2; }
name=$1
shift
case $name in
    -h | --help | help) usage; exit 0 ;;
    paper | beyond-replay | sb3-cells) exec "$root/scripts/bench/$name.sh" "$@" ;;
    "esac" | cluster)
        cd "$root"
        . scripts/setup.sh
        cargo build -q --release --locked -p aerl-master -p aerl-worker --bins
        AERL="$CARGO_TARGET_DIR/release/aerl" exec "scripts/bench/$name.sh" "$@"
        ;;
    sac) package=aerl-master example=bench_sac ;;
    sb3-step) package=aerl-master example=sb3_step ;;
    learning) package=aerl-master example=bench_learning ;;
    rollout) package=aerl-worker example=bench_rollout ;;
    *) echo "scripts/bench.sh: no benchmark named '$name'" >&2; usage >&2; exit 2 ;;
esac
cd "$root"
. scripts/setup.sh
exec cargo run -q --release --locked -p "$package" --example "$example" -- "$@"

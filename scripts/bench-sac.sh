#!/usr/bin/env bash
# SAC update benchmark (master/examples/bench_sac.rs): AERL's SAC vs Stable-Baselines3's, same shapes.
# Usage: scripts/bench-sac.sh [--env HalfCheetah-v5] [--updates 1000] [--threads 2] [--hidden 256] [--device cpu|cuda]
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
"$AERL_PYTHON" -c 'import stable_baselines3' 2>/dev/null || "$AERL_PYTHON" -m pip install -q stable-baselines3==2.9.2
cargo run -q --release -p aerl-master --example bench_sac -- "$@"

#!/usr/bin/env bash
# The SAC update on CUDA, on a machine with a GPU:
#   1. against the CPU path (master/examples/check_cuda.rs): gradients after one update within
#      1e-4 of each network's largest, losses over 20 updates within 1e-3 relative;
#   2. against Stable-Baselines3's train() on the same device, step for step over 100 updates
#      (master/examples/sb3_step: within float32 rounding of SB3's float64 run).
# Usage: scripts/check-cuda.sh [--device cuda|cpu]   (cpu: a dry run of the checks on this machine)
# Exit status: 0 both agree, 1 one does not, 2 no such device.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
cargo run -q --release --locked -p aerl-master --example check_cuda -- "$@"
device=cuda
[ "${1:-}" != --device ] || device=${2:?--device needs cuda or cpu}
cargo run -q --release --locked -p aerl-master --example sb3_step -- --updates 100 --record 1,10,100 --device "$device"

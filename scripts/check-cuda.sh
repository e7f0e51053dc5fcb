#!/usr/bin/env bash
# The SAC update on CUDA against the CPU path (master/examples/check_cuda.rs): gradients after one
# update within 1e-4 of each network's largest, losses over 20 updates within 1e-3 relative.
# Usage: scripts/check-cuda.sh [--device cuda|cpu]   (cpu: a dry run of the check on this machine)
# Exit status: 0 the paths agree, 1 they do not, 2 no such device.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
cargo run -q --release -p aerl-master --example check_cuda -- "$@"

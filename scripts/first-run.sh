#!/usr/bin/env bash
# The first run: AESAC learns InvertedPendulum-v5 (scripts/first-run.toml) in about a minute on
# 2 cores, once the set-up is done (scripts/setup.sh, which this runs), then its plots.
# Usage: scripts/first-run.sh [RUN_DIR]   (default: runs/first-run-DATE-TIME)
set -euo pipefail
cd "$(dirname "$0")/.."
run=${1:-runs/first-run-$(date +%Y%m%d-%H%M%S)}
scripts/aerl train --config scripts/first-run.toml --run-dir "$run"
scripts/aerl plot "$run" >/dev/null
echo "first-run: the plots of the run are in $run/plots/ (return_vs_steps.png: each generation's best return)" >&2

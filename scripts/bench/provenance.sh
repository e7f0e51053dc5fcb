# Sourced by the benchmark scripts: `provenance DIR` writes DIR/provenance.json, what made a
# committed cell, for the results page's stamps (scripts/results-page.py): the code's commit
# (AERL_BIN/COMMIT, written when the binaries were frozen, else the working tree's, "-dirty"
# with uncommitted changes outside docs/) and the CPU's model with its core count.
provenance() {
    local code machine
    if [ -n "${AERL_BIN:-}" ]; then
        code=$(cat "$AERL_BIN/COMMIT" 2>/dev/null || echo unrecorded)
    else
        local tree
        tree=$(dirname "${BASH_SOURCE[0]}")
        code=$(git -C "$tree" rev-parse --short=7 HEAD 2>/dev/null || echo unrecorded)
        # Results the benchmarks write under docs/ do not make the code dirty.
        git -C "$tree" diff --quiet HEAD -- ':(top)' ':(top,exclude)docs' 2>/dev/null || code+=-dirty
    fi
    machine="$(sed -n 's/^model name[[:space:]]*: *//p' /proc/cpuinfo | head -n 1) ($(nproc) cores)"
    printf '{"code": "%s", "machine": "%s"}\n' "$code" "${machine//\"/}" >"$1/provenance.json"
}

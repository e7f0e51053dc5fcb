#!/usr/bin/env bash
# The paper's comparison (Table 2, Fig. 3): aesac, esac and sac, each to the same number of SAC
# updates, through `aerl grid`, then `aerl report` (which also evaluates every run's SAC actor, ES
# mean and best individual over 10 fresh episodes) and `aerl plot`. Resumable: run the same
# command again and finished cells are skipped, an interrupted one resumes from its checkpoint.
set -euo pipefail

usage() {
    cat <<'EOF'
Usage: scripts/bench.sh paper [--out DIR] [--results DIR] [--presets aesac,esac,sac]
                              [--envs HalfCheetah-v5] [--seeds 0,1,2] [--updates 100000]
                              [--local-workers N] [--set KEY=VALUE]...

Runs every preset x task x seed to --updates SAC updates (seed by seed, so that a comparison
is there early), one cell after another, into --out (default runs/paper), then writes the
report (report.md, table2.csv, table3.csv, evaluated.csv) and the figures (plots/) there.

Budget per cell: --updates SAC updates (max_sac_updates) for every preset with SAC. The
population presets make 1000 updates a generation once the replay holds start_steps (10,000)
transitions (aesac's phases catch up the generations the adaptive module skipped), so they run
updates / 1000 generations where the first generation fills the replay (HalfCheetah-v5,
Swimmer-v5) and more where early episodes are short (Hopper-v5, Walker2d-v5) or where only the
exploration episodes feed it (replay_source=exploration); their ceiling is twice that, and
Eq. 13's lambda decays over updates / 1000 generations (n_decay) whatever they run. sac runs
generations of one episode and one update per step after its random start steps (on
HalfCheetah-v5, whose episodes are 1000 steps, updates / 1000 + 9 generations). es, with no
SAC, runs updates / 1000 generations.

--set KEY=VALUE (repeatable) changes a setting in every cell: an ablation. Give it its own
--out and --results, since its cells have the names of the presets' own.

Time: on a 2-core machine of this project (one local worker, torch on both cores), a cell of
100,000 updates takes 10-25 minutes on HalfCheetah-v5, depending on the machine: measured alone
on one, aesac 5.9 s a generation (about 10 minutes a cell), esac 6.3 s (11 minutes), sac 5.2 s
(9.5 minutes); on a slower one about 12-13 s a generation (20-25 minutes). 9 cells: 1.5-3.5
hours. Other work on the machine slows the cells down and shows in their wall times.

After each finished cell its policies are evaluated (aerl eval: eval.json) and its small
outputs (config.toml, metrics.jsonl, eval.json, and provenance.json: the binaries' commit and
the CPU; never checkpoints or policies) copied to --results (default docs/results/paper), and cells found
there are restored into --out first, so a new machine continues the grid instead of rerunning it.

AERL_BIN=DIR runs the aerl and aerl-worker binaries in DIR instead of building the working tree;
DIR/COMMIT (one line: the commit they were built from) goes into each cell's provenance.json.
EOF
}

root="$(cd "$(dirname "$0")/../.." && pwd)"
out=runs/paper results=docs/results/paper presets=aesac,esac,sac envs=HalfCheetah-v5 seeds=0,1,2 updates=100000 workers=() sets=()
while [ $# -gt 0 ]; do
    case "$1" in
        --out) out=$2; shift 2 ;;
        --results) results=$2; shift 2 ;;
        --presets) presets=$2; shift 2 ;;
        --envs) envs=$2; shift 2 ;;
        --seeds) seeds=$2; shift 2 ;;
        --updates) updates=$2; shift 2 ;;
        --local-workers) workers=(--local-workers "$2"); shift 2 ;;
        --set) sets+=(--set "$2"); shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "bench.sh paper: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
[[ $updates =~ ^[0-9]+$ ]] && [ "$updates" -ge 1000 ] || { echo "bench.sh paper: --updates must be a whole number >= 1000, got $updates" >&2; exit 2; }
cd "$root"
if [ -n "${AERL_BIN:-}" ]; then
    # A fixed build (a directory holding aerl and aerl-worker), so that rebuilding the working
    # tree during a long benchmark never changes the binary of its later cells.
    . scripts/setup.sh
    aerl=("$AERL_BIN/aerl")
else
    aerl=(scripts/aerl)
fi

. "$root/scripts/bench/provenance.sh"

preset_of() { sed -n 's/^preset = "\(.*\)"$/\1/p' "$1/config.toml"; }

generations() { # preset -> the generation ceiling of a cell (max_sac_updates ends it before, but for es)
    case "$1" in
        sac) echo $(( updates + 10 )) ;;
        es) echo $(( updates / 1000 )) ;;
        *) echo $(( 2 * updates / 1000 )) ;;
    esac
}

finished() { # cell-dir -> whether the cell has run its budget: --updates SAC updates or its ceiling
    local rows last
    [ -f "$1/metrics.jsonl" ] && [ -f "$1/config.toml" ] || return 1
    rows=$(wc -l <"$1/metrics.jsonl")
    [ "$rows" -ge "$(generations "$(preset_of "$1")")" ] && return 0
    last=$(tail -n 1 "$1/metrics.jsonl" | sed -n 's/.*"sac_updates":\([0-9]*\).*/\1/p')
    [ -n "$last" ] && [ "$last" -ge "$updates" ]
}

# Cells finished on another machine: their small outputs are enough for the grid to skip them.
# A cell of a smaller budget (an older grid's) is left there until this grid's run replaces it.
if [ -d "$results" ]; then
    for cell in "$results"/*/; do
        name=$(basename "$cell")
        [ -f "$cell/metrics.jsonl" ] && [ ! -e "$out/$name" ] || continue
        if ! finished "$cell"; then
            echo "bench.sh paper: $name in $results ran less than $updates updates; running it again" >&2
            continue
        fi
        mkdir -p "$out/$name"
        cp "$cell"/config.toml "$cell"/metrics.jsonl "$out/$name/"
        [ -f "$cell/eval.json" ] && cp "$cell/eval.json" "$out/$name/"
        echo "bench.sh paper: $name restored from $results" >&2
    done
fi

IFS=, read -r -a seed_list <<<"$seeds"
IFS=, read -r -a preset_list <<<"$presets"
for seed in "${seed_list[@]}"; do
    for preset in "${preset_list[@]}"; do
        budget=()
        [ "$preset" = es ] || budget=(--set "max_sac_updates=$updates")
        # Eq. 13's decay keeps the length of the updates' generations, not of the ceiling (for
        # the presets that mutate).
        case "$preset" in sac|es|sac-more-data) ;; *) budget+=(--set "n_decay=$(( updates / 1000 ))") ;; esac
        "${aerl[@]}" grid "$out" --presets "$preset" --envs "$envs" --seeds "$seed" \
            --generations "$(generations "$preset")" "${budget[@]}" ${sets[@]+"${sets[@]}"} ${workers[@]+"${workers[@]}"}
        # The finished cells' small outputs, for the repository.
        IFS=, read -r -a env_list <<<"$envs"
        for env in "${env_list[@]}"; do
            cell="$preset-$env-s$seed"
            # Finished cells only: a cut-short one resumes from its checkpoint, which stays here.
            finished "$out/$cell" || continue
            [ -f "$results/$cell/eval.json" ] && finished "$results/$cell" && continue
            # Its policies over fresh episodes now, while they are here (the results keep no policies).
            "${aerl[@]}" eval "$out/$cell" --episodes 10 >&2
            mkdir -p "$results/$cell"
            cp "$out/$cell/config.toml" "$out/$cell/metrics.jsonl" "$out/$cell/eval.json" "$results/$cell/"
            provenance "$results/$cell"
        done
    done
done

"${aerl[@]}" report "$out" --episodes 10
"${aerl[@]}" plot "$out"
mkdir -p "$results"
cp "$out"/report.md "$out"/table2.csv "$out"/table3.csv "$out"/evaluated.csv "$results/"
echo "bench.sh paper: report in $out/report.md (copied to $results), figures in $out/plots" >&2

#!/usr/bin/env bash
# The `esac` preset at the ESAC reference's own workload against a proxy of the reference, in one
# run. Ours: `aerl train --preset esac --set n_all=20 --set sac_updates_per_phase=950` on
# HalfCheetah-v5 with 1 local worker, 11 generations, seconds per generation over generations
# 1-10 (generation 0 holds the start-up). The proxy: the reference's generation done serially,
# as the reference does it, from its parts measured here: 950 Stable-Baselines3 SAC updates
# (master/benches/sb3_sac.py, batch 256, (256, 256) networks, torch's threads = this machine's
# cores) plus 21 episodes of 1000 steps of Gymnasium with a NumPy (256, 256) policy
# (worker/benches/gym_numpy.py). The proxy runs before and after ours (the machine's speed drifts
# within minutes), and the ratio is taken against their mean.
# Usage: scripts/bench.sh esac [--rounds 1]
set -euo pipefail
here="$(cd "$(dirname "$0")/../.." && pwd)"
rounds=1
while [ $# -gt 0 ]; do
    case "$1" in
        --rounds) rounds=$2; shift 2 ;;
        *) echo "usage: scripts/bench.sh esac [--rounds N]" >&2; exit 2 ;;
    esac
done
[[ $rounds =~ ^[1-9][0-9]*$ ]] || { echo "scripts/bench.sh esac: --rounds takes a whole number >= 1, got $rounds" >&2; exit 2; }
# scripts/bench.sh set up, built the binaries and named them.
aerl=${AERL:?run this through scripts/bench.sh $(basename "$0" .sh)}
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
env=HalfCheetah-v5 updates=950 episodes=21 cores="$(nproc)"

proxy() { # prints the proxy's seconds per generation, and its parts on stderr
    local rate steps
    # The peers' stderr (MuJoCo's warnings) is shown only if one fails.
    rate=$("$AERL_PYTHON" "$here/master/benches/sb3_sac.py" "$env" "$updates" "$cores" cpu 2>"$out/peer.log") || { cat "$out/peer.log" >&2; exit 1; }
    steps=$("$AERL_PYTHON" "$here/worker/benches/gym_numpy.py" "$env" $((episodes * 1000)) 2>"$out/peer.log") || { cat "$out/peer.log" >&2; exit 1; }
    "$AERL_PYTHON" - "$rate" "$steps" "$updates" "$episodes" <<'PY'
import json, sys
rate, steps = float(sys.argv[1]), json.loads(sys.argv[2])["steps_per_s"]
updates, episodes = int(sys.argv[3]), int(sys.argv[4])
u, r = updates / rate, episodes * 1000 / steps
print(f"proxy     {u + r:6.2f} s/gen: {updates} SB3 updates {u:.2f} s ({1e3 / rate:.2f} ms each), "
      f"{episodes} Gymnasium episodes {r:.2f} s ({steps:,.0f} steps/s)", file=sys.stderr)
print(u + r)
PY
}

for r in $(seq 1 "$rounds"); do
    echo "== round $r: $env, N_ALL 20, $updates updates per SAC phase, 1 local worker"
    before=$(proxy)
    "$aerl" train --preset esac --env "$env" --generations 11 --set n_all=20 --set sac_updates_per_phase=$updates \
        --set checkpoint_every=0 --local-workers 1 --run-dir "$out/esac-$r" >/dev/null 2>&1
    after=$(proxy)
    "$AERL_PYTHON" - "$out/esac-$r/metrics.jsonl" "$before" "$after" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
assert len(rows) == 11, f"expected 11 generations, the run wrote {len(rows)}"
ours = (rows[10]["wall_time_s"] - rows[0]["wall_time_s"]) / 10
proxy = (float(sys.argv[2]) + float(sys.argv[3])) / 2
print(f"esac      {ours:6.2f} s/gen over generations 1-10")
print(f"ratio     {proxy / ours:6.2f}x (the proxy's mean {proxy:.2f} s against ours)")
PY
done

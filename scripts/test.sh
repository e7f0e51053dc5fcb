#!/usr/bin/env bash
# AERL's test command: sets everything up (scripts/setup.sh, idempotent), then runs every test
# and closes with one summary line. Extra arguments go to `cargo test` (e.g. `-p aerl-worker`).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
# System tools some tests use: openssl (deploy/make-certs.sh), a TrueType font (aerl plot), and
# for the deployment tests, where a Docker daemon runs, debootstrap (deploy/base-image.sh) and
# readelf (deploy/build-images.sh).
need=()
command -v openssl >/dev/null 2>&1 || need+=(openssl)
[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || [ -n "${AERL_FONT:-}" ] || need+=(fonts-dejavu-core)
# Tests that need a Docker daemon are ignored by default and run where one answers.
harness=()
if docker info >/dev/null 2>&1; then
    command -v debootstrap >/dev/null 2>&1 || need+=(debootstrap)
    command -v readelf >/dev/null 2>&1 || need+=(binutils)
    harness+=(--include-ignored)
else
    echo "aerl tests: no Docker daemon here: the deployment tests (tests/tests/deploy_compose.rs) are skipped" >&2
fi
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "aerl tests: installing ${need[*]}" >&2
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
    else
        echo "aerl tests: need ${need[*]} (Debian: sudo apt-get install ${need[*]})" >&2
        exit 1
    fi
fi
if [ "$#" -eq 0 ]; then set -- --workspace; fi
# The harness's arguments go after the caller's `--`, or after one of our own.
case " $* " in *" -- "*) ;; *) [ ${#harness[@]} -gt 0 ] && set -- "$@" -- ;; esac
log="$(mktemp)"
started="$(mktemp)"
trap 'rm -f "$log" "$started"' EXIT
status=0
# Every process the tests start inherits this mark, so that those left behind can be found.
export AERL_TEST_RUN="tests-$$-$(date +%s%N)"
# One build serves the tests, `scripts/aerl` and the images: the release profile.
cargo test --locked --release --no-fail-fast "$@" ${harness[@]+"${harness[@]}"} 2>&1 | tee "$log" || status=$?
# No learner or worker the tests started may outlive them (those still finishing their last
# episode after a SIGTERM get 10 s).
leftovers() {
    local p exe
    for p in /proc/[0-9]*; do
        exe="$(readlink "$p/exe" 2>/dev/null)" || continue
        case "$(basename "${exe% (deleted)}")" in aerl | aerl-worker) ;; *) continue ;; esac
        tr '\0' '\n' <"$p/environ" 2>/dev/null | grep -qxF "AERL_TEST_RUN=$AERL_TEST_RUN" || continue
        echo "${p#/proc/} $exe"
    done
}
for _ in $(seq 10); do
    left="$(leftovers)"
    [ -z "$left" ] && break
    sleep 1
done
if [ -n "$left" ]; then
    echo "aerl tests: processes the tests started are still running (killed now):" >&2
    echo "$left" >&2
    echo "$left" | awk '{ print $1 }' | xargs -r kill -9
    status=1
fi
awk '/^test result:/ { for (i = 1; i <= NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i; if ($(i+1) ~ /^ignored/) s += $i } }
     END { printf "aerl tests: %d passed, %d failed, %d skipped\n", p, f, s }' "$log"
exit "$status"

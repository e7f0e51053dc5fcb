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
if docker info >/dev/null 2>&1; then
    command -v debootstrap >/dev/null 2>&1 || need+=(debootstrap)
    command -v readelf >/dev/null 2>&1 || need+=(binutils)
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
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
status=0
cargo test "$@" 2>&1 | tee "$log" || status=$?
awk '/^test result:/ { for (i = 1; i <= NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i } }
     END { printf "aerl tests: %d passed, %d failed\n", p, f }' "$log"
exit "$status"

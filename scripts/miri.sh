#!/usr/bin/env bash
# The SAC learner's slice kernels and its row split under Miri (undefined behaviour, data races,
# aliasing): `master/src/algo/sac/tests.rs`, module `miri`. Needs a nightly toolchain with the
# miri component (`rustup toolchain install nightly --component miri,rust-src`); the AVX2 paths
# run too. The tensor views cannot run under Miri: their memory is libtorch's (see the safety
# section of master/src/algo/sac/kernels.rs).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
# Miri builds its own sysroot and dependencies; keep them apart from the release build.
export CARGO_TARGET_DIR="$AERL_CACHE/target-miri"
export MIRIFLAGS="${MIRIFLAGS:--Zmiri-disable-isolation}"
export RUSTFLAGS="${RUSTFLAGS:-} -C target-feature=+avx2"
cargo +nightly miri test -p aerl-master --lib sac::tests::miri "$@"

#!/usr/bin/env bash
# The SAC learner's tests under Valgrind's memcheck, tensor views included: the part of the
# unsafe code that Miri cannot run, because its memory is libtorch's. Memcheck reports a read of
# memory nothing wrote, an access outside an allocation and a use after free. It does not know
# Rust's aliasing or validity rules (a slice over unwritten memory that nobody reads passes):
# those are Miri's (scripts/miri.sh). Needs valgrind (`apt-get install valgrind`).
#
# Runs `master/src/algo/sac/tests.rs` in one thread, leaving out the hundred-update test (under
# memcheck it had not finished after 25 minutes) and the helper-thread test (it times its join).
# About 2 minutes on 2 cores once built. Extra arguments go to the test binary (e.g. a test's
# name, to run only that one).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh >/dev/null
command -v valgrind >/dev/null || { echo "valgrind.sh: valgrind is not installed (apt-get install valgrind)" >&2; exit 1; }
bin=$(cargo test --locked --release -p aerl-master --lib --no-run --message-format=json |
    python3 -c 'import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["kind"] == ["lib"]:
        print(m["executable"])')
[ -x "$bin" ] || { echo "valgrind.sh: cargo named no test binary for aerl-master's library" >&2; exit 1; }
filter=(algo::sac::tests --skip for_a_hundred_updates --skip a_join_takes_back)
[ $# -gt 0 ] && filter=("$@")
# Tests read their fixtures relative to the crate, as `cargo test` runs them.
cd master
exec valgrind --error-exitcode=9 --quiet "$bin" --test-threads=1 "${filter[@]}"

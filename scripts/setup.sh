#!/usr/bin/env bash
# One idempotent set-up for AERL. Source it (`. scripts/setup.sh`) to get a shell environment in which
# `cargo build`, `cargo test` and the binaries work; run it (`bash scripts/setup.sh`) to install and check only.
#
# It keeps everything heavy outside the clone, under $AERL_CACHE (default ~/.cache/aerl):
#   venv/        Python with the pinned torch, mujoco, gymnasium (scripts/requirements.txt)
#   mujoco-lib/  libmujoco.so -> the pip package's libmujoco.so.3.17.0, for mujoco-rs to link
#   target/      the cargo target directory (unless CARGO_TARGET_DIR is already set)
# A second run only checks versions and takes seconds.

_aerl_fail() { echo "aerl setup: $*" >&2; return 1; }

_aerl_setup() {
    local root; root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    local cache="${AERL_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/aerl}"
    local venv="$cache/venv" req="$root/scripts/requirements.txt"
    mkdir -p "$cache" || { _aerl_fail "cannot create the cache directory $cache; set AERL_CACHE to a writable directory"; return 1; }

    command -v cargo >/dev/null 2>&1 || [ -x "$HOME/.cargo/bin/cargo" ] ||
        { _aerl_fail "cargo not found: install Rust 1.95 or newer (https://rustup.rs), then run this again"; return 1; }
    [ -x "$HOME/.cargo/bin/cargo" ] && case ":$PATH:" in *":$HOME/.cargo/bin:"*) ;; *) PATH="$HOME/.cargo/bin:$PATH" ;; esac

    local py="${AERL_BOOTSTRAP_PYTHON:-python3}"
    command -v "$py" >/dev/null 2>&1 || { _aerl_fail "$py not found: install Python 3.10-3.13 with venv and pip (Debian: apt-get install python3-venv)"; return 1; }
    "$py" -c 'import sys; sys.exit(not ((3,10) <= sys.version_info[:2] <= (3,13)))' ||
        { _aerl_fail "$("$py" --version 2>&1) is not supported: torch 2.13 and gymnasium 1.4 need Python 3.10-3.13 (set AERL_BOOTSTRAP_PYTHON)"; return 1; }

    # Python environment: (re)install when the pinned requirements changed since the last install.
    local want; want="$(sha256sum "$req" | cut -d' ' -f1)"
    if [ "$(cat "$venv/.aerl-requirements" 2>/dev/null)" != "$want" ]; then
        echo "aerl setup: installing the pinned Python packages into $venv (torch is ~5 GB; once)" >&2
        [ -x "$venv/bin/python" ] || "$py" -m venv "$venv" ||
            { _aerl_fail "could not create a virtual environment at $venv (Debian: apt-get install python3-venv)"; return 1; }
        "$venv/bin/python" -m pip install -q --disable-pip-version-check -r "$req" ||
            { _aerl_fail "pip could not install scripts/requirements.txt into $venv; see pip's message above, then run this again"; return 1; }
        echo "$want" > "$venv/.aerl-requirements"
    fi

    # Check what we got and find the pieces cargo and the binaries need.
    local facts
    facts="$("$venv/bin/python" - "$req" <<'PY'
import importlib, importlib.metadata, os, sys
want = {}
for line in open(sys.argv[1]):
    line = line.split("#")[0].strip()
    if "==" in line:
        name, version = line.split("==")
        want[name] = version
bad = []
# The few whose import name is not their package's.
import_names = {"PyOpenGL": "OpenGL", "absl-py": "absl"}
for name, version in want.items():
    try:
        importlib.import_module(import_names.get(name, name))
        got = importlib.metadata.version(name)
    except Exception as e:
        bad.append(f"{name}: cannot import ({e})")
        continue
    if got.split("+")[0] != version:
        bad.append(f"{name}: found {got}, need {version}")
if bad:
    print("BAD " + "; ".join(bad))
    sys.exit(0)
import mujoco, torch, gymnasium.envs.mujoco as gm
lib = os.path.join(os.path.dirname(mujoco.__file__), f"libmujoco.so.{mujoco.__version__}")
print("MUJOCO_LIB", lib)
print("TORCH_LIB", os.path.join(os.path.dirname(torch.__file__), "lib"))
print("ASSETS", os.path.join(os.path.dirname(gm.__file__), "assets"))
PY
)" || { _aerl_fail "the Python environment at $venv is broken; delete it and run this again"; return 1; }
    case "$facts" in
        BAD*) rm -f "$venv/.aerl-requirements"
              _aerl_fail "${facts#BAD } -- run this script again to reinstall (or delete $venv)"; return 1 ;;
    esac
    local mujoco_lib torch_lib assets
    mujoco_lib="$(sed -n 's/^MUJOCO_LIB //p' <<<"$facts")"
    torch_lib="$(sed -n 's/^TORCH_LIB //p' <<<"$facts")"
    assets="$(sed -n 's/^ASSETS //p' <<<"$facts")"
    [ -f "$mujoco_lib" ] || { _aerl_fail "the mujoco package has no $mujoco_lib; reinstall with: rm -rf $venv && bash scripts/setup.sh"; return 1; }
    [ -f "$assets/half_cheetah.xml" ] || { _aerl_fail "gymnasium's MuJoCo assets are missing from $assets"; return 1; }

    # mujoco-rs links `libmujoco.so` from MUJOCO_DYNAMIC_LINK_DIR; the binary then needs the versioned soname.
    mkdir -p "$cache/mujoco-lib"
    ln -sfn "$mujoco_lib" "$cache/mujoco-lib/libmujoco.so"
    ln -sfn "$mujoco_lib" "$cache/mujoco-lib/$(basename "$mujoco_lib")"

    export AERL_CACHE="$cache"
    export AERL_PYTHON="$venv/bin/python"
    export AERL_ASSETS="${AERL_ASSETS:-$assets}"
    export MUJOCO_DYNAMIC_LINK_DIR="$cache/mujoco-lib"
    export LIBTORCH_USE_PYTORCH=1
    export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$cache/target}"
    case ":$PATH:" in *":$venv/bin:"*) ;; *) export PATH="$venv/bin:$PATH" ;; esac
    case ":${LD_LIBRARY_PATH:-}:" in *":$cache/mujoco-lib:"*) ;; *)
        export LD_LIBRARY_PATH="$cache/mujoco-lib:$torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;; esac
    # The binaries find libmujoco and libtorch without LD_LIBRARY_PATH too.
    export RUSTFLAGS="-C link-arg=-Wl,-rpath,$cache/mujoco-lib:$torch_lib"
}

if [ "${BASH_SOURCE[0]}" = "$0" ]; then
    set -euo pipefail
    _aerl_setup
    echo "aerl setup: ok (python: $AERL_PYTHON, assets: $AERL_ASSETS, target: $CARGO_TARGET_DIR)"
else
    _aerl_setup
fi

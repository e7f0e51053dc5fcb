#!/usr/bin/env bash
# Builds AERL's images without any image registry, from binaries built on this machine:
#   aerl-worker:TAG        aerl-worker, libmujoco, the MJCF assets
#   aerl-learner:TAG       aerl with libtorch for the CPU (and everything of the worker)
#   aerl-learner-cuda:TAG  the learner plus torch's CUDA libraries (with --cuda)
# on the local Debian base of deploy/base-image.sh. It sources scripts/setup.sh for where the
# libraries are (the Python environment under $AERL_CACHE), stages binaries, libraries and
# assets into a build context under $AERL_CACHE/images/ (never in the repository) and runs
# deploy/Dockerfile with BINARIES=prebuilt. Each image is labelled with a hash of its inputs
# (binaries, libraries, assets, Dockerfile, base image, this script); when an image with that
# label exists it is reused, so a run with nothing changed takes seconds.
#
# Usage: deploy/build-images.sh [--bin-dir DIR] [--cuda] [--tag TAG] [--rebuild]
#   --bin-dir DIR     the directory holding aerl and aerl-worker
#                     (default: ${CARGO_TARGET_DIR:-$AERL_CACHE/target}/release, what scripts/aerl builds)
#   --cuda            also build aerl-learner-cuda (stages ~3 GB of CUDA libraries)
#   --tag TAG         the images' tag (default: latest; docker-compose.yml reads AERL_TAG)
#   --rebuild         build from scratch (docker build --no-cache) even when images with the
#                     same inputs exist
#   --stage-only DIR  only stage the parts below DIR (no Docker; deploy/Dockerfile's `build`
#                     stage uses this)
# Prints what it built or reused and the image sizes on stdout; progress goes to stderr.
# Environment: AERL_CACHE; AERL_BASE_IMAGE (default: the image of deploy/base-image.sh);
# DOCKER_BUILDKIT (default 0, the classic builder, which needs no buildx plugin).
set -euo pipefail

say() { echo "build-images.sh: $*" >&2; }
die() { say "$*"; exit 1; }

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin_dir="" cuda=0 tag=latest rebuild=0 stage_only=""
while [ $# -gt 0 ]; do
    case $1 in
        --bin-dir) bin_dir=${2:?--bin-dir needs a directory}; shift 2 ;;
        --bin-dir=*) bin_dir=${1#*=}; shift ;;
        --cuda) cuda=1; shift ;;
        --tag) tag=${2:?--tag needs a value}; shift 2 ;;
        --tag=*) tag=${1#*=}; shift ;;
        --rebuild) rebuild=1; shift ;;
        --stage-only) stage_only=${2:?--stage-only needs a directory}; shift 2 ;;
        -h | --help) sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p;}' "${BASH_SOURCE[0]}"; exit 0 ;;
        *) die "unknown argument: $1 (see --help)" ;;
    esac
done

# --- Where everything comes from -------------------------------------------------------------
# shellcheck source=../scripts/setup.sh
. "$root/scripts/setup.sh" || die "scripts/setup.sh failed (see above)"
bin_dir=${bin_dir:-$CARGO_TARGET_DIR/release}
for b in aerl aerl-worker; do
    [ -x "$bin_dir/$b" ] || die "no $bin_dir/$b: build the binaries first (scripts/aerl builds both), or pass --bin-dir DIR"
done
bin_dir="$(cd "$bin_dir" && pwd)"
command -v readelf >/dev/null || die "needs readelf (Debian: apt-get install binutils)"
site="$("$AERL_PYTHON" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
torch_lib="$site/torch/lib"
mujoco_lib="$(readlink -f "$MUJOCO_DYNAMIC_LINK_DIR/libmujoco.so")"
[ -f "$torch_lib/libtorch_cpu.so" ] || die "no libtorch in $torch_lib"
[ -d "$AERL_ASSETS" ] || die "no MJCF assets at $AERL_ASSETS"
search=("$(dirname "$mujoco_lib")" "$torch_lib")
for d in "$site"/nvidia/*/lib; do if [ -d "$d" ]; then search+=("$d"); fi; done

# Where a bundled library goes under /opt/aerl: torch's and NVIDIA's keep the wheel's layout
# (torch/lib, nvidia/X/lib), so that torch's $ORIGIN/../../nvidia/X/lib run paths hold.
dest_of() {
    case $1 in
        "$site"/torch/lib/* | "$site"/nvidia/*) echo "${1#"$site"/}" ;;
        *) echo "lib/$(basename "$1")" ;;
    esac
}

# The bundled libraries (those found in $search) that ELF files need, transitively. The others
# (glibc, libstdc++, libgcc_s, libz) come with the base image: each build checks that with ldd.
closure() {
    local -A seen=()
    local queue=("$@") f n d hit
    while [ ${#queue[@]} -gt 0 ]; do
        f=${queue[0]}
        queue=("${queue[@]:1}")
        while read -r n; do
            if [ -z "$n" ] || [ -n "${seen[$n]:-}" ]; then continue; fi
            seen[$n]=1
            hit=""
            for d in "${search[@]}"; do
                if [ -f "$d/$n" ]; then hit="$d/$n"; break; fi
            done
            if [ -n "$hit" ]; then
                echo "$hit"
                queue+=("$hit")
            fi
        done < <(readelf -d "$f" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p')
    done
}

# The parts, one image layer each: DEST (relative to /opt/aerl) -> SOURCE. Libraries change
# rarely and lie below the binaries, which change with every build:
#   worker:       wlib (libmujoco, assets) + wbin (aerl-worker)
#   learner:      wlib + llib (libtorch for the CPU) + lbin (aerl, aerl-worker)
#   learner-cuda: wlib + llib + clib (torch's CUDA half, NVIDIA's libraries) + lbin
declare -A wlib=() wbin=() llib=() lbin=() clib=()
add() { # part dest source
    local -n ap=$1
    ap[$2]=$3
}
have() { # dest -> whether a library part already holds it
    [ -n "${wlib[$1]:-}" ] || [ -n "${llib[$1]:-}" ] || [ -n "${clib[$1]:-}" ]
}

wbin[bin/aerl-worker]="$bin_dir/aerl-worker"
lbin[bin/aerl-worker]="$bin_dir/aerl-worker"
lbin[bin/aerl]="$bin_dir/aerl"
while read -r l; do
    case $l in "$site"/torch/* | "$site"/nvidia/*)
        die "aerl-worker needs $(basename "$l"): the worker must link neither libtorch nor CUDA" ;;
    esac
    add wlib "$(dest_of "$l")" "$l"
done < <(closure "$bin_dir/aerl-worker")
while IFS= read -r -d '' a; do
    add wlib "assets/${a#"$AERL_ASSETS"/}" "$a"
done < <(find "$AERL_ASSETS" -type f -print0)
while read -r l; do
    have "$(dest_of "$l")" || add llib "$(dest_of "$l")" "$l"
done < <(closure "$bin_dir/aerl")

if [ "$cuda" = 1 ]; then
    # libtorch_cuda.so holds torch's CUDA backend and registers it when loaded (aerl does not
    # link it); libtorch.so is the umbrella library of both halves. NVIDIA's directories come
    # whole, since torch and cuDNN open parts of them at run time, less what torch never loads.
    roots=()
    for n in libtorch.so libtorch_cuda.so libtorch_cuda_linalg.so libtorch_nvshmem.so libcaffe2_nvrtc.so libc10_cuda.so; do
        [ -f "$torch_lib/$n" ] || die "$torch_lib/$n is missing: --cuda needs the CUDA build of torch (the PyPI wheel)"
        roots+=("$torch_lib/$n")
    done
    while read -r l; do
        have "$(dest_of "$l")" || add clib "$(dest_of "$l")" "$l"
    done < <(printf '%s\n' "${roots[@]}"; closure "${roots[@]}"
             find "$site"/nvidia/*/lib -maxdepth 1 -name '*.so*' -type f \
                 ! -name 'libcufftw.so*' ! -name 'libnvblas.so*' ! -name 'libcusolverMg.so*' ! -name '*.alt.so*')
fi

# --- What the images carry: /opt/aerl/LIBRARIES.txt and /opt/aerl/licenses/ -------------------
# The pip package (name-version) of every staged library and asset, from the packages' RECORDs.
declare -A owner=()
while IFS=' ' read -r dist rel; do owner[$rel]=$dist; done < <(
    for r in "$site"/*.dist-info/RECORD; do
        dist=$(basename "$(dirname "$r")" .dist-info)
        cut -d, -f1 "$r" | sed "s|^|$dist |"
    done)
dist_version() { # dist-info name glob -> its version
    local d
    for d in "$site"/$1-*.dist-info; do
        if [ -d "$d" ]; then basename "$d" .dist-info | sed 's/^[^-]*-//'; return; fi
    done
    echo unknown
}
torch_version=$(sed -n "s/^__version__ = '\(.*\)'/\1/p" "$site/torch/version.py")
torch_cuda=$(sed -n "s/^cuda: .* = '\(.*\)'/\1/p" "$site/torch/version.py")
cudnn_version=$(dist_version 'nvidia_cudnn_cu*')

list_part() { # part -> "PATH  PACKAGE" lines
    local -n lp=$1
    local dest
    for dest in "${!lp[@]}"; do
        printf '%-60s %s\n' "/opt/aerl/$dest" "${owner[${lp[$dest]#"$site"/}]:-"?"}"
    done
}
libraries_txt() { # image parts...
    local image=$1 p
    shift
    echo "# /opt/aerl/LIBRARIES.txt of $image: what it carries (made by deploy/build-images.sh)."
    echo "# /opt/aerl/bin: aerl-worker$([ "$image" = aerl-worker ] || echo ' and aerl'), built on the host, debug info stripped."
    echo "mujoco $(dist_version mujoco) (libmujoco), gymnasium $(dist_version gymnasium) (MJCF assets)"
    for p in "$@"; do
        case $p in
            llib) echo "torch $torch_version: libtorch_cpu and libc10, with the two CUDA runtime libraries libtorch_cpu links (libcudart, libcupti)" ;;
            clib) echo "torch's CUDA half (libtorch_cuda), CUDA ${torch_cuda:-none} (torch's build), cuDNN $cudnn_version, NCCL $(dist_version 'nvidia_nccl_cu*'), cuBLAS $(dist_version nvidia_cublas); libcuda.so.1 comes from the host's driver" ;;
        esac
    done
    echo
    for p in "$@"; do list_part "$p"; done | LC_ALL=C sort
}

# --- Staging ---------------------------------------------------------------------------------
put() { # source dest: a hard link (same file system) or a copy; binaries are stripped copies
    mkdir -p "$(dirname "$2")"
    case $2 in
        */bin/*)
            if command -v strip >/dev/null; then
                strip --strip-debug -o "$2" "$1"
            else
                say "no strip (binutils): $(basename "$1") keeps its debug info"
                cp "$1" "$2"
            fi ;;
        *) ln -f "$1" "$2" 2>/dev/null || cp -f "$1" "$2" ;;
    esac
}
stage_part() { # dir part [image parts...]: the files, then LIBRARIES.txt and licences if asked
    local dir=$1 dest d lic
    local -n sp=$2
    shift 2
    local -A dists=()
    rm -rf "$dir"
    mkdir -p "$dir"
    for dest in "${!sp[@]}"; do
        put "${sp[$dest]}" "$dir/$dest"
        d=${owner[${sp[$dest]#"$site"/}]:-}
        if [ -n "$d" ]; then dists[$d]=1; fi
    done
    # The licences of the bundled packages (NVIDIA's libraries come under NVIDIA's licence).
    for d in "${!dists[@]}"; do
        for lic in "$site/$d.dist-info"/licenses/* "$site/$d.dist-info"/LICENSE*; do
            if [ -f "$lic" ]; then
                mkdir -p "$dir/licenses/$d"
                cp "$lic" "$dir/licenses/$d/"
            fi
        done
    done
    if [ $# -gt 0 ]; then libraries_txt "$@" >"$dir/LIBRARIES.txt"; fi
}
stage_all() { # dir
    stage_part "$1/wlib" wlib aerl-worker wlib
    stage_part "$1/wbin" wbin
    stage_part "$1/llib" llib aerl-learner wlib llib
    stage_part "$1/lbin" lbin
    if [ "$cuda" = 1 ]; then stage_part "$1/clib" clib aerl-learner-cuda wlib llib clib; fi
}

if [ -n "$stage_only" ]; then
    stage_all "$stage_only"
    say "staged into $stage_only: $(du -sh "$stage_only" | cut -f1)"
    exit 0
fi

# --- Base image, inputs, builds --------------------------------------------------------------
command -v docker >/dev/null || die "needs the docker command line and a running Docker daemon"
docker info >/dev/null 2>&1 || die "cannot reach the Docker daemon (is it running; may this user use it?)"
work="$AERL_CACHE/images"
mkdir -p "$work"
exec 9>"$work/.lock"
flock 9 # one build at a time: builds share the context directory and the tags

base=${AERL_BASE_IMAGE:-$("$root/deploy/base-image.sh")}
base_id=$(docker image inspect -f '{{.Id}}' "$base" 2>/dev/null) || die "base image $base does not exist"

# The Dockerfile without its `build` stage: the classic builder builds every stage before the
# target, and that one starts from rust:1.95-bookworm, which no registry here can give.
dockerfile="$work/Dockerfile.prebuilt"
sed '/^# --- build stage: begin/,/^# --- build stage: end/d' "$root/deploy/Dockerfile" >"$dockerfile.tmp"
mv "$dockerfile.tmp" "$dockerfile"
if grep -q '^FROM .* AS build$' "$dockerfile"; then die "deploy/Dockerfile: cannot cut out the build stage (its begin/end markers)"; fi

# sha256 of files, cached by (size, mtime, inode, path): hashing the CUDA libraries takes half
# a minute, a warm run only stats them.
sums="$work/sha256.cache"
declare -A sum_of=()
if [ -f "$sums" ]; then
    while IFS=' ' read -r s k; do sum_of[$k]=$s; done <"$sums"
fi
new_sums=()
file_sum() { # file -> REPLY (sha256), MODE
    local st k
    st=$(stat -Lc '%s:%.9Y:%i:%a' "$1")
    MODE=${st##*:}
    k="${st%:*}:$(readlink -f "$1")"
    REPLY=${sum_of[$k]:-}
    if [ -z "$REPLY" ]; then
        REPLY=$(sha256sum <"$1" | cut -d' ' -f1)
        sum_of[$k]=$REPLY
        new_sums+=("$REPLY $k")
    fi
}
part_lines() { # part -> PART_LINES+=("part dest sha256 mode")
    local -n pp=$1
    local dest
    for dest in "${!pp[@]}"; do
        file_sum "${pp[$dest]}"
        PART_LINES+=("$1 $dest $REPLY $MODE")
    done
}
common=$({
    sha256sum <"$dockerfile"
    sha256sum <"${BASH_SOURCE[0]}"
    echo "base $base_id torch $torch_version"
    strip --version 2>/dev/null | head -1 || true
} | sha256sum | cut -d' ' -f1)
target_hash() { # target parts... -> REPLY
    local t=$1 p
    shift
    PART_LINES=()
    for p in "$@"; do part_lines "$p"; done
    REPLY=$({ echo "$t $common"; printf '%s\n' "${PART_LINES[@]}" | LC_ALL=C sort; } | sha256sum | cut -d' ' -f1)
}
declare -A hash=()
target_hash worker wlib wbin
hash[worker]=$REPLY
target_hash learner wlib llib lbin
hash[learner]=$REPLY
targets=(worker learner)
if [ "$cuda" = 1 ]; then
    target_hash learner-cuda wlib llib clib lbin
    hash[learner-cuda]=$REPLY
    targets+=(learner-cuda)
fi
if [ ${#new_sums[@]} -gt 0 ]; then printf '%s\n' "${new_sums[@]}" >>"$sums"; fi

ctx="$work/context"
staged=""
report=()
for t in "${targets[@]}"; do
    img="aerl-$t:$tag"
    h=${hash[$t]}
    found=""
    if [ "$rebuild" = 0 ]; then
        found=$(docker images -q --no-trunc --filter "label=org.aerl.inputs=$h" | head -1)
    fi
    if [ -n "$found" ]; then
        docker tag "$found" "$img"
        report+=("reused $img (inputs ${h:0:12})")
        continue
    fi
    if [ -z "$staged" ]; then
        say "staging the build context in $ctx"
        rm -rf "$ctx"
        mkdir -p "$ctx/deploy"
        cp "$dockerfile" "$ctx/deploy/Dockerfile"
        stage_all "$ctx/stage"
        staged=yes
    fi
    # The classic builder sends the whole context: leave out what the target's stages never read.
    case $t in
        worker) printf 'stage/llib\nstage/lbin\nstage/clib\n' ;;
        learner) printf 'stage/clib\n' ;;
        *) : ;;
    esac >"$ctx/.dockerignore"
    say "building $img (inputs ${h:0:12})"
    start=$(date +%s)
    no_cache=()
    if [ "$rebuild" = 1 ]; then no_cache=(--no-cache); fi
    DOCKER_BUILDKIT=${DOCKER_BUILDKIT:-0} docker build "${no_cache[@]}" -f "$ctx/deploy/Dockerfile" --target "$t" \
        --build-arg BASE_IMAGE="$base" --build-arg BINARIES=prebuilt \
        --build-arg WORKER_INPUTS="${hash[worker]}" --build-arg LEARNER_INPUTS="${hash[learner]}" \
        --build-arg CUDA_INPUTS="${hash[learner-cuda]:-none}" \
        --build-arg TORCH_VERSION="$torch_version" --build-arg CUDA_VERSION="${torch_cuda:-none}" \
        --build-arg CUDNN_VERSION="$cudnn_version" \
        -t "$img" "$ctx" >&2 || die "docker build of $img failed (see above)"
    # The prebuilt stage's image is a copy of the context: no cache worth keeping.
    docker images -q --filter label=org.aerl.stage=prebuilt --filter dangling=true | xargs -r docker rmi >/dev/null 2>&1 || true
    # Every binary and torch library finds what it needs in the image alone (but libcuda.so.1,
    # which the NVIDIA container runtime brings from the host's driver).
    missing=$(docker run --rm --entrypoint /bin/sh "$img" -c \
        'for f in /opt/aerl/bin/* /opt/aerl/torch/lib/*.so; do if [ -e "$f" ]; then ldd "$f" | sed "s|^|$f: |"; fi; done' |
        grep 'not found' | grep -v 'libcuda\.so\.1' || true)
    [ -z "$missing" ] || die "$img lacks libraries: $missing"
    docker run --rm "$img" --help >/dev/null || die "$img: --help failed"
    report+=("built $img (inputs ${h:0:12}) in $(($(date +%s) - start)) s")
done
rm -f "$ctx/.dockerignore"

for r in "${report[@]}"; do echo "$r"; done
for t in "${targets[@]}"; do
    docker image inspect -f '{{.Size}}' "aerl-$t:$tag" | awk -v i="aerl-$t:$tag" '{ printf "%s %.0f MB\n", i, $1 / 1e6 }'
done

#!/usr/bin/env bash
# Makes AERL's local Debian bookworm base image without any image registry: a `debootstrap
# --variant=minbase` root file system (no documentation, locales, man pages or apt lists),
# imported into Docker with `docker import`. It is made once: a second call finds the image and
# returns at once; a Docker daemon that lost its images re-imports the root file system kept in
# ${AERL_CACHE:-~/.cache/aerl}/base/ without running debootstrap again.
#
# Usage: deploy/base-image.sh [TAG]        (default TAG: aerl-base:bookworm; prints TAG on stdout)
# Environment: AERL_CACHE (cache root), AERL_DEBIAN_MIRROR (default http://deb.debian.org/debian).
# Needs root (debootstrap makes device nodes and chroots) and installs debootstrap with apt-get
# when it is missing. deploy/build-images.sh calls it; images built from it use it as BASE_IMAGE.
set -euo pipefail

tag=${1:-aerl-base:bookworm}
suite=bookworm
mirror=${AERL_DEBIAN_MIRROR:-http://deb.debian.org/debian}
dir="${AERL_CACHE:-$HOME/.cache/aerl}/base"
tarball="$dir/debian-$suite-minbase.tar.gz"

say() { echo "base-image.sh: $*" >&2; }
die() { say "$*"; exit 1; }

command -v docker >/dev/null || die "needs the docker command line and a running Docker daemon"
if docker image inspect "$tag" >/dev/null 2>&1; then
    echo "$tag"
    exit 0
fi

mkdir -p "$dir"
# One maker at a time (tests may call this in parallel); the others wait and reuse its work.
exec 9>"$dir/.lock"
flock 9
if docker image inspect "$tag" >/dev/null 2>&1; then
    echo "$tag"
    exit 0
fi

if [ ! -s "$tarball" ]; then
    [ "$(id -u)" = 0 ] || die "making the root file system needs root (debootstrap); run it as root once, later calls only import $tarball"
    if ! command -v debootstrap >/dev/null; then
        command -v apt-get >/dev/null || die "needs debootstrap (Debian/Ubuntu: apt-get install debootstrap)"
        say "installing debootstrap"
        apt-get install -y --no-install-recommends debootstrap >&2 ||
            die "apt-get could not install debootstrap; install it, then run this again"
    fi
    root="$dir/rootfs.tmp"
    rm -rf "$root"
    say "debootstrap $suite (minbase) from $mirror into $root (a minute or two, once)"
    keyring=/usr/share/keyrings/debian-archive-keyring.gpg
    [ -f "$keyring" ] || die "needs Debian's archive keys to check the packages: apt-get install debian-archive-keyring"
    debootstrap --variant=minbase --keyring="$keyring" "$suite" "$root" "$mirror" >"$dir/debootstrap.log" 2>&1 ||
        die "debootstrap failed; its log: $dir/debootstrap.log"

    # Keep future package installs small, as Debian's -slim images do.
    cat >"$root/etc/dpkg/dpkg.cfg.d/aerl-slim" <<'EOF'
# AERL base image: no documentation, manuals or translations.
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
path-exclude /usr/share/lintian/*
EOF
    cat >"$root/etc/apt/apt.conf.d/aerl-slim" <<'EOF'
// AERL base image: no recommends, no package cache or translations left behind.
APT::Install-Recommends "false";
APT::Install-Suggests "false";
Acquire::Languages "none";
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/*.bin || true"; };
EOF
    printf 'deb %s %s main\ndeb %s %s-updates main\ndeb http://security.debian.org/debian-security %s-security main\n' \
        "$mirror" "$suite" "$mirror" "$suite" "$suite" >"$root/etc/apt/sources.list"
    find "$root/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete
    find "$root/usr/share/doc" -mindepth 1 -type d -empty -delete
    rm -rf "$root"/usr/share/{man,info,lintian}/* "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/* \
        "$root"/var/cache/debconf/*-old "$root"/var/log/* "$root"/tmp/* "$root"/root/.bash_history
    find "$root/usr/share/locale" -mindepth 1 -maxdepth 1 -not -name locale.alias -exec rm -rf {} +
    : >"$root/etc/hostname"
    # The daemon provides /dev, /proc and /sys; the image only needs the empty directories.
    tar --numeric-owner -C "$root" --exclude='./dev/*' --exclude='./proc/*' --exclude='./sys/*' -czf "$tarball.tmp" .
    mv "$tarball.tmp" "$tarball"
    rm -rf "$root"
    say "root file system kept in $tarball ($(du -h "$tarball" | cut -f1))"
fi

sum=$(sha256sum "$tarball" | cut -d' ' -f1)
say "importing $tarball as $tag"
docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["bash"]' \
    --change "LABEL org.aerl.base.suite=$suite org.aerl.base.variant=minbase org.aerl.base.rootfs-sha256=$sum" \
    --message "AERL base: Debian $suite minbase (deploy/base-image.sh)" \
    "$tarball" "$tag" >/dev/null
echo "$tag"

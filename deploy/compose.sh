#!/usr/bin/env bash
# Runs Docker Compose with whichever tool this host has: `docker compose` (the v2 plugin) when
# `docker compose version` works, else `docker-compose` (1.29 works with docker-compose.yml).
# Every argument goes through unchanged, e.g.:
#   deploy/compose.sh up --scale worker=4
#   deploy/compose.sh -f docker-compose.yml -f deploy/compose/tls.yml up --scale worker=4
set -euo pipefail

usage() {
    cat <<'USAGE'
Usage: deploy/compose.sh [COMPOSE ARGUMENTS...]

Runs `docker compose ARGUMENTS...` (the Compose v2 plugin) if `docker compose version` works,
else `docker-compose ARGUMENTS...` if docker-compose is installed, else exits with status 2.
The arguments are passed through unchanged; either tool may also be called directly, with
AERL_UID and AERL_GID set to the user the containers run as (default 10001, never root), who
must be able to write the runs directory and read the mounted key and credential files.
Before `up`, `run`, `start` and `create` it makes the runs directory (AERL_RUNS, default ./runs)
and, run as root, gives it and the key and credential files the services mount to 10001.

  deploy/compose.sh up --scale worker=4
  deploy/compose.sh -f docker-compose.yml -f deploy/compose/gpu.yml up --scale worker=8
  deploy/compose.sh help        the chosen tool's own help
USAGE
}

case "${1:-}" in
    -h|--help) usage; exit 0 ;;
esac

# The containers run as the user who runs this (docker-compose.yml's `user`), so that the runs,
# keys and credentials on the host stay theirs; for root, as 10001:10001, never root. That user
# must be able to write the runs directory and read the key and credential files the services
# mount: a user's own files are; for root, this gives that user the runs directory and the files
# compose/tls.yml and compose/publish.yml mount (never ca.key), and says so.
uid=$(id -u) gid=$(id -g)
[ "$uid" != 0 ] || uid=10001 gid=10001
export AERL_UID=${AERL_UID:-$uid} AERL_GID=${AERL_GID:-$gid}
# Whether the command starts containers: its subcommand (the first of these words) is one of them.
starts=0
for a in "$@"; do case $a in up | run | start | create) starts=1; break ;; esac; done
case $starts in
    1)
        runs=${AERL_RUNS:-./runs}
        mkdir -p "$runs"
        if [ "$(id -u)" = 0 ]; then
            given=()
            [ "$(stat -c %u "$runs")" = "$AERL_UID" ] || { chown "$AERL_UID:$AERL_GID" "$runs"; given+=("$runs"); }
            certs=${AERL_CERTS:-./certs} creds=${AERL_CREDENTIALS:-./credentials}
            for f in "$certs"/learner.key "$certs"/worker.key "$creds"/learner.dict "$creds"/worker*.cred; do
                [ -f "$f" ] && [ "$(stat -c %u "$f")" != "$AERL_UID" ] || continue
                chown "$AERL_UID:$AERL_GID" "$f"
                given+=("$f")
            done
            [ ${#given[@]} -eq 0 ] ||
                echo "deploy/compose.sh: the containers run as $AERL_UID:$AERL_GID; gave it ${given[*]}" >&2
        fi
        ;;
esac

if command -v docker >/dev/null 2>&1 && docker compose version >/dev/null 2>&1; then
    exec docker compose "$@"
elif command -v docker-compose >/dev/null 2>&1; then
    exec docker-compose "$@"
else
    echo "deploy/compose.sh: neither \`docker compose\` (the Docker Compose v2 plugin) nor \`docker-compose\` is installed; install one of them" >&2
    exit 2
fi

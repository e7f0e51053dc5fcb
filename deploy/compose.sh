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
The arguments are passed through unchanged; either tool may also be called directly.

  deploy/compose.sh up --scale worker=4
  deploy/compose.sh -f docker-compose.yml -f deploy/compose/gpu.yml up --scale worker=8
  deploy/compose.sh help        the chosen tool's own help
USAGE
}

case "${1:-}" in
    -h|--help) usage; exit 0 ;;
esac

if command -v docker >/dev/null 2>&1 && docker compose version >/dev/null 2>&1; then
    exec docker compose "$@"
elif command -v docker-compose >/dev/null 2>&1; then
    exec docker-compose "$@"
else
    echo "deploy/compose.sh: neither \`docker compose\` (the Docker Compose v2 plugin) nor \`docker-compose\` is installed; install one of them" >&2
    exit 2
fi

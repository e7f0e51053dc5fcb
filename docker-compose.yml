# AERL on one Docker host: the learner, whose own Zenoh router workers connect to, and any
# number of stateless worker containers on the project's private network. Nothing is published
# on the host: only containers on this project's network (which only the host's Docker users can
# start) reach the router, so the learner trusts that network without credentials. To let workers
# of other hosts in, add deploy/compose/publish.yml (a published port, worker credentials) or
# deploy/compose/tls.yml (mutual TLS). Workers may come and go; the run's results do not depend
# on how many there are.
#
# With a registry and the internet (builds the images from the sources; BuildKit, Compose v2):
#   docker compose up --build --scale worker=4
# Without a registry (images from binaries built on the host, see deploy/README.md):
#   deploy/build-images.sh && docker compose up --scale worker=4
# Stop: `docker compose stop` (or Ctrl-C): the learner finishes its generation, with its own
# cores if the workers stopped first, checkpoints and exits. Continue the run with the worker
# containers serving it (--use-aliases gives the container the name `learner` the workers dial):
#   docker compose run --rm --use-aliases learner resume /runs/aesac-HalfCheetah-v5-s0
# A run of your own: docker compose run --rm --use-aliases learner train --preset esac ... --run-dir /runs/NAME
# GPU learner: -f docker-compose.yml -f deploy/compose/gpu.yml; mutual TLS and access control:
# -f docker-compose.yml -f deploy/compose/tls.yml; both together work (deploy/README.md).
# Environment: AERL_RUNS (host directory of the runs, default ./runs), AERL_TAG (image tag,
# default latest), AERL_WORKER_SLOTS (rollouts per worker container, default 1: scale the
# containers, not the slots), RUST_LOG; with publish.yml, AERL_PUBLISH and AERL_CREDENTIALS.
# Works with docker compose v2 and docker-compose 1.29.
services:
  learner:
    image: aerl-learner:${AERL_TAG:-latest}
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: learner
    command: ["train", "--preset", "aesac", "--env", "HalfCheetah-v5", "--seed", "0", "--generations", "100",
              "--run-dir", "/runs/aesac-HalfCheetah-v5-s0"]
    environment:
      # Where workers come from, for every aerl command run in this service (train, resume, grid):
      # the workers of this project on the router's port, none started inside the container.
      - AERL_LISTEN=tcp/0.0.0.0:7447
      - AERL_LOCAL_WORKERS=0
      # The project's network: nothing outside this compose project reaches the router.
      - AERL_TRUST_NETWORK_WITHOUT_AUTH=true
      - RUST_LOG
    volumes:
      - "${AERL_RUNS:-./runs}:/runs"
    <<: &locked
      # Never root: the user who runs deploy/compose.sh (it sets AERL_UID and AERL_GID; for root,
      # 10001), on a read-only root filesystem, with no capabilities and no way to gain any.
      user: "${AERL_UID:-10001}:${AERL_GID:-10001}"
      read_only: true
      tmpfs: [/tmp]
      cap_drop: [ALL]
      security_opt: ["no-new-privileges:true"]
    init: true
    # SIGTERM: the learner finishes the generation in flight, checkpoints and exits.
    stop_grace_period: 2m
  worker:
    image: aerl-worker:${AERL_TAG:-latest}
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: worker
    command: ["--connect", "tcp/learner:7447", "--slots", "${AERL_WORKER_SLOTS:-1}"]
    environment: [RUST_LOG]
    depends_on: [learner]
    <<: *locked
    init: true
    # SIGTERM: a worker finishes its running episodes; the learner re-issues anything unfinished.
    stop_grace_period: 1m

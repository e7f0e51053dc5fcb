# AERL on one Docker host: the learner, whose own Zenoh router is the only published port, and
# any number of stateless worker containers that connect to it over the project's network.
# Workers may come and go; the run's results do not depend on how many there are.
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
# Environment: AERL_RUNS (host directory of the runs, default ./runs), AERL_PUBLISH (host side
# of the router port, default 7447 on every interface; e.g. 127.0.0.1:7447), AERL_TAG (image
# tag, default latest), AERL_WORKER_SLOTS (rollouts per worker container, default 1: scale the
# containers, not the slots), RUST_LOG.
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
      - RUST_LOG
    volumes:
      - "${AERL_RUNS:-./runs}:/runs"
    ports:
      - "${AERL_PUBLISH:-7447}:7447"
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
    init: true
    # SIGTERM: a worker finishes its running episodes; the learner re-issues anything unfinished.
    stop_grace_period: 1m

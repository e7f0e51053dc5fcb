# AERL on one Docker host: the learner (whose own Zenoh router the workers connect to) and
# worker containers. Workers may come and go; the run's results do not depend on how many.
#   docker compose up --build --scale worker=8
# The run directory (metrics, checkpoints, policies) is ./runs on the host; after a stop,
# continue with: docker compose run learner resume /runs/aesac-HalfCheetah-v5-s0
# Workers on other hosts: aerl-worker --connect tcp/THIS_HOST:7447 (or, across networks you do
# not trust, TLS and access control: deploy/README.md).
services:
  learner:
    build: { context: ., dockerfile: deploy/Dockerfile, target: learner }
    command: ["train", "--preset", "aesac", "--env", "HalfCheetah-v5", "--seed", "0",
              "--listen", "tcp/0.0.0.0:7447", "--local-workers", "0",
              "--run-dir", "/runs/aesac-HalfCheetah-v5-s0"]
    volumes: ["./runs:/runs"]
    ports: ["7447:7447"]
    # SIGTERM: the learner finishes its generation and checkpoints.
    stop_grace_period: 5m
  worker:
    build: { context: ., dockerfile: deploy/Dockerfile, target: worker }
    command: ["--connect", "tcp/learner:7447", "--slots", "1"]
    depends_on: [learner]
    deploy: { replicas: 4 }
    # SIGTERM: a worker finishes its episode; anything unfinished is re-issued.
    stop_grace_period: 30s

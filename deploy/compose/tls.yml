# Compose override: mutual TLS and access control between learner and workers, with the
# configs deploy/zenoh/learner.json5 and worker.json5 (see deploy/README.md for what they allow).
# The certificates come from deploy/make-certs.sh; the learner's must name the service `learner`,
# which is the name the workers dial and check:
#   deploy/make-certs.sh certs learner
#   docker compose -f docker-compose.yml -f deploy/compose/tls.yml up --scale worker=4
# AERL_CERTS is the certificate directory (default ./certs); it is mounted at /work/certs, where
# the configs' relative certs/... paths point (the containers' working directory is /work).
# Continue a run as with the base file, with both files:
#   docker compose -f docker-compose.yml -f deploy/compose/tls.yml run --rm --use-aliases learner resume /runs/RUN
services:
  learner:
    environment:
      # The config's TLS endpoint tls/0.0.0.0:7447 is the only one: no plain TCP listener.
      - AERL_LISTEN=
      - AERL_ZENOH_CONFIG=deploy/zenoh/learner.json5
    volumes:
      - "${AERL_CERTS:-./certs}:/work/certs:ro"
      - "./deploy/zenoh:/work/deploy/zenoh:ro"
  worker:
    command: ["--zenoh-config", "deploy/zenoh/worker.json5", "--connect", "tls/learner:7447",
              "--slots", "${AERL_WORKER_SLOTS:-1}"]
    volumes:
      - "${AERL_CERTS:-./certs}:/work/certs:ro"
      - "./deploy/zenoh:/work/deploy/zenoh:ro"

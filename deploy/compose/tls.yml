# Compose override: mutual TLS and access control between learner and workers, with the
# configs deploy/zenoh/learner.json5 and worker.json5 (see deploy/README.md for what they allow).
# The certificates come from deploy/make-certs.sh; the learner's must name the service `learner`,
# which is the name the workers dial and check:
#   deploy/make-certs.sh certs learner
#   docker compose -f docker-compose.yml -f deploy/compose/tls.yml up --scale worker=4
# AERL_CERTS is the certificate directory (default ./certs); each service gets only its own key
# and certificate and the CA's certificate, at /work/certs, where the configs' relative certs/...
# paths point (the containers' working directory is /work). Nothing is published on the host:
# add deploy/compose/publish.yml's ports for workers of other hosts.
# Continue a run as with the base file, with both files:
#   docker compose -f docker-compose.yml -f deploy/compose/tls.yml run --rm --use-aliases learner resume /runs/RUN
services:
  learner:
    environment:
      # The config's TLS endpoint tls/0.0.0.0:7447 is the only one: no plain TCP listener.
      - AERL_LISTEN=
      - AERL_ZENOH_CONFIG=deploy/zenoh/learner.json5
      # The config decides who gets in (mutual TLS, access control).
      - AERL_TRUST_NETWORK_WITHOUT_AUTH=false
    volumes:
      - "${AERL_CERTS:-./certs}/ca.pem:/work/certs/ca.pem:ro"
      - "${AERL_CERTS:-./certs}/learner.pem:/work/certs/learner.pem:ro"
      - "${AERL_CERTS:-./certs}/learner.key:/work/certs/learner.key:ro"
      - "./deploy/zenoh/learner.json5:/work/deploy/zenoh/learner.json5:ro"
  worker:
    command: ["--zenoh-config", "deploy/zenoh/worker.json5", "--connect", "tls/learner:7447",
              "--slots", "${AERL_WORKER_SLOTS:-1}"]
    volumes:
      - "${AERL_CERTS:-./certs}/ca.pem:/work/certs/ca.pem:ro"
      - "${AERL_CERTS:-./certs}/worker.pem:/work/certs/worker.pem:ro"
      - "${AERL_CERTS:-./certs}/worker.key:/work/certs/worker.key:ro"
      - "./deploy/zenoh/worker.json5:/work/deploy/zenoh/worker.json5:ro"

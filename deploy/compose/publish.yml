# Compose override: the learner's router published on the host, for workers of other hosts, and
# worker credentials at its door (every worker, the project's own included, presents one).
# Make the credentials first, one identity per worker host (replicas of one container share one):
#   aerl credentials credentials --workers 1       (or: docker run --rm -v "$PWD/credentials:/c" \
#                                                    aerl-learner credentials /c/new --workers 1)
#   docker compose -f docker-compose.yml -f deploy/compose/publish.yml up --scale worker=4
# A worker on another host: aerl-worker --connect tcp/THIS_HOST:7447 --credentials worker1.cred
# AERL_PUBLISH is the host side of the port (default 127.0.0.1:7447; 7447 alone is every
# interface); AERL_CREDENTIALS the credential directory (default ./credentials). The learner
# gets the dictionary, each worker only its own credential.
services:
  learner:
    environment:
      - AERL_TRUST_NETWORK_WITHOUT_AUTH=false
      - AERL_LEARNER_CREDENTIALS=/credentials/learner.dict
    volumes:
      - "${AERL_CREDENTIALS:-./credentials}/learner.dict:/credentials/learner.dict:ro"
    ports:
      - "${AERL_PUBLISH:-127.0.0.1:7447}:7447"
  worker:
    environment:
      - AERL_CREDENTIALS=/credentials/worker.cred
    volumes:
      - "${AERL_CREDENTIALS:-./credentials}/worker0.cred:/credentials/worker.cred:ro"

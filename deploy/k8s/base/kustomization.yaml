# AERL on Kubernetes, the part shared by every variant: the learner (StatefulSet, its volume for
# run directories, the Service of its Zenoh router), the workers (Deployment), the access-control
# configs (ConfigMap) and the TLS certificates (two Secrets). Deploy an overlay, not this
# directory: overlays/cpu or overlays/gpu add the learner's CPU or GPU resources (README.md).
#
# Needs kubectl 1.27 or newer (kustomize v5). Before the first build, make the certificates:
#   deploy/make-certs.sh deploy/k8s/base/certs aerl-learner aerl-learner.aerl.svc aerl-learner.aerl.svc.cluster.local
namespace: aerl

resources:
  - learner.yaml
  - worker.yaml
  # The ConfigMap aerl-zenoh: deploy/zenoh/learner.json5 and worker.json5, as they are.
  - ../../zenoh

secretGenerator:
  # Each side gets only its own key: a worker pod never holds the learner's.
  - name: aerl-learner-tls
    type: Opaque
    files:
      - certs/ca.pem
      - certs/learner.pem
      - certs/learner.key
  - name: aerl-worker-tls
    type: Opaque
    files:
      - certs/ca.pem
      - certs/worker.pem
      - certs/worker.key

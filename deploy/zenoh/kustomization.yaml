# The Zenoh configs of this directory as the ConfigMap `aerl-zenoh`, for the Kubernetes manifests
# (deploy/k8s/base lists this directory among its resources; kustomize reads a generator's files
# only from within its own kustomization's directory, so the generator lives here).
configMapGenerator:
  - name: aerl-zenoh
    files:
      - learner.json5
      - worker.json5

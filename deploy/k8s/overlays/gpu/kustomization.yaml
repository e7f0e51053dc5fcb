# AERL with the learner on a GPU node: the base (../../base), the CUDA learner image, one
# nvidia.com/gpu and `--set device=cuda` (training fails loudly rather than falling back to CPU).
#   kubectl apply -k deploy/k8s/overlays/gpu        (see ../../README.md first: certificates)
# The nodes need the NVIDIA device plugin, which provides the nvidia.com/gpu resource.
resources:
  - ../../base

images:
  - name: aerl-learner
    newName: aerl-learner-cuda

patches:
  - path: learner-gpu.yaml
  # Appends `--set device=cuda` to the learner's arguments (container 0 must be the learner).
  - target:
      kind: StatefulSet
      name: aerl-learner
    patch: |-
      - op: test
        path: /spec/template/spec/containers/0/name
        value: learner
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: --set
      - op: add
        path: /spec/template/spec/containers/0/args/-
        value: device=cuda

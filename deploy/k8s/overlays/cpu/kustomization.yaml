# AERL with the learner on CPU: the base (../../base) plus the learner's CPU resources.
#   kubectl apply -k deploy/k8s/overlays/cpu        (see ../../README.md first: certificates)
# Image aerl-learner (CPU libtorch); torch needs several cores.
resources:
  - ../../base

patches:
  - path: learner-cpu.yaml

# Compose override: the learner on one NVIDIA GPU, with the aerl-learner-cuda image (libtorch
# and its CUDA libraries; /opt/aerl/LIBRARIES.txt and the image's labels say which). Needs the
# NVIDIA driver and the NVIDIA Container Toolkit on the host.
#   deploy/build-images.sh --cuda       (no registry; with one: add --build below)
#   docker compose -f docker-compose.yml -f deploy/compose/gpu.yml up --scale worker=8
# AERL_DEVICE=cuda is `aerl train --device cuda`: training refuses to start, and says why, if
# torch sees no GPU (no fallback to the CPU). Combines with deploy/compose/tls.yml.
services:
  learner:
    image: aerl-learner-cuda:${AERL_TAG:-latest}
    build:
      target: learner-cuda
    environment:
      - AERL_DEVICE=cuda
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]

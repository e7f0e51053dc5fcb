# AERL's images, one Dockerfile, three targets:
#   worker        aerl-worker, libmujoco and the MJCF assets (no torch, no Python)
#   learner       aerl with libtorch for the CPU, plus everything of `worker` (local workers)
#   learner-cuda  learner plus the CUDA libraries of the torch wheel (GPU nodes)
# Build arguments:
#   BASE_IMAGE  the runtime base (default debian:bookworm-slim; deploy/build-images.sh gives the
#               local debootstrap image of deploy/base-image.sh)
#   BINARIES    where binaries and libraries come from:
#               build     (default) the `build` stage compiles them: needs rust:1.95-bookworm
#                         from a registry, PyPI and crates.io, and BuildKit (which skips the
#                         stages a target does not use)
#               prebuilt  the directory stage/ of the build context, staged by
#                         deploy/build-images.sh from binaries built on the host
# With a registry, from the repository root:
#   docker compose up --build
#   docker build -f deploy/Dockerfile --target worker -t aerl-worker .
# Without one: deploy/build-images.sh (stages the context, builds every target).
#
# Everything lives under /opt/aerl: bin/, lib/ (libmujoco), assets/ (MJCF), torch/lib/ and
# nvidia/*/lib/ in the torch wheel's relative places (torch's $ORIGIN/../../nvidia/*/lib run
# paths find the CUDA libraries), LIBRARIES.txt (what the image carries), licenses/.
# Layers: base, libraries (rarely change), binaries (change with every build) on top.
ARG BASE_IMAGE=debian:bookworm-slim
ARG BINARIES=build
ARG RUST_IMAGE=rust:1.95-bookworm

# --- build stage: begin (deploy/build-images.sh leaves this block out: the classic builder
# builds every stage before the target, and would pull this one's image for BINARIES=prebuilt)
FROM ${RUST_IMAGE} AS build
# scripts/setup.sh is bash.
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3 python3-venv binutils \
    && rm -rf /var/lib/apt/lists/*
ENV AERL_CACHE=/var/cache/aerl
WORKDIR /src
COPY . .
# One layer: the Python environment (torch, ~5 GB) and the cargo target directory are deleted
# once the binaries and the libraries the images need are staged into /stage.
RUN . scripts/setup.sh \
    && cargo build --release --locked --bin aerl --bin aerl-worker \
    && bash deploy/build-images.sh --stage-only /stage --cuda --bin-dir "$CARGO_TARGET_DIR/release" \
    && rm -rf "$AERL_CACHE" /usr/local/cargo/registry
# --- build stage: end

# The staged directory of deploy/build-images.sh. deploy/Dockerfile comes along only so that
# this COPY also works in the repository's context (no stage/ there), where the classic builder
# (docker-compose 1.x) runs this stage too.
FROM scratch AS prebuilt
COPY deploy/Dockerfile stag[e] /stage/
LABEL org.aerl.stage=prebuilt

FROM ${BINARIES} AS binaries

FROM ${BASE_IMAGE} AS runtime
COPY --from=binaries /stage/wlib/ /opt/aerl/
ENV PATH=/opt/aerl/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    LD_LIBRARY_PATH=/opt/aerl/lib \
    AERL_ASSETS=/opt/aerl/assets
WORKDIR /work
# Never root: a numeric user with no entry, home or files on the image (compose runs the
# containers as the user who starts them, Kubernetes as this one).
USER 10001:10001

FROM runtime AS worker
ARG WORKER_INPUTS=build
COPY --from=binaries /stage/wbin/ /opt/aerl/
LABEL org.opencontainers.image.title="aerl-worker" \
      org.opencontainers.image.description="AERL rollout worker: MuJoCo and the Gymnasium MJCF assets, no libtorch (/opt/aerl/LIBRARIES.txt)" \
      org.aerl.inputs="${WORKER_INPUTS}"
ENTRYPOINT ["aerl-worker"]
CMD ["--help"]

FROM runtime AS learner-libs
COPY --from=binaries /stage/llib/ /opt/aerl/
ENV LD_LIBRARY_PATH=/opt/aerl/lib:/opt/aerl/torch/lib:/opt/aerl/nvidia/cu13/lib

FROM learner-libs AS learner
ARG LEARNER_INPUTS=build
COPY --from=binaries /stage/lbin/ /opt/aerl/
LABEL org.opencontainers.image.title="aerl-learner" \
      org.opencontainers.image.description="AERL learner, libtorch on the CPU, with aerl-worker for local workers (/opt/aerl/LIBRARIES.txt)" \
      org.aerl.inputs="${LEARNER_INPUTS}"
ENTRYPOINT ["aerl"]
CMD ["--help"]

FROM learner-libs AS learner-cuda
ARG CUDA_INPUTS=build
ARG TORCH_VERSION=2.13.0+cu130
ARG CUDA_VERSION=13.0
ARG CUDNN_VERSION=9.20.0.48
COPY --from=binaries /stage/clib/ /opt/aerl/
ENV LD_LIBRARY_PATH=/opt/aerl/lib:/opt/aerl/torch/lib:/opt/aerl/nvidia/cu13/lib:/opt/aerl/nvidia/cudnn/lib:/opt/aerl/nvidia/nccl/lib:/opt/aerl/nvidia/cusparselt/lib:/opt/aerl/nvidia/nvshmem/lib \
    NVIDIA_VISIBLE_DEVICES=all \
    NVIDIA_DRIVER_CAPABILITIES=compute,utility
COPY --from=binaries /stage/lbin/ /opt/aerl/
LABEL org.opencontainers.image.title="aerl-learner-cuda" \
      org.opencontainers.image.description="AERL learner with libtorch and its CUDA libraries (/opt/aerl/LIBRARIES.txt)" \
      org.aerl.torch="${TORCH_VERSION}" \
      org.aerl.cuda="${CUDA_VERSION}" \
      org.aerl.cudnn="${CUDNN_VERSION}" \
      org.aerl.inputs="${CUDA_INPUTS}"
ENTRYPOINT ["aerl"]
CMD ["--help"]

# Images of AERL: `worker` (aerl-worker, MuJoCo, the task assets; no libtorch) and `learner`
# (aerl with libtorch, plus aerl-worker for local workers). Built from the repository root:
#   docker build -f deploy/Dockerfile --target worker -t aerl-worker .
#   docker build -f deploy/Dockerfile --target learner -t aerl-learner .
# Everything lives under /opt/aerl, the path scripts/setup.sh bakes into the binaries' rpath.

FROM rust:1.95-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-venv python3-pip \
    && rm -rf /var/lib/apt/lists/*
ENV AERL_CACHE=/opt/aerl
WORKDIR /src
COPY . .
RUN bash scripts/setup.sh && . scripts/setup.sh && cargo build --release --bins \
    && cp "$CARGO_TARGET_DIR/release/aerl" "$CARGO_TARGET_DIR/release/aerl-worker" /opt/aerl/ \
    && rm -rf "$CARGO_TARGET_DIR"

FROM debian:bookworm-slim AS worker
RUN apt-get update && apt-get install -y --no-install-recommends python3 python3-venv \
    && rm -rf /var/lib/apt/lists/*
# Only MuJoCo and the Gymnasium assets: the worker never links libtorch.
RUN python3 -m venv /opt/aerl/venv \
    && /opt/aerl/venv/bin/pip install --no-cache-dir mujoco==3.17.0 gymnasium==1.4.0 numpy==2.4.6 \
    && mkdir -p /opt/aerl/mujoco-lib \
    && ln -s /opt/aerl/venv/lib/python3.11/site-packages/mujoco/libmujoco.so.3.17.0 /opt/aerl/mujoco-lib/libmujoco.so \
    && ln -s /opt/aerl/venv/lib/python3.11/site-packages/mujoco/libmujoco.so.3.17.0 /opt/aerl/mujoco-lib/libmujoco.so.3.17.0
COPY --from=build /opt/aerl/aerl-worker /usr/local/bin/aerl-worker
ENV AERL_ASSETS=/opt/aerl/venv/lib/python3.11/site-packages/gymnasium/envs/mujoco/assets
ENTRYPOINT ["aerl-worker"]

FROM debian:bookworm-slim AS learner
RUN apt-get update && apt-get install -y --no-install-recommends python3 libgomp1 \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /opt/aerl/venv /opt/aerl/venv
COPY --from=build /opt/aerl/mujoco-lib /opt/aerl/mujoco-lib
COPY --from=build /opt/aerl/aerl /opt/aerl/aerl-worker /usr/local/bin/
ENV AERL_ASSETS=/opt/aerl/venv/lib/python3.11/site-packages/gymnasium/envs/mujoco/assets
WORKDIR /work
ENTRYPOINT ["aerl"]

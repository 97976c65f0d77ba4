# The hrl image: every binary (hrl-orchestrator, hrl-replay, hrl-learner, hrl-actor,
# hrl-eval, hrl) plus the Python venv the actors and the learner load at run time.
#
#   docker build -f deploy/Dockerfile -t hrl:latest .        # from the repository root
#
# Two stages on the same Debian release, with the venv at the same path in both: the
# binaries find libtorch through an rpath to <venv>/.../torch/lib and libpython through the
# system's libpython3.11 (DESIGN.md section 3), so the venv must not move after the build.
# The venv comes from envs/requirements.lock (torch==2.11.0 for tch 0.24). The CPU wheel
# runs everywhere; on GPU nodes use a CUDA build of torch 2.11.0 in the lock and request
# nvidia.com/gpu for the learner.

ARG DEBIAN=bookworm
ARG VENV=/opt/hrl/venv

# --- build ---------------------------------------------------------------------------------
FROM rust:1.95-${DEBIAN} AS build
ARG VENV
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      python3 python3-venv python3-dev libpython3.11 protobuf-compiler libssl-dev pkg-config \
      clang \
 && rm -rf /var/lib/apt/lists/*
COPY envs/requirements.lock /tmp/requirements.lock
RUN python3 -m venv ${VENV} \
 && ${VENV}/bin/pip install -q --upgrade pip \
 && ${VENV}/bin/pip install -q --no-deps -r /tmp/requirements.lock \
 && ${VENV}/bin/python -c "import torch, dm_control, mujoco, numpy"
WORKDIR /src
COPY . .
# What scripts/setup.sh writes into .cargo/config.toml, for this venv.
ENV PYO3_PYTHON=${VENV}/bin/python \
    PYTHON_SYS_EXECUTABLE=${VENV}/bin/python \
    LIBTORCH_CXX11_ABI=1
RUN export LIBTORCH="$(${VENV}/bin/python -c 'import os, torch; print(os.path.realpath(os.path.dirname(torch.__file__)))')" \
 && rm -f .cargo/config.toml target \
 && cargo build --release --locked --workspace --bins \
 && mkdir -p /out \
 && for bin in hrl-orchestrator hrl-replay hrl-learner hrl-actor hrl-eval hrl; do \
      if [ -f target/release/$bin ]; then cp target/release/$bin /out/; fi; \
    done

# --- run -----------------------------------------------------------------------------------
FROM debian:${DEBIAN}-slim
ARG VENV
# libpython for pyo3, EGL/Mesa for headless dm_control rendering, libssl for the Kubernetes
# client, ca-certificates for the API server's TLS, coreutils/sed for the actor entrypoint.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libpython3.11 python3 libssl3 ca-certificates \
      libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libopengl0 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build ${VENV} ${VENV}
COPY --from=build /out/ /usr/local/bin/
COPY envs /opt/hrl/envs
ENV HRL_ENVS_PATH=/opt/hrl/envs \
    MUJOCO_GL=egl \
    PATH=${VENV}/bin:/usr/local/bin:/usr/bin:/bin
# Not root: the pods need no privilege. The data volumes must be writable by this uid.
RUN useradd --uid 10001 --create-home hrl \
 && mkdir -p /var/lib/hrl /var/lib/hrl-replay /var/lib/hrl-actor /var/lib/hrl-eval \
 && chown hrl /var/lib/hrl /var/lib/hrl-replay /var/lib/hrl-actor /var/lib/hrl-eval
USER 10001
WORKDIR /var/lib/hrl
CMD ["hrl-orchestrator", "--help"]

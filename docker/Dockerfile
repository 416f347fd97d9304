# syntax=docker/dockerfile:1
# TEDi Stream server image: tedi-serve on the bundled model, as a non-root user.
# Build from the repository root (docs/deploy.md):
#   CPU:  docker build -f docker/Dockerfile -t tedi-stream:cpu .
#   CUDA: docker build -f docker/Dockerfile -t tedi-stream:cuda \
#           --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 .
# The CUDA wheels bring their own CUDA libraries: the host needs only the NVIDIA driver and
# the container toolkit (docker run --gpus all). TEDI_DEVICE=auto picks the GPU when it is seen.
# Every runtime dependency is installed at its version in docker/requirements.lock (written by
# `.ci/setup lock`, checked by tests/server/test_lock.py); only a CUDA build's own NVIDIA
# libraries are not in it: that torch build pins them itself.
# Layers, least changed first: Python and torch, the other dependencies (from the lock alone),
# then the package, so an edit to the code rebuilds only the last layer. The source is
# bind-mounted for the installs (BuildKit), never copied into a layer of its own.

ARG PYTHON_IMAGE=python:3.11-slim-bookworm
FROM ${PYTHON_IMAGE}

ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

# The user, its crash-recovery folder (TEDI_STATE_DIR in compose.yaml: a named volume there
# starts with this folder's owner), and torch from the index that picks its build (CPU, or a
# CUDA variant with its NVIDIA libraries); the next layer sets its dependencies to the lock's
# versions. This layer, the largest, depends on the torch version and index alone, so a change
# to the lock keeps it.
RUN useradd --create-home --uid 10001 --user-group --shell /usr/sbin/nologin tedi \
    && install -d -o 10001 -g 10001 -m 0700 /var/lib/tedi/state \
    && python -m venv /opt/venv \
    && pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"

# Every other runtime dependency exactly as locked, and nothing more (--no-deps): one the lock
# lacks fails `pip check` below instead of arriving at whatever version is newest that day.
RUN --mount=type=bind,source=docker/requirements.lock,target=/tmp/requirements.lock \
    pip install --no-deps -r /tmp/requirements.lock

RUN --mount=type=bind,target=/src,rw pip install --no-deps /src/clients/python /src \
    && pip check

USER 10001:10001
WORKDIR /home/tedi

ENV TEDI_HOST=0.0.0.0 \
    TEDI_PORT=8000 \
    TEDI_CACHE_DIR=/home/tedi/.cache/tedi-stream \
    MPLCONFIGDIR=/tmp/matplotlib
EXPOSE 8000

# Liveness (GET /livez): a draining or full replica stays healthy; only a dead engine is not.
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-m", "tedi_server.healthcheck"]

CMD ["tedi-serve"]

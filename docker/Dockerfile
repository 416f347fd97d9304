# syntax=docker/dockerfile:1
# TEDi Stream server image: tedi-serve on the bundled model, as a non-root user.
# Build from the repository root (docs/deploy.md):
#   CPU:  docker build -f docker/Dockerfile -t tedi-stream:cpu .
#   CUDA: docker build -f docker/Dockerfile -t tedi-stream:cuda \
#           --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 .
# The CUDA wheels bring their own CUDA libraries: the host needs only the NVIDIA driver and
# the container toolkit (docker run --gpus all). TEDI_DEVICE=auto picks the GPU when it is seen.
# Layers, least changed first: Python, torch, the other dependencies (from pyproject.toml
# alone), then the package, so an edit to the code rebuilds only the last layer. The source is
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

RUN useradd --create-home --uid 10001 --user-group --shell /usr/sbin/nologin tedi \
    && python -m venv /opt/venv \
    && pip install --index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"

# The project's dependencies but its own client (clients/python, installed from the source below).
RUN --mount=type=bind,source=pyproject.toml,target=/tmp/pyproject.toml \
    --mount=type=bind,source=clients/python/pyproject.toml,target=/tmp/client.toml \
    python -c "import tomllib; deps = [d for f in ('/tmp/pyproject.toml', '/tmp/client.toml') for d in tomllib.load(open(f, 'rb'))['project']['dependencies'] if not d.startswith('tedi-stream-client')]; print(chr(10).join(deps))" > /tmp/requirements.txt \
    && pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt

RUN --mount=type=bind,target=/src,rw pip install --no-deps /src/clients/python /src

USER 10001:10001
WORKDIR /home/tedi

ENV TEDI_HOST=0.0.0.0 \
    TEDI_PORT=8000 \
    TEDI_CACHE_DIR=/home/tedi/.cache/tedi-stream \
    MPLCONFIGDIR=/tmp/matplotlib
EXPOSE 8000

# A draining replica answers 503 too: it is on its way out (docs/deploy.md).
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-m", "tedi_server.healthcheck"]

CMD ["tedi-serve"]

# syntax=docker/dockerfile:1
#
# gesturelets service image.
#
#   CPU (default):   docker build -t gesturelets .
#   NVIDIA CUDA:     docker build -t gesturelets:cuda   --build-arg VARIANT=cuda .
#   Jetson (L4T):    docker build -t gesturelets:jetson --build-arg VARIANT=jetson .   (on the Jetson, JetPack 6)
#
#   docker run -d -p 8000:8000 -v gesturelets-data:/data -e GESTURE_API_TOKEN=change-me gesturelets
#   (CUDA: add --gpus all; Jetson: add --runtime nvidia)
#
# The server listens on 0.0.0.0 inside the container, so it refuses to start without GESTURE_API_TOKEN.
# Everything it writes (SQLite, clips, models) goes to the /data volume. See docs/deployment.md.
#
# VARIANT picks the base image (build args CPU_BASE / CUDA_BASE / JETSON_BASE override each one) and
# whether the CPU onnxruntime is replaced by onnxruntime-gpu (ONNXRUNTIME_PACKAGE, from
# PIP_EXTRA_INDEX_URL on Jetson). BuildKit (the default builder) only pulls the base it uses.

ARG VARIANT=cpu
ARG CPU_BASE=python:3.12-slim-bookworm
ARG CUDA_BASE=nvidia/cuda:12.6.3-cudnn-runtime-ubuntu24.04
ARG JETSON_BASE=nvcr.io/nvidia/l4t-jetpack:r36.4.0

FROM ${CPU_BASE} AS base-cpu
ENV ONNXRUNTIME_PACKAGE="" PIP_EXTRA_INDEX_URL=""

# onnxruntime-gpu >= 1.19 on PyPI is built for CUDA 12 + cuDNN 9, which this base provides. (For the
# TensorRT provider use a base with TensorRT, e.g. nvcr.io/nvidia/tensorrt; without it the service
# falls back to CUDA with one log line.)
FROM ${CUDA_BASE} AS base-cuda
ENV ONNXRUNTIME_PACKAGE="onnxruntime-gpu" PIP_EXTRA_INDEX_URL=""

# JetPack 6 (CUDA 12.6, cuDNN, TensorRT, Python 3.10, aarch64): onnxruntime-gpu from NVIDIA's Jetson AI
# Lab package index (PyPI has no CUDA build for aarch64).
FROM ${JETSON_BASE} AS base-jetson
ENV ONNXRUNTIME_PACKAGE="onnxruntime-gpu" PIP_EXTRA_INDEX_URL="https://pypi.jetson-ai-lab.io/jp6/cu126"

FROM base-${VARIANT}
ARG VARIANT
# empty = keep the variant's choice; e.g. --build-arg ONNXRUNTIME=onnxruntime-gpu==1.20.1
ARG ONNXRUNTIME=""

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    DEBIAN_FRONTEND=noninteractive

# The CUDA and L4T bases are plain Ubuntu: give them Python with venv (the python base has it). On
# aarch64 a dependency without a wheel for this Python (e.g. pycocotools) is built: add a compiler.
RUN if ! python3 -c "import venv, ensurepip" >/dev/null 2>&1; then \
        apt-get update \
        && apt-get install -y --no-install-recommends python3 python3-venv python3-pip ca-certificates \
           $([ "$(uname -m)" = aarch64 ] && echo build-essential python3-dev) \
        && rm -rf /var/lib/apt/lists/*; \
    fi \
    && python3 -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

WORKDIR /opt/gesturelets
COPY pyproject.toml README.md NOTICE ./
COPY gesturelets ./gesturelets
COPY static ./static
COPY openapi ./openapi

# Editable install: the dashboard (static/) and openapi/ are served from this folder, beside the code.
# The online detector's kernels are compiled here, into a numba cache the service user may write
# (the code folder is root's, and numba only uses a cache it can write to), so that a container does
# not compile them at each start; on another CPU model numba compiles them again, into the same cache.
ENV NUMBA_CACHE_DIR=/opt/numba-cache
RUN pip install --upgrade pip setuptools wheel \
    && pip install -e . \
    && ORT="${ONNXRUNTIME:-$ONNXRUNTIME_PACKAGE}" \
    && if [ -n "$ORT" ] && [ "$ORT" != "onnxruntime" ]; then \
           pip uninstall -y onnxruntime && pip install "$ORT"; \
       fi \
    && python -c "import onnxruntime as ort, cv2; print('variant ${VARIANT}: onnxruntime', ort.__version__, ort.get_available_providers(), 'opencv', cv2.__version__)" \
    && gesturelets --help >/dev/null \
    && python -c "from gesturelets.recognition.model_io import load_default_model; from gesturelets.recognition.online import warm_up; print('online detector compiled in %.1f s' % warm_up(load_default_model()))" \
    && python -c "from gesturelets.recognition.tuning_kernels import warm_up; print('training kernels compiled in %.1f s' % warm_up())"

RUN useradd --system --uid 10001 --user-group --create-home --home-dir /home/gesturelets gesturelets \
    && mkdir -p /data \
    && chown gesturelets:gesturelets /data \
    && chown -R gesturelets:gesturelets "$NUMBA_CACHE_DIR"

ENV GESTURE_DATA_DIR=/data \
    GESTURE_HOST=0.0.0.0 \
    GESTURE_PORT=8000
VOLUME ["/data"]
USER gesturelets
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD python3 -c "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('GESTURE_PORT', '8000'), timeout=4)" || exit 1

CMD ["gesturelets", "serve"]

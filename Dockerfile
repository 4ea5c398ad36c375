# The serving image: `trajpred serve` on ONNX Runtime with the shipped model, nothing of training.
#
#   docker build -t trajpred .
#   docker run --rm -p 127.0.0.1:8000:8000 --cpus 2 --read-only trajpred
#
# Behind a TLS-intercepting proxy, give pip the proxy's CA bundle as the optional build secret
# pip_cert: docker build --secret id=pip_cert,src=/path/to/ca-bundle.crt -t trajpred .
#
# No "# syntax=" line on purpose: it makes BuildKit fetch its frontend image from a registry, which
# is unreachable where this is built, and the built-in frontends of Docker >= 23 and of podman
# (buildah) already understand RUN --mount.

FROM debian:bookworm-slim AS builder

# Debian's pip installs into the venv from outside it (PIP_PYTHON, pip's --python), so the venv
# never holds pip or setuptools, and this stage is the only one with them.
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-venv python3-pip \
 && rm -rf /var/lib/apt/lists/*

RUN python3 -m venv --without-pip /opt/venv
ENV PIP_PYTHON=/opt/venv/bin/python3 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src

# The pinned dependencies first, read from pyproject.toml alone: this layer, and the image layer
# copied from it, stay the same until pyproject.toml changes, whatever happens to app/ or the
# README. numpy's test suites (17 MB) go: the service never runs them.
COPY pyproject.toml ./
RUN --mount=type=secret,id=pip_cert,required=false \
    if [ -f /run/secrets/pip_cert ]; then export PIP_CERT=/run/secrets/pip_cert; fi \
 && python3 -c 'import tomllib; print("\n".join(tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]))' \
    > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt \
 && rm -rf /opt/venv/lib/python3*/site-packages/numpy/*/tests

# Then the project itself, laid out under /project as it belongs in the venv (--root), so that a
# code change makes a new layer of a few hundred kB instead of a new copy of the whole venv.
# training/ is not in the build context (.dockerignore): the package is app/ alone, and
# `trajpred` offers `serve` only.
COPY README.md ./
COPY app ./app
RUN --mount=type=secret,id=pip_cert,required=false \
    if [ -f /run/secrets/pip_cert ]; then export PIP_CERT=/run/secrets/pip_cert; fi \
 && pip install --no-deps --root /project . \
 && test -x /project/opt/venv/bin/trajpred

# The model store, readable by the service whatever modes the export left (it stages versions in
# 0700 temporary directories), owned by root and so read-only to it: it serves models, never writes.
COPY model_store /opt/trajpred/model_store
RUN chmod -R u=rwX,go=rX /opt/trajpred/model_store


FROM debian:bookworm-slim

LABEL org.opencontainers.image.title="trajpred" \
      org.opencontainers.image.description="Intention-aware 5 s vehicle trajectory prediction (dual LSTM) on ONNX Runtime"

# The same interpreter the venv was made with (/opt/venv/bin/python3 links to /usr/bin/python3).
# A fixed numeric uid, so that runAsNonRoot-style checks can verify it without an /etc/passwd.
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --uid 10001 --user-group --no-create-home --home-dir /nonexistent \
            --shell /usr/sbin/nologin trajpred

# Three layers, from the least to the most often changed: the dependencies (162 MB, new only when
# pyproject.toml changes), the project merged into the same venv, the model store.
COPY --from=builder /opt/venv /opt/venv
COPY --from=builder /project/opt/venv /opt/venv
COPY --from=builder /opt/trajpred /opt/trajpred

# Every setting is a TRAJPRED_* variable, as for `trajpred serve` (docs/DEPLOY.md, "Container").
# Threads: the defaults must suit a 2-CPU container, and neither ONNX Runtime nor OpenBLAS may size
# its pool from the host's core count, which a CPU limit does not change: one intra-op thread per
# session and two inference workers use both CPUs (docs/PERFORMANCE.md, "Where the time goes"); numpy's own work here is
# element-wise, so OpenBLAS gets one thread. For more CPUs raise TRAJPRED_WORKERS.
# The pinned ONNX Runtime (1.32) uploads usage telemetry from Linux too and writes a device id
# under $HOME; a serving container should do neither (its root filesystem is read-only): opted out.
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    TRAJPRED_HOST=0.0.0.0 \
    TRAJPRED_PORT=8000 \
    TRAJPRED_MODEL_STORE=/opt/trajpred/model_store \
    TRAJPRED_MODEL_NAME=dual_lstm \
    TRAJPRED_INTRA_OP_THREADS=1 \
    TRAJPRED_INTER_OP_THREADS=1 \
    TRAJPRED_WORKERS=2 \
    OPENBLAS_NUM_THREADS=1 \
    ORT_DISABLE_TELEMETRY=1

USER 10001:10001
WORKDIR /opt/trajpred
EXPOSE 8000

# Liveness only (/readyz says whether a model is served). urllib raises on anything but a 2xx, and
# any exception exits 1. Podman keeps a HEALTHCHECK only when building in docker format
# (--format docker or BUILDAH_FORMAT=docker).
HEALTHCHECK --interval=30s --timeout=3s --start-period=10s --retries=3 \
    CMD ["python3", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ.get('TRAJPRED_PORT', '8000'), timeout=2)"]

# Exec form: the server is PID 1 and gets SIGTERM itself (a shell would not pass it on, and the
# engine would kill it after its timeout); it finishes in-flight requests, which take milliseconds
# (it would allow them 10 s), and exits 0. Arguments after the image name are `trajpred serve`
# options, e.g. `docker run trajpred --log-level debug`.
STOPSIGNAL SIGTERM
ENTRYPOINT ["trajpred", "serve"]
CMD []

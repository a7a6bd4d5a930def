# btexec images. Two targets:
#   executive     the executive with the PyBullet world, the btexec command line and the client
#                 (docker build --target executive -t btexec-executive .)
#   skill-server  a slim skill server: the skills SDK and the example skills, no PyBullet
#                 (docker build --target skill-server -t btexec-skill-server .)
# Both run as the unprivileged user btexec and check themselves through the gRPC health service.
# `make image` builds both with buildah (no Docker engine needed); `make image-smoke` runs them.

ARG PYTHON_IMAGE=python:3.11-slim

# ---------------------------------------------------------------- build: the five wheels
FROM ${PYTHON_IMAGE} AS build
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1
WORKDIR /src
COPY requirements-dev.txt ./
# The code generator (protoc, googleapis protos, typed stubs) at the project's pinned versions.
RUN python3 -m venv /opt/build \
    && /opt/build/bin/pip install -c requirements-dev.txt \
        "setuptools>=69" wheel grpcio-tools googleapis-common-protos mypy-protobuf
COPY protos/ protos/
COPY client/ client/
COPY skills_sdk/ skills_sdk/
COPY world/ world/
COPY server/ server/
# Building btexec-api runs protos/generate.py, so the generated modules are in its wheel.
RUN /opt/build/bin/pip wheel --no-deps --no-build-isolation --wheel-dir /wheels \
        ./protos ./client ./skills_sdk ./world ./server

# ---------------------------------------------------------------- base: user and empty venv
FROM ${PYTHON_IMAGE} AS base
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 PATH=/opt/btexec/bin:$PATH
RUN groupadd --gid 10001 btexec \
    && useradd --uid 10001 --gid btexec --home-dir /srv/btexec --create-home \
        --shell /usr/sbin/nologin btexec \
    && python3 -m venv /opt/btexec
WORKDIR /srv/btexec

# ---------------------------------------------------------------- skill-server (slim)
FROM base AS skill-server
COPY --from=build /src/requirements-dev.txt /tmp/constraints.txt
COPY --from=build /wheels/ /tmp/wheels/
RUN pip install -c /tmp/constraints.txt /tmp/wheels/btexec_api-*.whl /tmp/wheels/btexec_skills-*.whl \
    && rm -rf /tmp/wheels /tmp/constraints.txt
COPY --chown=10001:10001 examples/skills/ examples/skills/
USER 10001:10001
ENV SKILL_SERVER_PORT=50052
EXPOSE 50052
# The probe checks 127.0.0.1:$SKILL_SERVER_PORT over TLS when BTEXEC_SKILLS_TLS_CERT or
# BTEXEC_CA_CERT is set (trusting BTEXEC_CA_CERT), in plaintext otherwise.
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 CMD ["python", "-m", "btexec.skills.health"]
# examples/skills/robot.py is the other example server (give it --listen 0.0.0.0:$SKILL_SERVER_PORT).
# Secure by default: mount a certificate and key (compose secrets) and set BTEXEC_SKILLS_TLS_CERT
# and BTEXEC_SKILLS_TLS_KEY; plaintext off loopback refuses to start (docs/security.md).
CMD ["python", "examples/skills/basic.py", "--listen", "0.0.0.0:50052"]

# ---------------------------------------------------------------- executive (with the world)
FROM base AS executive
COPY --from=build /src/requirements-dev.txt /tmp/constraints.txt
COPY --from=build /wheels/ /tmp/wheels/
RUN pip install -c /tmp/constraints.txt /tmp/wheels/*.whl \
    && rm -rf /tmp/wheels /tmp/constraints.txt \
    && mkdir -p /var/lib/btexec \
    && chown btexec:btexec /var/lib/btexec
COPY --chown=10001:10001 examples/trees/ examples/trees/
USER 10001:10001
# The record lives on a volume; BTEXEC_ADDRESS is where `btexec health` and the other
# client subcommands look (keep its port equal to BTEXEC_LISTEN's). Secure by default: mount
# the certificates and tokens (compose secrets, never in the image) and set BTEXEC_TLS_CERT,
# BTEXEC_TLS_KEY, BTEXEC_TOKENS, and BTEXEC_CA_CERT for `btexec health` (compose.yaml);
# plaintext off loopback refuses to start (docs/security.md).
ENV BTEXEC_LISTEN=0.0.0.0:50051 BTEXEC_DB=/var/lib/btexec/btexec.db \
    BTEXEC_ADDRESS=127.0.0.1:50051
VOLUME ["/var/lib/btexec"]
EXPOSE 50051
HEALTHCHECK --interval=10s --timeout=5s --start-period=20s --retries=3 CMD ["btexec", "health"]
ENTRYPOINT ["btexec"]
CMD ["serve"]

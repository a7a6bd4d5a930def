# Operator surfaces: the container images and their checks. Included by the Makefile.
#
#   make image          lint the Dockerfile, then build both images with buildah (no Docker engine)
#   make image-smoke    build, then run both images with `buildah run` and reach them with grpcurl
#   make compose-secrets  write compose.yaml's secrets into var/compose (gitignored): a dev CA,
#                       certificates naming the services, tokens (printed once); kept if there
#   make compose-config validate compose.yaml (docker-compose or podman-compose; no engine needed)
#   make image-tools    install buildah, podman, mmdebstrap, docker-compose (Debian; as root)
#
# With no registry to pull python:3.11-slim from, image-base makes a stand-in of it from Debian
# packages (mmdebstrap: python3, python3-venv, ca-certificates) and tags it under that name; a
# real python:3.11-slim already in local storage is used as it is. pip inside RUN steps needs the
# host's CA bundle (mounted read-only), since the registries are reached through the host's proxy.

BUILDAH      ?= buildah --storage-driver vfs
PODMAN       ?= podman --storage-driver vfs
CA_BUNDLE    ?= /etc/ssl/certs/ca-certificates.crt
IMAGE_PREFIX ?= localhost/btexec
PYTHON_BASE  ?= docker.io/library/python:3.11-slim
DEBIAN_SUITE ?= bookworm
STANDIN_TAR  := build/images/python-standin.tar
IMAGE_BUILD   = $(BUILDAH) bud --isolation chroot --pull=never --format docker \
                -v $(CA_BUNDLE):/etc/ssl/certs/ca-certificates.crt:ro
IMAGE_TOOLS  := buildah podman mmdebstrap uidmap fuse-overlayfs docker-compose

COMPOSE_SECRETS ?= var/compose

.PHONY: image image-lint image-base image-smoke image-tools image-clean compose-config \
	compose-secrets

image-tools:
	apt-get update -q
	DEBIAN_FRONTEND=noninteractive apt-get install -y -q $(IMAGE_TOOLS)

image-lint: install
	$(BIN)/hadolint Dockerfile

image-base:
	@command -v buildah >/dev/null && command -v podman >/dev/null && command -v mmdebstrap \
		>/dev/null || { echo "image-base: buildah, podman and mmdebstrap are needed:" \
		"run 'make image-tools' (as root)" >&2; exit 1; }
	@if $(BUILDAH) inspect --type image $(PYTHON_BASE) >/dev/null 2>&1; then \
		echo "image-base: using $(PYTHON_BASE) from local storage"; \
	else \
		echo "image-base: making a stand-in $(PYTHON_BASE) with mmdebstrap"; \
		mkdir -p build/images && \
		mmdebstrap --quiet --variant=minbase --include=python3,python3-venv,ca-certificates \
			$(DEBIAN_SUITE) $(STANDIN_TAR) /etc/apt/sources.list.d/debian.sources && \
		$(PODMAN) import $(STANDIN_TAR) $(PYTHON_BASE) >/dev/null && rm -f $(STANDIN_TAR); \
	fi

image: image-lint image-base
	$(IMAGE_BUILD) --target skill-server -t $(IMAGE_PREFIX)-skill-server:latest .
	$(IMAGE_BUILD) --target executive -t $(IMAGE_PREFIX)-executive:latest .

image-smoke: image
	$(BIN)/python tests/surfaces/image_smoke.py --buildah "$(BUILDAH)" --prefix $(IMAGE_PREFIX)

# Secrets are bind-mounted with the host file's owner and mode, and the images run as uid
# 10001: the files are made readable (0644) inside a directory only the owner may enter (0700).
compose-secrets: install
	@if [ -f $(COMPOSE_SECRETS)/tokens ]; then \
		echo "compose-secrets: $(COMPOSE_SECRETS) already holds a set (remove it to renew)"; \
	else \
		$(BIN)/btexec dev-certs $(COMPOSE_SECRETS) --host executive --host skills-basic \
			--host skills-robot && \
		chmod 0700 $(COMPOSE_SECRETS) && chmod 0644 $(COMPOSE_SECRETS)/* && \
		chmod 0600 $(COMPOSE_SECRETS)/ca.key $(COMPOSE_SECRETS)/client.key; \
	fi

compose-config:
	@if command -v docker-compose >/dev/null; then docker-compose -f compose.yaml config --quiet; \
	elif command -v podman-compose >/dev/null; then podman-compose -f compose.yaml config >/dev/null; \
	else echo "compose-config: docker-compose or podman-compose is needed (make image-tools)" >&2; \
		exit 1; fi
	@echo "compose.yaml is valid"

image-clean:
	-$(BUILDAH) rmi $(IMAGE_PREFIX)-executive:latest $(IMAGE_PREFIX)-skill-server:latest
	-$(BUILDAH) rmi --prune

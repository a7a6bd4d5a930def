# Kubernetes manifests (deploy/k8s, docs/deploy.md). Included by the Makefile.
#
#   make k8s          rewrite deploy/k8s from deploy/k8s/generate.py (K8S_CELLS to change cells)
#   make k8s-check    the manifests are the generator's output and valid (kubernetes-validate
#                     --strict, Kubernetes 1.37), probes, NetworkPolicies, Secrets (tests/deploy)
#   make k8s-secrets  a dev CA, certificates and tokens per cell (btexec dev-certs) in
#                     var/k8s/<cell>, and their Secret manifests in var/k8s/secrets (gitignored)

K8S_CELLS ?= cell-a:robot cell-b:robot cell-c:basic
K8S_CERTS ?= var/k8s
K8S_GEN    = $(BIN)/python deploy/k8s/generate.py $(addprefix --cell ,$(K8S_CELLS))

.PHONY: k8s k8s-check k8s-secrets

k8s: install
	$(K8S_GEN)

k8s-check: install
	$(BIN)/python -m pytest -q tests/deploy

k8s-secrets: install
	@for cell in $(K8S_CELLS); do \
		name=$${cell%%:*}; \
		if [ -f $(K8S_CERTS)/$$name/tokens ]; then \
			echo "k8s-secrets: $(K8S_CERTS)/$$name already holds a set (remove it to renew)"; \
		else \
			echo "== $$name: keep these tokens"; \
			$(BIN)/btexec dev-certs $(K8S_CERTS)/$$name \
				$$($(K8S_GEN) --print-hosts $$name) || exit 1; \
		fi; \
	done
	$(K8S_GEN) secrets --certs $(K8S_CERTS)

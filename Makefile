# btexec: `make demo` sets everything up and runs the demo; `make test` runs the tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
PKGS   := protos client skills_sdk world server
STAMP  := $(VENV)/.installed
GEN    := protos/btexec/v1/executive_pb2.py
PROTOS := $(shell find protos -name "*.proto")
export HOME_BUF := $(CURDIR)/build/buf-home

.PHONY: install protos test lint typecheck demo demo-basic bench clean

install: $(STAMP) $(GEN)

$(STAMP): requirements-dev.txt $(addsuffix /pyproject.toml,$(PKGS)) protos/setup.py
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -r requirements-dev.txt
	$(BIN)/python protos/generate.py
	$(BIN)/python -m pip install -q --no-build-isolation --no-deps \
		--config-settings editable_mode=compat $(addprefix -e ,$(PKGS))
	$(BIN)/python -m pip check
	touch $@

protos $(GEN): $(PROTOS) protos/generate.py | $(STAMP)
	$(BIN)/python protos/generate.py

test: install
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	HOME=$(HOME_BUF) $(BIN)/buf lint

typecheck: install
	$(BIN)/mypy

demo: install
	$(BIN)/python examples/pick_and_place.py
	$(BIN)/python examples/demo.py

demo-basic: install
	$(BIN)/python examples/demo.py

bench: install
	$(BIN)/python bench/run_all.py

clean:
	find protos -name "*_pb2*.py*" -delete; rm -rf $(VENV) build var

-include mk/*.mk

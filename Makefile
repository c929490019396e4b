# topo-nbv: `make demo` runs the full pipeline on the emulated rig; `make test` runs
# the checks (ruff, mypy, pytest). Both bootstrap .venv first (idempotent).
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.bootstrapped
DEMO_OUT ?= demo-out

.PHONY: all test lint typecheck pytest demo bench clean venv

all: test

$(STAMP): pyproject.toml scripts/bootstrap.sh
	VENV=$(VENV) ./scripts/bootstrap.sh
	touch $@

venv: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/pytest -q

test: lint typecheck pytest

demo: $(STAMP)
	PATH=$(abspath $(BIN)):$$PATH DEMO_OUT=$(DEMO_OUT) ./scripts/demo.sh

bench: $(STAMP)
	for b in bench/*_bench.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(DEMO_OUT) .mypy_cache .ruff_cache .pytest_cache

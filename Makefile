# topo-nbv: `make demo` runs the full pipeline on the emulated rig; `make test` runs
# the checks (ruff, mypy, pytest). Both bootstrap .venv first (idempotent), with the
# dev extra (= all: daemon + trainer, and the test tools). `make extras` checks that
# each program runs from an install of its own extra.
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.bootstrapped
KERNELS := $(VENV)/.kernels
# what trainer/topology/warmup.py fingerprints (KERNEL_MODULES), and the warm-up itself
KERNEL_SRC := $(addprefix trainer/topology/,edges.py engine.py gf2.py grid.py union_find.py \
    views.py warmup.py)
DEMO_OUT ?= demo-out

.PHONY: all test lint typecheck pytest demo bench clean venv extras

all: test

$(STAMP): pyproject.toml scripts/bootstrap.sh
	VENV=$(VENV) ./scripts/bootstrap.sh
	touch $@

# A kernel source changed: compile again (the warm-up drops the stale cached kernels).
# The bootstrap ends with the warm-up, so when it ran after the last change (a fresh
# clone, a new venv) there is nothing to redo.
$(KERNELS): $(STAMP) $(KERNEL_SRC)
	@if [ -n "$$(find $(KERNEL_SRC) -newer $(STAMP))" ]; then \
	  echo "$(BIN)/python -m trainer.topology.warmup"; \
	  $(BIN)/python -m trainer.topology.warmup; \
	fi
	@touch $@

venv: $(KERNELS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(KERNELS)
	$(BIN)/pytest -q

test: lint typecheck pytest

demo: $(KERNELS)
	PATH=$(abspath $(BIN)):$$PATH DEMO_OUT=$(DEMO_OUT) ./scripts/demo.sh

# One install per program (#20): fresh venvs with only [daemon] and only [trainer] run
# their programs (a few minutes; needs no .venv; CI runs it after make test).
extras:
	./scripts/check_extras.sh

bench: $(KERNELS)
	for b in bench/*_bench.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(DEMO_OUT) .mypy_cache .ruff_cache .pytest_cache

# kstar: `make quickstart` runs the main job, `make test` the test suite. Both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl

.PHONY: setup test test-fast lint bench quickstart mutation clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[test]'
	touch $@

test: setup
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest

test-fast: setup
	$(BIN)/python -m pytest -m "not slow"

# mutation testing of the core modules against the fast unit tests ([tool.mutmut] in pyproject.toml);
# about 40 minutes on two cores; results in mutants/ and docs/results/mutation.md
mutation: setup
	$(BIN)/pip install -q -e '.[test,mutation]'
	OMP_NUM_THREADS=1 $(BIN)/mutmut run --max-children 2 || true
	$(BIN)/python benchmarks/mutation_report.py --out docs/results/mutation.json

lint: setup
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

quickstart: setup
	$(BIN)/kstar quickstart

bench: setup
	$(BIN)/python benchmarks/bench_graph.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

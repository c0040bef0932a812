# Two entry points: `make demo` (the main job) and `make test` (the suite CI runs).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# one BLAS thread per process: faster on 2 shared cores (many agent processes, small matrices)
export OPENBLAS_NUM_THREADS ?= 1

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

.PHONY: setup demo test lint figures bench
setup: $(BIN)/.installed

demo: $(BIN)/.installed
	$(BIN)/swarmctl demo

test: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

figures: $(BIN)/.installed
	$(BIN)/swarmctl figures

bench: $(BIN)/.installed
	$(BIN)/swarmctl bench all

# fipy_rafts: `make run` (default scene), `make test` and `make test-slow` each set up .venv first.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
SCENE ?= rafts

.PHONY: run test test-slow setup clean

$(BIN)/.installed: setup.cfg pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	# PARDISO (Intel MKL, from PyPI) factorises 1.6-3.4x faster than SuperLU here (runs/bench_direct.py); SuperLU stays the fallback
	$(BIN)/python -m pip install --quiet -e ".[pardiso]" || echo "PARDISO not available: the solvers use SuperLU"
	touch $@

setup: $(BIN)/.installed

run: $(BIN)/.installed
	MPLBACKEND=Agg OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/fipy-rafts run $(SCENE)

test: $(BIN)/.installed
	MPLBACKEND=Agg OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -n 2

test-slow: $(BIN)/.installed
	MPLBACKEND=Agg OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 $(BIN)/python -m pytest -m slow -n 2

clean:
	rm -rf $(VENV) results

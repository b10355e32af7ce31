# heatbench: every target creates .venv (Python 3.12) and installs on first use.
SHELL := /bin/bash
PYTHON ?= $(shell pyenv which python3.12 2>/dev/null || command -v python3.12 || echo python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?=

.PHONY: setup run-all test bench lint quick clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[all,dev]"
	@touch $(STAMP)

setup: $(STAMP)

run-all: $(STAMP)
	$(BIN)/heatbench run-all $(if $(OUT),--out $(OUT))

quick: $(STAMP)
	$(BIN)/heatbench run-all --quick --out reports/quick

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check comparison methods cases tests benchmarks
	$(BIN)/mypy comparison

clean:
	rm -rf $(VENV) .pytest_cache

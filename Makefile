# heatbench: every target creates .venv (Python 3.12) and installs on first use.
SHELL := /bin/bash
PYTHON ?= $(shell pyenv which python3.12 2>/dev/null || command -v python3.12 || echo python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?=

.PHONY: setup run-all test bench lint quick clean browser

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[all,dev]"
	$(BIN)/python -m methods.particles.warm
	@touch $(STAMP)

setup: $(STAMP)

run-all: $(STAMP)
	$(BIN)/heatbench run-all $(if $(OUT),--out $(OUT))

quick: $(STAMP)
	$(BIN)/heatbench run-all --quick --out reports/quick

# one worker process a core (pytest-xdist), each test module on one worker (its module fixtures built once)
test: $(STAMP) browser
	$(BIN)/python -m pytest -q -n auto --dist loadscope

# headless Chromium for tests/test_html.py (Debian's chromium package), installed when missing and apt-get can;
# otherwise that test skips and says why
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	{ if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    echo "installing chromium (apt-get) for the report page's browser test"; \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null || \
	    { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null; } || \
	    echo "chromium could not be installed: tests/test_html.py skips its browser test"; \
	  else echo "no chromium and no apt-get as root: tests/test_html.py skips its browser test"; fi; }

bench: $(STAMP)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

lint: $(STAMP)
	$(BIN)/ruff check comparison methods cases tests benchmarks
	$(BIN)/mypy comparison

clean:
	rm -rf $(VENV) .pytest_cache

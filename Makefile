# Two commands set everything up on a fresh machine (Python 3.11+ and make):
#   make serve   - create .venv, install, start the service on 127.0.0.1:8000
#   make test    - install the test extras and the glTF validator, run the whole suite
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
HOST   ?= 127.0.0.1
PORT   ?= 8000
WORKERS ?= 2
PYTEST_ARGS ?=

.PHONY: serve test lint openapi bench clean demo-assets browser

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.runtime: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e .
	touch $@

$(VENV)/.test: pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(VENV)/.runtime $@

node_modules/.installed: package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $@

# The browser demo's three.js comes from npm; the API works without it.
demo-assets:
	@if command -v npm >/dev/null 2>&1; then \
	  [ node_modules/.installed -nt package-lock.json ] || \
	  { npm ci --no-audit --no-fund --loglevel=error && touch node_modules/.installed; }; \
	else echo "npm not found: the API runs, but the browser demo at / needs 'npm ci'"; fi

serve: $(VENV)/.runtime demo-assets
	$(BIN)/salience serve --host $(HOST) --port $(PORT) --workers $(WORKERS)

# The browser test drives Debian's chromium (never a downloaded browser build).
browser:
	@if [ ! -x "$${SALIENCE_CHROMIUM:-/usr/bin/chromium}" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	  else echo "chromium not installed (apt-get install chromium): the browser test will skip"; fi; \
	fi

test: $(VENV)/.test node_modules/.installed browser
	$(BIN)/ruff check .
	@# Compile the numba kernels once (cached on disk) before tests start servers.
	$(BIN)/python -c "from workers.pipeline import warm_up; warm_up()"
	$(BIN)/pytest $(PYTEST_ARGS)

lint: $(VENV)/.test
	$(BIN)/ruff check .

openapi: $(VENV)/.runtime
	$(BIN)/salience openapi -o openapi/openapi.json

bench: $(VENV)/.test
	$(BIN)/python benchmarks/service_overhead.py
	$(BIN)/python benchmarks/lee2005.py

clean:
	rm -rf $(VENV) node_modules .pytest_cache .ruff_cache

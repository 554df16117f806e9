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

.PHONY: serve test lint openapi bench clean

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

serve: $(VENV)/.runtime
	$(BIN)/salience serve --host $(HOST) --port $(PORT) --workers $(WORKERS)

test: $(VENV)/.test node_modules/.installed
	$(BIN)/ruff check .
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

# Two commands set everything up on a fresh machine with Python 3.11 and pip:
#   make demo   -- create .venv, install asphaltfit, fit the bundled default config into out/demo/
#   make test   -- create .venv, install asphaltfit with its test extras, run the whole suite
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-blender bench lint clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	$(BIN)/asphaltfit fit configs/asphalt.toml --out out/demo

test: $(VENV)/.installed
	$(BIN)/python -m pytest -q -n auto

# Blender as a Python module (~375 MB, CPython 3.11): runs the Cycles check of export --blender
test-blender: $(VENV)/.installed
	$(BIN)/python -m pip install -q -e '.[blender]'
	$(BIN)/python -m pytest -q -n 0 tests/test_materials.py

bench: $(VENV)/.installed
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/asphaltfit bench --out out/bench

lint: $(VENV)/.installed
	$(BIN)/python -m pip install -q ruff
	$(BIN)/ruff check src tests benchmarks scripts

clean:
	rm -rf out .pytest_cache

# Two commands set everything up on a fresh machine with Python 3.11 and pip:
#   make demo   -- create .venv, install asphaltfit (no test extras), fit the bundled default config
#                  (native.toml: structured layers at the scan's 1:1 scale) into out/demo/;
#                  then run .venv/bin/asphaltfit, or `. .venv/bin/activate`
#   make test   -- create .venv, install asphaltfit with its test extras, run the whole suite
#   make check  -- the same without the tests marked slow (the inner loop; CI runs make test)
# Each step says what it does before it starts, and pip shows its progress (no -q on the installs).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test check test-blender bench lint clean

$(BIN)/python:
	@echo "make: creating the virtual environment $(VENV) with $(PYTHON)"
	$(PYTHON) -m venv $(VENV)
	@echo "make: upgrading pip in $(VENV)"
	$(BIN)/python -m pip install --upgrade pip

# asphaltfit and what it runs on (JAX, NumPy, matplotlib, ...): what `make demo` needs
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	@echo "make: installing asphaltfit and its dependencies into $(VENV) (about 700 MB; after 'Installing collected packages' pip unpacks for a minute or two without output)"
	$(BIN)/python -m pip install -e .
	touch $@

# the test extras on top (pytest, hypothesis, PyGLM, moderngl, ...): what `make test` adds
$(VENV)/.installed-test: pyproject.toml $(VENV)/.installed
	@echo "make: installing the test extras into $(VENV)"
	$(BIN)/python -m pip install -e '.[test]'
	touch $@

demo: $(VENV)/.installed
	@echo "make: fitting configs/native.toml into out/demo (the first run compiles: about a minute)"
	$(BIN)/asphaltfit fit configs/native.toml --out out/demo
	@echo "make: asphaltfit is $(BIN)/asphaltfit; to type it as asphaltfit, run: . $(BIN)/activate"

# --dist loadfile: each test file runs in one worker, so the programs its tests share (one size per file)
# and its module fixtures are compiled once, not once per worker; tests/conftest.py shares one compilation
# cache between the workers for the rest. It stays in .cache/jax-tests between runs (about 70 MB; a
# second run on 2 cores took 3.5 min instead of 9): ASPHALTFIT_TEST_CACHE_DIR=DIR puts it elsewhere,
# ASPHALTFIT_TEST_NO_CACHE=1 runs without one, and deleting the folder is always safe.
TEST_CACHE ?= $(CURDIR)/.cache/jax-tests
test: $(VENV)/.installed-test
	ASPHALTFIT_TEST_CACHE_DIR="$${ASPHALTFIT_TEST_CACHE_DIR:-$(TEST_CACHE)}" $(BIN)/python -m pytest -q -n auto --dist loadfile

# the fast tier: everything but the tests marked slow (pyproject.toml's markers)
check: $(VENV)/.installed-test
	ASPHALTFIT_TEST_CACHE_DIR="$${ASPHALTFIT_TEST_CACHE_DIR:-$(TEST_CACHE)}" $(BIN)/python -m pytest -q -n auto --dist loadfile -m "not slow"

# Blender as a Python module (~375 MB download, 820 MB installed, CPython 3.11): runs the Cycles checks of
# export --gltf --blender. bpy 5.0 declares numpy<2 (its Python API runs with the numpy 2 JAX needs): its
# wheel is installed without its declared dependencies, which would replace numpy, and those others by name.
test-blender: $(VENV)/.installed-test
	@echo "make: installing bpy (Blender as a Python module) into $(VENV)"
	$(BIN)/python -m pip install --no-deps 'bpy>=4.0'
	$(BIN)/python -m pip install cython requests zstandard
	$(BIN)/python -m pytest -q -n 0 tests/test_materials.py

bench: $(VENV)/.installed
	$(BIN)/python -m pip install -q -e '.[bench]'
	$(BIN)/asphaltfit bench --out out/bench

lint: $(VENV)/.installed
	$(BIN)/python -m pip install -q ruff
	$(BIN)/ruff check src tests benchmarks scripts

clean:
	rm -rf out .pytest_cache

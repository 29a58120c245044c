"""Strict numerics for every test: rank promotion raises, so shape bugs cannot hide behind broadcasting.

One persistent compilation cache for the whole run, in a temporary folder: the xdist workers and the
command-line subprocesses inherit it through ``ASPHALTFIT_CACHE_DIR``, so a program one of them compiled
is loaded by the others instead of compiled again (never the user's ``~/.cache``). Every program is kept,
however fast it compiled: the eager operations' small programs recur across test files, and loading one
is faster than compiling it again (suite CPU 16:36 -> 15:41 min, 2026-12-18). Set
``ASPHALTFIT_TEST_CACHE_DIR`` to keep the cache between runs, ``ASPHALTFIT_TEST_NO_CACHE=1`` to run
without one (as a first run of every command would).
"""

import os
import shutil
import tempfile
from pathlib import Path

import jax
import pytest

from asphaltfit._src.compile_cache import enable_compilation_cache

jax.config.update("jax_numpy_rank_promotion", "raise")

_OWN_CACHE = None  # the temporary cache folder this process made (removed when the run ends)
if os.environ.get("ASPHALTFIT_TEST_NO_CACHE") == "1":
    os.environ["ASPHALTFIT_NO_CACHE"] = "1"  # the command-line subprocesses too
elif "PYTEST_XDIST_WORKER" not in os.environ:  # the controller (or a run without xdist) picks the folder
    _kept = os.environ.get("ASPHALTFIT_TEST_CACHE_DIR")
    _OWN_CACHE = None if _kept else tempfile.mkdtemp(prefix="asphaltfit-test-jax-cache-")
    os.environ["ASPHALTFIT_CACHE_DIR"] = _kept or _OWN_CACHE
if os.environ.get("ASPHALTFIT_TEST_NO_CACHE") != "1":
    os.environ.pop("ASPHALTFIT_NO_CACHE", None)
    enable_compilation_cache(os.environ["ASPHALTFIT_CACHE_DIR"], min_compile_seconds=0.0)


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


REFERENCES = Path(
    os.environ.get("ASPHALTFIT_REFERENCES", Path(__file__).resolve().parents[2] / "shared" / "references")
)


@pytest.fixture(scope="session")
def references_dir() -> Path:
    """The CC0 reference scans beside the checkout (``../shared/references``); skips where absent."""
    if not (REFERENCES / "polyhaven_asphalt_02").is_dir():
        pytest.skip(f"reference scans not found at {REFERENCES} (set ASPHALTFIT_REFERENCES)")
    return REFERENCES

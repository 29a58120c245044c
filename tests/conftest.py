"""Strict numerics for every test: rank promotion raises, so shape bugs cannot hide behind broadcasting.

One persistent compilation cache for the whole run: the xdist workers and the command-line subprocesses
inherit it through ``ASPHALTFIT_CACHE_DIR``, so a program one of them compiled is loaded by the others
instead of compiled again (never the user's ``~/.cache``). Every program is kept, however fast it
compiled: the eager operations' small programs recur across test files, and loading one is faster than
compiling it again (suite CPU 16:36 -> 15:41 min, 2026-12-18). ``ASPHALTFIT_TEST_CACHE_DIR`` keeps the
cache between runs in that folder (``make test`` sets it to ``.cache/jax-tests``: a second run on 2
cores took 3 min 31 s against 9 min 14 s, 2026-12-24), emptied at the start of a run once it holds
more than TEST_CACHE_MAX_BYTES (it grows with every change of the code); without it the cache is a
temporary folder, removed at the end.
``ASPHALTFIT_TEST_NO_CACHE=1`` runs without one (as a first run of every command would). The program
cache's secret key (``program_cache.key_file``) is kept beside that folder (``XDG_STATE_HOME``), never in
the user's ``~/.local/state``.
"""

import os
import shutil
import tempfile
from pathlib import Path

from asphaltfit._src.runtime.xla_flags import make_reproducible

make_reproducible()  # as the command line runs: every FFT on one thread, the same bits every run (xla_flags.py)

import jax  # noqa: E402 (after XLA_FLAGS is set)
import pytest  # noqa: E402

from asphaltfit._src.runtime.compile_cache import enable_compilation_cache  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")

_OWN_CACHE = None  # the temporary cache folder this process made (removed when the run ends)
TEST_CACHE_MAX_BYTES = 1 << 30  # a kept cache past this is emptied first (one run's programs: about 70 MB)


def _folder_bytes(folder: str) -> int:
    return sum(f.stat().st_size for f in Path(folder).rglob("*") if f.is_file())


if os.environ.get("ASPHALTFIT_TEST_NO_CACHE") == "1":
    os.environ["ASPHALTFIT_NO_CACHE"] = "1"  # the command-line subprocesses too
elif "PYTEST_XDIST_WORKER" not in os.environ:  # the controller (or a run without xdist) picks the folder
    _kept = os.environ.get("ASPHALTFIT_TEST_CACHE_DIR")
    _OWN_CACHE = None if _kept else tempfile.mkdtemp(prefix="asphaltfit-test-jax-cache-")
    if _kept and Path(_kept).is_dir() and _folder_bytes(_kept) > TEST_CACHE_MAX_BYTES:
        shutil.rmtree(_kept, ignore_errors=True)
    os.environ["ASPHALTFIT_CACHE_DIR"] = _kept or _OWN_CACHE
_OWN_STATE = None  # the temporary state folder this process made (the program cache's key; removed at the end)
if "PYTEST_XDIST_WORKER" not in os.environ:  # the program cache's secret key: never the user's own
    _cache = os.environ.get("ASPHALTFIT_CACHE_DIR")
    if _cache:  # beside the test cache, so that a kept cache's programs stay valid between runs
        os.environ["XDG_STATE_HOME"] = str(Path(_cache).parent / (Path(_cache).name + "-state"))
    else:
        _OWN_STATE = tempfile.mkdtemp(prefix="asphaltfit-test-state-")
        os.environ["XDG_STATE_HOME"] = _OWN_STATE
if os.environ.get("ASPHALTFIT_TEST_NO_CACHE") != "1":
    os.environ.pop("ASPHALTFIT_NO_CACHE", None)
    enable_compilation_cache(os.environ["ASPHALTFIT_CACHE_DIR"], min_compile_seconds=0.0)


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)
        shutil.rmtree(_OWN_CACHE + "-state", ignore_errors=True)
    if _OWN_STATE is not None:
        shutil.rmtree(_OWN_STATE, ignore_errors=True)


REFERENCES = Path(
    os.environ.get("ASPHALTFIT_REFERENCES", Path(__file__).resolve().parents[2] / "shared" / "references")
)


@pytest.fixture(scope="session")
def references_dir() -> Path:
    """The CC0 reference scans beside the checkout (``../shared/references``); skips where absent."""
    if not (REFERENCES / "polyhaven_asphalt_02").is_dir():
        pytest.skip(f"reference scans not found at {REFERENCES} (set ASPHALTFIT_REFERENCES)")
    return REFERENCES

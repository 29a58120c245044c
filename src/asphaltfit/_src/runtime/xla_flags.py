"""Bit-reproducible FFTs: XLA CPU's FFTs on one thread each.

XLA CPU runs an FFT through DUCC on its Eigen thread pool when ``xla_cpu_multi_thread_eigen`` is on (the
default). The result then depends on how many of the pool's threads are free when the FFT starts: run
after another operation, or beside another process, the same ``irfft2(rfft2(x) * 2)`` at 512^2 came out
different in the last bit in some runs, and a fit amplifies that into a different final loss (measured:
``benchmarks/HISTORY.md``, "Measured in module docstrings").

With the flag off each FFT runs on one thread: the same program gives the same bits every time, and the
fit step takes the same time within the machine's noise. Other operations are unaffected: XLA splits its
own loops over the threads, not through Eigen.

The command line sets it before JAX starts (``cli._start``); so does the test suite. A program of your own
gets it by calling :func:`make_reproducible` before its first JAX computation (or by setting
``XLA_FLAGS`` itself). A setting of the flag already in ``XLA_FLAGS`` is left as it is.
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping

__all__ = ["REPRODUCIBLE_FLAG", "make_reproducible", "reproducible_xla_flags"]

#: The XLA flag this module adds.
REPRODUCIBLE_FLAG = "--xla_cpu_multi_thread_eigen=false"


def reproducible_xla_flags(flags: str) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with :data:`REPRODUCIBLE_FLAG` appended, unless it sets the flag."""
    name = REPRODUCIBLE_FLAG.split("=", 1)[0]
    if any(f == name or f.startswith(name + "=") for f in flags.split()):
        return flags
    return f"{flags} {REPRODUCIBLE_FLAG}".strip()


def make_reproducible(environ: MutableMapping[str, str] | None = None) -> None:
    """Adds :data:`REPRODUCIBLE_FLAG` to ``XLA_FLAGS`` in ``environ`` (default ``os.environ``). XLA reads
    the variable when JAX creates its CPU client, so this must come before the first computation."""
    env = os.environ if environ is None else environ
    env["XLA_FLAGS"] = reproducible_xla_flags(env.get("XLA_FLAGS", ""))

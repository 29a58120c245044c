"""Keep freed memory for reuse (glibc): a fit's steps allocate the same temporaries again and again.

Each step of the default fit at 512^2 asks XLA for about 67 MB of temporary buffers and frees them when
it ends. glibc's malloc serves a request that large with a fresh ``mmap`` (its threshold is at most 32
MB) and returns it with ``munmap`` on free, so every step touches 67 MB of new pages (what that cost, and
what these settings save: ``benchmarks/HISTORY.md``, "Measured in module docstrings").

:func:`keep_freed_memory` keeps them, with three settings for the rest of the process:

* ``mmap`` off and the heap never trimmed (two ``mallopt`` calls): a freed buffer stays in its heap and the
  next step's request reuses it;
* JAX runs each CPU program inline, on the thread that calls it (``jax_cpu_enable_async_dispatch`` off),
  so the step's buffers are allocated by the Python thread, from glibc's main heap. By default JAX hands
  the call to a worker thread, and a worker allocates from a thread arena of its own, whose heaps hold at
  most 64 MB: the 67 MB request is mapped afresh whatever the ``mallopt`` settings. The fit loop waits for
  each step's metrics anyway, so running inline costs it nothing.

Either part alone leaves the page faults; both together remove them, with the same loss. One arena
(``M_ARENA_MAX`` 1) instead would keep the memory too, but XLA's compiler threads would then share one
heap and compile more slowly.

The CLI calls :func:`keep_freed_memory` for the verbs that loop (fit, batch, and bench, which times the
fit step and the kernels as a fit runs them) before JAX creates its CPU client (JAX reads the dispatch
setting then; the memory a fit frees stays with the process until it exits). A script that runs its own
fit loop can call it first thing. Elsewhere (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["keep_freed_memory"]

_M_TRIM_THRESHOLD = -1  # glibc malloc.h: free memory at the heap's top beyond this goes back to the system
_M_MMAP_MAX = -4  # the most mmap'd chunks at once (0: never mmap)


def keep_freed_memory() -> bool:
    """Makes glibc's malloc keep the fit's freed buffers for reuse (module docstring): ``mmap`` off, no
    trim, and JAX's CPU programs run inline. Call it before JAX's first computation. True where it took
    effect (glibc); elsewhere it changes nothing."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    if not all([bool(mallopt(option, value)) for option, value in ((_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, 2**31 - 1))]):
        return False
    import jax  # here, not at the top: the command line imports this module before JAX (cli/main.py)

    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True

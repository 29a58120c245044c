"""Keep freed memory for reuse (glibc): a fit's steps allocate the same temporaries again and again.

Each step of the default fit at 512^2 asks XLA for about 67 MB of temporary buffers and frees them when
it ends. glibc's malloc serves a request that large with a fresh ``mmap`` (its threshold is at most 32
MB) and returns it with ``munmap`` on free, so every step touches 67 MB of new pages: 16,000 page faults a
step, 2.66 million in a 150-step fit, 8.6 s of system time on two cores (``/usr/bin/time``, 2026-12-18).
With one arena, ``mmap`` off and the heap never trimmed, freed buffers stay in the heap and the next step
reuses them (all three settings are needed): 0.13 million faults, 0.6 s of system time, the same loss;
the default fit's warm command went from 16.7-17.1 s to 10.5 s, its peak memory from 577 to 620-670 MB
(README, "Fit figures").

:func:`keep_freed_memory` makes those three ``mallopt`` calls for the rest of the process. The CLI calls
it for the verbs that loop (fit, batch, and bench, which times the fit step and the kernels as a fit runs
them) before JAX starts its threads (the memory a fit frees then stays with the process until it exits); a
script that runs its own fit loop can call it first thing, or start Python with
``GLIBC_TUNABLES=glibc.malloc.arena_max=1:glibc.malloc.mmap_max=0:``
``glibc.malloc.trim_threshold=2147483647``. Elsewhere (macOS, musl) it does nothing.

The price is compile time: with one arena XLA's compiler threads share one heap. The default fit's step
compiled in 4.7-5.4 s without the settings and 6.6-8.9 s with them (2026-12-18). Two or four arenas
compiled faster and, in these runs, kept the steps' memory, but eight did not (6.8 s of system time
again, with or without a 128 MB ``top_pad``); the likely cause is that glibc gives a thread arena's extra
heap back once it is entirely free, whatever the trim threshold. One arena is the setting that holds on
any machine.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

__all__ = ["keep_freed_memory"]

_M_TRIM_THRESHOLD = -1  # glibc malloc.h: free memory at the heap's top beyond this goes back to the system
_M_MMAP_MAX = -4  # the most mmap'd chunks at once (0: never mmap)
_M_ARENA_MAX = -8  # the most arenas (1: every thread allocates from the main heap)


def keep_freed_memory() -> bool:
    """Makes glibc's malloc keep freed memory for reuse (module docstring); True where it took effect."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    settings = ((_M_ARENA_MAX, 1), (_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, 2**31 - 1))
    return all([bool(mallopt(option, value)) for option, value in settings])

"""malloc.keep_freed_memory: a freed 64 MB buffer is reused, not mapped afresh (counted in page faults), both
from Python and as a jitted program's buffers."""

import subprocess
import sys
import textwrap

import pytest

_CHILD = textwrap.dedent(
    """
    import resource, sys
    from asphaltfit._src.runtime.memory import keep_freed_memory
    took = keep_freed_memory() if sys.argv[1] == "keep" else None
    faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    b = bytearray(64 << 20); del b
    before = faults()
    for _ in range(10):
        b = bytearray(64 << 20); b[::4096] = bytes(len(b) // 4096); del b
    print(took, (faults() - before) / 10)
    """
)


# A jitted program's output, 64 MB (2^24 float32), allocated at every call and freed when the result is
# dropped: an XLA buffer, allocated by whichever thread runs the program (a thread arena's heaps hold at most
# 64 MB, so there it is mapped afresh whatever the mallopt settings).
_JAX_CHILD = textwrap.dedent(
    """
    import resource, sys
    from asphaltfit._src.runtime.memory import keep_freed_memory
    took = keep_freed_memory() if sys.argv[1] == "keep" else None
    import jax, jax.numpy as jnp
    faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    f = jax.jit(lambda x: x[::-1] * 2.0)
    x = jnp.ones(1 << 24)
    for _ in range(3):  # the heap settles
        f(x).block_until_ready()
    per_call = []
    for _ in range(15):
        before = faults()
        f(x).block_until_ready()
        per_call.append(faults() - before)
    print(took, sorted(per_call)[7])  # the median: now and then the heap grows once more (fragmentation)
    """
)


def _faults_per_buffer(mode: str, child: str = _CHILD) -> tuple[str, float]:
    out = subprocess.run([sys.executable, "-c", child, mode], capture_output=True, text=True, check=True).stdout
    took, faults = out.split()
    return took, float(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's (Linux)")
def test_a_freed_buffer_is_reused_instead_of_mapped_again():
    took, kept = _faults_per_buffer("keep")
    _, default = _faults_per_buffer("default")
    if took != "True":
        pytest.skip("this libc has no mallopt (not glibc)")
    assert default > 8000  # 16,384 pages of 4 KB: each buffer mapped afresh (measured 16,386)
    assert kept < 100  # measured 0.8


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's (Linux)")
def test_a_jitted_programs_freed_buffers_are_reused():
    """The fit step's case: XLA's buffers come from the thread that runs the program, which is the caller's
    (main heap) only with JAX's CPU programs running inline (runtime/memory.py)."""
    took, kept = _faults_per_buffer("keep", _JAX_CHILD)
    _, default = _faults_per_buffer("default", _JAX_CHILD)
    if took != "True":
        pytest.skip("this libc has no mallopt (not glibc)")
    assert default > 8000  # 16,384 pages mapped afresh each call (measured 16,385); mmap off alone: the same
    assert kept < 100  # measured 0-2

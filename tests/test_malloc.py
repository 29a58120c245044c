"""malloc.keep_freed_memory: a freed 64 MB buffer is reused, not mapped afresh (counted in page faults)."""

import subprocess
import sys
import textwrap

import pytest

_CHILD = textwrap.dedent(
    """
    import resource, sys
    from asphaltfit._src.malloc import keep_freed_memory
    took = keep_freed_memory() if sys.argv[1] == "keep" else None
    faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    b = bytearray(64 << 20); del b
    before = faults()
    for _ in range(10):
        b = bytearray(64 << 20); b[::4096] = bytes(len(b) // 4096); del b
    print(took, (faults() - before) / 10)
    """
)


def _faults_per_buffer(mode: str) -> tuple[str, float]:
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], capture_output=True, text=True, check=True).stdout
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

"""Large exports in bounded memory: time and peak resident memory of `asphaltfit export` by size.

Each size runs in a fresh process (peak RSS is the child's own). Prints a Markdown table.

    python -m benchmarks.export                   # 2048, 4096, 8192
    python -m benchmarks.export 4096 16384        # the sizes given
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(sizes=(2048, 4096, 8192)) -> str:
    return markdown(measure(sizes))


def markdown(results: list[dict]) -> str:
    lines = [
        f"`asphaltfit export configs/asphalt.toml --size N --height-bits 16`, {os.cpu_count()} CPU cores:",
        "",
        "| size | seconds | peak RSS (GiB) |",
        "|---|---|---|",
    ]
    lines += [f"| {r['size']} | {r['seconds']:.1f} | {r['peak_gib']:.2f} |" for r in results]
    return "\n".join(lines)


def measure(sizes=(2048, 4096, 8192)) -> list[dict]:
    """``{size, seconds, peak_gib}`` of each export, in increasing size."""
    results = []
    exe = Path(sys.executable).with_name("asphaltfit")
    for n in sorted(sizes):
        with tempfile.TemporaryDirectory(prefix="asphaltfit-export-") as out:
            cmd = [str(exe), "export", str(ROOT / "configs" / "asphalt.toml"), "--out", out]
            cmd += ["--size", str(n), "--height-bits", "16", "--quiet"]
            t = time.perf_counter()
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            _, status, usage = os.wait4(proc.pid, 0)  # this child's own peak, not earlier children's
            secs = time.perf_counter() - t
            if os.waitstatus_to_exitcode(status) != 0:
                raise RuntimeError(f"{' '.join(cmd)} failed")
        peak = usage.ru_maxrss / 2**20  # KiB -> GiB
        results.append({"size": n, "seconds": secs, "peak_gib": peak})
    return results


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    print(run(tuple(int(a) for a in argv) or (2048, 4096, 8192)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

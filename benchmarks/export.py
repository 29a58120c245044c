"""Large exports in bounded memory: time and peak resident memory of `asphaltfit export` by size.

Each size runs in a fresh process (peak RSS is the child's own). Prints a Markdown table.

    python -m benchmarks.export                   # 2048, 4096, 8192
    python -m benchmarks.export 4096 16384        # the sizes given
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(sizes=(2048, 4096, 8192)) -> str:
    lines = [
        f"`asphaltfit export configs/asphalt.toml --size N --height-bits 16`, {os.cpu_count()} CPU cores:",
        "",
        "| size | seconds | peak RSS (GiB) |",
        "|---|---|---|",
    ]
    exe = Path(sys.executable).with_name("asphaltfit")
    for n in sorted(sizes):
        with tempfile.TemporaryDirectory(prefix="asphaltfit-export-") as out:
            cmd = [str(exe), "export", str(ROOT / "configs" / "asphalt.toml"), "--out", out]
            cmd += ["--size", str(n), "--height-bits", "16", "--quiet"]
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            secs = time.perf_counter() - t
        # children's peak so far; sizes run in increasing order, so this is this size's peak
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20
        lines.append(f"| {n} | {secs:.1f} | {peak:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    print(run(tuple(int(a) for a in argv) or (2048, 4096, 8192)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Batch-fit scaling: the same batch of references fitted on 1, 2 and 4 (forced) CPU devices.

Each device count runs in its own process (``XLA_FLAGS=--xla_force_host_platform_device_count=N`` must be
set before JAX starts). Prints a Markdown table; times are the step loop after a warm-up compile.

    python -m benchmarks.batch            # 8 references, 256 px, 40 steps
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
from pathlib import Path
import jax
from asphaltfit._src.config import document as config_lib
from asphaltfit._src.fit.batch import run_batch_fit
refs = sorted(Path(sys.argv[1]).glob("*.json"))
cfg = config_lib.load_config(sys.argv[2])
size, steps = int(sys.argv[3]), int(sys.argv[4])
run_batch_fit(cfg, refs, Path(sys.argv[1]) / "warm", steps=1, size=size, progress=False)  # compile
t = time.perf_counter()
res = run_batch_fit(cfg, refs, Path(sys.argv[1]) / "out", steps=steps, size=size, progress=False)
secs = time.perf_counter() - t
print(json.dumps({"devices": len(jax.devices()), "seconds": secs, "refs": len(refs)}))
"""


def run(batch: int = 8, size: int = 256, steps: int = 40, counts=(1, 2, 4)) -> str:
    tmp = Path(tempfile.mkdtemp(prefix="asphaltfit-batch-"))
    try:
        sources = sorted((ROOT / "references").glob("*_height.json"))
        for i in range(batch):
            shutil.copy(sources[i % len(sources)], tmp / f"ref{i:02d}.json")
        rows = []
        for n in counts:
            env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}", JAX_PLATFORMS="cpu")
            args = [
                sys.executable,
                "-c",
                CHILD,
                str(tmp),
                str(ROOT / "configs" / "asphalt.toml"),
                str(size),
                str(steps),
            ]
            r = subprocess.run(args, capture_output=True, text=True, env=env, check=True)
            rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        base = rows[0]["seconds"]
        lines = [
            f"Batch fit of {batch} references at {size}x{size}, {steps} steps (configs/asphalt.toml), "
            f"{os.cpu_count()} CPU cores:",
            "",
            "| devices | seconds | references x steps / s | time ratio to 1 device |",
            "|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {r['devices']} | {r['seconds']:.2f} | {r['refs'] * steps / r['seconds']:.1f}"
                f" | {r['seconds'] / base:.2f} |"
            )
        return "\n".join(lines)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> int:
    print(run())
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Seconds from command to result: `asphaltfit fit`, `export` and `preview` as a user runs them.

Each command runs in a fresh process three times, back to back: with ``--no-cache`` (the baseline: every
program compiled, nothing kept), then with an empty compilation cache (the first run), then again with
that cache (a repeated command). Wall and CPU seconds (user + system of the child) are both reported:
on a shared machine the wall time grows with the load, the CPU time much less.

    python -m benchmarks.commands               # the issue-15 commands, the default fit's 300 steps
    python -m benchmarks.commands --steps 30    # a shorter fit
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "asphalt.toml"
STATES = ("--no-cache", "first run (empty cache)", "second run (cache warm)")


@dataclasses.dataclass
class CommandTime:
    command: str  # the verb and its arguments, as a user types them (paths shortened)
    state: str  # one of STATES
    wall: float  # seconds
    cpu: float  # user + system seconds of the child process


def _run(argv: list[str], env: dict) -> tuple[float, float]:
    exe = Path(sys.executable).with_name("asphaltfit")
    cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "asphaltfit"]), *argv]
    # stderr goes to a file, not a pipe: the parent reads nothing until the child exits (wait4 gives the
    # child's own CPU time), and a pipe would block a child writing more than its 64 KiB buffer
    with tempfile.TemporaryFile() as err_file:
        t = time.perf_counter()
        with subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err_file, env=env, cwd=ROOT) as proc:
            _, status, usage = os.wait4(proc.pid, 0)
            wall = time.perf_counter() - t
            proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: Popen's wait() returns at once
        err_file.seek(0)
        err = err_file.read().decode(errors="replace")
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {proc.returncode}: {err[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime


def commands(steps: int | None) -> list[tuple[str, list[str]]]:
    """(label, argv with {out} for the output folder) of the commands of issue 15's table."""
    fit = ["fit", str(CONFIG), "--quiet"] + ([] if steps is None else ["--steps", str(steps)])
    label = "fit configs/asphalt.toml" + ("" if steps is None else f" --steps {steps}")
    return [
        (label, [*fit, "--out", "{out}/fit"]),
        ("export configs/asphalt.toml (512²)", ["export", str(CONFIG), "--quiet", "--out", "{out}/export"]),
        ("preview configs/asphalt.toml", ["preview", str(CONFIG), "--quiet", "--out", "{out}/preview.png"]),
    ]


def measure(steps: int | None = None) -> list[CommandTime]:
    """Every command in every state (module docstring); the caches live in a temporary folder."""
    results = []
    with tempfile.TemporaryDirectory(prefix="asphaltfit-bench-commands-") as tmp:
        for label, argv in commands(steps):
            cache = Path(tmp) / ("cache-" + label.split()[0])
            env = {k: v for k, v in os.environ.items() if k not in ("ASPHALTFIT_NO_CACHE",)}
            env["ASPHALTFIT_CACHE_DIR"] = str(cache)
            for state in STATES:
                out = Path(tmp) / f"out-{len(results)}"
                args = [a.replace("{out}", str(out)) for a in argv]
                wall, cpu = _run((["--no-cache"] if state == "--no-cache" else []) + args, env)
                results.append(CommandTime(label, state, wall, cpu))
    return results


def markdown(results: list[CommandTime]) -> str:
    lines = [
        "| command | run | wall (s) | CPU (s) | wall × --no-cache | CPU × --no-cache |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        base = next(b for b in results if b.command == r.command and b.state == STATES[0])
        ratios = f"{r.wall / base.wall:.2f} | {r.cpu / base.cpu:.2f}"
        lines.append(f"| `{r.command}` | {r.state} | {r.wall:.1f} | {r.cpu:.1f} | {ratios} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.commands", description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, help="fit steps (default: the config's)")
    a = p.parse_args(argv)
    a0 = os.getloadavg()[0]
    res = measure(a.steps)
    print(markdown(res))
    print(f"\nload average {a0:.2f} at start, {os.getloadavg()[0]:.2f} at end, {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Repeatable runs on CPU: the same command, config and seed give the same bits in every process.

XLA CPU hands some reductions to YNNPACK ("YNN fusions", on by default in jaxlib 0.10). With them on, the
same fit did not always end at the same loss. ``configs/asphalt.toml`` at 512², 300 steps, one process
per run, with the same program text, noise bases, reference statistics and start state in every
process (hashed): 3 of 10 runs left the common path between steps 20 and 300 (losses 2.966542 and
2.969357 against 2.969135 in the other 7), as did 2 of 9 timing runs the same day and 2 of 17 in an
earlier session. Within one process, 500 repeated calls of the first step gave identical bits, idle and
with two busy loops beside it. So a step now and then adds in another order, which fits a reduction
split over threads by a scheduler that depends on timing. With YNN's reduce fusions off
(``--xla_cpu_experimental_ynn_fusion_type=-LIBRARY_FUSION_TYPE_REDUCE``) 13 of 13 runs ended at
2.941218, as did 23 of 23 with every YNN fusion off (two sessions): XLA's own loops then do those
reductions, in another order than YNN's (hence another loss) but the same one every time. The step's
time did not change (median 17.7-19.1 ms against 18.2-22.3 ms, three processes each; 2026-12-18).

:func:`repeatable_reductions` adds that flag to ``XLA_FLAGS``. The command line calls it first thing,
for every verb, before JAX starts its backend (XLA reads its flags then). The Python API leaves XLA's
flags alone: a script that wants repeatable runs calls it before its first JAX computation.

The flag is experimental and XLA aborts the process on a flag it does not know. So it is added only
where this jaxlib's own binary names both the flag and its value, and never over a choice already in
``XLA_FLAGS``.
"""

from __future__ import annotations

import functools
import importlib.util
import mmap
import os
from collections.abc import MutableMapping
from pathlib import Path

__all__ = ["repeatable_reductions"]

_FLAG = "xla_cpu_experimental_ynn_fusion_type"
_VALUE = "-LIBRARY_FUSION_TYPE_REDUCE"


def repeatable_reductions(environ: MutableMapping[str, str] | None = None) -> bool:
    """Turns XLA CPU's YNNPACK reduce fusions off in ``environ["XLA_FLAGS"]`` (default ``os.environ``;
    module docstring). True where the flag was added; False where ``XLA_FLAGS`` already sets it or this
    jaxlib does not know it."""
    env = os.environ if environ is None else environ
    flags = env.get("XLA_FLAGS", "")
    if _FLAG in flags or not _jaxlib_knows(_FLAG.encode(), _VALUE.lstrip("-").encode()):
        return False
    env["XLA_FLAGS"] = f"{flags} --{_FLAG}={_VALUE}".strip()
    return True


@functools.cache
def _jaxlib_knows(*names: bytes) -> bool:
    """Whether one of jaxlib's shared libraries holds every string in ``names`` (its flag table does)."""
    spec = importlib.util.find_spec("jaxlib")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        for path in sorted(Path(folder).glob("*.so")):
            try:
                with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
                    if all(m.find(name) >= 0 for name in names):
                        return True
            except (OSError, ValueError):  # unreadable, or empty (mmap refuses length 0)
                continue
    return False

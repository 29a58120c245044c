"""References: what a texture is compared with, read from an image or a fingerprint JSON.

A reference is a path and a kind (``"height"``, ``"normal"`` or ``"photo"``). An image is read with
``images.read_image`` (heights [H, W], normals [H, W, 3], photos [H, W, 3] linear RGB, float32) and its statistics
measured at the size asked for (area-resampled, ``fingerprint.measure``); a fingerprint carries the
statistics at the sizes it was measured at and no pixels. The fit, the batch fit and the preview read
references only through this module.

At a size a fingerprint lacks (``fingerprint_stats``): where it records its scan and the file is at hand,
unchanged (its SHA-256), the scan is measured at that size exactly as an image reference is; otherwise the
statistics are derived from the measured sizes around it (``derive.py``, with a one-line warning saying
so); what can be neither is refused in one line naming the sizes there are.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path

import numpy as np

from asphaltfit._src.core.errors import UserError
from asphaltfit._src.io import images
from asphaltfit._src.references import fingerprint as fp_lib
from asphaltfit._src.references.derive import derive_stats
from asphaltfit._src.stats.statistics import STATISTICS, measurable

__all__ = [
    "Reference",
    "is_fingerprint",
    "fingerprint_kind",
    "fingerprint_stats",
    "read_reference",
    "reference_stats",
]


@dataclasses.dataclass(frozen=True)
class Reference:
    """A reference as read: ``image`` for an image file, ``fingerprint`` for a JSON (the other is None)."""

    path: Path
    kind: str
    image: np.ndarray | None = None
    fingerprint: dict | None = None

    @property
    def source(self) -> str:
        """A short name for captions: the material of a fingerprint, else the file name."""
        if self.fingerprint is not None:
            return str(self.fingerprint.get("material", self.path.name))
        return self.path.name


def is_fingerprint(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a fingerprint (``.json``) rather than an image."""
    return str(path).lower().endswith(".json")


def fingerprint_kind(path: str | os.PathLike, default: str) -> str:
    """The kind a fingerprint records (``default`` for an image, whose kind the caller says)."""
    if not is_fingerprint(path):
        return default
    return str(fp_lib.read_fingerprint(path, names=()).get("kind", default))


def read_reference(
    path: str | os.PathLike, kind: str, names: tuple[str, ...] | None = None, sizes: tuple[int, ...] | None = None
) -> Reference:
    """Reads an image or fingerprint as a reference of ``kind`` (for a fingerprint, the lengths of the
    statistics ``names`` are checked, default all, at ``sizes`` where it has them, else at every size).

    Raises:
      UserError: unreadable, corrupt or non-finite input, or a fingerprint of another kind.
    """
    path = Path(path)
    if is_fingerprint(path):
        fp = fp_lib.read_fingerprint(path, names=names, sizes=sizes)
        if fp.get("kind") != kind:
            raise UserError(str(path), f"is a {fp.get('kind')} fingerprint, but the target's kind is {kind!r}")
        return Reference(path, kind, fingerprint=fp)
    return Reference(path, kind, image=images.read_image(path, kind=kind, rgb=kind == "photo"))


def reference_stats(path: str | os.PathLike, kind: str, size: int, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The reference's statistics ``names`` at ``size`` pixels, from an image or a fingerprint JSON.

    Raises:
      UserError: a bad reference, statistics that are neither measured nor derivable at that size, or a
        non-finite statistic.
    """
    ref = read_reference(path, kind, names, sizes=(int(size),))
    if ref.fingerprint is not None:
        stats = fingerprint_stats(ref, size, names, where=str(path))
    else:
        stats = _measured(ref.image, path, kind, size, names)
    missing = [n for n in names if n not in stats]
    if missing:
        why = [
            f"{n} needs a size of at least {STATISTICS[n].min_size}"
            + (f" and a multiple of {STATISTICS[n].size_multiple}" if STATISTICS[n].size_multiple > 1 else "")
            for n in missing
            if n in STATISTICS and not measurable(n, size)
        ]
        because = f" ({'; '.join(why)})" if why else ""
        raise UserError(str(path), f"has no statistics {missing} at size {size}{because}")
    for n in names:
        if not np.all(np.isfinite(stats[n])):
            raise UserError(str(path), f"statistic {n!r} is not finite")
    return {n: np.asarray(stats[n]) for n in names}


def _measured(image: np.ndarray, path, kind: str, size: int, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    if min(image.shape[:2]) < size:
        warnings.warn(
            f"{path}: reference is {image.shape[1]}x{image.shape[0]}, smaller than the fitting size"
            f" {size}; it is upsampled, which adds no detail",
            stacklevel=3,
        )
    allowed = tuple(n for n in names if n in STATISTICS and measurable(n, size))  # the rest: refused by the caller
    return fp_lib.measure(image, kind, size, allowed)  # only what is compared


def fingerprint_stats(
    ref: Reference, size: int, names: tuple[str, ...], *, where: str | None = None
) -> dict[str, np.ndarray]:
    """A fingerprint reference's statistics ``names`` at ``size``: as stored; else measured on its scan where
    it records one that is at hand and unchanged; else derived (``derive.py``), with a warning (module
    docstring).

    Args:
      ref: a fingerprint reference (``read_reference``).
      size: pixels.
      names: the statistics wanted.
      where: how errors and warnings name the fingerprint (default its path).

    Raises:
      UserError: one line naming the sizes the fingerprint has, when a statistic is not stored at ``size`` and
        can be neither measured nor derived there.
    """
    fp = ref.fingerprint
    where = where or str(ref.path)
    table = fp["stats"]
    if str(int(size)) in table:
        return fp_lib.stats_at(fp, size, where=where)
    scan, no_scan = _scan(fp)
    if scan is not None:
        image = images.read_image(
            scan, kind=ref.kind, convention=fp["image"].get("convention", "opengl"), rgb=ref.kind == "photo"
        )
        return _measured(image, scan, ref.kind, size, names)
    sizes = sorted(int(s) for s in table)
    have = ", ".join(map(str, sizes))
    measure_it = f"asphaltfit stats SCAN --kind {ref.kind} --sizes {','.join(map(str, sorted({*sizes, size})))}"
    if not sizes[0] < size < sizes[-1]:
        if size > sizes[-1]:
            height, width = fp["image_size"]
            why, fix = "above the largest", f" (its scan is {width}x{height}: a larger size adds no detail)"
        else:
            why, fix = "below the smallest", f", or measure the scan there: {measure_it}"
        raise UserError(
            where,
            f"no statistics at size {size}; this fingerprint has sizes {have}, and none are derived {why}"
            f" ({no_scan}): fit at one of those sizes{fix}",
        )
    derived = derive_stats({int(s): v for s, v in table.items()}, size, names)
    if derived.refused:
        name, why = next(iter(derived.refused.items()))
        others = f" and {len(derived.refused) - 1} more" if len(derived.refused) > 1 else ""
        raise UserError(
            where,
            f"no statistics at size {size}; this fingerprint has sizes {have}, and {name}{others} cannot be derived"
            f" ({why}; {no_scan}): fit at one of those sizes, or measure the scan there: {measure_it}",
        )
    lo, hi = derived.sizes
    warnings.warn(
        f"{where}: statistics at size {size} derived from the measured sizes {lo} and {hi}, not measured"
        f" ({no_scan}; how and how well: docs/statistics.md, Fingerprints at other sizes)",
        stacklevel=2,
    )
    return derived.stats


def _scan(fp: dict) -> tuple[Path | None, str]:
    """The scan a fingerprint records if it is at hand and unchanged, else None and why not (a phrase)."""
    entry = fp.get("image")
    if entry is None:
        return None, "the fingerprint records no scan to measure"
    path = Path(entry["path"])
    try:
        digest = fp_lib.file_sha256(path)
    except UserError as e:  # missing, or not a regular file (a planted /dev/zero is not hashed)
        return None, f"its scan {path} is not at hand ({e.what})"
    except OSError as e:  # a read error midway
        return None, f"its scan {path} is not at hand ({e.strerror or type(e).__name__})"
    if digest != entry["sha256"]:
        return None, f"its scan {path} has changed since (SHA-256 differs)"
    return path, ""

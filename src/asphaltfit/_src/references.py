"""References: what a texture is compared with, read from an image or a fingerprint JSON.

A reference is a path and a kind (``"height"``, ``"normal"`` or ``"photo"``). An image is read with
``images.read_image`` (heights [H, W], normals [H, W, 3], photos [H, W, 3] linear RGB, float32) and its statistics
measured at the size asked for (area-resampled, ``fingerprint.measure``); a fingerprint carries the
statistics at the sizes it was measured at and no pixels. The fit, the batch fit and the preview read
references only through this module.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path

import numpy as np

from asphaltfit._src import fingerprint as fp_lib
from asphaltfit._src import images
from asphaltfit._src.errors import UserError
from asphaltfit._src.stats import MIN_SIZE

__all__ = ["Reference", "is_fingerprint", "fingerprint_kind", "read_reference", "reference_stats"]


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


def read_reference(path: str | os.PathLike, kind: str, names: tuple[str, ...] | None = None) -> Reference:
    """Reads an image or fingerprint as a reference of ``kind`` (for a fingerprint, the lengths of the
    statistics ``names`` are checked, default all).

    Raises:
      UserError: unreadable, corrupt or non-finite input, or a fingerprint of another kind.
    """
    path = Path(path)
    if is_fingerprint(path):
        fp = fp_lib.read_fingerprint(path, names=names)
        if fp.get("kind") != kind:
            raise UserError(str(path), f"is a {fp.get('kind')} fingerprint, but the target's kind is {kind!r}")
        return Reference(path, kind, fingerprint=fp)
    return Reference(path, kind, image=images.read_image(path, kind=kind, rgb=kind == "photo"))


def reference_stats(path: str | os.PathLike, kind: str, size: int, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The reference's statistics ``names`` at ``size`` pixels, from an image or a fingerprint JSON.

    Raises:
      UserError: a bad reference, missing statistics at that size, or a non-finite statistic.
    """
    ref = read_reference(path, kind, names)
    if ref.fingerprint is not None:
        stats = fp_lib.stats_at(ref.fingerprint, size)
    else:
        if min(ref.image.shape[:2]) < size:
            warnings.warn(
                f"{path}: reference is {ref.image.shape[1]}x{ref.image.shape[0]}, smaller than the fitting size"
                f" {size}; it is upsampled, which adds no detail",
                stacklevel=2,
            )
        allowed = tuple(n for n in names if n in MIN_SIZE and size >= MIN_SIZE[n])  # the rest: refused below
        stats = fp_lib.measure(ref.image, kind, size, allowed)  # only what the fit compares
    missing = [n for n in names if n not in stats]
    if missing:
        raise UserError(str(path), f"has no statistics {missing} at size {size}")
    for n in names:
        if not np.all(np.isfinite(stats[n])):
            raise UserError(str(path), f"statistic {n!r} is not finite")
    return {n: np.asarray(stats[n]) for n in names}

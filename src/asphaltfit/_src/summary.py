"""What a verb wrote, as a short table for the terminal: path, size in pixels, what the file is.

``describe_outputs(paths)`` reads image sizes from the files' headers (Pillow opens lazily: no pixel
is decoded) and names each file by :data:`OUTPUT_KINDS`; a file not listed there is described by its
suffix. ``next_step(fitted)`` is the one-line command to run after a fit.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable
from pathlib import Path

from PIL import Image

__all__ = ["OUTPUT_KINDS", "describe_outputs", "next_step"]

#: File name -> what it is (one line).
OUTPUT_KINDS: dict[str, str] = {
    "fitted.toml": "the fitted config: complete, every verb reads it",
    "history.csv": "loss and each statistic's distance per step",
    "checkpoint.npz": "the fit's state (continue with --resume)",
    "height.png": "height map (grey, brighter = higher)",
    "normal.png": "tangent-space normal map",
    "render.png": "the config's road scene (sRGB)",
    "asphaltfit.toml": "the config of this export (reproduces it)",
    "preview.png": "comparison sheet: reference, before, after, statistics",
    "material.gltf": "glTF 2.0 material on a tiled plane (engines, viewers)",
    "material.py": "Blender script building the material (blender --python)",
    "photo.png": "the fit's photo render, as compared with the photo (sRGB)",
    "albedo.png": "base colour (sRGB)",
    "roughness.png": "roughness (linear grey)",
}
_BY_SUFFIX = {".glsl": "GLSL height and normal functions", ".json": "fingerprint", ".png": "image"}


def _pixels(path: Path) -> str:
    """``W x H`` from the file's header ("" when it is not an image). A PNG's is read directly: Pillow
    refuses to open images over 179M pixels (a 16384² export) as possible decompression bombs."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
        if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
            width, height = struct.unpack(">II", head[16:24])
            return f"{width} x {height}"
        with Image.open(path) as im:
            return f"{im.size[0]} x {im.size[1]}"
    except (OSError, ValueError, Image.DecompressionBombError):  # not an image, or one Pillow will not open
        return ""


def describe_outputs(paths: Iterable[str | os.PathLike]) -> list[str]:
    """One line per existing file: ``path  W x H  what it is`` (columns aligned)."""
    rows = []
    for p in map(Path, paths):
        if not p.is_file():
            continue
        what = OUTPUT_KINDS.get(p.name) or _BY_SUFFIX.get(p.suffix.lower(), "")
        rows.append((str(p), _pixels(p) if p.suffix.lower() in (".png", ".jpg", ".jpeg") else "", what))
    if not rows:
        return []
    wide = max(len(r[0]) for r in rows)
    return [f"  {path:<{wide}}  {px:>11}  {what}".rstrip() for path, px, what in rows]


def next_step(fitted: str | os.PathLike, *, size: int = 2048) -> str:
    """The command that exports a fit's textures at ``size`` for use in a renderer."""
    folder = Path(fitted).parent / f"textures_{size}"
    return f"next: asphaltfit export {fitted} --size {size} --gltf --out {folder}"

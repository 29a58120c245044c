"""Fingerprints: a reference scan's statistics at several pixel sizes, stored as small JSON files.

A fit at ``--size 512`` must compare against the reference's statistics at 512 pixels (statistics
are in per-pixel units and cannot be resampled), so a fingerprint holds every statistic of its kind
(``stats.AVAILABLE_STATS``) at each size, the scan area-downsampled (``images.resample``) to that
size.

Format (version 1)::

    {"format": "asphaltfit-fingerprint", "version": 1,
     "kind": "height" | "normal" | "photo",
     "source": "<file name and provenance>", "licence": "CC0 1.0",
     "author": "...", "material": "...",
     "image_size": [H, W],
     "tile_size_m": 3.0,       # only when known
     "window": false,          # the band-power window the stats were taken with
     "thumbnail": {"size": [h, w], "png": "<base64>"},   # optional
     "image": {"path": "<the scan>", "sha256": "<hex>", "convention": "opengl"},   # optional
     "stats": {"256": {name: [numbers]}, "512": {...}, "1024": {...}}}

Conventions: numbers are rounded to ``SIGNIFICANT_DIGITS = 6`` significant digits (relative error
at most 5e-6), so a recomputation agrees to ``rtol = 5e-6``. Statistics are computed in float64.
Normal maps are downsampled per component and renormalized (as mip-maps are); photos are averaged
in linear RGB (the scalar statistics measure its luminance, ``stats/statistics.py``).

The optional thumbnail is a picture of the scan, for previews, not a statistic: the scan
area-downsampled (``images.resample``, the centred square of a non-square scan) to at most
``THUMBNAIL_SIZE`` = 128 pixels a side and stored as an 8-bit PNG, base64-encoded (``size`` is its
``[h, w]``). Heights: grey ``round(255 h)``; normal maps: RGB ``round(255 (n + 1) / 2)`` of the
renormalized OpenGL normals (``normals.encode_normals``); photos: sRGB-coded RGB8 of the colours
averaged in linear light (grey, from the luminance, when the file has no colour). Fingerprints
without one still read; ``fingerprint_thumbnail`` decodes it.

The optional ``image`` records the scan the statistics were measured on, so that a fit at a size the
fingerprint lacks can measure the scan at that size while it is at hand (``references.fingerprint_stats``;
otherwise the statistics are derived, ``derive.py``): its ``path`` (in the file relative to the
fingerprint's folder, as ``write_fingerprint`` writes it; in memory absolute, as ``read_fingerprint`` and
``fingerprint_from_image`` return it), the ``sha256`` of its bytes (a file changed since is not used) and,
for a normal map, the ``convention`` it was read with. The relative path is the one trace of where the scan
lay on the measuring machine: leave it out (``image=False``, ``asphaltfit stats --no-image``) where that
should not travel.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import io
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from PIL import Image

from asphaltfit._src.core.color import luminance, srgb_decode, srgb_encode
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.io import inputs
from asphaltfit._src.io.files import write_text
from asphaltfit._src.io.images import read_image, resample, unit_normals
from asphaltfit._src.runtime.progress import Progress
from asphaltfit._src.stats import statistics as stats_lib
from asphaltfit._src.texture.normals import encode_normals

FORMAT = "asphaltfit-fingerprint"
VERSION = 1
SIGNIFICANT_DIGITS = 6
_TEXT_FIELDS = ("source", "licence", "author", "material")
_REQUIRED = ("format", "version", "kind", "image_size", "stats", *_TEXT_FIELDS)
_OPTIONAL = ("tile_size_m", "window", "thumbnail", "image")
_CONVENTIONS = ("opengl", "directx")
THUMBNAIL_SIZE = 128
#: The largest fingerprint file read (a fingerprint with a thumbnail and three sizes is about 100 KiB).
FINGERPRINT_LIMIT = 64 << 20
#: The sizes ``asphaltfit stats`` measures by default (those the image holds: :func:`default_sizes`).
DEFAULT_SIZES = (256, 512, 1024)
# A thumbnail is a preview picture: refuse to decode anything larger than a 1024-pixel scan.
_THUMBNAIL_MAX_SIDE = 1024


def _round(x: float) -> float:
    return float(f"{x:.{SIGNIFICANT_DIGITS}g}")


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a finite number")


# --------------------------------------------------------------------------------------- validation
def _problems(fp: Any, names: tuple[str, ...] | None = None, sizes: tuple[int, ...] | None = None) -> list[str]:
    """Every problem with a fingerprint dict, as short phrases (empty when valid). The lengths of the
    statistics ``names`` are checked against ``stats.stat_shapes`` (default: every statistic; a
    reader passes the ones it will use, so that reading a fingerprint for its band powers does not
    trace the steerable pyramid), at the ``sizes`` the table has (default, or when it has none of
    them: every size; a reader at one stored size passes it: each length found costs a trace, about
    50 ms)."""
    if not isinstance(fp, dict):
        return [f"expected a JSON object, got {type(fp).__name__}"]
    if fp.get("format") != FORMAT:
        return [f"not an asphaltfit fingerprint (format is {fp.get('format')!r}, expected {FORMAT!r})"]
    if fp.get("version") != VERSION:
        return [f"unknown fingerprint version {fp.get('version')!r} (this asphaltfit reads {VERSION})"]
    problems = [f"missing key {k!r}" for k in _REQUIRED if k not in fp]
    problems += [f"unknown key {k!r}" for k in fp if k not in _REQUIRED + _OPTIONAL]
    if problems:
        return problems
    kind = fp["kind"]
    if kind not in stats_lib.AVAILABLE_STATS:
        return [f"kind {kind!r} is not one of {sorted(stats_lib.AVAILABLE_STATS)}"]
    for k in _TEXT_FIELDS:
        if not isinstance(fp[k], str):
            problems.append(f"{k!r} must be a string")
    size = fp["image_size"]
    if not (isinstance(size, list) and len(size) == 2 and all(_is_int(v) and v > 0 for v in size)):
        problems.append("'image_size' must be [H, W], two positive integers")
    if "tile_size_m" in fp and not (_is_number(fp["tile_size_m"]) and fp["tile_size_m"] > 0):
        problems.append("'tile_size_m' must be a positive number")
    if "window" in fp and not isinstance(fp["window"], bool):
        problems.append("'window' must be true or false")
    if "thumbnail" in fp:
        try:
            _decode_thumbnail(fp["thumbnail"], kind)
        except ValueError as e:
            problems.append(str(e))
    if "image" in fp:
        problems += _image_problems(fp["image"], kind)
    table = fp["stats"]
    if not isinstance(table, dict) or not table:
        return problems + ["'stats' must be a non-empty object {size: {name: [numbers]}}"]
    measured = {str(s) for s in sizes or ()} & set(table)
    for key, entry in table.items():
        if not (isinstance(key, str) and key.isdigit() and int(key) > 0 and str(int(key)) == key):
            problems.append(f"stats size {key!r} is not a positive integer")
            continue
        if not isinstance(entry, dict):
            problems.append(f"stats[{key!r}] must be an object")
            continue
        known = stats_lib.AVAILABLE_STATS[kind]
        checked = not measured or key in measured
        shapes = stats_lib.stat_shapes(
            kind,
            (int(key), int(key)),
            tuple(n for n in entry if checked and n in known and (names is None or n in names)),
        )
        for name, values in entry.items():
            if name not in known or not stats_lib.measurable(name, int(key)):
                problems.append(f"stats[{key!r}]: {name!r} is not a {kind} statistic at size {key}")
            elif not (isinstance(values, list) and all(_is_number(v) for v in values)):
                problems.append(f"stats[{key!r}][{name!r}] must be a list of finite numbers")
            elif name in shapes and (len(values),) != shapes[name]:
                problems.append(f"stats[{key!r}][{name!r}] has {len(values)} values, expected {shapes[name][0]}")
    return problems


def _image_problems(entry: Any, kind: str) -> list[str]:
    keys = {"path", "sha256", "convention"} if kind == "normal" else {"path", "sha256"}
    if not (isinstance(entry, dict) and set(entry) == keys):
        return [f"'image' must be an object with the keys {sorted(keys)}"]
    problems = []
    if not (isinstance(entry["path"], str) and entry["path"] and "\0" not in entry["path"]):
        problems.append("'image' path must be a non-empty string")
    if not (isinstance(entry["sha256"], str) and re.fullmatch(r"[0-9a-f]{64}", entry["sha256"])):
        problems.append("'image' sha256 must be 64 lowercase hex digits")
    if "convention" in entry and entry["convention"] not in _CONVENTIONS:
        problems.append(f"'image' convention must be one of {list(_CONVENTIONS)}")
    return problems


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's bytes, as 64 lowercase hex digits (what a fingerprint's ``image`` records).

    Raises:
      UserError: ``path`` is not a regular file that can be read (``inputs.open_input``).
    """
    digest = hashlib.sha256()
    with inputs.open_input(path, what="scan") as f:  # a regular file: /dev/zero would hash forever
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


# ---------------------------------------------------------------------------------------- thumbnail
def _thumbnail_mode(kind: str) -> str:
    return "L" if kind == "height" else "RGB"


def _decode_thumbnail(entry: Any, kind: str) -> np.ndarray:
    """The uint8 pixels of a ``"thumbnail"`` entry; ValueError with a short phrase when malformed."""
    if not (isinstance(entry, dict) and set(entry) == {"size", "png"}):
        raise ValueError('\'thumbnail\' must be an object {"size": [h, w], "png": "<base64>"}')
    size = entry["size"]
    sides_ok = isinstance(size, list) and len(size) == 2
    if not (sides_ok and all(_is_int(v) and 0 < v <= _THUMBNAIL_MAX_SIDE for v in size)):
        raise ValueError(f"'thumbnail' size must be [h, w], two integers in 1..{_THUMBNAIL_MAX_SIDE}")
    if not isinstance(entry["png"], str):
        raise ValueError("'thumbnail' png must be a base64 string")
    try:
        data = base64.b64decode(entry["png"], validate=True)
    except (binascii.Error, ValueError):
        raise ValueError("'thumbnail' png is not valid base64") from None
    mode = _thumbnail_mode(kind)
    pixels = None
    try:
        with Image.open(io.BytesIO(data), formats=("PNG",)) as im:
            width, height, found = im.size[0], im.size[1], im.mode
            if (height, width) == tuple(size) and found == mode:  # checked before decoding the pixels
                im.load()
                pixels = np.asarray(im, dtype=np.uint8)
    except Exception as e:  # noqa: BLE001 - Pillow raises OSError, SyntaxError, EOFError ... for a bad PNG
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ValueError(f"'thumbnail' png is not a readable PNG ({reason})") from None
    if pixels is None:
        raise ValueError(
            f"'thumbnail' PNG is a {width}x{height} {found} image, but a {kind} thumbnail of size {size} is a "
            f"{size[1]}x{size[0]} {mode} image"
        )
    return pixels


def fingerprint_thumbnail(fp: Mapping) -> np.ndarray | None:
    """The fingerprint's thumbnail of its scan as stored, or None when it has none.

    Returns:
      ``uint8`` ``[h, w]`` for a height fingerprint (grey levels ``round(255 h)``), ``[h, w, 3]`` for a
      normal map (its OpenGL RGB encoding) or a photo (sRGB-coded RGB); module docstring.

    Raises:
      ValueError: for a malformed thumbnail (``read_fingerprint`` has already refused those).

    Example::

        pixels = fingerprint_thumbnail(read_fingerprint("references/asphalt_02_height.json"))  # (128, 128)
    """
    if "thumbnail" not in fp:
        return None
    return _decode_thumbnail(fp["thumbnail"], str(fp.get("kind")))


def _photo_linear_rgb(path: str | os.PathLike, shape: tuple[int, ...]) -> np.ndarray | None:
    """The linear RGB of a colour photo file (sRGB-decoded), or None for a grey, 16-bit, float or
    ``.npy`` file (whose thumbnail is then grey)."""
    try:
        with inputs.open_input(path, what="image file") as f, Image.open(f) as im:
            if im.mode not in ("RGB", "RGBA", "RGBX", "P", "CMYK", "YCbCr", "LAB", "HSV"):
                return None
            coded = np.asarray(im.convert("RGB"), dtype=np.float64) / 255
    except Exception:  # noqa: BLE001 - read_image has read this file; anything else has no colour to give
        return None
    return srgb_decode(coded) if coded.shape[:2] == tuple(shape[:2]) else None


def _thumbnail(path: str | os.PathLike, image: np.ndarray, kind: str, size: int) -> dict[str, Any]:
    side = min(int(size), *image.shape[:2])
    if kind == "height":
        pixels = np.round(np.clip(resample(image, side).astype(np.float64), 0.0, 1.0) * 255).astype(np.uint8)
    elif kind == "normal":
        pixels = np.asarray(encode_normals(unit_normals(resample(image, side).astype(np.float64))))
    else:
        rgb = _photo_linear_rgb(path, image.shape)
        small = resample(rgb if rgb is not None else image, side).astype(np.float64)
        if small.ndim == 2:
            small = np.repeat(small[..., None], 3, axis=-1)
        pixels = np.round(srgb_encode(np.clip(small, 0.0, 1.0)) * 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels, dtype=np.uint8)).save(buf, format="PNG", optimize=True)
    return {"size": [int(pixels.shape[0]), int(pixels.shape[1])], "png": base64.b64encode(buf.getvalue()).decode()}


# ------------------------------------------------------------------------------------------ reading
def read_fingerprint(
    path: str | os.PathLike, *, names: tuple[str, ...] | None = None, sizes: tuple[int, ...] | None = None
) -> dict:
    """Reads and validates a fingerprint JSON file (the lengths of the statistics ``names``, default
    all of them: a reader passes the ones it uses; at ``sizes``, where the file has them, else at all).

    Raises:
      UserError: ``path: what`` for a missing, unreadable, non-JSON, foreign, wrong-version or
        malformed file, one holding NaN/Infinity, or one whose thumbnail is not valid base64 PNG.
    """
    where = str(path)
    text = inputs.read_text(path, what="fingerprint file", limit=FINGERPRINT_LIMIT)
    try:
        fp = json.loads(text, parse_constant=_reject_constant)
    except ValueError as e:  # json.JSONDecodeError is a ValueError; so is our NaN rejection
        raise UserError(where, f"not valid fingerprint JSON ({str(e).splitlines()[0]})") from None
    except RecursionError:
        raise UserError(where, "not a fingerprint: JSON arrays or objects nested too deeply") from None
    problems = _problems(fp, names, sizes)
    if problems:
        raise UserError(where, "; ".join(problems))
    if "image" in fp:  # in memory: absolute (module docstring)
        fp["image"]["path"] = str(inputs.resolve(Path(path).parent / fp["image"]["path"]))
    return fp


def write_fingerprint(path: str | os.PathLike, fp: Mapping) -> None:
    """Validates ``fp`` and writes it atomically as JSON (one line per statistic).

    Raises:
      ValueError: when ``fp`` is not a valid fingerprint (a programming error: build it with
        ``fingerprint_from_image``).
    """
    fp = json.loads(json.dumps(fp, allow_nan=False))  # plain JSON types, NaN refused
    problems = _problems(fp)
    if problems:
        raise ValueError("write_fingerprint: " + "; ".join(problems))
    if "image" in fp:  # in the file: relative to its folder (module docstring)
        folder = inputs.resolve(path).parent
        try:
            fp["image"]["path"] = os.path.relpath(inputs.resolve(fp["image"]["path"]), folder)
        except ValueError:  # another drive (Windows): no relative path
            fp["image"]["path"] = str(inputs.resolve(fp["image"]["path"]))
    text = json.dumps(fp, indent=2, allow_nan=False)
    # Keep each list of numbers on one line: a few hundred short lines instead of thousands.
    text = re.sub(
        r"\[\s*([-+0-9.eE,\s]*?)\s*\]",
        lambda m: "[" + ", ".join(m.group(1).split()).replace(",,", ",") + "]",
        text,
    )
    write_text(path, text + "\n")


def stats_at(fp: Mapping, size: int, *, where: str | None = None) -> dict[str, np.ndarray]:
    """The statistics at ``size`` pixels as float64 arrays ``{name: [n]}``.

    Args:
      fp: a fingerprint from ``read_fingerprint`` or ``fingerprint_from_image``.
      size: the fit's image size in pixels.
      where: how to name the fingerprint in an error (its path); default "<kind> fingerprint of
        <material>".

    Raises:
      UserError: naming the sizes the fingerprint has when ``size`` is not one of them.
    """
    table = fp["stats"]
    if str(int(size)) not in table:
        have = ", ".join(sorted(table, key=int))
        raise UserError(
            where or f"{fp.get('kind')} fingerprint of {fp.get('material')}",
            f"no statistics at size {size}; this fingerprint has sizes {have}",
        )
    return {name: np.asarray(v, dtype=np.float64) for name, v in table[str(int(size))].items()}


# ---------------------------------------------------------------------------------------- computing
def fingerprint_from_image(
    path: str | os.PathLike,
    *,
    kind: str,
    sizes: Sequence[int] | None = DEFAULT_SIZES,
    provenance: Mapping[str, Any] | None = None,
    convention: str = "opengl",
    thumbnail: int | None = THUMBNAIL_SIZE,
    image: bool = True,
    progress: bool = False,
    interrupt=None,
) -> dict:
    """Measures every statistic of ``kind`` on the image at each of ``sizes`` (float64), rounded.

    Args:
      path: the scan (any format ``read_image`` reads).
      kind: "height", "normal" or "photo".
      sizes: square pixel sizes, each at most the image's short side (no upsampling: it adds no
        detail); ``None`` for :func:`default_sizes` of the image.
      provenance: ``source``, ``licence``, ``author``, ``material`` (strings) and optionally
        ``tile_size_m``; ``source`` defaults to the file name, the others to "unknown".
      convention: for normal maps, "opengl" or "directx".
      thumbnail: pixels a side of the stored thumbnail (at most the image's short side; module
        docstring), or None for none.
      image: record the scan (its path and SHA-256, module docstring), so that a fit at another size
        measures it while it is at hand.
      progress: show a bar on stderr, one step per size (``progress.Progress`` rules).
      interrupt: an ``interrupts.Interrupt``; after a signal, ``KeyboardInterrupt`` at the next size.

    Returns:
      A fingerprint dict (module docstring), ready for ``write_fingerprint``.
    """
    count = len(set(DEFAULT_SIZES if sizes is None else sizes))  # at most, for default sizes
    bar = Progress(count + 1, f"stats {Path(path).name}", enabled=progress, interrupt=interrupt)
    bar.phase("reading")
    with bar:
        pixels = read_image(path, kind=kind, convention=convention, rgb=kind == "photo")
        bar.advance()
        fp = _fingerprint(path, pixels, kind, sizes, provenance, thumbnail, bar)
    if image:
        fp["image"] = {"path": str(inputs.resolve(path)), "sha256": file_sha256(path)}
        if kind == "normal":
            fp["image"]["convention"] = convention
    return fp


def default_sizes(height: int, width: int) -> tuple[int, ...]:
    """The sizes of :data:`DEFAULT_SIZES` an ``height`` x ``width`` image holds without upsampling; for a
    smaller image, its short side rounded down to a multiple of 16 (the statistics' smallest step)."""
    side = min(int(height), int(width))
    fits = tuple(s for s in DEFAULT_SIZES if s <= side)
    return fits or (max(16, side // 16 * 16),)


def _fingerprint(path, image, kind, sizes, provenance, thumbnail, bar) -> dict:
    height, width = image.shape[:2]
    if sizes is None:
        sizes = default_sizes(height, width)
    too_big = [s for s in sizes if s > min(height, width)]
    if too_big:
        raise UserError(
            str(path),
            f"sizes {too_big} exceed the image's short side {min(height, width)} (no upsampling)",
        )
    provenance = dict(provenance or {})
    fp: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "kind": kind,
        "source": str(provenance.pop("source", Path(path).name)),
        "licence": str(provenance.pop("licence", "unknown")),
        "author": str(provenance.pop("author", "unknown")),
        "material": str(provenance.pop("material", "unknown")),
        "image_size": [int(height), int(width)],
    }
    if provenance.get("tile_size_m") is not None:
        fp["tile_size_m"] = float(provenance.pop("tile_size_m"))
    provenance.pop("tile_size_m", None)
    if provenance:
        raise ValueError(f"fingerprint_from_image: unknown provenance keys {sorted(provenance)}")
    fp["window"] = False
    if thumbnail is not None:
        if not 1 <= int(thumbnail) <= _THUMBNAIL_MAX_SIDE:
            raise ValueError(
                f"fingerprint_from_image: thumbnail must be 1..{_THUMBNAIL_MAX_SIDE} pixels or None, got {thumbnail!r}"
            )
        fp["thumbnail"] = _thumbnail(path, image, kind, int(thumbnail))
    fp["stats"] = {}
    for s in sorted(set(sizes)):
        bar.phase(f"measuring at {s} px")
        fp["stats"][str(s)] = _stats_at_size(image, kind, int(s))
        bar.advance()
    return fp


def measure(image: np.ndarray, kind: str, size: int, which: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
    """All statistics of ``kind`` of ``image`` (from ``read_image``) resampled to ``size`` x
    ``size`` (``images.resample``: area averaging, normals renormalized), in float64, not rounded.

    This is what a fingerprint stores at each size; use it to compare against a reference image
    directly. Unlike ``fingerprint_from_image`` it does not refuse ``size`` above the image's.
    """
    small = resample(image, size).astype(np.float64)
    if kind == "normal":
        small = unit_normals(small)
    if which is None:  # every statistic the size allows (what a fingerprint stores)
        which = tuple(n for n in stats_lib.AVAILABLE_STATS[kind] if stats_lib.measurable(n, size))
    with jax.enable_x64():
        out = stats_lib.image_stats(small, kind=kind, which=which, window=False)
        out = {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}
        scalar = luminance(small) if small.ndim == 3 and kind == "photo" else small
        if "hann_band_power_db" in out and tiles(scalar):
            out["hann_band_power_db"] = _expected_hann_band_power_db(scalar)
        return out


#: A reference tiles when the differences across its wrapped edges are at most this many times its
#: interior neighbour differences (a seamless texture: about 1; a photo cut from a larger scene: > 2).
TILE_RATIO = 1.5
_SHIFTS = 8


def tiles(image: np.ndarray) -> bool:
    """Whether [H, W] ``image`` wraps around seamlessly (``TILE_RATIO``)."""
    if image.ndim != 2 or min(image.shape) < 2:
        return False
    inside = np.abs(np.diff(image, axis=1)).mean() + np.abs(np.diff(image, axis=0)).mean()
    across = np.abs(image[:, 0] - image[:, -1]).mean() + np.abs(image[0] - image[-1]).mean()
    return bool(across <= TILE_RATIO * max(inside, 1e-30))


def _expected_hann_band_power_db(image: np.ndarray) -> np.ndarray:
    """The Hann-windowed band power of a tiling reference as its expected value, not one sample's: the
    mean power over ``_SHIFTS`` circular shifts (evenly spaced along the diagonal) before the window.

    Why: the window weights the centre of the image and fades out its border, so one windowed sample
    depends on where the largest features happen to lie. Poly Haven's asphalt_02 scan, unshifted,
    measures 5 and 8.6 dB below its own periodic spectrum in the two lowest bands, and within 1.2 dB
    of it averaged over shifts; a texture fitted to the unshifted sample would need a narrower value
    distribution than the scan's to match it. A texture that tiles is stationary in the same way, so
    the two are compared like with like.
    """
    h, w = image.shape
    powers = [
        10.0
        ** (
            np.asarray(
                stats_lib.band_power_db(np.roll(image, (k * h // _SHIFTS, k * w // _SHIFTS), (0, 1)), window=True)
            )
            / 10
        )
        for k in range(_SHIFTS)
    ]
    return 10.0 * np.log10(np.mean(powers, axis=0))


def _stats_at_size(image: np.ndarray, kind: str, size: int) -> dict[str, list[float]]:
    return {k: [_round(float(x)) for x in v] for k, v in measure(image, kind, size).items()}

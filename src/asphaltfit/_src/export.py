"""Export a config's textures as image files: height, normal map, rendered scene, and the config
itself.

``export_textures(cfg, out_dir)`` writes, in ``out_dir``:

* ``height.png``: the [0, 1] height map (``texture_height``), 8-bit grey (mode ``L``, ``round(h *
  255)``) or 16-bit grey (mode ``I;16``, ``round(h * 65535)``). Brighter = higher; row 0 is the top
  of the image.
* ``normal.png``: the tangent-space normal map (``texture_normals`` of the float height), RGB8,
  ``round((n + 1) / 2 * 255)``; ``normal_convention="opengl"`` (+Y green, the default) or
  ``"directx"`` (green flipped).
* ``render.png``: the config's scene (``texture_render``) rendered with the normals *decoded from
  normal.png* (what a renderer loading the export sees), its linear RGB clipped to [0, 1] and then
  **sRGB encoded** (IEC 61966-2-1: ``12.92 c`` for ``c <= 0.0031308``, else ``1.055 c^(1/2.4) -
  0.055``), RGB8.
* ``asphaltfit.toml``: the config used (``dump_config(cfg.doc)``, bases merged in, reference paths
  absolute), so ``asphaltfit export DIR/asphaltfit.toml --out DIR2 --size N`` reproduces the export
  exactly.
* with ``glsl=FILE``: ``glsl_source`` of the config, its constants measured at the export size.

Large sizes (8192 x 8192 on a 24 GiB, 2-core machine): nothing holds the full ``(K, H, W)`` noise
basis. The raw octave sum is evaluated in square tiles (``_raw_window``: the same lattice
coordinates, in the same float32 arithmetic, as ``height_field`` on the full grid, so tiles join bit
for bit); the global min/max come from that first pass; the normal map is computed per tile from the
finished height with a halo of 1 pixel (2 for the 5 x 5 stencils) taken with wrap-around
(``normal.wrap = true``) or edge replication, so it equals ``normal_map`` of the full height. Host
memory is then about 4 + 4 + 3 bytes per pixel (raw/height float32, height PNG buffer, normal RGB8)
plus the render's float normal texture and mip pyramid (about 28 bytes per pixel, only while
rendering). Measured (``configs/asphalt.toml``, 16-bit height, 2 shared cores under load ~6.5, fresh
process, ``resource.getrusage`` peak RSS): 4096^2 in 31 s wall (19 s CPU), 1.05 GiB; 8192^2 in
113 s wall (63 s CPU), 3.0 GiB.

Atomicity: every file is first written to a temporary file in ``out_dir`` (``files.atomic_path``);
only when all of them are complete are they renamed onto their names. An error or Ctrl-C before that
leaves ``out_dir`` as it was (no partial file, no temporary left behind); exporting again replaces
the files.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from asphaltfit._src import files, noise
from asphaltfit._src import height as height_lib
from asphaltfit._src.config import Config, dump_config
from asphaltfit._src.errors import UserError
from asphaltfit._src.normals import decode_normals, encode_normals, normal_map
from asphaltfit._src.texture import finish_height, texture_render

__all__ = ["export_textures", "raw_height_tiled", "srgb_encode", "DEFAULT_TILE"]

#: Tile side in pixels for the tiled passes: a 1024^2 tile of 7 octaves needs a few hundred MiB.
DEFAULT_TILE = 1024
#: Exports with at least this many pixels show a progress bar (when ``progress=True``).
_PROGRESS_PIXELS = 2048 * 2048
_HALO = {"sobel5": 2, "prewitt5": 2}
# zlib level 3: noise textures barely compress; against Pillow's default 6, level 3 writes a 4096^2
# 16-bit height and RGB normal map in 3.9 s instead of 10 s, for files 1% (height) and 24% (normal)
# larger.
_PNG_LEVEL = 3
# Normal tiles are smaller than noise tiles: the 8-triangle stencil's temporaries ([8, h, w, 3]) fit
# in cache at 256^2 and run at ~0.5 us/pixel, against ~1 us/pixel at 1024^2 (2 cores, XLA CPU).
_NORMAL_TILE = 256  # every other stencil reads the 3 x 3 neighbourhood


# ----------------------------------------------------------------------------------------- raw
# tiles
@functools.partial(jax.jit, static_argnames=("spec", "width", "window"))
def _raw_window(params, spec, r0, c0, *, width: int, window: tuple[int, int]):
    """The raw octave sum on pixel rows ``r0 .. r0 + h`` and columns ``c0 .. c0 + w`` of a
    ``width``-wide grid.

    The same coordinates and float operations as ``height._noise_basis`` on the full grid (pixel
    index as float, plus sub-pixel offsets, times ``frequency * base_size / width``, plus offset),
    so each value is the one ``height_field(params, spec, (H, width))`` gives at that pixel. ``r0``,
    ``c0``: traced int32 scalars (moving the window does not recompile).
    """
    h, w = window
    s = spec.supersample
    dtype = params.frequency.dtype
    scale = spec.base_size / width
    sub = (jnp.arange(s, dtype=dtype) + 0.5) / s - 0.5
    cols = ((c0 + jnp.arange(w, dtype=jnp.int32)).astype(dtype)[:, None] + sub[None, :]).reshape(-1)
    rows = ((r0 + jnp.arange(h, dtype=jnp.int32)).astype(dtype)[:, None] + sub[None, :]).reshape(-1)
    grid = (h * s, w * s)
    parts, order = [], []
    for kind, periodic, idx in spec.groups:
        ix = np.asarray(idx)
        periods = jnp.asarray([spec.periods[k] for k in idx], dtype)
        xs = (
            params.frequency[ix] * scale,
            params.z[ix],
            params.offset[ix, 0],
            params.offset[ix, 1],
            periods,
        )

        def one(freq, z, ox, oy, period, kind=kind, periodic=periodic):
            if periodic:
                ox, oy = noise._wrap(ox, period), noise._wrap(oy, period)
            x = jnp.broadcast_to((cols * freq + ox)[None, :], grid)
            y = jnp.broadcast_to((rows * freq + oy)[:, None], grid)
            n = height_lib._octave_noise(kind, periodic, spec.variant, x, y, z, period, period)
            if s > 1:
                n = n.reshape(h, s, w, s).mean(axis=(1, 3))
            return n

        parts.append(jax.vmap(one)(*xs))
        order.extend(idx)
    basis = jnp.concatenate(parts, axis=0) if len(parts) > 1 else parts[0]
    inverse = np.argsort(np.asarray(order))
    if not np.array_equal(inverse, np.arange(len(order))):
        basis = basis[inverse]
    return height_lib.combine(params.amplitude, basis)


def _tiles(n: int, tile: int) -> list[tuple[int, int]]:
    return [(a, min(a + tile, n)) for a in range(0, n, tile)]


def raw_height_tiled(cfg: Config, size: int, *, tile: int = DEFAULT_TILE, on_tile=None) -> np.ndarray:
    """The config's raw (un-normalized) octave sum at ``size`` x ``size`` pixels, computed tile by
    tile.

    Equals ``texture.raw_height(cfg, size)`` exactly (same float32 operations per pixel) while
    holding only one tile's noise basis at a time.

    Args:
      cfg: the config.
      size: width and height in pixels.
      tile: tile side in pixels.
      on_tile: optional callback, called once after each tile.

    Returns:
      ``[size, size]`` float32 NumPy array.
    """
    size, tile = int(size), int(tile)
    if size < 1 or tile < 1:
        raise ValueError(f"raw_height_tiled: size and tile must be positive, got {size=}, {tile=}")
    height_lib.check_aliasing(cfg.spec, [o.frequency for o in cfg.octaves], size)
    params = height_lib.height_params(cfg.octaves, dtype=jnp.float32)
    spec = cfg.spec
    out = np.empty((size, size), np.float32)
    for r0, r1 in _tiles(size, tile):
        for c0, c1 in _tiles(size, tile):
            win = _raw_window(params, spec, jnp.int32(r0), jnp.int32(c0), width=size, window=(r1 - r0, c1 - c0))
            out[r0:r1, c0:c1] = np.asarray(win)
            if on_tile is not None:
                on_tile()
    return out


def _finish_tiled(cfg: Config, raw: np.ndarray, lo, hi, tile: int, on_tile=None) -> np.ndarray:
    """``finish_height`` (normalize by the global ``lo``/``hi``, tone) in place, row band by row
    band."""
    lo_j, hi_j = jnp.float32(lo), jnp.float32(hi)
    for r0, r1 in _tiles(raw.shape[0], tile):
        raw[r0:r1] = np.asarray(finish_height(cfg, jnp.asarray(raw[r0:r1]), lo_j, hi_j))
        if on_tile is not None:
            on_tile()
    return raw


def _normals_tiled(cfg: Config, height: np.ndarray, tile: int, convention: str, on_tile=None) -> np.ndarray:
    """RGB8 ``encode_normals(normal_map(height))``, tile by tile with a wrapped or replicated
    halo."""
    n_rows, n_cols = height.shape
    halo = _HALO.get(cfg.stencil, 1)
    out = np.empty((n_rows, n_cols, 3), np.uint8)

    def index(a, b, n):
        ix = np.arange(a - halo, b + halo)
        return np.mod(ix, n) if cfg.wrap else np.clip(ix, 0, n - 1)

    for r0, r1 in _tiles(n_rows, tile):
        rows = index(r0, r1, n_rows)
        for c0, c1 in _tiles(n_cols, tile):
            block = height[np.ix_(rows, index(c0, c1, n_cols))]
            n = normal_map(jnp.asarray(block), depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)
            n = n[halo:-halo, halo:-halo]
            out[r0:r1, c0:c1] = np.asarray(encode_normals(n, bits=8, convention=convention))
            if on_tile is not None:
                on_tile()
    return out


# ----------------------------------------------------------------------------------------- writing
def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear RGB -> clipped to [0, 1] -> sRGB-encoded RGB8 (IEC 61966-2-1), as ``render.png``
    stores it."""
    c = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _finish_file(f) -> None:
    """Flushes and fsyncs; temporary files are created 0600, so give the usual 0666 & ~umask
    first."""
    f.flush()
    os.fchmod(f.fileno(), 0o666 & ~_umask())
    os.fsync(f.fileno())


def _write_png(path: Path, array: np.ndarray, mode: str) -> None:
    """Encodes ``array`` (uint8 ``L``/``RGB``, or uint16 ``I;16``) as a PNG into ``path`` (a
    temporary file)."""
    image = Image.fromarray(array)
    if image.mode != mode:
        raise ValueError(f"_write_png: expected an array for mode {mode}, got {image.mode}")
    with open(path, "wb") as f:
        image.save(f, format="PNG", compress_level=_PNG_LEVEL)
        _finish_file(f)


def _write_text(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
        _finish_file(f)


class _Progress:
    """A one-line progress bar on stderr (redrawn in place on a terminal, every 10% otherwise)."""

    def __init__(self, total: float, label: str, enabled: bool, stream=None):
        self.stream = stream if stream is not None else sys.stderr
        self.total, self.label, self.enabled = float(total), label, enabled
        self.done, self.t0, self.phase = 0.0, time.perf_counter(), ""
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.shown_decile = -1

    def step(self, amount: float = 1.0, phase: str | None = None) -> None:
        if phase is not None:
            self.phase = phase
        self.done = min(self.total, self.done + amount)
        self._draw()

    def _draw(self, final: bool = False) -> None:
        if not self.enabled:
            return
        frac = self.done / self.total if self.total else 1.0
        decile = int(frac * 10)
        if not self.tty and not final and decile == self.shown_decile:
            return
        self.shown_decile = decile
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        elapsed = time.perf_counter() - self.t0
        eta = f", {elapsed / frac - elapsed:4.0f} s left" if 0 < frac < 1 else ""
        line = f"{self.label} [{bar}] {frac * 100:3.0f}% {self.phase:<14s} {elapsed:5.1f} s{eta}"
        self.stream.write(("\r" + line + "\033[K") if self.tty else line + "\n")
        self.stream.flush()

    def abort(self) -> None:
        """Ends an unfinished bar's line (the error message then starts on its own line)."""
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.done = self.total
            self.phase = "done"
            self._draw(final=True)
            if self.tty:
                self.stream.write("\n")
                self.stream.flush()


def _config_text(cfg: Config, size: int) -> str:
    head = (
        f"# Written by asphaltfit export ({size} x {size} pixels) from {cfg.path}.\n"
        f"# Reproduce: asphaltfit export THIS_FILE --out FOLDER --size {size}\n\n"
    )
    return head + dump_config(cfg.doc)


def export_textures(
    cfg: Config,
    out_dir: str | os.PathLike,
    *,
    size: int | None = None,
    height_bits: int = 8,
    normal_convention: str = "opengl",
    glsl: str | os.PathLike | None = None,
    progress: bool = True,
    tile: int = DEFAULT_TILE,
) -> dict[str, Path]:
    """Writes ``height.png``, ``normal.png``, ``render.png`` and ``asphaltfit.toml`` (module
    docstring).

    Args:
      cfg: the config (``load_config``).
      out_dir: folder to write into (created when missing).
      size: width = height in pixels; ``texture.size`` when ``None``. The texture is the same at
      every
        size (frequencies are per pixel at ``texture.size``), only its resolution changes.
      height_bits: 8 (mode ``L``) or 16 (mode ``I;16``).
      normal_convention: ``"opengl"`` (+Y green) or ``"directx"`` (green flipped).
      glsl: also write ``glsl_source`` of the config (aligned to this export's texel grid and
      min/max) to
        this path.
      progress: show a progress bar on stderr for exports of 2048^2 pixels or more.
      tile: tile side of the tiled passes (results do not depend on it).

    Returns:
      ``{"height": path, "normal": path, "render": path, "config": path}`` (and ``"glsl"``).

    Raises:
      UserError: a bad size, or ``out_dir`` cannot be written.

    Example:
      >>> export_textures(load_config("configs/asphalt.toml"), "out/asphalt", size=2048,
      height_bits=16)
    """
    size = int(cfg.size if size is None else size)
    if not 4 <= size <= 65536:
        raise UserError("--size", f"expected a size in pixels from 4 to 65536, got {size}")
    if height_bits not in (8, 16):
        raise UserError("--height-bits", f"expected 8 or 16, got {height_bits!r}")
    if normal_convention not in ("opengl", "directx"):
        raise UserError("--normal-convention", f"expected 'opengl' or 'directx', got {normal_convention!r}")
    if int(tile) < 1:
        raise ValueError(f"export_textures: tile must be positive, got {tile!r}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(str(out), f"cannot create the output folder ({e.strerror})") from None
    paths = {
        "height": out / "height.png",
        "normal": out / "normal.png",
        "render": out / "render.png",
        "config": out / "asphaltfit.toml",
    }
    if glsl is not None:
        paths["glsl"] = Path(glsl)

    n_tiles = math.ceil(size / tile) ** 2
    n_bands = math.ceil(size / tile)
    bar = _Progress(
        total=2 * n_tiles + n_bands + 4 * n_tiles / 4 + 1,
        label=f"export {size}x{size}",
        enabled=bool(progress) and size * size >= _PROGRESS_PIXELS,
    )
    try:
        with contextlib.ExitStack() as stack:
            tmp = {k: stack.enter_context(files.atomic_path(p)) for k, p in paths.items()}
            # pass 1: raw octave sum, global range
            raw = raw_height_tiled(cfg, size, tile=tile, on_tile=lambda: bar.step(1, "noise"))
            lo, hi = float(raw.min()), float(raw.max())
            height = _finish_tiled(cfg, raw, lo, hi, tile, on_tile=lambda: bar.step(1, "height"))
            del raw  # normalized in place
            levels = float(2**height_bits - 1)
            coded = np.round(np.clip(height, 0.0, 1.0) * levels)
            coded = coded.astype(np.uint8 if height_bits == 8 else np.uint16)
            _write_png(tmp["height"], coded, "L" if height_bits == 8 else "I;16")
            del coded
            bar.step(n_tiles / 4, "height.png")
            # pass 2: normals from the finished height, tile by tile
            n_tile = min(tile, _NORMAL_TILE)
            per = (tile / n_tile) ** 2 if tile > n_tile else 1.0  # progress units: noise tiles' worth
            rgb = _normals_tiled(cfg, height, n_tile, normal_convention, on_tile=lambda: bar.step(1 / per, "normals"))
            _write_png(tmp["normal"], rgb, "RGB")
            bar.step(n_tiles / 4, "normal.png")
            if "glsl" in tmp:
                from asphaltfit._src.glsl import glsl_source

                _write_text(tmp["glsl"], glsl_source(cfg, size=size, raw_range=(lo, hi)))
            del height
            # the scene, from what normal.png stores
            normals = decode_normals(jnp.asarray(rgb), convention=normal_convention, bits=8)
            del rgb
            image = np.asarray(texture_render(cfg, normals))
            del normals
            bar.step(n_tiles / 4, "render")
            _write_png(tmp["render"], srgb_encode(image), "RGB")
            _write_text(tmp["config"], _config_text(cfg, size))
            bar.step(n_tiles / 4 + 1, "files")
            # leaving the stack renames every temporary file onto its name (or removes them all on
            # error)
    except OSError as e:
        bar.abort()
        raise UserError(str(out), f"cannot write the export ({e.strerror or e})") from None
    except BaseException:
        bar.abort()
        raise
    bar.close()
    return paths

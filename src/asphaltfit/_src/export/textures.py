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
* for a photo material (``photo.is_photo_material``: an albedo ramp, or a photo target):
  ``albedo.png``, the base colour ``photo.albedo_ramp`` of the float height, sRGB encoded, RGB8; and
  ``roughness.png``, grey8 ``round(255 r)`` everywhere with ``r = gltf.roughness_from_shininess`` of
  the fitted ``[photo] shininess`` ``n``: ``r = (2 / (n + 2))^(1/4)`` (Blinn-Phong ``n`` matches a
  Beckmann/GGX lobe of width ``alpha = sqrt(2 / (n + 2))``, and engines take ``alpha = r^2``). The
  exponent is one number, so the map is uniform; it is there so the set drops into a PBR slot (glTF
  reads roughness from G: grey has it, and ``metallicFactor = 0`` ignores B).
* ``asphaltfit.toml``: the config used (``config_document(cfg)``, written from typed values, reference paths
  absolute), so ``asphaltfit export DIR/asphaltfit.toml --out DIR2 --size N`` reproduces the export
  exactly.
* with ``glsl=FILE``: ``glsl_source`` of the config, its constants measured at the export size, its
  normal in ``normal_convention``.
* with ``gltf=True``: ``material.gltf``, a tiled plane with the normal map and the material
  (``gltf.gltf_document``); with ``blender=True``: ``material.py``, a Blender script building the
  material from the textures (``blender_script.blender_script``). Both need the OpenGL normal
  convention (glTF and Blender read tangent normal maps as +Y green): with ``normal_convention="directx"``
  they are refused, and so is a DirectX export into a folder whose ``material.gltf`` or ``material.py``
  (of an earlier export) reads ``normal.png`` (``UserError`` before anything is written), so a material
  file never reads a DirectX ``normal.png`` as OpenGL. A DirectX set for an engine goes into a folder of
  its own.
* ``render_size=(W, H)`` renders ``render.png`` at W x H pixels instead of the scene's own size.

Large sizes (8192 x 8192 on a 24 GiB, 2-core machine): nothing holds the full ``(K, H, W)`` noise
basis. The raw octave sum is evaluated in square tiles (``texture.raw_height_tiled``: the same lattice
coordinates, in the same float32 arithmetic, as the full grid, so tiles join bit for bit wherever the
size is a multiple of 8; elsewhere a tile's last column may differ by one float32 ulp); the global
min/max come from that first pass; the normal map is computed per tile from the finished height with a
halo of 1 pixel (2 for the 5 x 5 stencils) taken with wrap-around (``normal.wrap = true``) or edge
replication, so it equals ``normal_map`` of the full height. Host memory peaks at about 4 + 3 bytes per
pixel (the float32 height and the RGB8 normals, while the normals are computed), plus the height's 1 or
2 byte PNG pixels (coded band by band) while ``height.png`` is written; the float height is freed before
``normal.png`` is written. The PNG files are encoded on a thread of their own (``png.write_png``, which
deflates bands of rows on every core without the GIL), ``height.png`` while the normals are computed and
``normal.png`` while the scene is rendered. The render decodes ``normal.png``'s pixels
band by band into the one mip level it reads (``_decoded_level``).

Atomicity: every file is first written to a temporary file in ``out_dir`` (``files.atomic_path``);
only when all of them are complete are they renamed onto their names, as one ``files.transaction``. An
error or Ctrl-C before that leaves ``out_dir`` as it was (no partial file, no temporary left behind);
exporting again replaces the files. Given the caller's ``transaction``, the renames are left to it (a
fit's textures and its ``preview.png`` are committed together).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.config.document import Config, config_document, dump_config
from asphaltfit._src.core import limits
from asphaltfit._src.core.color import srgb_encode_u8
from asphaltfit._src.core.errors import UserError
from asphaltfit._src.core.safe_text import comment_text
from asphaltfit._src.export.blender_script import blender_script
from asphaltfit._src.export.glsl import glsl_source
from asphaltfit._src.export.gltf import gltf_document, roughness_from_shininess
from asphaltfit._src.io import files
from asphaltfit._src.io.png import write_png
from asphaltfit._src.runtime import program_cache
from asphaltfit._src.runtime.progress import Progress
from asphaltfit._src.texture.height import check_aliasing
from asphaltfit._src.texture.normals import HALO, decode_normals, encode_normals, normal_map
from asphaltfit._src.texture.photo import albedo_ramp, is_photo_material
from asphaltfit._src.texture.pipeline import (
    finish_height,
    raw_height_tiled,
    texture_params,
    texture_render,
    texture_spec,
)
from asphaltfit._src.texture.scene import coarser_scene, finest_mip_level, mip_pyramid

__all__ = ["export_textures", "DEFAULT_TILE", "OUTPUT_NAMES"]

#: Tile side in pixels for the tiled passes: a 1024^2 tile of 7 octaves needs a few hundred MiB.
DEFAULT_TILE = 1024
# zlib level 3: noise textures barely compress; against Pillow's default 6, level 3 wrote a 4096^2
# 16-bit height and RGB normal map in 3.9 s instead of 10 s, for files 1% (height) and 24% (normal)
# larger (measured with Pillow's encoder; png.py's docstring has our encoder's figures at level 3).
_PNG_LEVEL = 3
#: The arrays ``_write_png`` takes, by the PNG mode the caller means: (dtype, shape of one pixel).
_PNG_MODES = {"L": (np.dtype(np.uint8), ()), "I;16": (np.dtype(np.uint16), ()), "RGB": (np.dtype(np.uint8), (3,))}
# Normal tiles are smaller than noise tiles: the 8-triangle stencil's per-face buffers stay in cache. Over
# 4096^2 of tiles (2 cores, XLA CPU, 2026-12-24): 52 ns/pixel at 256^2 and at 512^2, 82 at 1024^2.
_NORMAL_TILE = 256  # every other stencil reads the 3 x 3 neighbourhood


# ----------------------------------------------------------------------------------------- tiles
def _bands(n: int, tile: int) -> list[tuple[int, int]]:
    return [(a, min(a + tile, n)) for a in range(0, n, tile)]


def _finish_tiled(spec, params, raw: np.ndarray, lo, hi, tile: int, on_tile=None) -> np.ndarray:
    """``texture.finish_height`` (normalize by the global ``lo``/``hi``, tone) in place, row band by
    row band."""
    lo_j, hi_j = jnp.float32(lo), jnp.float32(hi)
    for r0, r1 in _bands(raw.shape[0], tile):
        raw[r0:r1] = np.asarray(_finish_band(spec, params, jnp.asarray(raw[r0:r1]), lo_j, hi_j))
        if on_tile is not None:
            on_tile()
    return raw


#: Each tiled pass runs one program per tile shape: eager, their few dozen operations were as many
#: programs to trace and load on every export (about 3 s of a 512² export's 7.7 s).
_finish_band = program_cache.program(finish_height, static_argnums=(0,))


@program_cache.program(static_argnames=("stencil", "wrap", "halo", "convention"))
def _encoded_normals(block, depth, *, stencil, wrap, halo, convention):
    """RGB8 normals of the centre of ``block`` (a tile with a ``halo``-pixel border)."""
    n = normal_map(block, depth=depth, stencil=stencil, wrap=wrap)[halo:-halo, halo:-halo]
    return encode_normals(n, bits=8, convention=convention)


@program_cache.program(static_argnames=("level", "convention"))
def _decoded_mip(rgb, *, level, convention):
    """Mip level ``level`` of the float normals that RGB8 ``rgb`` decodes to."""
    decoded = decode_normals(rgb, convention=convention, bits=8)
    return decoded if level == 0 else mip_pyramid(decoded, levels=level + 1)[level]


_albedo_band = program_cache.program(albedo_ramp)


def _coded_height(height: np.ndarray, bits: int, tile: int) -> np.ndarray:
    """``round(clip(h, 0, 1) * (2^bits - 1))`` as uint8/uint16, row band by row band: in one piece its
    float temporaries were two more copies of a 16384² height (2 GiB) at the export's peak."""
    levels = float(2**bits - 1)
    coded = np.empty(height.shape, np.uint8 if bits == 8 else np.uint16)
    for r0, r1 in _bands(height.shape[0], tile):
        coded[r0:r1] = np.round(np.clip(height[r0:r1], 0.0, 1.0) * levels)  # whole numbers in range: exact
    return coded


def _normals_tiled(cfg: Config, height: np.ndarray, tile: int, convention: str, on_tile=None) -> np.ndarray:
    """RGB8 ``encode_normals(normal_map(height))``, tile by tile with a wrapped or replicated
    halo."""
    n_rows, n_cols = height.shape
    halo = HALO[cfg.stencil]
    depth = jnp.float32(cfg.depth)
    out = np.empty((n_rows, n_cols, 3), np.uint8)

    def index(a, b, n):
        ix = np.arange(a - halo, b + halo)
        return np.mod(ix, n) if cfg.wrap else np.clip(ix, 0, n - 1)

    for r0, r1 in _bands(n_rows, tile):
        rows = index(r0, r1, n_rows)
        for c0, c1 in _bands(n_cols, tile):
            if halo <= r0 and r1 + halo <= n_rows and halo <= c0 and c1 + halo <= n_cols:
                block = height[r0 - halo : r1 + halo, c0 - halo : c1 + halo]  # inside: a slice (ix_ took 10x)
            else:
                block = height[np.ix_(rows, index(c0, c1, n_cols))]
            out[r0:r1, c0:c1] = np.asarray(
                _encoded_normals(block, depth, stencil=cfg.stencil, wrap=cfg.wrap, halo=halo, convention=convention)
            )
            if on_tile is not None:
                on_tile()
    return out


def _albedo_tiled(cfg: Config, height: np.ndarray, tile: int) -> np.ndarray:
    """sRGB8 ``albedo_ramp`` of the float height, row band by row band."""
    knots = jnp.asarray(np.asarray(cfg.photo.ramp, np.float32))
    out = np.empty((*height.shape, 3), np.uint8)
    for r0, r1 in _bands(height.shape[0], max(1, tile // 4)):
        out[r0:r1] = srgb_encode_u8(_albedo_band(height[r0:r1], knots))
    return out


# ----------------------------------------------------------------------------------------- writing
def _decoded_level(rgb: np.ndarray, level: int, convention: str, band_texels: int = 1 << 24) -> jax.Array:
    """Mip level ``level`` of the normals that ``rgb`` (the normal.png pixels) decodes to, built in bands of
    rows (about ``band_texels`` texels each) so that the full-size float texture never exists: a 16384²
    export renders its 320 x 240 scene from level 5 (512²), which is all the scene reads
    (``scene.finest_mip_level``). Each band's level is ``mip_pyramid``'s, the same means in the same
    order, so the render equals one from the full texture."""
    if level == 0:
        return _decoded_mip(rgb, level=0, convention=convention)
    rows, cols = rgb.shape[:2]
    step = 1 << level
    band = max(step, (band_texels // max(cols, 1)) // step * step)
    parts = [_decoded_mip(rgb[r0 : r0 + band], level=level, convention=convention) for r0 in range(0, rows, band)]
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=0)


def _write_png(path: Path, array: np.ndarray, mode: str) -> None:
    """Encodes ``array`` (uint8 ``L``/``RGB``, or uint16 ``I;16``) as a PNG into ``path`` (a
    temporary file), deflated on every core (:mod:`asphaltfit._src.io.png`)."""
    dtype, pixel = _PNG_MODES[mode]
    if array.dtype != dtype or array.ndim != 2 + len(pixel) or array.shape[2:] != pixel:
        raise ValueError(f"_write_png: expected an array for mode {mode}, got {array.dtype} {array.shape}")
    with files.naming(path), open(path, "wb") as f:
        write_png(f, array, level=_PNG_LEVEL)
        files.sync(f)


def _write_text(path: Path, text: str) -> None:
    with files.naming(path), open(path, "w", encoding="utf-8") as f:
        f.write(text)
        files.sync(f)


def _config_text(cfg: Config, size: int) -> str:
    head = (
        f"# Written by asphaltfit export ({size} x {size} pixels) from {comment_text(str(cfg.path))}.\n"
        f"# Reproduce: asphaltfit export THIS_FILE --out FOLDER --size {size}\n\n"
    )
    return head + dump_config(config_document(cfg))


def _write_materials(cfg: Config, tmp: dict[str, Path], paths: dict[str, Path], size: int, height_mean: float) -> None:
    """``material.gltf`` and/or ``material.py`` naming the textures of this export by relative path (the
    script also by the export folder's absolute path, and the height's mean as its displacement midlevel)."""
    textures = {name: paths[name].name for name in ("normal", "albedo", "roughness") if name in paths}
    name = cfg.name or "asphalt"
    if "gltf" in tmp:
        doc = gltf_document(
            cfg.scene, textures, name=name, height=paths["height"].name, depth=cfg.depth, texture_size=size
        )
        _write_text(tmp["gltf"], json.dumps(doc, indent=2) + "\n")
    if "blender" in tmp:
        script = blender_script(
            cfg.scene,
            {**textures, "height": paths["height"].name},
            name=name,
            depth=cfg.depth,
            texture_size=size,
            source=str(cfg.path),
            script_name=paths["blender"].name,
            folder=str(paths["blender"].parent.resolve()),
            midlevel=height_mean,
        )
        _write_text(tmp["blender"], script)


#: The names of the files an export may write in its folder, by the keys of ``export_textures``'s result.
OUTPUT_NAMES = {
    "height": "height.png",
    "normal": "normal.png",
    "render": "render.png",
    "config": "asphaltfit.toml",
    "albedo": "albedo.png",
    "roughness": "roughness.png",
    "gltf": "material.gltf",
    "blender": "material.py",
}


#: The material files an export writes, each reading ``normal.png`` as an OpenGL normal map.
MATERIAL_FILES = ("material.gltf", "material.py")


def _check_no_opengl_material(out: Path) -> None:
    """Refuses a DirectX export into a folder whose ``material.gltf`` or ``material.py`` (of an earlier
    export) reads ``normal.png``: glTF and Blender take it as OpenGL, and a DirectX one would invert
    their relief. Only regular files are read (the first 1 MiB), never a FIFO or a device."""
    for name in MATERIAL_FILES:
        path = out / name
        try:
            if not path.is_file():
                continue
            with open(path, "rb") as f:
                head = f.read(1 << 20)
        except OSError:
            continue
        if b"normal.png" in head:
            raise UserError(
                str(path),
                "reads normal.png as an OpenGL normal map (glTF's and Blender's convention); a DirectX"
                " normal.png would invert its relief: export --normal-convention directx into another"
                " folder, or remove the material files first",
            )


def export_textures(
    cfg: Config,
    out_dir: str | os.PathLike,
    *,
    size: int | None = None,
    height_bits: int = 8,
    normal_convention: str = "opengl",
    glsl: str | os.PathLike | None = None,
    gltf: bool = False,
    blender: bool = False,
    render_size: tuple[int, int] | None = None,
    progress: bool = True,
    tile: int = DEFAULT_TILE,
    interrupt=None,
    transaction: files.Transaction | None = None,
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
      gltf: also write ``material.gltf`` (module docstring).
      blender: also write ``material.py``, a Blender script (module docstring).
      render_size: ``(width, height)`` of ``render.png`` in pixels; the scene's when ``None``.
      progress: show a progress bar on stderr (each step named: noise, normals, render, files).
      tile: tile side of the tiled passes (results do not depend on it).
      interrupt: an ``interrupts.Interrupt``: after a signal, ``KeyboardInterrupt`` is raised at the next
        tile or phase (never inside a computation) and nothing is renamed into place.
      transaction: a ``files.Transaction`` that renames the files into place when the caller's block
        ends (with other files of the caller's); by default the export commits its own.

    Returns:
      ``{"height": path, "normal": path, "render": path, "config": path}`` (and ``"albedo"``,
      ``"roughness"``, ``"glsl"``, ``"gltf"``, ``"blender"``).

    Raises:
      UserError: a bad size, or ``out_dir`` cannot be written.

    Example:
      >>> export_textures(load_config("configs/asphalt.toml"), "out/asphalt", size=2048,
      height_bits=16)
    """
    size = int(cfg.size if size is None else size)
    limits.check_side(size, "--size", lo=4)
    if height_bits not in (8, 16):
        raise UserError("--height-bits", f"expected 8 or 16, got {height_bits!r}")
    if normal_convention not in ("opengl", "directx"):
        raise UserError("--normal-convention", f"expected 'opengl' or 'directx', got {normal_convention!r}")
    if int(tile) < 1:
        raise ValueError(f"export_textures: tile must be positive, got {tile!r}")
    if (gltf or blender) and normal_convention != "opengl":
        flag = "--gltf" if gltf else "--blender"
        raise UserError(
            flag, "glTF and Blender read normal maps as OpenGL (+Y green); drop --normal-convention directx"
        )
    if normal_convention != "opengl":
        _check_no_opengl_material(Path(out_dir))
    written = cfg  # asphaltfit.toml keeps the scene's own size: the render size is an export option
    if render_size is not None:
        width, height = limits.check_width_by_height(*render_size, "--render-size")
        cfg = dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, width=width, height=height))
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(str(out), f"cannot create the output folder ({e.strerror})") from None
    paths = {k: out / OUTPUT_NAMES[k] for k in ("height", "normal", "render", "config")}
    if is_photo_material(cfg):
        paths["albedo"] = out / OUTPUT_NAMES["albedo"]
        paths["roughness"] = out / OUTPUT_NAMES["roughness"]
    if glsl is not None:
        paths["glsl"] = Path(glsl)
        if paths["glsl"].is_dir():
            raise UserError(str(glsl), "is a folder; --glsl names the GLSL file to write")
    if gltf:
        paths["gltf"] = out / OUTPUT_NAMES["gltf"]
    if blender:
        paths["blender"] = out / OUTPUT_NAMES["blender"]

    n_tiles = math.ceil(size / tile) ** 2
    n_bands = math.ceil(size / tile)
    spec, params = texture_spec(cfg), texture_params(cfg)
    check_aliasing(cfg.spec, [o.frequency for o in cfg.octaves], size)
    show = bool(progress)
    bar = Progress(2 * n_tiles + n_bands + n_tiles + 1, f"export {size}x{size}", enabled=show, interrupt=interrupt)
    targets: dict[str, str] = {}  # each temporary's target, for naming it in an error
    try:
        with contextlib.ExitStack() as stack:
            commit = transaction if transaction is not None else stack.enter_context(files.transaction())
            tmp = {k: stack.enter_context(files.atomic_path(p, transaction=commit)) for k, p in paths.items()}
            targets.update({str(t): str(paths[k]) for k, t in tmp.items()})
            # entered after the temporary files: on any exit it waits for the write in progress first
            writer = stack.enter_context(ThreadPoolExecutor(max_workers=1, thread_name_prefix="asphaltfit-png"))
            writes = []
            # pass 1: raw octave sum, global range
            bar.phase("noise (the first tile compiles it)", usually="2-15 s before the first tile")
            raw = raw_height_tiled(spec, params, size, tile=tile, on_tile=bar.advance)
            lo, hi = float(raw.min()), float(raw.max())
            bar.phase("height")
            height = _finish_tiled(spec, params, raw, lo, hi, tile, on_tile=bar.advance)
            del raw  # normalized in place
            height_mean = float(np.mean(height, dtype=np.float64)) if "blender" in paths else 0.5
            coded = _coded_height(height, height_bits, tile)
            writes.append(writer.submit(_write_png, tmp["height"], coded, "L" if height_bits == 8 else "I;16"))
            del coded  # the writer holds it until height.png is written
            # pass 2: normals from the finished height, tile by tile
            n_tile = min(tile, _NORMAL_TILE)
            per = (tile / n_tile) ** 2 if tile > n_tile else 1.0  # progress units: noise tiles' worth
            bar.phase("normals")
            rgb = _normals_tiled(cfg, height, n_tile, normal_convention, on_tile=lambda: bar.advance(1 / per))
            if "albedo" in tmp:  # the last use of the float height
                bar.phase("albedo.png")
                _write_png(tmp["albedo"], _albedo_tiled(cfg, height, tile), "RGB")
                level = round(255 * roughness_from_shininess(cfg.photo.shininess))
                _write_png(tmp["roughness"], np.full((size, size), level, np.uint8), "L")
            del height  # before encoding normal.png: at 16384², 1 GiB of the export's peak (3.1 -> 2.1 GiB)
            writes.append(writer.submit(_write_png, tmp["normal"], rgb, "RGB"))  # rgb is only read from here on
            if "glsl" in tmp:
                bar.phase("glsl")
                _write_text(
                    tmp["glsl"],
                    glsl_source(cfg, size=size, raw_range=(lo, hi), normal_convention=normal_convention),
                )
            # the scene, from what normal.png stores
            bar.phase("render")
            level = finest_mip_level(cfg.scene, rgb.shape[:2])
            normals = _decoded_level(rgb, level, normal_convention)
            del rgb
            image = np.asarray(texture_render(dataclasses.replace(cfg, scene=coarser_scene(cfg.scene, level)), normals))
            del normals
            bar.advance(n_tiles / 4)
            _write_png(tmp["render"], srgb_encode_u8(image), "RGB")
            bar.phase("height.png, normal.png")
            for write in writes:  # an error of the writer (a full disk) is raised here
                write.result()
                bar.advance(n_tiles / 4)
            _write_text(tmp["config"], _config_text(written, size))
            if "gltf" in tmp or "blender" in tmp:
                _write_materials(cfg, tmp, paths, size, height_mean)
            bar.advance(n_tiles / 4 + 1)
            bar.check()  # the last safe point: a signal until here leaves the old files
            # leaving the stack renames every temporary file onto its name, all together (or removes
            # them all on error); with the caller's transaction, its block does
    except OSError as e:
        where = targets.get(str(e.filename), e.filename) if e.filename is not None else out
        raise UserError(str(where), f"cannot write the export ({e.strerror or e})") from None
    finally:
        bar.close()
    return paths

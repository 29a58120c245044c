"""The one texture pipeline: a static description and traced parameters in, the image a target compares.

Every verb (fit, export, preview, batch) makes its textures here and nowhere else::

    raw     = sum_k a_k noise_k(x, y)                 # height.py, over the noise-basis registry
    height  = tone(normalize(raw))                    # [0, 1], what height.png stores
    normals = normal_map(height, depth, stencil)      # what normal.png stores (OpenGL tangent space)
    photo   = render_photo(height, normals, light, albedo ramp)   # photo.py: top-down, one light, linear RGB

:class:`TextureSpec` is static and hashable (octave structure, tone-curve length, stencil, wrap): it is
closed over at trace time, so a change of structure is a new program and a change of a number is not.
:class:`TextureParams` is a pytree of the traced numbers a fit may free. ``target_images(spec, params,
kinds, size)`` returns the image each target kind is compared with; the kind switch lives in
:data:`TARGET_KINDS` alone, and only what the requested kinds need is computed (a height target never
builds the normal map).

Conventions: images are (H, W) (heights) or (H, W, 3) (normals, linear RGB photos), row 0 at the top; see ``height.py``
for the pixel grid and ``normals.py`` for the normal convention. Heights are [0, 1] floats, not
quantized. ``raw_height_tiled`` is the same raw sum computed window by window (exports at 16K pixels):
windows join bit for bit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.core.numerics import host_array, safe_ratio
from asphaltfit._src.runtime import program_cache
from asphaltfit._src.texture import tone as tone_lib
from asphaltfit._src.texture.height import (
    HeightParams,
    HeightSpec,
    check_aliasing,
    combine,
    height_field,
    height_params,
    noise_basis,
    normalize_minmax,
)
from asphaltfit._src.texture.normals import normal_map
from asphaltfit._src.texture.photo import PhotoParams, photo_params, render_photo
from asphaltfit._src.texture.scene import render

__all__ = [
    "TextureSpec",
    "TextureParams",
    "TARGET_KINDS",
    "texture_spec",
    "texture_params",
    "raw_height",
    "raw_height_tiled",
    "finish_height",
    "target_images",
    "texture_height",
    "texture_normals",
    "texture_render",
    "texture_photo",
]


@dataclasses.dataclass(frozen=True)
class TextureSpec:
    """The static structure of a texture (hashable).

    Attributes:
      height: the octave structure (``height.HeightSpec``).
      tone_knots: knots of the tone curve; 0 for none.
      stencil: the normal-map stencil (``normals.STENCILS``).
      wrap: whether the normal map wraps at the edges (the texture tiles).
      photo_effects: the photo render's static shading terms (``photo.PHOTO_EFFECTS``).
    """

    height: HeightSpec
    tone_knots: int
    stencil: str
    wrap: bool
    photo_effects: tuple[str, ...] = ("diffuse", "specular")


class TextureParams(NamedTuple):
    """The traced numbers of a texture (a pytree)."""

    height: HeightParams  # octave amplitudes (K,), frequencies (K,), z (K,), offsets (K, 2)
    tone: jax.Array  # (tone_knots,) curve outputs at evenly spaced inputs; (0,) for no curve
    depth: jax.Array  # () normal-map depth: the height of 1.0 in pixel spacings
    photo: PhotoParams | None = None  # light, material and albedo ramp of photo targets (photo.py)


def texture_spec(cfg, *, tone_knots: int | None = None) -> TextureSpec:
    """The static structure of config ``cfg`` (``tone_knots`` overrides the curve's length)."""
    knots = len(cfg.tone or ()) if tone_knots is None else int(tone_knots)
    return TextureSpec(
        height=cfg.spec, tone_knots=knots, stencil=cfg.stencil, wrap=cfg.wrap, photo_effects=cfg.photo.effects
    )


def texture_params(cfg, *, dtype=jnp.float32) -> TextureParams:
    """The config's numbers as traced parameters."""
    return TextureParams(
        height=height_params(cfg.octaves, dtype=dtype),
        tone=host_array(cfg.tone if cfg.tone else np.zeros(0), dtype),
        depth=host_array(cfg.depth, dtype),
        photo=photo_params(cfg.photo, dtype=dtype),
    )


def raw_height(spec: TextureSpec, params: TextureParams, shape: int | tuple[int, int], **window) -> jax.Array:
    """The un-normalized octave sum on an (H, W) grid; ``window``: ``origin=(row, col)`` and ``width`` of a
    larger grid (``height.noise_basis``)."""
    return height_field(params.height, spec.height, shape, **window)


def finish_height(spec: TextureSpec, params: TextureParams, raw: jax.Array, lo=None, hi=None) -> jax.Array:
    """Normalizes a raw field to [0, 1] (by its own min/max, or the given global ``lo``/``hi``) and tones it."""
    if lo is None:
        h = normalize_minmax(raw)
    else:
        h = safe_ratio(raw - lo, hi - lo, 0.0)  # the same guarded division as normalize_minmax
    if spec.tone_knots:
        h = tone_lib.apply_tone(h, params.tone)
    return h


def _height_target(spec, params, height, cache):
    return height


def _normal_target(spec, params, height, cache):
    if "normal" not in cache:
        cache["normal"] = normal_map(height, depth=params.depth, stencil=spec.stencil, wrap=spec.wrap)
    return cache["normal"]


def _photo_target(spec, params, height, cache):
    if params.photo is None:
        raise ValueError("target_images: a photo target needs TextureParams.photo (light, material, albedo ramp)")
    normals = _normal_target(spec, params, height, cache)
    return render_photo(height, normals, params.photo, effects=spec.photo_effects)


#: The image each target kind is compared with: ``(spec, params, height, cache) -> image``; ``cache`` is
#: a dict shared by the kinds of one call, so intermediates (the normal map) are computed once.
TARGET_KINDS: dict[str, Callable] = {"height": _height_target, "normal": _normal_target, "photo": _photo_target}


def target_images(
    spec: TextureSpec,
    params: TextureParams,
    kinds: Sequence[str],
    size: int,
    *,
    basis: jax.Array | None = None,
) -> dict[str, jax.Array]:
    """The images targets of ``kinds`` compare with, at ``size`` x ``size`` pixels.

    Args:
      spec: static structure.
      params: traced numbers.
      kinds: static target kinds (keys of :data:`TARGET_KINDS`).
      size: static pixels per side.
      basis: a precomputed (K, size, size) noise basis (a fit whose noise does not move computes it
        once); computed from ``params`` when ``None``.

    Returns:
      ``{kind: image}``.
    """
    unknown = [k for k in kinds if k not in TARGET_KINDS]
    if unknown:
        raise ValueError(f"target_images: unknown kinds {unknown}; known: {sorted(TARGET_KINDS)}")
    if basis is None:
        basis = noise_basis(params.height, spec.height, size)
    height = finish_height(spec, params, combine(params.height.amplitude, basis, spec.height.blends))
    cache: dict = {}
    return {k: TARGET_KINDS[k](spec, params, height, cache) for k in kinds}


def raw_height_tiled(
    spec: TextureSpec, params: TextureParams, size: int, *, tile: int = 1024, on_tile=None
) -> np.ndarray:
    """The raw octave sum at ``size`` x ``size`` pixels, computed tile by tile (a [size, size] float32 array).

    Equals ``raw_height(spec, params, size)`` exactly (the same float32 operations per pixel) while
    holding only one tile's noise basis at a time. ``on_tile`` is called after each tile.
    """
    size, tile = int(size), int(tile)
    if size < 1 or tile < 1:
        raise ValueError(f"raw_height_tiled: size and tile must be positive, got {size=}, {tile=}")
    out = np.empty((size, size), np.float32)
    for r0 in range(0, size, tile):
        r1 = min(r0 + tile, size)
        for c0 in range(0, size, tile):
            c1 = min(c0 + tile, size)
            window = raw_height(spec, params, (r1 - r0, c1 - c0), origin=(r0, c0), width=size)
            out[r0:r1, c0:c1] = np.asarray(window)
            if on_tile is not None:
                on_tile()
    return out


# --- a config's textures, with its concrete values ---------------------------------------------------
def texture_height(cfg, size: int | None = None, *, dtype=jnp.float32) -> jax.Array:
    """The config's [0, 1] height map at ``size`` pixels (default ``texture.size``)."""
    size = int(size or cfg.size)
    check_aliasing(cfg.spec, [o.frequency for o in cfg.octaves], size)
    spec, params = texture_spec(cfg), texture_params(cfg, dtype=dtype)
    return _finished_height(spec, params, noise_basis(params.height, spec.height, size))


@program_cache.program(static_argnums=(0,))
def _finished_height(spec: TextureSpec, params: TextureParams, basis: jax.Array) -> jax.Array:
    """``target_images``' height from a noise basis, as one program: eager, its sum, normalization and
    tone were some forty dispatches, each a program to trace and load on every command. The noise is
    its own program (``noise_basis``), the one a fit of the same config compiled."""
    return target_images(spec, params, ("height",), basis.shape[-1], basis=basis)["height"]


def texture_normals(cfg, height: jax.Array) -> jax.Array:
    """The config's tangent-space normal map of ``height`` (its depth, stencil and wrap)."""
    return normal_map(height, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)


def texture_photo(cfg, height: jax.Array, normals: jax.Array | None = None) -> jax.Array:
    """The config's top-down photo render of ``height`` (its ``[photo]`` light and albedo ramp), linear RGB."""
    if normals is None:
        normals = texture_normals(cfg, height)
    return render_photo(height, normals, photo_params(cfg.photo, dtype=height.dtype), effects=cfg.photo.effects)


def texture_render(cfg, normals: jax.Array) -> jax.Array:
    """The config's scene rendered with ``normals`` (linear RGB, not clipped)."""
    return render(cfg.scene, {"normal": normals})

"""A config's textures: the normalized, toned height map, its normal map and its rendered scene.

The same pipeline the fit differentiates (``fit.py``), evaluated with a config's concrete values:
``height = tone(normalize_minmax(sum_k a_k noise_k))``, ``normals = normal_map(height, depth)``,
``image = render(scene, {"normal": normals})``. Heights are [0, 1] floats; see ``height.py`` for the
pixel grid and ``normals.py`` for the normal convention.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from asphaltfit._src import tone as tone_lib
from asphaltfit._src.config import Config
from asphaltfit._src.height import _safe_ratio, check_aliasing, height_field, height_params, normalize_minmax
from asphaltfit._src.normals import normal_map
from asphaltfit._src.scene import render

__all__ = ["texture_height", "texture_normals", "texture_render", "raw_height"]


def raw_height(cfg: Config, shape, *, dtype=jnp.float32) -> jax.Array:
    """The un-normalized octave sum of ``cfg`` on an (H, W) grid (``shape`` = N or (H, W))."""
    width = shape if isinstance(shape, int) else shape[1]
    check_aliasing(cfg.spec, [o.frequency for o in cfg.octaves], int(width))
    return height_field(height_params(cfg.octaves, dtype=dtype), cfg.spec, shape)


def finish_height(cfg: Config, raw: jax.Array, lo=None, hi=None) -> jax.Array:
    """Normalizes a raw field to [0, 1] (by its own min/max, or the given global ``lo``/``hi``) and tones it."""
    if lo is None:
        h = normalize_minmax(raw)
    else:
        h = _safe_ratio(raw - lo, hi - lo, 0.0)  # the same guarded division as normalize_minmax
    if cfg.tone:
        h = tone_lib.apply_tone(h, jnp.asarray(cfg.tone, h.dtype))
    return h


def texture_height(cfg: Config, size: int | None = None, *, dtype=jnp.float32) -> jax.Array:
    """The config's [0, 1] height map at ``size`` pixels (default ``texture.size``)."""
    size = int(size or cfg.size)
    return finish_height(cfg, raw_height(cfg, size, dtype=dtype))


def texture_normals(cfg: Config, height: jax.Array) -> jax.Array:
    """The config's tangent-space normal map of ``height`` (its depth, stencil and wrap)."""
    return normal_map(height, depth=cfg.depth, stencil=cfg.stencil, wrap=cfg.wrap)


def texture_render(cfg: Config, normals: jax.Array) -> jax.Array:
    """The config's scene rendered with ``normals`` (linear RGB, not clipped)."""
    return render(cfg.scene, {"normal": normals})

"""Colour conversions shared by reading, rendering and previews (IEC 61966-2-1 sRGB, Rec.709 luminance).

Arrays are ``[..., 3]`` RGB (luminance: ``[...]``). NumPy in, NumPy out; JAX in, JAX out (traceable).
Linear values are not clipped by the conversions except :func:`srgb_encode_u8`, which stores them.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = ["LUMA_WEIGHTS", "luminance", "srgb_decode", "srgb_encode", "srgb_encode_u8"]

LUMA_WEIGHTS = (0.2126, 0.7152, 0.0722)  # Rec.709 / sRGB primaries, sum to 1


def _xp(a):
    return np if isinstance(a, np.ndarray | float | int) else jnp


def luminance(rgb):
    """``0.2126 R + 0.7152 G + 0.0722 B`` of linear RGB."""
    return rgb[..., 0] * LUMA_WEIGHTS[0] + rgb[..., 1] * LUMA_WEIGHTS[1] + rgb[..., 2] * LUMA_WEIGHTS[2]


def srgb_decode(coded):
    """sRGB-coded values in [0, 1] -> linear: ``c / 12.92`` for ``c <= 0.04045``, else ``((c + 0.055) / 1.055)^2.4``."""
    xp = _xp(coded)
    safe = xp.maximum(coded, 0.04045)  # the power branch never sees a negative base
    return xp.where(coded <= 0.04045, coded / 12.92, ((safe + 0.055) / 1.055) ** 2.4)


def srgb_encode(linear):
    """Linear values in [0, 1] -> sRGB-coded: ``12.92 c`` for ``c <= 0.0031308``, else ``1.055 c^(1/2.4) - 0.055``."""
    xp = _xp(linear)
    safe = xp.maximum(linear, 0.0031308)
    return xp.where(linear <= 0.0031308, 12.92 * linear, 1.055 * safe ** (1.0 / 2.4) - 0.055)


def srgb_encode_u8(linear) -> np.ndarray:
    """Linear RGB -> clipped to [0, 1] -> sRGB-coded RGB8, as ``render.png`` stores it (float64 on the host)."""
    c = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.round(srgb_encode(c) * 255.0).astype(np.uint8)

"""Tangent-space normal maps from height maps, and their 8/16-bit RGB encoding.

Conventions (stated once, used by every function here):

- A height map is one ``[H, W]`` float image. Row 0 is the top of the image, column 0 its left edge.
  Brighter (larger) means higher. Kernels take one image; ``vmap`` over a batch.
- Tangent space is OpenGL-style (+Y green, like Poly Haven's ``_nor_gl`` maps):
  **x** points toward +column (right), **y** toward row 0 (the top of the image), **z** out of the
  surface. So pixel ``(r, c)`` sits at ``(x, y) = (c, -r)`` in pixel spacings.
- ``depth`` is the height of ``h = 1.0`` measured in pixel spacings: the surface point of pixel
  ``(r, c)`` is ``(c, -r, depth * h[r, c])``. ``depth`` may be a traced scalar (the fit tunes it);
  ``depth = 0`` gives the flat normal ``(0, 0, 1)`` everywhere.
- Normals are ``[H, W, 3]`` unit vectors with the height map's float dtype (float32 by default,
  float64 under x64). They are never clipped.
- ``wrap=True``: the texture tiles, neighbours wrap around the edges. ``wrap=False``: edge pixels
  are replicated (clamp-to-edge).

Stencils (``normal_map(..., stencil=...)``):

- ``"triangles8"``: the original project's rule. Around the centre ``P = (0, 0, depth*h0)`` the
  eight neighbours are visited counter-clockwise from ``(1, 0)``: ``(1,0), (1,1), (0,1), (-1,1),
  (-1,0), (-1,-1), (0,-1), (1,-1)`` and back to ``(1,0)`` (offsets in the ``(x, y)`` convention
  above). Each triangle ``(P, n_i, n_{i+1})`` contributes its unit face normal ``cross(n_i - P,
  n_{i+1} - P)``; the sum is normalized.
- ``"4sample"``, ``"sobel3"``, ``"sobel5"``, ``"prewitt3"``, ``"prewitt5"`` (the GIMP normalmap
  plugin's filters) and ``"scharr3"``: separable derivative kernels, each scaled so that it measures
  the true slope ``dh/dx`` (height units per pixel, ``dh/dy`` measured toward row 0). The normal is
  ``normalize(-depth * dh/dx, -depth * dh/dy, 1)``.

Every stencil gives the exact normal of a tilted plane. RGB encoding maps ``n`` in ``[-1, 1]`` to
``round((n + 1) / 2 * (2**bits - 1))``; the ``"directx"`` convention flips green (y).
"""

from __future__ import annotations

import enum
import functools

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.core.numerics import max_last, sum_last
from asphaltfit._src.runtime import program_cache

__all__ = [
    "STENCILS",
    "Stencil",
    "SEPARABLE_KERNELS",
    "RING8",
    "HALO",
    "decode_normals",
    "encode_normals",
    "normal_map",
    "safe_normalize",
]


class Stencil(enum.Enum):
    """The normal-map stencils (their ``value`` is the config name)."""

    TRIANGLES8 = "triangles8"
    FOUR_SAMPLE = "4sample"
    SOBEL3 = "sobel3"
    SOBEL5 = "sobel5"
    PREWITT3 = "prewitt3"
    PREWITT5 = "prewitt5"
    SCHARR3 = "scharr3"


STENCILS: tuple[str, ...] = tuple(s.value for s in Stencil)
"""The stencil names ``normal_map`` accepts."""

# Separable kernels: (derivative profile over offsets -R..R, smoothing profile over offsets -R..R).
# The derivative of a tilted plane h = a*x is measured as a * sum_k(k * d_k) * sum(s); dividing by
# that constant makes every kernel return the true slope. The constants, in closed form:
#   4sample  d=(-1,0,1)        s=(1)            sum(k d)=2, sum(s)=1   -> 2  (GIMP's +-1/2 pair)
#   prewitt3 d=(-1,0,1)        s=(1,1,1)        2 * 3                  -> 6
#   sobel3   d=(-1,0,1)        s=(1,2,1)        2 * 4                  -> 8
#   scharr3  d=(-1,0,1)        s=(3,10,3)       2 * 16                 -> 32
#   prewitt5 d=(-1,-2,0,2,1)   s=(1,1,1,1,1)    8 * 5                  -> 40
#   sobel5   d=(-1,-2,0,2,1)   s=(1,4,6,4,1)    8 * 16                 -> 128
SEPARABLE_KERNELS = {
    Stencil.FOUR_SAMPLE: ((-1.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    Stencil.PREWITT3: ((-1.0, 0.0, 1.0), (1.0, 1.0, 1.0)),
    Stencil.SOBEL3: ((-1.0, 0.0, 1.0), (1.0, 2.0, 1.0)),
    Stencil.SCHARR3: ((-1.0, 0.0, 1.0), (3.0, 10.0, 3.0)),
    Stencil.PREWITT5: ((-1.0, -2.0, 0.0, 2.0, 1.0), (1.0, 1.0, 1.0, 1.0, 1.0)),
    Stencil.SOBEL5: ((-1.0, -2.0, 0.0, 2.0, 1.0), (1.0, 4.0, 6.0, 4.0, 1.0)),
}

# The original's eight neighbours, counter-clockwise from (1, 0), as (x, y) offsets (y: to row 0).
RING8 = ((1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1))

#: Pixels of neighbourhood each stencil reads on every side (tiles need a halo this wide).
HALO: dict[str, int] = {s.value: 2 if s in (Stencil.SOBEL5, Stencil.PREWITT5) else 1 for s in Stencil}

_CONVENTIONS = ("opengl", "directx")


def safe_normalize(v: jax.Array, *, fallback=None) -> jax.Array:
    """Unit vectors along the last axis, with finite values and gradients everywhere.

    The vector is first divided by its largest absolute component (held constant for
    differentiation, which is exact because ``v / |v|`` is scale invariant), so ``|v|**2`` can
    neither overflow nor underflow. Vectors whose largest component is below ``sqrt(finfo.tiny)``
    (about 1e-19 in float32) get ``fallback``. Nested ``where``: the inner one replaces the unsafe
    input before dividing, the outer one picks the result, so gradients stay finite (zero) at the
    fallback.

    Args:
      v: ``[..., C]`` float array.
      fallback: ``[C]`` vector for (near-)zero input; zeros when ``None``.

    Returns:
      ``[..., C]`` array of ``v``'s dtype, unit length except where the fallback was used.
    """
    v = jnp.asarray(v)
    tiny = np.sqrt(np.finfo(v.dtype).tiny)
    scale = jax.lax.stop_gradient(max_last(jnp.abs(v), keepdims=True))
    ok = scale > tiny
    v_safe = jnp.where(ok, v, jnp.ones_like(v))
    u = v_safe / jnp.where(ok, scale, jnp.ones_like(scale))
    unit = u * jax.lax.rsqrt(sum_last(u * u, keepdims=True))
    if fallback is None:
        fb = jnp.zeros_like(v)
    else:
        fb = jnp.broadcast_to(jnp.asarray(fallback, v.dtype), v.shape)
    return jnp.where(ok, unit, fb)


def _float_dtype(x: jax.Array, where: str):
    if not jnp.issubdtype(x.dtype, jnp.floating):
        raise ValueError(f"{where}: expected a float array, got dtype {x.dtype} (convert 8-bit images with x / 255)")
    return x.dtype


def normal_map(height, *, depth=1.0, stencil: str = "triangles8", wrap: bool = True) -> jax.Array:
    """Tangent-space unit normals of a height map (conventions in the module docstring).

    Args:
      height: ``[H, W]`` float height map (one example; ``vmap`` for a batch).
      depth: height of ``h = 1.0`` in pixel spacings; a Python float or a (traced) scalar.
      stencil: one of :data:`STENCILS`.
      wrap: ``True`` wraps around the edges (tiling texture), ``False`` replicates edge pixels.

    Returns:
      ``[H, W, 3]`` unit normals, x right, y toward row 0, z out of the surface, in ``height``'s
      dtype.

    Example:
      >>> n = normal_map(jnp.zeros((4, 4)), depth=2.0)   # flat: every normal is (0, 0, 1)
    """
    height = jnp.asarray(height)
    if height.ndim != 2:
        raise ValueError(f"normal_map: height must be [H, W], got shape {height.shape}")
    dtype = _float_dtype(height, "normal_map")
    try:
        choice = Stencil(stencil)
    except ValueError:
        raise ValueError(f"normal_map: unknown stencil {stencil!r}; choose from {STENCILS}") from None
    if not isinstance(wrap, bool):
        raise ValueError(f"normal_map: wrap must be True or False, got {wrap!r}")
    depth = jnp.asarray(depth, dtype)
    if depth.ndim != 0:
        raise ValueError(f"normal_map: depth must be a scalar, got shape {depth.shape}")
    return _normal_map(height, depth, stencil=choice, wrap=wrap)


@program_cache.program(static_argnames=("stencil", "wrap"))
def _normal_map(height, depth, *, stencil: Stencil, wrap: bool):
    if stencil is Stencil.TRIANGLES8:
        return _triangles8(height, depth, wrap)
    deriv, smooth = SEPARABLE_KERNELS[stencil]
    return _separable(height, depth, deriv, smooth, wrap)


def _pad(height, radius: int, wrap: bool):
    return jnp.pad(height, radius, mode="wrap" if wrap else "edge")


def _triangles8(height, depth, wrap: bool):
    hgt, wid = height.shape
    padded = _pad(height, 1, wrap)
    # Edge vectors n_i - P = (dx_i, dy_i, z_i) with z_i = depth * (h_i - h0); the neighbour at
    # (x, y) offset (dx, dy) is pixel (r - dy, c + dx), as y points toward row 0.
    z = [depth * (padded[1 - dy : 1 - dy + hgt, 1 + dx : 1 + dx + wid] - height) for dx, dy in RING8]
    total = [0.0, 0.0, 0.0]
    # An unrolled loop over [H, W] arrays: XLA fuses it into one pass (7x faster at 1024 x 1024 than
    # [8, H, W] stacks, for 2x the compile time).
    for i in range(8):
        j = (i + 1) % 8
        (xi, yi), (xj, yj) = RING8[i], RING8[j]
        # Face normal cross((xi, yi, zi), (xj, yj, zj)) = (fx, fy, 1): the z part xi*yj - yi*xj is 1
        # for every counter-clockwise pair (each triangle spans half a pixel), so faces point out of
        # the surface and never have zero length.
        fx = yi * z[j] - yj * z[i]
        fy = xj * z[i] - xi * z[j]
        # Normalize: divide by the largest component first (>= 1, held constant, as normalizing is
        # scale invariant) so the squares stay finite at any depth.
        scale = jax.lax.stop_gradient(jnp.maximum(jnp.maximum(jnp.abs(fx), jnp.abs(fy)), 1.0))
        ax, ay, az = fx / scale, fy / scale, 1.0 / scale
        inv = jax.lax.rsqrt(ax * ax + ay * ay + az * az)
        total = [total[0] + ax * inv, total[1] + ay * inv, total[2] + az * inv]
    return _unit_z_fallback(jnp.stack(total, axis=-1))


def _separable(height, depth, deriv, smooth, wrap: bool):
    hgt, wid = height.shape
    radius = len(deriv) // 2
    offsets = range(-radius, radius + 1)
    scale = sum(k * d for k, d in zip(offsets, deriv, strict=True)) * sum(smooth)
    padded = _pad(height, radius, wrap)

    def along_y(weights):  # sum_b w_b * h(row - b): y offset b is row -b; keeps the padded columns
        return sum(w * padded[radius - b : radius - b + hgt, :] for b, w in zip(offsets, weights, strict=True) if w)

    def along_x(rows, weights):  # sum_a w_a * rows(col + a)
        return sum(w * rows[:, radius + a : radius + a + wid] for a, w in zip(offsets, weights, strict=True) if w)

    dhdx = along_x(along_y(smooth), deriv) / scale  # derivative along x, smoothing along y
    dhdy = along_x(along_y(deriv), smooth) / scale  # derivative along y (toward row 0), smoothing along x
    vec = jnp.stack([-depth * dhdx, -depth * dhdy, jnp.ones_like(height)], axis=-1)
    return _unit_z_fallback(vec)


def _unit_z_fallback(v):
    return safe_normalize(v, fallback=jnp.array([0.0, 0.0, 1.0], v.dtype))


def _check_convention(convention: str, where: str) -> None:
    if convention not in _CONVENTIONS:
        raise ValueError(f"{where}: convention must be one of {_CONVENTIONS}, got {convention!r}")


def _green_sign(convention: str, dtype):
    return jnp.array([1.0, -1.0 if convention == "directx" else 1.0, 1.0], dtype)


def encode_normals(normals, *, bits: int = 8, convention: str = "opengl") -> jax.Array:
    """Quantizes unit normals to RGB: ``round((n + 1) / 2 * (2**bits - 1))``.

    Args:
      normals: ``[H, W, 3]`` float normals in tangent space (module convention, OpenGL).
      bits: 8 (``uint8`` output) or 16 (``uint16``).
      convention: ``"opengl"`` (+Y green) or ``"directx"`` (green flipped).

    Returns:
      ``[H, W, 3]`` ``uint8`` / ``uint16`` image. Components outside ``[-1, 1]`` saturate (this is a
      storage step, not a composable one).
    """
    if bits not in (8, 16):
        raise ValueError(f"encode_normals: bits must be 8 or 16, got {bits!r}")
    _check_convention(convention, "encode_normals")
    normals = jnp.asarray(normals)
    if normals.ndim < 1 or normals.shape[-1] != 3:
        raise ValueError(f"encode_normals: normals must be [..., 3], got shape {normals.shape}")
    _float_dtype(normals, "encode_normals")
    return _encode(normals, bits=bits, convention=convention)


@program_cache.program(static_argnames=("bits", "convention"))
def _encode(normals, *, bits: int, convention: str):
    # one program (its five operations, run one by one, compiled five: about 0.25 s of a preview)
    top = float(2**bits - 1)
    n = normals * jnp.broadcast_to(_green_sign(convention, normals.dtype), normals.shape)
    q = jnp.round((n + 1.0) * (0.5 * top))
    return jnp.clip(q, 0.0, top).astype(jnp.uint8 if bits == 8 else jnp.uint16)


def decode_normals(rgb, *, convention: str = "opengl", bits: int | None = None) -> jax.Array:
    """Unit tangent-space normals from an RGB normal map (inverse of :func:`encode_normals`).

    Args:
      rgb: ``[H, W, 3]`` (or ``[H, W, 4]``, alpha ignored) integer image; float input needs
        ``bits``.
      convention: ``"opengl"`` (+Y green) or ``"directx"`` (green flipped back to OpenGL).
      bits: bits per channel; ``None`` reads 8 from ``uint8`` and 16 from ``uint16``.

    Returns:
      ``[H, W, 3]`` unit normals in the module convention, float32 (float64 under x64),
      renormalized; a (near-)zero vector decodes to ``(0, 0, 1)``.
    """
    _check_convention(convention, "decode_normals")
    rgb = jnp.asarray(rgb)
    if rgb.ndim < 1 or rgb.shape[-1] not in (3, 4):
        raise ValueError(f"decode_normals: rgb must be [..., 3] or [..., 4], got shape {rgb.shape}")
    if bits is None:
        by_dtype = {jnp.dtype(jnp.uint8): 8, jnp.dtype(jnp.uint16): 16}
        if rgb.dtype not in by_dtype:
            raise ValueError(f"decode_normals: give bits= for {rgb.dtype} input (uint8/uint16 are inferred)")
        bits = by_dtype[rgb.dtype]
    if not isinstance(bits, int) or not 1 <= bits <= 32:
        raise ValueError(f"decode_normals: bits must be an int in [1, 32], got {bits!r}")
    return _decode(rgb, bits=bits, convention=convention, dtype=jnp.result_type(float))


@functools.partial(jax.jit, static_argnames=("bits", "convention", "dtype"))
def _decode(rgb, *, bits: int, convention: str, dtype):
    # (2 v - top) / top: the numerator is exact, so mid-grey (v = top / 2) decodes to exactly 0 in one
    # program too (v * (2 / top) - 1 fused into one multiply-add does not: 2 / top is rounded)
    top = float(2**bits - 1)
    x = (rgb[..., :3].astype(dtype) * 2.0 - top) / top
    x = x * jnp.broadcast_to(_green_sign(convention, dtype), x.shape)
    return _unit_z_fallback(x)

"""The original project's fragment shader as small pure functions: Blinn-Phong, tangent frame.

Conventions (stated once, used by every function here):

- World space is right-handed with **+y up**; the road is the plane ``y = 0`` with normal ``N = (0,
  1, 0)``.
- Vectors are ``[..., 3]`` float arrays; functions broadcast over the leading axes (one pixel or an
  image). Direction arguments need not be unit length: they are normalized safely here (nested
  ``where``, finite values and gradients at zero length). A zero-length light or view direction
  contributes nothing.
- ``light_dirs`` point **from the surface toward the light**; ``to_view`` points from the surface
  toward the camera. Lights are ``[L, 3]`` directions with ``[L, 3]`` linear RGB colours.
- Tangent frame of the flat road (the original "arbitrarily set [the tangent] to a line
  perpendicular to the y axis"): ``T = +x`` (so texture u grows with world x), ``N = +y``, ``B = N x
  T = -z``. The frame ``(T, B, N)`` is right-handed (``T x B = N``). Tangent-space y (green, toward
  texture row 0) therefore points to world **-z**: a camera at the origin looking down -z sees the
  texture upright.
- Camera space is OpenGL's: the camera looks down its -z axis, x right, y up (:func:`view_matrix`).
  Shading is rotation invariant, so it may be evaluated in world or camera space alike.
- Small contractions (dot products over 3 components, sums over lights) are written as products and
  sums, not ``einsum``/``@``: those may run at reduced (TF32) precision on GPUs.
- Colours are linear RGB and are **not clipped**: highlights may exceed 1 (so steps compose); clip
  or tone-map when writing an image.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.core.numerics import sum_last
from asphaltfit._src.texture.normals import safe_normalize

__all__ = [
    "blinn_phong",
    "blinn_specular",
    "lambert",
    "road_tangent_frame",
    "safe_pow",
    "tangent_to_world",
    "to_camera",
    "view_matrix",
]


def road_tangent_frame(dtype=None) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The flat road's tangent frame ``(T, B, N) = (+x, -z, +y)`` (see the module docstring).

    Args:
      dtype: float dtype; the default float (float32, float64 under x64) when ``None``.

    Returns:
      Three ``[3]`` unit vectors ``T, B, N`` with ``B = N x T``.
    """
    dtype = jnp.result_type(float) if dtype is None else dtype
    t = jnp.array([1.0, 0.0, 0.0], dtype)
    n = jnp.array([0.0, 1.0, 0.0], dtype)
    return t, jnp.cross(n, t), n


def _lift(v, ndim: int):
    """Adds leading unit axes to ``v`` up to ``ndim`` axes (explicit, for strict rank promotion)."""
    return jnp.reshape(v, (1,) * (ndim - v.ndim) + v.shape)


def _mat_vec(m, v):
    """``m [K, 3]`` times each vector of ``v [..., 3]``: ``[..., K]``, full precision anywhere."""
    return sum_last(_lift(m, v.ndim + 1) * v[..., None, :])


def _weighted_sum(w, colors):
    """``sum_l w[..., l] * colors[l]`` for ``w [..., L]`` and ``colors [L, 3]``: ``[..., 3]``."""
    terms = w[..., :, None] * _lift(colors, w.ndim + 1)  # [..., L, 3]
    return sum_last(jnp.swapaxes(terms, -1, -2))  # L is static (0 lights: zeros)


def tangent_to_world(n_tangent, tangent, bitangent, normal) -> jax.Array:
    """Rotates tangent-space normals into world space: ``x * T + y * B + z * N``.

    Args:
      n_tangent: ``[..., 3]`` tangent-space vectors (x right, y toward texture row 0, z out).
      tangent, bitangent, normal: the frame ``T, B, N`` (e.g. :func:`road_tangent_frame`), each
        ``[3]`` (one frame for all) or ``[..., 3]`` (per pixel, like the original's interpolated
        tangent).

    Returns:
      ``[..., 3]`` world vectors; unit length when the input and the frame are orthonormal.
    """
    n_tangent = jnp.asarray(n_tangent)
    nd = n_tangent.ndim
    t, b, n = (_lift(jnp.asarray(v, n_tangent.dtype), nd) for v in (tangent, bitangent, normal))
    return n_tangent[..., 0:1] * t + n_tangent[..., 1:2] * b + n_tangent[..., 2:3] * n


def view_matrix(position, look_at, *, up=(0.0, 1.0, 0.0)) -> jax.Array:
    """OpenGL ``lookAt``: the ``[4, 4]`` world-to-camera matrix (camera looks down its -z).

    Args:
      position: ``[3]`` camera position in world space.
      look_at: ``[3]`` point the camera looks at.
      up: ``[3]`` world up hint; when parallel to the view direction the camera's x falls back to
        +x.

    Returns:
      ``[4, 4]`` matrix ``M`` with ``M @ (p, 1)`` the camera-space point; rows 0-2 of its upper-left
      block are the camera's right, up and backward axes.
    """
    position = jnp.asarray(position)
    dtype = position.dtype if jnp.issubdtype(position.dtype, jnp.floating) else jnp.result_type(float)
    position = position.astype(dtype)
    forward = safe_normalize(jnp.asarray(look_at, dtype) - position, fallback=jnp.array([0.0, 0.0, -1.0], dtype))
    right = safe_normalize(jnp.cross(forward, jnp.asarray(up, dtype)), fallback=jnp.array([1.0, 0.0, 0.0], dtype))
    cam_up = jnp.cross(right, forward)
    rot = jnp.stack([right, cam_up, -forward])
    top = jnp.concatenate([rot, -_mat_vec(rot, position)[:, None]], axis=1)
    return jnp.concatenate([top, jnp.array([[0.0, 0.0, 0.0, 1.0]], dtype)], axis=0)


def to_camera(v, view, *, points: bool = False) -> jax.Array:
    """Transforms world vectors (directions by default, or points) into camera space.

    Args:
      v: ``[..., 3]`` world directions or points.
      view: ``[4, 4]`` matrix from :func:`view_matrix`.
      points: ``True`` applies the translation too.

    Returns:
      ``[..., 3]`` camera-space vectors.
    """
    v = jnp.asarray(v)
    out = _mat_vec(view[:3, :3], v)
    if points:
        out = out + _lift(view[:3, 3], out.ndim)
    return out


def safe_pow(x, p) -> jax.Array:
    """``x ** p`` for ``x >= 0`` and ``p > 0``, as ``exp(p * log x)`` with finite gradients.

    ``x`` at or below ``sqrt(finfo.tiny)`` (about 1e-19 in float32) gives exactly 0 (the true value
    is below 1e-19 for ``p >= 1``): the inner ``where`` keeps ``log`` away from 0, so neither
    ``d/dx`` nor ``d/dp`` (which has a ``log x`` factor) sees an infinity. Safe for ``p`` up to 1e4
    and beyond.

    Args:
      x: non-negative array.
      p: exponent, scalar or broadcastable array (``p > 0``).

    Returns:
      Array of ``x``'s shape and dtype.
    """
    x = jnp.asarray(x)
    tiny = np.sqrt(np.finfo(x.dtype).tiny)
    ok = x > tiny
    x_safe = jnp.where(ok, x, jnp.ones_like(x))
    p = jnp.asarray(p, x.dtype)
    return jnp.where(ok, jnp.exp(p * jnp.log(x_safe)), jnp.zeros_like(x))


def _dots(normal, light_dirs):
    """Cosines ``[..., L]`` of unit ``normal [..., 3]`` and normalized ``light_dirs [L, 3]``."""
    lights = safe_normalize(jnp.asarray(light_dirs, normal.dtype).reshape(-1, 3))
    return _mat_vec(lights, normal), lights


def lambert(normal, light_dirs, light_colors) -> jax.Array:
    """Diffuse irradiance ``sum_l color_l * max(N . L_l, 0)``.

    Args:
      normal: ``[..., 3]`` unit surface normals.
      light_dirs: ``[L, 3]`` directions toward the lights.
      light_colors: ``[L, 3]`` linear RGB light colours.

    Returns:
      ``[..., 3]`` irradiance (multiply by the surface colour).
    """
    normal = jnp.asarray(normal)
    cos, _ = _dots(normal, light_dirs)
    colors = jnp.asarray(light_colors, normal.dtype).reshape(-1, 3)
    return _weighted_sum(jnp.maximum(cos, 0.0), colors)


def blinn_specular(normal, to_view, light_dirs, light_colors, *, shininess) -> jax.Array:
    """Blinn-Phong highlight ``sum_l color_l * max(N . H_l, 0) ** shininess``, ``H = norm(L + V)``.

    A light on the back side of the (perturbed) normal (``N . L <= 0``) gives no highlight, and a
    half-vector of zero length (light exactly opposite the viewer) gives none either.

    Args:
      normal: ``[..., 3]`` unit surface normals.
      to_view: ``[..., 3]`` (or ``[3]``) directions from the surface toward the camera.
      light_dirs: ``[L, 3]`` directions toward the lights.
      light_colors: ``[L, 3]`` linear RGB light colours.
      shininess: Blinn-Phong exponent (``> 0``; up to 1e4 is safe), scalar.

    Returns:
      ``[..., 3]`` specular radiance, before the specular strength.
    """
    normal = jnp.asarray(normal)
    nd = normal.ndim
    cos_l, lights = _dots(normal, light_dirs)
    view = safe_normalize(jnp.broadcast_to(_lift(jnp.asarray(to_view, normal.dtype), nd), normal.shape))
    half = safe_normalize(_lift(lights, nd + 1) + view[..., None, :])  # [..., L, 3]
    cos_h = sum_last(normal[..., None, :] * half)
    lobe = safe_pow(jnp.maximum(cos_h, 0.0), shininess)
    lobe = jnp.where(cos_l > 0.0, lobe, jnp.zeros_like(lobe))
    colors = jnp.asarray(light_colors, normal.dtype).reshape(-1, 3)
    return _weighted_sum(lobe, colors)


def blinn_phong(
    normal,
    to_view,
    light_dirs,
    light_colors,
    *,
    base_color,
    ambient,
    specular_strength,
    shininess,
    diffuse: bool = True,
    specular: bool = True,
) -> jax.Array:
    """The original's shading: ``base * (ambient + diffuse) + strength * specular``.

    ``diffuse`` and ``specular`` are static Python choices: a term switched off is not traced at
    all.

    Args:
      normal: ``[..., 3]`` unit world (or camera) space normals.
      to_view: ``[..., 3]`` or ``[3]`` directions toward the camera (same space).
      light_dirs: ``[L, 3]`` directions toward the lights (same space).
      light_colors: ``[L, 3]`` linear RGB light colours.
      base_color: ``[3]`` or ``[..., 3]`` material colour (times any albedo texture).
      ambient: scalar ambient intensity (white), multiplies ``base_color``.
      specular_strength: scalar multiplier of the (white) highlight.
      shininess: scalar Blinn-Phong exponent (``> 0``).
      diffuse: include ``base * sum_l color_l * max(N.L, 0)``.
      specular: include ``strength * sum_l color_l * max(N.H, 0) ** shininess`` (where ``N.L > 0``).

    Returns:
      ``[..., 3]`` linear RGB, not clipped.
    """
    normal = jnp.asarray(normal)
    base = jnp.broadcast_to(_lift(jnp.asarray(base_color, normal.dtype), normal.ndim), normal.shape)
    light = jnp.zeros_like(normal) + jnp.asarray(ambient, normal.dtype)
    if diffuse:
        light = light + lambert(normal, light_dirs, light_colors)
    color = base * light
    if specular:
        spec = blinn_specular(normal, to_view, light_dirs, light_colors, shininess=shininess)
        color = color + jnp.asarray(specular_strength, normal.dtype) * spec
    return color

"""The photo target: the tile seen straight down under one directional light, as a photo of a road is taken.

A photo of asphalt is a picture, not a height: to fit octaves against one, the texture is rendered the
way such a photo is made and the render's statistics are compared with the photo's (sRGB decoded to
linear light)::

    albedo  = ramp(height)                                  # [H, W, 3] linear RGB, monotone in height
    n_world = T * n_x + B * n_y + N * n_z                   # the normal map in the road frame
    photo   = albedo * (ambient + diffuse * max(N.L, 0))    # Blinn-Phong as shading.py writes it,
              + specular * max(N.H, 0)^shininess            # white highlight where N.L > 0

Conventions (stated once for the module):

- **Camera**: orthographic, straight down (``to_view = +y``), one output pixel per texel: the image is
  the tile itself, row 0 at the top, the same pixels as the height. This equals ``scene.render`` with
  a ``topdown`` camera, the albedo as its texture and ``base_color = 1`` (tested).
- **Light**: one white directional light, ``elevation`` above the road plane (radians, (0, pi/2]) and
  ``azimuth`` in the texture plane (radians, counter-clockwise seen from above, 0 = toward image
  right = world +x = tangent +x, pi/2 = toward image row 0 = world -z = tangent +y)::

      L = (cos(e) cos(a), sin(e), -cos(e) sin(a))    # world, toward the light

- **Albedo ramp**: ``K`` knots of linear RGB at evenly spaced heights ``i / (K - 1)``, each channel
  non-decreasing and joined by the monotone cubic of ``tone.py`` (so dark cracks, light aggregate: the
  colour is a function of height, as in real asphalt). Values are reflectances in [0, 1].
- Output: ``[H, W, 3]`` linear RGB, not clipped (a highlight may exceed 1); the photo it is compared
  with is sRGB decoded (``color.srgb_decode``) and not clipped either.

What each parameter explains in a photo (and what cannot be told apart):

==================  ==============================================================================
amplitudes, tone    the height's spectrum and value distribution: through the ramp, the photo's
                    colour spectrum and its texture; through the normals, its shading
depth              the strength of the shading (slopes): contrast that follows the height's gradient
light direction    azimuth: the shading's orientation (directional-derivative power lies along the
                   light's azimuth: ``hann_orientation_db``), seen modulo 180 degrees by spectral and
                   marginal statistics; elevation: the ratio of shading contrast to mean brightness
ambient, diffuse   mean brightness (``albedo * (ambient + diffuse sin e)``) and the shading's share
specular,          sheen on slopes facing the half-vector: skews the luminance distribution upward
shininess
albedo ramp        the colour and luminance distributions (``channel_quantiles``, ``chroma_quantiles``)
==================  ==============================================================================

Confounded: a common scale of the albedo against ``ambient`` and ``diffuse`` (``c albedo (ambient / c +
diffuse / c ..)`` is the same photo for any ``c``): fit the albedo or the light strength, not both
(``fit.free`` refuses ``"albedo"`` with ``"diffuse"``). With small slopes, ``N.L ~ sin e - depth cos e
dh/dl``: depth and elevation trade off, so a fit that frees both recovers their product's effect, not
each (``configs/photo.toml`` fixes the elevation).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from asphaltfit._src.core.numerics import host_array
from asphaltfit._src.texture import shading, tone
from asphaltfit._src.texture.normals import safe_normalize

__all__ = [
    "PHOTO_EFFECTS",
    "Photo",
    "PhotoParams",
    "albedo_ramp",
    "is_photo_material",
    "light_direction",
    "photo_params",
    "render_photo",
]

PHOTO_EFFECTS: tuple[str, ...] = ("diffuse", "specular")
"""Static shading terms of the photo render (the normal map is always used): canonical order."""

#: The default ramp: dark binder in the pits to light grey aggregate on top (linear reflectances).
DEFAULT_ALBEDO = ((0.03, 0.03, 0.03), (0.06, 0.06, 0.06), (0.10, 0.10, 0.10), (0.15, 0.15, 0.15), (0.22, 0.22, 0.22))


@dataclasses.dataclass(frozen=True)
class Photo:
    """The ``[photo]`` table: how a photo target renders the texture (module docstring).

    Attributes:
      effects: static subset of :data:`PHOTO_EFFECTS`.
      elevation_deg: light elevation above the road, degrees, (0, 90].
      azimuth_deg: light azimuth, degrees (module docstring).
      diffuse: the directional light's intensity (white): the diffuse strength.
      ambient: ambient intensity (white).
      specular: highlight strength.
      shininess: Blinn-Phong exponent, > 0.
      albedo: ramp knots ``((r, g, b), ...)``, or ``None`` (:data:`DEFAULT_ALBEDO`, and a fit that frees
        the albedo starts from a histogram match to the photo).
    """

    effects: tuple[str, ...] = PHOTO_EFFECTS
    elevation_deg: float = 45.0
    azimuth_deg: float = 135.0
    diffuse: float = 1.0
    ambient: float = 0.25
    specular: float = 0.04
    shininess: float = 16.0
    albedo: tuple[tuple[float, float, float], ...] | None = None

    @property
    def ramp(self) -> tuple[tuple[float, float, float], ...]:
        return self.albedo if self.albedo is not None else DEFAULT_ALBEDO


class PhotoParams(NamedTuple):
    """The traced numbers of the photo render (a pytree)."""

    elevation: jax.Array  # () radians
    azimuth: jax.Array  # () radians
    diffuse: jax.Array  # () directional light intensity (diffuse strength)
    ambient: jax.Array  # () ambient intensity
    specular: jax.Array  # () highlight strength
    shininess: jax.Array  # () Blinn-Phong exponent
    albedo: jax.Array  # (K, 3) ramp knots, linear RGB


def photo_params(photo: Photo, *, dtype=jnp.float32) -> PhotoParams:
    """The ``[photo]`` table's numbers as traced parameters."""

    def scalar(x):
        return host_array(x, dtype)

    return PhotoParams(
        elevation=scalar(math.radians(photo.elevation_deg)),
        azimuth=scalar(math.radians(photo.azimuth_deg)),
        diffuse=scalar(photo.diffuse),
        ambient=scalar(photo.ambient),
        specular=scalar(photo.specular),
        shininess=scalar(photo.shininess),
        albedo=host_array(np.asarray(photo.ramp, np.float64).reshape(-1, 3), dtype),
    )


def is_photo_material(cfg) -> bool:
    """Whether config ``cfg`` describes a photographed material (its exports add albedo and roughness):
    it has an albedo ramp, or its fit has a photo target."""
    return cfg.photo.albedo is not None or bool(cfg.fit and any(t.kind == "photo" for t in cfg.fit.targets))


def light_direction(elevation, azimuth) -> jax.Array:
    """``[3]`` world direction toward the light (module docstring); unit length (for ``scene.Light``)."""
    ce = jnp.cos(elevation)
    return jnp.stack([ce * jnp.cos(azimuth), jnp.sin(elevation), -ce * jnp.sin(azimuth)])


def albedo_ramp(height: jax.Array, knots: jax.Array) -> jax.Array:
    """``[H, W]`` heights in [0, 1] -> ``[H, W, 3]`` linear RGB through the ramp ``knots [K, 3]``
    (each channel's monotone cubic, ``tone.apply_tone``)."""
    knots = jnp.asarray(knots, height.dtype)
    return jnp.stack([tone.apply_tone(height, knots[:, c]) for c in range(3)], axis=-1)


def render_photo(
    height: jax.Array, normals: jax.Array, params: PhotoParams, *, effects: tuple[str, ...] = PHOTO_EFFECTS
) -> jax.Array:
    """The top-down photo of a texture (module docstring).

    Args:
      height: ``[H, W]`` heights in [0, 1] (the ramp's input).
      normals: ``[H, W, 3]`` unit tangent-space normals (``normals.normal_map`` of ``height``).
      params: light, material and ramp.
      effects: static subset of :data:`PHOTO_EFFECTS`; a term left out is not traced (no ``exp``/``log``
        without ``"specular"``).

    Returns:
      ``[H, W, 3]`` linear RGB, not clipped, in ``height``'s dtype.
    """
    unknown = [e for e in effects if e not in PHOTO_EFFECTS]
    if unknown:
        raise ValueError(f"render_photo: unknown effects {unknown}; known: {PHOTO_EFFECTS}")
    dtype = height.dtype
    n = safe_normalize(normals.astype(dtype), fallback=jnp.array([0.0, 0.0, 1.0], dtype))
    # Tangent space: the frame (T, B, N) = (+x, -z, +y) takes world (x, y, z) to tangent (x, -z, y), so the
    # light is (cos e cos a, cos e sin a, sin e) and the orthographic viewer (0, 0, 1): the same dot
    # products as shading.blinn_phong's in world space, without rotating every normal.
    e = jnp.asarray(params.elevation, dtype)
    a = jnp.asarray(params.azimuth, dtype)
    to_light = jnp.stack([jnp.cos(e) * jnp.cos(a), jnp.cos(e) * jnp.sin(a), jnp.sin(e)])
    n_dot_l = n[..., 0] * to_light[0] + n[..., 1] * to_light[1] + n[..., 2] * to_light[2]
    light = jnp.zeros_like(n_dot_l) + jnp.asarray(params.ambient, dtype)
    if "diffuse" in effects:
        light = light + jnp.asarray(params.diffuse, dtype) * jnp.maximum(n_dot_l, 0.0)
    color = albedo_ramp(height, params.albedo) * light[..., None]
    if "specular" in effects:
        half = safe_normalize(to_light + jnp.array([0.0, 0.0, 1.0], dtype))  # H = norm(L + V)
        n_dot_h = n[..., 0] * half[0] + n[..., 1] * half[1] + n[..., 2] * half[2]
        lobe = shading.safe_pow(jnp.maximum(n_dot_h, 0.0), jnp.asarray(params.shininess, dtype))
        lobe = jnp.where(n_dot_l > 0.0, lobe, jnp.zeros_like(lobe))  # no highlight on the back side
        strength = jnp.asarray(params.specular, dtype) * jnp.asarray(params.diffuse, dtype)  # white light
        color = color + (strength * lobe)[..., None]
    return color

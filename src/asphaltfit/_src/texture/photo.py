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

from asphaltfit._src.config import validate
from asphaltfit._src.core.numerics import host_array
from asphaltfit._src.texture import shading, tone
from asphaltfit._src.texture.normals import safe_normalize

__all__ = [
    "PHOTO_EFFECTS",
    "PHOTO_KEYS",
    "Photo",
    "PhotoParams",
    "albedo_ramp",
    "is_photo_material",
    "light_direction",
    "photo_params",
    "photo_table",
    "read_photo",
    "render_photo",
]

PHOTO_EFFECTS: tuple[str, ...] = ("diffuse", "specular")
"""Static shading terms of the photo render (the normal map is always used): canonical order."""

PHOTO_KEYS = ("effects", "elevation_deg", "azimuth_deg", "diffuse", "ambient", "specular", "shininess", "albedo")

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


# ----------------------------------------------------------------------------------------- TOML
def _ramp(x):
    if not isinstance(x, list | tuple) or len(x) < 2:
        raise validate.Invalid()
    rows = [validate.vector(3, nonnegative=True)(r) for r in x]
    if any(v > 1 for r in rows for v in r):
        raise validate.Invalid()
    if any(b[c] < a[c] for a, b in zip(rows, rows[1:], strict=False) for c in range(3)):
        raise validate.Invalid()
    return tuple(tuple(float(v) for v in r) for r in rows)


_RAMP = validate.Check(
    "a list of at least 2 [r, g, b] knots in [0, 1], each channel non-decreasing (linear RGB at evenly spaced heights)",
    _ramp,
)

_CHECKS = {
    "effects": validate.names(PHOTO_EFFECTS, noun="effect"),
    "elevation_deg": validate.number(lo=0, hi=90, lo_open=True),
    "azimuth_deg": validate.number(),
    "diffuse": validate.number(lo=0),
    "ambient": validate.number(lo=0),
    "specular": validate.number(lo=0),
    "shininess": validate.number(lo=0, hi=1e4, lo_open=True),
    "albedo": _RAMP,
}


def read_photo(checker: validate.Checker, table, *, at: str = "photo") -> Photo | None:
    """Reads a ``[photo]`` table, adding each problem to ``checker``; ``None`` when any was found."""
    start = len(checker.problems)
    if not isinstance(table, dict):
        checker.got(at, table, f"a table [{at}]")
        return None
    checker.keys(table, PHOTO_KEYS, at)
    d = Photo()
    values = {key: checker.value(table, key, at, check, default=getattr(d, key)) for key, check in _CHECKS.items()}
    if len(checker.problems) > start:
        return None
    values["effects"] = tuple(e for e in PHOTO_EFFECTS if e in values["effects"])
    return Photo(**values)


def photo_table(photo: Photo) -> dict:
    """The ``[photo]`` table that :func:`read_photo` reads back as ``photo`` (``albedo`` when set)."""
    table: dict = {
        "effects": list(photo.effects),
        "elevation_deg": float(photo.elevation_deg),
        "azimuth_deg": float(photo.azimuth_deg),
        "diffuse": float(photo.diffuse),
        "ambient": float(photo.ambient),
        "specular": float(photo.specular),
        "shininess": float(photo.shininess),
    }
    if photo.albedo is not None:
        table["albedo"] = [[float(v) for v in knot] for knot in photo.albedo]
    return table

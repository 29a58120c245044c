"""The ``[scene]`` and ``[photo]`` tables of a config: read (each problem added to a ``Checker``) and
written back.

The renderers (``texture/scene.py``, ``texture/photo.py``) define the dataclasses and their defaults; this
module holds the TOML side (keys, checks, readers, writers), so the texture layer never imports the
validator. :func:`read_scene` / :func:`read_photo` take a :class:`~asphaltfit._src.config.validate.Checker`
(``config/document.py`` passes its own); :func:`parse_scene` reads a ``[scene]`` table on its own.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from asphaltfit._src.config import validate
from asphaltfit._src.core import limits
from asphaltfit._src.texture.photo import PHOTO_EFFECTS, Photo
from asphaltfit._src.texture.scene import CAMERA_KINDS, EFFECTS, MAX_MIP_LEVELS, Camera, Light, Scene, default_scene

__all__ = ["PHOTO_KEYS", "parse_scene", "photo_table", "read_photo", "read_scene", "scene_table"]

PHOTO_KEYS = ("effects", "elevation_deg", "azimuth_deg", "diffuse", "ambient", "specular", "shininess", "albedo")


# --------------------------------------------------------------------------------------------------
# [scene]

_SCENE_KEYS = tuple(f.name for f in dataclasses.fields(Scene))  # a config key per field
_CAMERA_KEYS = tuple(f.name for f in dataclasses.fields(Camera))
_LIGHT_KEYS = tuple(f.name for f in dataclasses.fields(Light))

# The check of each key (the defaults are the dataclasses' own).
_SCENE_CHECKS = {
    "effects": validate.names(EFFECTS, noun="effect"),
    "width": validate.integer(lo=1, hi=limits.MAX_SIDE),
    "height": validate.integer(lo=1, hi=limits.MAX_SIDE),
    "mip_levels": validate.integer(lo=1, hi=MAX_MIP_LEVELS),
    "repeat": validate.number(lo=0, lo_open=True),
    "ambient": validate.number(lo=0),
    "base_color": validate.vector(3, nonnegative=True),
    "specular": validate.number(lo=0),
    "shininess": validate.number(lo=0, hi=1e4, lo_open=True),
    "background": validate.vector(3, nonnegative=True),
}
_CAMERA_CHECKS = {
    "kind": validate.one_of(CAMERA_KINDS),
    "position": validate.vector(3),
    "look_at": validate.vector(3),
    "fov_deg": validate.number(lo=0, hi=180, lo_open=True, hi_open=True),
}
_LIGHT_CHECKS = {
    "direction": validate.vector(3, nonzero=True),
    "color": validate.vector(3, nonnegative=True),
}


def read_scene(checker: validate.Checker, table: dict, *, at: str = "scene") -> Scene | None:
    """Reads a ``[scene]`` table (keys: :func:`parse_scene`), adding each problem to ``checker``.

    Returns:
      The scene, or ``None`` when any problem was found in this table.
    """
    start = len(checker.problems)
    if not isinstance(table, dict):
        checker.got(at, table, f"a table [{at}]")
        return None
    checker.keys(table, _SCENE_KEYS, at)
    d = default_scene()
    fields = {
        key: checker.value(table, key, at, check, default=getattr(d, key)) for key, check in _SCENE_CHECKS.items()
    }
    camera = d.camera
    camera_table = checker.table(table, "camera", at)
    if camera_table:
        where = f"{at}.camera"
        checker.keys(camera_table, _CAMERA_KEYS, where)
        camera = Camera(
            **{
                key: checker.value(camera_table, key, where, check, default=getattr(d.camera, key))
                for key, check in _CAMERA_CHECKS.items()
            }
        )
    lights = d.lights
    if "lights" in table:
        base = d.lights[0] if d.lights else Light()  # a light's missing keys: the default light's
        lights = []
        for where, light_table in checker.tables(table, "lights", at):
            checker.keys(light_table, _LIGHT_KEYS, where)
            lights.append(
                Light(
                    **{
                        key: checker.value(light_table, key, where, check, default=getattr(base, key))
                        for key, check in _LIGHT_CHECKS.items()
                    }
                )
            )
        lights = tuple(lights)
    if len(checker.problems) > start:
        return None
    return Scene(camera=camera, lights=lights, **fields)


def parse_scene(table: dict, *, at: str = "scene", path: str = "<scene>") -> Scene:
    """Builds a :class:`Scene` from a TOML ``[scene]`` table, reporting every problem at once.

    Keys (all optional, defaults from :func:`default_scene`): ``effects`` (list from
    :data:`EFFECTS`), ``width``, ``height``, ``mip_levels`` (integers >= 1), ``repeat`` (> 0),
    ``ambient``, ``specular`` (>= 0), ``shininess`` (in (0, 1e4]), ``base_color``, ``background`` (3
    numbers >= 0), a ``[scene.camera]`` table (``kind``, ``position``, ``look_at``, ``fov_deg`` in
    (0, 180)) and ``[[scene.lights]]`` tables (``direction`` toward the light, not all 0; ``color``
    >= 0; a missing key takes the default light's). An empty ``lights`` list means no lights.
    :func:`scene_table` writes the table back.

    Args:
      table: the parsed ``[scene]`` table.
      at: the table's dotted key for messages.
      path: the file named in messages.

    Raises:
      ConfigErrors: every problem, e.g. ``<scene>: scene.camera.fov_deg: got "wide"; expected a number
        in (0, 180)``.

    Example:
      >>> parse_scene({"camera": {"fov_deg": 45.0}}).camera.fov_deg
      45.0
    """
    checker = validate.Checker()
    scene = read_scene(checker, table, at=at)
    checker.raise_if_any(path)
    return scene


def _float(x) -> float:
    return float(np.asarray(x))


def _floats(x) -> list[float]:
    return [float(v) for v in np.asarray(x, np.float64).reshape(-1)]


def scene_table(scene: Scene) -> dict:
    """The ``[scene]`` table that :func:`parse_scene` reads back as ``scene`` (numbers as Python floats).

    Every key is written (``mip_levels`` only when set: TOML has no ``None``).
    """
    table: dict = {"effects": list(scene.effects), "width": scene.width, "height": scene.height}
    if scene.mip_levels is not None:
        table["mip_levels"] = scene.mip_levels
    table.update(
        repeat=_float(scene.repeat),
        ambient=_float(scene.ambient),
        base_color=_floats(scene.base_color),
        specular=_float(scene.specular),
        shininess=_float(scene.shininess),
        background=_floats(scene.background),
    )
    cam = scene.camera
    table["camera"] = {
        "kind": cam.kind,
        "position": _floats(cam.position),
        "look_at": _floats(cam.look_at),
        "fov_deg": _float(cam.fov_deg),
    }
    table["lights"] = [{"direction": _floats(light.direction), "color": _floats(light.color)} for light in scene.lights]
    return table


# --------------------------------------------------------------------------------------------------
# [photo]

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

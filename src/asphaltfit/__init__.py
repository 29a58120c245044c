"""asphaltfit: fit procedural simplex-noise asphalt textures to real scans, with JAX gradients.

Every step (noise, height field, normal map, shading, statistics) is a pure, jit-compiled,
differentiable JAX function; ``asphaltfit fit CONFIG`` tunes octave coefficients with optax.

The public names load on first use (PEP 562 module ``__getattr__``): ``import asphaltfit`` imports
neither JAX nor NumPy, so the command line takes Ctrl-C before its heavy imports begin
(``_src/cli/main.py``: Python's own handler, raising ``KeyboardInterrupt`` inside jaxlib's imports, crashed
the interpreter). ``from asphaltfit import make_fit`` works as before; the imports under
``TYPE_CHECKING`` are the same names for type checkers and must list what :data:`_PUBLIC` lists
(``tests/test_layout.py`` checks it).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from asphaltfit._src.config.document import Config, load_config
    from asphaltfit._src.config.tables import parse_scene
    from asphaltfit._src.core.errors import UserError
    from asphaltfit._src.export.blender_script import blender_script
    from asphaltfit._src.export.gltf import TEXTURE_ROLES, gltf_document
    from asphaltfit._src.fit.fit_loop import run_fit
    from asphaltfit._src.fit.step import FitState, make_fit
    from asphaltfit._src.io.images import guess_kind, read_image, resample
    from asphaltfit._src.noise.registry import BASES, NoiseBasis
    from asphaltfit._src.noise.simplex import simplex2, simplex3, wrap_offset
    from asphaltfit._src.references.fingerprint import (
        fingerprint_from_image,
        read_fingerprint,
        stats_at,
        write_fingerprint,
    )
    from asphaltfit._src.stats.statistics import (
        AVAILABLE_STATS,
        DEFAULT_STATS,
        STATISTICS,
        Statistic,
        image_stats,
        register_statistic,
        stat_distance,
    )
    from asphaltfit._src.texture.height import (
        ALIAS_FREQUENCY,
        HeightParams,
        HeightSpec,
        Octave,
        check_aliasing,
        combine,
        height_field,
        height_params,
        height_spec,
        noise_basis,
        normalize_minmax,
        quantize,
        standardize,
    )
    from asphaltfit._src.texture.normals import STENCILS, decode_normals, encode_normals, normal_map
    from asphaltfit._src.texture.photo import PHOTO_EFFECTS, Photo, PhotoParams, albedo_ramp, photo_params, render_photo
    from asphaltfit._src.texture.pipeline import TextureParams, TextureSpec, target_images, texture_params, texture_spec
    from asphaltfit._src.texture.scene import EFFECTS, Camera, Light, Scene, default_scene, render
    from asphaltfit._src.texture.shading import blinn_phong, road_tangent_frame, tangent_to_world

__version__ = "0.1.0"

#: Private module (under ``asphaltfit._src``) -> the public names it defines.
_PUBLIC: dict[str, tuple[str, ...]] = {
    "noise.registry": ("BASES", "NoiseBasis"),
    "export.blender_script": ("blender_script",),
    "config.document": ("Config", "load_config"),
    "config.tables": ("parse_scene",),
    "core.errors": ("UserError",),
    "references.fingerprint": ("fingerprint_from_image", "read_fingerprint", "stats_at", "write_fingerprint"),
    "fit.step": ("FitState", "make_fit"),
    "fit.fit_loop": ("run_fit",),
    "export.gltf": ("TEXTURE_ROLES", "gltf_document"),
    "texture.height": (
        "ALIAS_FREQUENCY",
        "HeightParams",
        "HeightSpec",
        "Octave",
        "check_aliasing",
        "combine",
        "height_field",
        "height_params",
        "height_spec",
        "noise_basis",
        "normalize_minmax",
        "quantize",
        "standardize",
    ),
    "io.images": ("guess_kind", "read_image", "resample"),
    "noise.simplex": ("simplex2", "simplex3", "wrap_offset"),
    "texture.normals": ("STENCILS", "decode_normals", "encode_normals", "normal_map"),
    "texture.photo": ("PHOTO_EFFECTS", "Photo", "PhotoParams", "albedo_ramp", "photo_params", "render_photo"),
    "texture.scene": ("EFFECTS", "Camera", "Light", "Scene", "default_scene", "render"),
    "texture.shading": ("blinn_phong", "road_tangent_frame", "tangent_to_world"),
    "stats.statistics": (
        "AVAILABLE_STATS",
        "DEFAULT_STATS",
        "STATISTICS",
        "Statistic",
        "image_stats",
        "register_statistic",
        "stat_distance",
    ),
    "texture.pipeline": ("TextureParams", "TextureSpec", "target_images", "texture_params", "texture_spec"),
}
_MODULE_OF: dict[str, str] = {name: module for module, names in _PUBLIC.items() for name in names}


def __getattr__(name: str) -> Any:
    """Imports the private module defining public ``name`` on first use and keeps the value here."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'asphaltfit' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"asphaltfit._src.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = [
    "__version__",
    "PHOTO_EFFECTS",
    "Photo",
    "PhotoParams",
    "albedo_ramp",
    "guess_kind",
    "photo_params",
    "render_photo",
    "AVAILABLE_STATS",
    "Camera",
    "Config",
    "DEFAULT_STATS",
    "EFFECTS",
    "FitState",
    "Light",
    "STENCILS",
    "Scene",
    "TEXTURE_ROLES",
    "blender_script",
    "blinn_phong",
    "decode_normals",
    "default_scene",
    "encode_normals",
    "gltf_document",
    "fingerprint_from_image",
    "image_stats",
    "load_config",
    "make_fit",
    "normal_map",
    "parse_scene",
    "read_fingerprint",
    "read_image",
    "render",
    "resample",
    "road_tangent_frame",
    "run_fit",
    "stat_distance",
    "stats_at",
    "tangent_to_world",
    "write_fingerprint",
    "ALIAS_FREQUENCY",
    "HeightParams",
    "HeightSpec",
    "Octave",
    "UserError",
    "check_aliasing",
    "combine",
    "height_field",
    "height_params",
    "height_spec",
    "noise_basis",
    "normalize_minmax",
    "quantize",
    "simplex2",
    "simplex3",
    "standardize",
    "wrap_offset",
    "STATISTICS",
    "Statistic",
    "register_statistic",
    "TextureParams",
    "TextureSpec",
    "target_images",
    "texture_params",
    "texture_spec",
    "BASES",
    "NoiseBasis",
]

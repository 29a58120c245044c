"""asphaltfit: fit procedural simplex-noise asphalt textures to real scans, with JAX gradients.

Every step (noise, height field, normal map, shading, statistics) is a pure, jit-compiled,
differentiable JAX function; ``asphaltfit fit CONFIG`` tunes octave coefficients with optax.
"""

from asphaltfit._src.bases import BASES, NoiseBasis
from asphaltfit._src.blender_script import blender_script
from asphaltfit._src.config import Config, load_config
from asphaltfit._src.errors import UserError
from asphaltfit._src.fingerprint import fingerprint_from_image, read_fingerprint, stats_at, write_fingerprint
from asphaltfit._src.fit import FitState, make_fit
from asphaltfit._src.fit_loop import run_fit
from asphaltfit._src.gltf import TEXTURE_ROLES, gltf_document
from asphaltfit._src.height import (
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
from asphaltfit._src.images import guess_kind, read_image, resample
from asphaltfit._src.noise import simplex2, simplex3, wrap_offset
from asphaltfit._src.normals import STENCILS, decode_normals, encode_normals, normal_map
from asphaltfit._src.photo import PHOTO_EFFECTS, Photo, PhotoParams, albedo_ramp, photo_params, render_photo
from asphaltfit._src.scene import EFFECTS, Camera, Light, Scene, default_scene, parse_scene, render
from asphaltfit._src.shading import blinn_phong, road_tangent_frame, tangent_to_world
from asphaltfit._src.stats import (
    AVAILABLE_STATS,
    DEFAULT_STATS,
    STATISTICS,
    Statistic,
    image_stats,
    register_statistic,
    stat_distance,
)
from asphaltfit._src.texture import TextureParams, TextureSpec, target_images, texture_params, texture_spec

__version__ = "0.1.0"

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

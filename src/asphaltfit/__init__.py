"""asphaltfit: fit procedural simplex-noise asphalt textures to real scans, with JAX gradients.

Every step (noise, height field, normal map, shading, statistics) is a pure, jit-compiled,
differentiable JAX function; ``asphaltfit fit CONFIG`` tunes octave coefficients with optax.
"""

from asphaltfit._src.errors import UserError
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
from asphaltfit._src.noise import simplex2, simplex3, wrap_offset

__version__ = "0.1.0"

__all__ = [
    "__version__",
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
]

"""asphaltfit: fit procedural simplex-noise asphalt textures to real scans, with JAX gradients."""

__version__ = "0.1.0"

__all__ = ["__version__"]

"""Noise: simplex and cellular (Worley) noise in JAX, their GLSL ports, and the registry of
octave kinds (``registry.BASES``) that the height field sums.
May import: core.
"""

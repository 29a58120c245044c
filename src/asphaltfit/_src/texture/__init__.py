"""The texture pipeline: height field, tone curve, normal map, shading, photo and road-scene
renderers, and ``pipeline`` (the one place every verb makes its images). Pure JAX.
May import: core, runtime, noise. Never config (configs are read above this layer).
"""

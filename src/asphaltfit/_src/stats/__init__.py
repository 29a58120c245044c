"""Statistics of one image (the registry ``statistics.STATISTICS``) and the steerable pyramid.
Differentiable JAX; they know images, not textures or configs.
May import: core, runtime.
"""

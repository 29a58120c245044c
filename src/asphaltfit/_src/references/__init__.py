"""What a texture is compared with: reference images and fingerprint JSONs, and statistics
derived at sizes a fingerprint was not measured at.
May import: core, io, runtime, stats, texture.
"""

"""Files and images on the host: atomic writes, reading and resampling images, the PNG writer.
NumPy and Pillow, no JAX tracing; what every verb reads and writes goes through here.
May import: core.
"""

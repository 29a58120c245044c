"""TOML configs: the document (read, checked, written back), the validator that reports every
problem at once, and the generated config reference.
May import: core, io, noise, texture, stats.
"""

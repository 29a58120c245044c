"""The process around the computation: Ctrl-C safe points, progress bars, the compilation and
program caches, XLA flags for reproducible FFTs, the allocator and dispatch settings.
May import: core, io.
"""

"""The fit: the pure init/step pair, the loop with its checkpoints, history and signals, and the
batch fit over many references.
May import: core, io, runtime, noise, texture, stats, references, config.
"""

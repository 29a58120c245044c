"""What a verb writes for other programs: texture PNGs, GLSL, glTF, the Blender script, the
preview sheet and the terminal summary of written files.
May import: core, io, runtime, noise, texture, stats, references, config.
"""

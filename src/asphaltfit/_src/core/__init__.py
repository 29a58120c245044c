"""Core: the helpers every layer uses, with no state and no asphaltfit imports.
Errors shown to users, safe divisions and norms, sRGB/luminance, control-character-safe text.
May import: nothing in asphaltfit.
"""

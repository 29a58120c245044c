"""Private implementation of asphaltfit; import the public names from ``asphaltfit``."""

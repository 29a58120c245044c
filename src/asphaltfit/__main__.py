"""``python -m asphaltfit``: the command line (``asphaltfit._src.cli``)."""

from asphaltfit._src.cli import run

run()

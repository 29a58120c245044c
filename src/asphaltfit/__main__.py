"""``python -m asphaltfit``: the command line (``asphaltfit._src.cli.main``)."""

from asphaltfit._src.cli.main import run

run()

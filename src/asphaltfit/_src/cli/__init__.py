"""The command line on top of every layer: ``asphaltfit VERB ...`` (``main.run`` is the console
script); heavy imports wait until a verb runs, so Ctrl-C is ours first.
May import: every layer.
"""

# ``asphaltfit._src.cli:run``: the console script of an environment installed before the layers (the
# new one is ``asphaltfit._src.cli.main:run``); pip writes the new one at the next install.
from asphaltfit._src.cli.main import run  # noqa: E402, F401

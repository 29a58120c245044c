"""``python -m asphaltfit``: the command line (``asphaltfit._src.cli``)."""

import sys

from asphaltfit._src.cli import main

sys.exit(main())

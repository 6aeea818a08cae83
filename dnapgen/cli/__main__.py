"""``python -m dnapgen.cli``: the same entry point as the ``dnapgen`` command."""

import sys

from . import main

sys.exit(main())

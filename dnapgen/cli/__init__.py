"""Command-line interface: ``dnapgen generate | fit | subjects | pool-knots | profiles | plugins | report``.

Bad input: one line on stderr naming the problem and the fix, exit status 2, no traceback.
SIGINT / SIGTERM: outputs under temporary names are removed, exit status 130 / 143.

One module per command (``generate``, ``fit``, ``subjects`` with ``pool-knots``, ``report``,
``point``, ``info`` for ``plugins`` and ``profiles``), the parser in ``parser`` and the entry
point in ``app``; a command's module, and what it needs, is imported only when it runs.
"""

from .app import main
from .parser import build_parser

__all__ = ["main", "build_parser"]

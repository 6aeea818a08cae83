"""dnapgen: unlimited populations of unique, human-like aimed movements.

Implements the displacement-normalized actuation program (DNAP) method of J. N. Shelton and
G. T.-C. Chiu, IEEE/ASME Trans. Mechatronics 19(6), 2014 (DOI 10.1109/TMECH.2014.2316156).

Notation: ``theta`` displacement (profile unit; rad for the shipped default), ``omega``
velocity, ``accel`` acceleration, ``tau`` actuation (N m for a rotary plant), ``zeta =
theta / alpha`` normalized displacement, ``psi(zeta)`` the DNAP (peak 1), ``alpha`` the
ballistic limit, ``lam`` the difficulty factor (``lambda`` is reserved), ``D``/``W`` target
distance and width, ``ID = log2(2 D / W)``.
"""

__version__ = "0.1.0"


def _startup_signals():
    """When this process is the ``dnapgen`` command, an interrupt while the libraries load
    (numpy, pandas, numba, pyarrow: the first second) ends it with one line and 128 + the
    signal number: nothing is written yet. :func:`dnapgen.cli.main` then installs the
    handlers that clean up outputs. A program that imports dnapgen keeps its handlers."""
    import os
    import signal
    import sys
    import threading
    main = sys.modules.get("__main__")
    argv = list(getattr(sys, "orig_argv", []))
    command = (os.path.basename(getattr(main, "__file__", None) or "") == "dnapgen"
               or any(a == "-m" and b == "dnapgen.cli" for a, b in zip(argv, argv[1:])))
    if not command or threading.current_thread() is not threading.main_thread():
        return

    def early(signum, frame):
        os.write(2, b"dnapgen: interrupted while starting; nothing was written\n")
        os._exit(128 + signum)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, early)


_startup_signals()

import sys  # noqa: E402
import types  # noqa: E402

from ._moved import install as _install_moved  # noqa: E402

_install_moved()  # dnapgen.generate, dnapgen.report, ...: the public names of the folders' modules

from .hookspecs import hookimpl, hookspec  # noqa: E402
from .errors import DnapgenError, PluginError, ProfileError, RecordingError  # noqa: E402
from . import examples  # noqa: E402  (paths only: no import cost)

# The heavy parts (numpy, scipy, pandas, numba) load on first use, so that the CLI and
# plugin modules start fast: ``dnapgen --help`` imports none of them.
_LAZY = {"Profile": "profile", "load_profile": "profile", "Population": "population",
         "generate": "generate", "Plan": "generate", "fit_profile": "fit", "export": "export",
         "write_chunks": "export"}

__all__ = ["__version__", "hookimpl", "hookspec", "DnapgenError", "PluginError", "ProfileError",
           "RecordingError", "Profile", "load_profile", "Population", "Plan", "generate",
           "fit_profile", "examples", "export", "write_chunks"]


def __getattr__(name):
    if name in _LAZY:
        import importlib
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


class _Package(types.ModuleType):
    """``dnapgen.generate`` and ``dnapgen.export`` are the functions, though modules of the
    same names exist: importing such a module binds it as an attribute of the package,
    which would hide the function; this keeps the function there (the module stays
    importable: ``from dnapgen.generate import Plan``)."""

    def __setattr__(self, name, value):
        if _LAZY.get(name) == name and isinstance(value, types.ModuleType):
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

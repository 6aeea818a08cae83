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

from .hookspecs import hookimpl, hookspec  # noqa: E402
from .errors import DnapgenError, PluginError, ProfileError, RecordingError  # noqa: E402
from .profile import Profile, load_profile  # noqa: E402
from .population import Population  # noqa: E402
from .generate import Plan, generate  # noqa: E402
from .fit import fit_profile  # noqa: E402
from .export import export, write_chunks  # noqa: E402
from . import examples  # noqa: E402  (paths only: no import cost)

__all__ = ["__version__", "hookimpl", "hookspec", "DnapgenError", "PluginError", "ProfileError",
           "RecordingError", "Profile", "load_profile", "Population", "Plan", "generate",
           "fit_profile", "examples", "export", "write_chunks"]

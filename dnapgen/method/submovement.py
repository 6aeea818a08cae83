"""Building blocks shared by corrector plugins: the minimum-jerk quintic from a full state
to rest, and the attrs validator of a finite setting.

The quintic is the jerk-minimal motion (Flash & Hogan 1985) from position, velocity and
acceleration ``(x0, v0, a0)`` to rest at ``xf`` in time ``T``: starting from the full state
keeps the actuation continuous where a corrector takes over.
"""

from __future__ import annotations

import numpy as np


def quintic(x0, v0, a0, xf, T):
    """Coefficients c0..c5 (x(s) = sum c_i s^i, s in [0, T]) from (x0, v0, a0) to (xf, 0, 0)."""
    d = xf - x0
    c3 = (20 * d - 12 * v0 * T - 3 * a0 * T**2) / (2 * T**3)
    c4 = (-30 * d + 16 * v0 * T + 3 * a0 * T**2) / (2 * T**4)
    c5 = (12 * d - 6 * v0 * T - a0 * T**2) / (2 * T**5)
    return np.stack([x0, v0, 0.5 * a0, c3, c4, c5])


def quintic_eval(c, s):
    """Position, velocity and acceleration of quintic(s) with coefficients ``c`` (rows c0..c5)
    at ``s`` (s since its start), by Horner's rule; the compiled references of the
    correctors do the same operations in the same order."""
    th = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
    om = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
    ac = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
    return th, om, ac


def finite_setting(inst, attribute, value):
    """attrs validator: a corrector setting must be a finite number."""
    if not np.isfinite(value):
        raise ValueError(f"setting {attribute.name} must be finite, got {value}")

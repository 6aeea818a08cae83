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


def finite_setting(inst, attribute, value):
    """attrs validator: a corrector setting must be a finite number."""
    if not np.isfinite(value):
        raise ValueError(f"setting {attribute.name} must be finite, got {value}")

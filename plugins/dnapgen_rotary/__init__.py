"""Built-in plant ``rotary``: one rotational DOF, ``J theta'' + beta theta' = tau`` (eq. 1).

Parameters: ``J`` moment of inertia (kg m^2, default 0.32) and ``beta`` viscous damping
(kg m^2/s, i.e. N m s/rad, default 0.20), the paper's values.
"""

from __future__ import annotations

import attrs

import dnapgen

__version__ = dnapgen.__version__


@attrs.frozen(kw_only=True)
class RotaryPlant:
    J: float = attrs.field(default=0.32, converter=float, validator=attrs.validators.gt(0))
    """Moment of inertia, kg m^2."""
    beta: float = attrs.field(default=0.20, converter=float, validator=attrs.validators.ge(0))
    """Viscous damping, kg m^2/s."""

    name = "rotary"
    linear = True

    def forward(self, theta, omega, tau):
        return (tau - self.beta * omega) / self.J

    def inverse(self, theta, omega, accel):
        return self.J * accel + self.beta * omega

    def params(self):
        return {"J": self.J, "beta": self.beta}

    def energy(self, theta, omega):
        """Kinetic energy ``J omega^2 / 2`` (J for rad and N m)."""
        return 0.5 * self.J * omega ** 2

    def dissipation(self, theta, omega):
        """Power dissipated by the viscous damping, ``beta omega^2`` (W)."""
        return self.beta * omega ** 2


@dnapgen.hookimpl
def dnapgen_register_plants(register):
    register.plant("rotary", RotaryPlant, default=True)

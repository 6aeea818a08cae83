"""Plants the tests use.

This file is also written out as a standalone plugin file by tests/test_plugins.py, so it
imports nothing from the test suite (only installed packages).
"""

import attrs
import numpy as np
from dnapgen_rotary import RotaryPlant


class Rotary(RotaryPlant):
    """The built-in plant (tests may import plugins; the core may not)."""
    name = "rotary-test"


@attrs.frozen
class Gravity:
    """A link with gravity: J th'' + beta th' + m g l sin(th) = tau (non-linear)."""
    J: float = attrs.field(default=0.32, converter=float)
    beta: float = attrs.field(default=0.2, converter=float)
    mgl: float = attrs.field(default=0.8, converter=float)
    name = "gravity"
    linear = False

    def __attrs_post_init__(self):
        if not self.J > 0:
            raise ValueError(f"J must be > 0, got {self.J}")

    def forward(self, theta, omega, tau):
        return (tau - self.beta * omega - self.mgl * np.sin(theta)) / self.J

    def inverse(self, theta, omega, accel):
        return self.J * accel + self.beta * omega + self.mgl * np.sin(theta)

    def params(self):
        return {"J": self.J, "beta": self.beta, "mgl": self.mgl}

"""The minimum-jerk quintic shared by the correctors meets its six boundary conditions, and
its jerk-minimal profile from rest to rest is the classical 10 s^3 - 15 s^4 + 6 s^5."""

import numpy as np
import pytest

from dnapgen.submovement import finite_setting, quintic


def _poly(c, s, der):
    p = np.polynomial.Polynomial(c)
    return p.deriv(der)(s) if der else p(s)


def test_boundary_conditions_hold_for_random_states():
    rng = np.random.default_rng(4)
    x0, v0, a0, xf = rng.normal(size=(4, 50))
    T = rng.uniform(0.05, 2.0, 50)
    C = quintic(x0, v0, a0, xf, T)
    for i in range(50):
        c = C[:, i]
        got = [_poly(c, 0, 0), _poly(c, 0, 1), _poly(c, 0, 2),
               _poly(c, T[i], 0), _poly(c, T[i], 1), _poly(c, T[i], 2)]
        want = [x0[i], v0[i], a0[i], xf[i], 0.0, 0.0]
        scale = 1 + abs(xf[i] - x0[i]) / T[i] ** 2 + abs(v0[i]) / T[i] + abs(a0[i])
        np.testing.assert_allclose(got, want, atol=1e-9 * scale)


def test_rest_to_rest_is_the_classical_minimum_jerk_profile():
    s = np.linspace(0, 1, 11)
    c = quintic(np.array([0.0]), np.array([0.0]), np.array([0.0]), np.array([1.0]),
                np.array([1.0]))[:, 0]
    np.testing.assert_allclose(_poly(c, s, 0), 10 * s**3 - 15 * s**4 + 6 * s**5, atol=1e-12)


def test_finite_setting_refuses_nan_and_inf():
    class A:
        name = "sub_a"
    finite_setting(None, A, 0.2)
    for bad in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="sub_a must be finite"):
            finite_setting(None, A, bad)

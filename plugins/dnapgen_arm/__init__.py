"""Built-in plant ``arm2``: a planar two-link arm (shoulder, elbow) whose hand follows a 2-D
path.

Joint angles ``q = (q1, q2)`` (rad): q1 the upper arm from the plane's +x axis about the
shoulder, q2 the forearm relative to the upper arm (0 straight, positive flexion towards
+q1). Hand ``p = (L1 cos q1 + L2 cos(q1 + q2), L1 sin q1 + L2 sin(q1 + q2))`` (m) with the
shoulder at the origin. Dynamics in the arm's plane (horizontal: no gravity term; the forearm
and hand are one rigid link, the wrist held)::

    M(q) q'' + C(q, q') q' + B q' = tau

    M11 = I1 + I2 + m1 r1^2 + m2 (L1^2 + r2^2 + 2 L1 r2 cos q2)
    M12 = M21 = I2 + m2 (r2^2 + L1 r2 cos q2),   M22 = I2 + m2 r2^2
    C q' = (-h q2' (2 q1' + q2'), h q1'^2),     h = m2 L1 r2 sin q2

Defaults: an adult of body mass 70 kg and height 1.75 m through the segment table of D. A.
Winter, *Biomechanics and Motor Control of Human Movement* (4th ed., Wiley 2009, Table 4.1
and Fig. 4.1, after Dempster): upper arm length 0.186 H, mass 0.028 M, centre of mass
0.436 L from the shoulder, radius of gyration about it 0.322 L; forearm length 0.146 H,
forearm and hand mass 0.022 M, centre of mass 0.682 of the forearm length from the elbow,
radius of gyration 0.468 of the forearm length; the hand point (where the hand holds the
pointer) at the hand's centre of mass, 0.506 of the hand length (0.108 H) past the wrist.
Joint viscosity ``B = [[b11, b12], [b12, b22]]`` = [[0.05, 0.025], [0.025, 0.05]] N m s/rad,
the values of the planar arm model of W. Li and E. Todorov (ICINCO 2004).

Joint limits (rad): shoulder [-pi/2, pi], elbow [0, 2.6] (about 150 degrees of flexion).
The inverse kinematics take the flexed-elbow branch (q2 > 0).
"""

from __future__ import annotations

import math

import attrs
import numpy as np

import dnapgen
from dnapgen.errors import DnapgenError

__version__ = dnapgen.__version__

_M, _H = 70.0, 1.75  # kg, m: the adult the defaults are taken for
_L1 = 0.186 * _H
_LF = 0.146 * _H
_L2 = _LF + 0.506 * 0.108 * _H
_M1 = 0.028 * _M
_M2 = 0.022 * _M


@attrs.frozen(kw_only=True)
class ArmPlant:
    L1: float = attrs.field(default=_L1, converter=float, validator=attrs.validators.gt(0))
    """Upper arm, shoulder to elbow, m."""
    L2: float = attrs.field(default=_L2, converter=float, validator=attrs.validators.gt(0))
    """Elbow to hand point, m."""
    m1: float = attrs.field(default=_M1, converter=float, validator=attrs.validators.gt(0))
    m2: float = attrs.field(default=_M2, converter=float, validator=attrs.validators.gt(0))
    """Masses of the upper arm and of forearm + hand, kg."""
    r1: float = attrs.field(default=0.436 * _L1, converter=float, validator=attrs.validators.ge(0))
    r2: float = attrs.field(default=0.682 * _LF, converter=float, validator=attrs.validators.ge(0))
    """Centre-of-mass distances from the shoulder and from the elbow, m."""
    I1: float = attrs.field(default=_M1 * (0.322 * _L1) ** 2, converter=float,
                            validator=attrs.validators.ge(0))
    I2: float = attrs.field(default=_M2 * (0.468 * _LF) ** 2, converter=float,
                            validator=attrs.validators.ge(0))
    """Moments of inertia about the centres of mass, kg m^2."""
    b11: float = attrs.field(default=0.05, converter=float, validator=attrs.validators.ge(0))
    b12: float = attrs.field(default=0.025, converter=float)
    b22: float = attrs.field(default=0.05, converter=float, validator=attrs.validators.ge(0))
    """Joint viscosity, N m s/rad."""
    q1_min: float = attrs.field(default=-math.pi / 2, converter=float)
    q1_max: float = attrs.field(default=math.pi, converter=float)
    q2_min: float = attrs.field(default=0.0, converter=float)
    q2_max: float = attrs.field(default=2.6, converter=float)

    name = "arm2"
    dof = 2
    joints = ("shoulder", "elbow")
    linear = False

    def __attrs_post_init__(self):
        if self.b12 ** 2 > self.b11 * self.b22:
            raise ValueError("joint viscosity B must be positive semi-definite (b12^2 <= b11 b22)")

    def params(self):
        return {k: getattr(self, k) for k in ("L1", "L2", "m1", "m2", "r1", "r2", "I1", "I2",
                                              "b11", "b12", "b22", "q1_min", "q1_max",
                                              "q2_min", "q2_max")}

    @property
    def limits(self):
        return np.array([[self.q1_min, self.q1_max], [self.q2_min, self.q2_max]])

    # -- kinematics ------------------------------------------------------------------------
    def fk(self, q):
        """Hand (n, 2) m from joint angles q (n, 2); elbow position too: (hand, elbow)."""
        q = np.asarray(q, float)
        c1, s1 = np.cos(q[:, 0]), np.sin(q[:, 0])
        c12, s12 = np.cos(q[:, 0] + q[:, 1]), np.sin(q[:, 0] + q[:, 1])
        elbow = np.column_stack([self.L1 * c1, self.L1 * s1])
        return elbow + np.column_stack([self.L2 * c12, self.L2 * s12]), elbow

    def ik(self, p):
        """Joint angles (n, 2) placing the hand at p (n, 2) m, flexed-elbow branch; a
        point out of reach is a DnapgenError."""
        p = np.asarray(p, float)
        r2 = p[:, 0] ** 2 + p[:, 1] ** 2
        c2 = (r2 - self.L1 ** 2 - self.L2 ** 2) / (2 * self.L1 * self.L2)
        if np.any(np.abs(c2) > 1):
            i = int(np.flatnonzero(np.abs(c2) > 1)[0])
            raise DnapgenError(f"hand point {p[i].tolist()} m is out of the arm's reach "
                               f"({abs(self.L1 - self.L2):.3f}-{self.L1 + self.L2:.3f} m from the "
                               "shoulder); move the hand origin or lower the metres per unit")
        q2 = np.arccos(c2)
        s2 = np.sin(q2)
        q1 = np.arctan2(p[:, 1], p[:, 0]) - np.arctan2(self.L2 * s2, self.L1 + self.L2 * c2)
        q1 = (q1 + np.pi) % (2 * np.pi) - np.pi
        # polish: one Newton step on the exact forward kinematics (IK error at rounding level)
        q = np.column_stack([q1, q2])
        hand, _ = self.fk(q)
        J = self.jacobian(q)
        return q + np.linalg.solve(J, (p - hand)[..., None])[..., 0]

    def jacobian(self, q):
        q = np.asarray(q, float)
        s1, c1 = np.sin(q[:, 0]), np.cos(q[:, 0])
        s12, c12 = np.sin(q[:, 0] + q[:, 1]), np.cos(q[:, 0] + q[:, 1])
        J = np.empty((q.shape[0], 2, 2))
        J[:, 0, 0] = -self.L1 * s1 - self.L2 * s12
        J[:, 0, 1] = -self.L2 * s12
        J[:, 1, 0] = self.L1 * c1 + self.L2 * c12
        J[:, 1, 1] = self.L2 * c12
        return J

    def follow(self, p, v, a):
        """Joint angles, rates and accelerations (n, 2 each) for hand positions, velocities
        and accelerations (n, 2; m, m/s, m/s^2): q = IK(p), q' = J^-1 v,
        q'' = J^-1 (a - J' q')."""
        q = self.ik(p)
        J = self.jacobian(q)
        qd = np.linalg.solve(J, np.asarray(v, float)[..., None])[..., 0]
        c1, s1 = np.cos(q[:, 0]), np.sin(q[:, 0])
        c12, s12 = np.cos(q[:, 0] + q[:, 1]), np.sin(q[:, 0] + q[:, 1])
        w1, w12 = qd[:, 0], qd[:, 0] + qd[:, 1]
        centripetal = np.column_stack([-self.L1 * c1 * w1 ** 2 - self.L2 * c12 * w12 ** 2,
                                       -self.L1 * s1 * w1 ** 2 - self.L2 * s12 * w12 ** 2])
        qdd = np.linalg.solve(J, (np.asarray(a, float) - centripetal)[..., None])[..., 0]
        return q, qd, qdd

    # -- dynamics --------------------------------------------------------------------------
    def mass_matrix(self, q):
        q = np.asarray(q, float)
        c2 = np.cos(q[:, 1])
        M = np.empty((q.shape[0], 2, 2))
        M[:, 0, 0] = (self.I1 + self.I2 + self.m1 * self.r1 ** 2
                      + self.m2 * (self.L1 ** 2 + self.r2 ** 2 + 2 * self.L1 * self.r2 * c2))
        M[:, 0, 1] = M[:, 1, 0] = self.I2 + self.m2 * (self.r2 ** 2 + self.L1 * self.r2 * c2)
        M[:, 1, 1] = self.I2 + self.m2 * self.r2 ** 2
        return M

    def bias(self, q, qd):
        """C(q, q') q' + B q' (n, 2), N m."""
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        h = self.m2 * self.L1 * self.r2 * np.sin(q[:, 1])
        c = np.column_stack([-h * qd[:, 1] * (2 * qd[:, 0] + qd[:, 1]), h * qd[:, 0] ** 2])
        B = np.array([[self.b11, self.b12], [self.b12, self.b22]])
        return c + qd @ B.T

    def inverse(self, q, qd, qdd):
        """Joint torques (n, 2) N m: M(q) q'' + C(q, q') q' + B q'."""
        M = self.mass_matrix(q)
        return (M @ np.asarray(qdd, float)[..., None])[..., 0] + self.bias(q, qd)

    def forward(self, q, qd, tau):
        """Joint accelerations (n, 2) rad/s^2 from torques."""
        M = self.mass_matrix(q)
        return np.linalg.solve(M, (np.asarray(tau, float) - self.bias(q, qd))[..., None])[..., 0]

    def kinetic_energy(self, q, qd):
        M = self.mass_matrix(q)
        qd = np.asarray(qd, float)
        return 0.5 * np.einsum("ni,nij,nj->n", qd, M, qd)

    def dissipation(self, qd):
        """Power taken by the joint viscosity, q'^T B q' (W)."""
        qd = np.asarray(qd, float)
        B = np.array([[self.b11, self.b12], [self.b12, self.b22]])
        return np.einsum("ni,ij,nj->n", qd, B, qd)


@dnapgen.hookimpl
def dnapgen_register_plants(register):
    register.plant("arm2", ArmPlant)

"""The planar two-link arm plant and the hand that follows generated 2-D paths."""

import numpy as np
import pytest

from dnapgen import multidof
from dnapgen.errors import DnapgenError
from dnapgen.generate import Plan
from dnapgen.pointing import Plan2D, ring


@pytest.fixture(scope="module")
def arm():
    return multidof.make_multidof_plant("arm2")


def _lagrangian_torque(arm, q, qd, qdd, h=1e-5):
    """tau = d/dt dL/dq' - dL/dq + B q', L the kinetic energy summed from each link's
    centre-of-mass velocity and spin (no mass matrix): dL/dq' by central differences (exact
    for a quadratic), d/dt and dL/dq by central differences in q along the trajectory."""
    P = arm.params()

    def com_vel(q, qd):
        q1, q12 = q[:, 0], q[:, 0] + q[:, 1]
        w1, w12 = qd[:, 0], qd[:, 0] + qd[:, 1]
        v1 = P["r1"] * w1[:, None] * np.column_stack([-np.sin(q1), np.cos(q1)])
        v2 = (P["L1"] * w1[:, None] * np.column_stack([-np.sin(q1), np.cos(q1)])
              + P["r2"] * w12[:, None] * np.column_stack([-np.sin(q12), np.cos(q12)]))
        return v1, v2, w1, w12

    def L(q, qd):
        v1, v2, w1, w12 = com_vel(q, qd)
        return 0.5 * (P["m1"] * (v1 ** 2).sum(1) + P["m2"] * (v2 ** 2).sum(1)
                      + P["I1"] * w1 ** 2 + P["I2"] * w12 ** 2)

    def dL_dqd(q, qd):
        out = np.empty_like(qd)
        for k in range(2):
            e = np.zeros(2)
            e[k] = 1.0
            out[:, k] = (L(q, qd + e) - L(q, qd - e)) / 2.0
        return out

    ddt = (dL_dqd(q + h * qd, qd + h * qdd) - dL_dqd(q - h * qd, qd - h * qdd)) / (2 * h)
    dLdq = np.empty_like(q)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        dLdq[:, k] = (L(q + e, qd) - L(q - e, qd)) / (2 * h)
    B = np.array([[P["b11"], P["b12"]], [P["b12"], P["b22"]]])
    return ddt - dLdq + qd @ B.T


@pytest.fixture(scope="module")
def followed(arm):
    plan = Plan2D("default", ring(9, 400, 40, centre=(960, 540)), trials=2, seed=5, rate=500)
    c = plan.chunk(0, plan.n_trials)
    return plan, c, multidof.joint_trajectories(arm, plan, c)


def test_defaults_are_winters_adult(arm):
    P = arm.params()
    # Winter (2009) Table 4.1 at 70 kg, 1.75 m
    assert P["L1"] == pytest.approx(0.186 * 1.75) and P["m1"] == pytest.approx(0.028 * 70)
    assert P["m2"] == pytest.approx(0.022 * 70)
    assert P["I1"] == pytest.approx(0.028 * 70 * (0.322 * 0.186 * 1.75) ** 2)


def test_hand_reaches_the_path_exactly_and_limits_hold(arm, followed):
    plan, c, j = followed
    assert np.max(j["ik_error"]) < 1e-9
    lim = np.asarray(arm.limits)
    assert np.all(j["q"] >= lim[:, 0]) and np.all(j["q"] <= lim[:, 1])
    # the hand path is the cursor path mapped to metres
    centre, origin, A = multidof.hand_mapping(plan)
    xy = np.column_stack([c.samples["x"], c.samples["y"]])
    np.testing.assert_allclose(j["hand"], origin + (xy - centre) @ A.T, atol=1e-9)


def test_joint_rates_are_the_derivatives_of_the_angles(followed):
    plan, c, j = followed
    s = c.samples
    for tr in np.unique(s["trial"])[:4]:
        m = s["trial"] == tr
        t = s["t"][m]
        fd = np.gradient(j["q"][m], t, axis=0, edge_order=2)
        err = np.abs(fd - j["qd"][m])[5:-5]
        assert np.median(err) < 1e-3 * np.abs(j["qd"][m]).max()


def test_inverse_dynamics_matches_an_independent_lagrangian(arm, followed):
    _, _, j = followed
    tau_ref = _lagrangian_torque(arm, j["q"], j["qd"], j["qdd"])
    peak = np.abs(j["tau"]).max()
    assert np.max(np.abs(j["tau"] - tau_ref)) < 1e-6 * peak
    # and forward dynamics inverts it
    np.testing.assert_allclose(arm.forward(j["q"], j["qd"], j["tau"]), j["qdd"],
                               atol=1e-9 * np.abs(j["qdd"]).max())


def test_energy_balance_over_each_trial(arm):
    """Joint work = kinetic energy change + viscous loss, by integrating the sampled power
    (trapezoidal rule at 8 kHz) over every trial, within 1e-3 of the total work done."""
    plan = Plan2D("default", ring(9, 400, 40, centre=(960, 540)), trials=1, seed=1, rate=8000)
    c = plan.chunk(0, 5)
    j = multidof.joint_trajectories(arm, plan, c)
    w = multidof.joint_work(arm, c.samples["trial"], c.samples["t"], j)
    total = np.abs(j["tau"] * j["qd"])
    gross = np.add.reduceat(total[:-1].sum(1) * np.diff(c.samples["t"]), np.flatnonzero(
        np.r_[True, np.diff(c.samples["trial"]) != 0])[:5])
    bal = w["joint_work"].sum(1) - w["kinetic_change"] - w["viscous_loss"]
    assert np.all(np.abs(bal) <= 1e-3 * gross)
    assert np.all(w["viscous_loss"] > 0)


def test_out_of_reach_and_wrong_dof_are_clear_errors(arm):
    plan = Plan2D("default", ring(9, 400, 40), trials=1, seed=0)
    c = plan.chunk(0, 2)
    with pytest.raises(DnapgenError, match="reach|limits"):
        multidof.joint_trajectories(arm, plan, c, multidof.hand_mapping(plan, m_per_unit=0.01))
    with pytest.raises(DnapgenError, match="one degree of freedom"):
        multidof.make_multidof_plant("rotary")
    with pytest.raises(DnapgenError, match="degrees of freedom"):
        Plan("default", [(0.5, 0.1)], 1, plant="arm2", allow_plant_mismatch=True)

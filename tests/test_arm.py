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


def _trapezoid_work(arm, rate, tasks, trials, seed):
    """Each joint's work per trial by the trapezoid rule over the samples of a run at
    ``rate``, and whether each trial's last sample is at rest."""
    plan = Plan2D("default", tasks, trials=trials, seed=seed, rate=rate)
    c = plan.chunk(0, plan.n_trials)
    s = c.samples
    j = multidof.joint_trajectories(arm, plan, c)
    same = s["trial"][1:] == s["trial"][:-1]
    pw = j["tau"] * j["qd"]
    seg = np.where(same[:, None], 0.5 * (pw[1:] + pw[:-1]) * np.diff(s["t"])[:, None], 0.0)
    starts = np.flatnonzero(np.r_[True, ~same])
    last = np.r_[starts[1:], s["t"].size] - 1
    return plan, c, np.add.reduceat(seg, starts, axis=0), s["omega"][last] == 0


def test_joint_work_at_500_hz_matches_a_fine_grid_reference(arm):
    """The work each joint does per trial, from the 500 Hz output, equals an independent
    reference: the trapezoid rule on runs of the same trials at 4 and 8 kHz (the engine's
    motion does not depend on the output rate), Richardson-extrapolated (error ~6e-7 of the
    gross work). The trapezoid rule on the 500 Hz samples themselves is off by ~1e-4."""
    tasks = ring(5, 400, 40, centre=(960, 540))
    plan, c, trap500, at_rest = _trapezoid_work(arm, 500, tasks, 3, 0)
    w = multidof.joint_work(arm, plan, c)
    _, c4, t4, _ = _trapezoid_work(arm, 4000, tasks, 3, 0)
    _, c8, t8, _ = _trapezoid_work(arm, 8000, tasks, 3, 0)
    ref = (4 * t8 - t4) / 3
    gross = w["gross_work"][:, None]
    # trials whose samples end before the motion rests integrate up to their last sample,
    # which is earlier at a lower rate: only trials that end at rest compare
    assert at_rest.sum() >= 5
    err = np.abs(w["joint_work"] - ref)[at_rest] / gross[at_rest]
    assert err.max() < 1e-5
    assert (np.abs(trap500 - ref)[at_rest] / gross[at_rest]).max() > 10 * err.max()
    # the path is the motion's, not the grid's: the furthest point and the lateral blend agree
    for key in ("theta_max", "blend_start", "blend_stop"):
        np.testing.assert_allclose(c.trials[key][at_rest], c8.trials[key][at_rest], atol=1e-8)


def test_energy_balance_over_each_trial_at_500_hz(arm):
    """Joint work = kinetic energy change + viscous loss on every trial at the default
    500 Hz, within 1e-9 of the gross work; and the damping's share is its own: the same
    path through an undamped arm needs exactly the viscous loss less work."""
    plan = Plan2D("default", ring(9, 400, 40, centre=(960, 540)), trials=3, seed=1, rate=500)
    c = plan.chunk(0, plan.n_trials)
    w = multidof.joint_work(arm, plan, c)
    bal = w["joint_work"].sum(1) - w["kinetic_change"] - w["viscous_loss"]
    assert np.all(np.abs(bal) <= 1e-9 * w["gross_work"])
    assert np.all(w["viscous_loss"] > 0)
    free = multidof.make_multidof_plant("arm2", {"b11": 0.0, "b12": 0.0, "b22": 0.0})
    w0 = multidof.joint_work(free, plan, c)
    assert np.all(w0["viscous_loss"] == 0)
    np.testing.assert_allclose(w["joint_work"].sum(1) - w0["joint_work"].sum(1),
                               w["viscous_loss"], rtol=1e-9)


def test_hermite_interpolation_reproduces_a_quintic():
    """The motion between two samples is the quintic through their states: exact for a
    quintic (the minimum-jerk corrector's submovement)."""
    from dnapgen.multidof import _hermite_at
    rng = np.random.default_rng(3)
    c = rng.normal(size=6)
    f = np.polynomial.Polynomial(c)
    t0, h = 0.3, 0.002
    ends = np.array([f(t0), h * f.deriv()(t0), h * h * f.deriv(2)(t0), h * h * f.deriv(2)(t0 + h),
                     h * f.deriv()(t0 + h), f(t0 + h)])
    s = np.linspace(0, 1, 7)
    H = _hermite_at(s)
    np.testing.assert_allclose(ends @ H[0], f(t0 + h * s), rtol=1e-12)
    np.testing.assert_allclose(ends @ H[1] / h, f.deriv()(t0 + h * s), rtol=1e-9)
    np.testing.assert_allclose(ends @ H[2] / h ** 2, f.deriv(2)(t0 + h * s), rtol=1e-7)


def test_out_of_reach_and_wrong_dof_are_clear_errors(arm):
    plan = Plan2D("default", ring(9, 400, 40), trials=1, seed=0)
    c = plan.chunk(0, 2)
    with pytest.raises(DnapgenError, match="reach|limits"):
        multidof.joint_trajectories(arm, plan, c, multidof.hand_mapping(plan, m_per_unit=0.01))
    with pytest.raises(DnapgenError, match="one degree of freedom"):
        multidof.make_multidof_plant("rotary")
    with pytest.raises(DnapgenError, match="degrees of freedom"):
        Plan("default", [(0.5, 0.1)], 1, plant="arm2", allow_plant_mismatch=True)

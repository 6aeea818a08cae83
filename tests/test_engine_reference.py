"""The engine (its compiled kernels on the linear path, the numpy RK4 on the generic path)
against an independent integrator written here: classical RK4 in time with a step 50x
smaller than the engine's, plain numpy, psi by np.interp, the switch located by cubic
Hermite interpolation of the last step. Every ballistic sample of every trial is compared,
the switch time and state, and stalls; the corrective samples are the corrector's
reference and the plant's inverse of it."""

import attrs
import numpy as np
import pytest

from dnapgen import engine
from dnapgen.dnap import lookup
from dnapgen.generate import Plan
from plants import Gravity, Rotary

RATE = 500.0
H_REF = 2e-5  # s


@attrs.frozen
class Spring(Rotary):
    """Linear with stiffness (exercises the theta term of the linear kernels)."""
    k: float = 0.4
    name = "spring-ref"

    def forward(self, theta, omega, tau):
        return (tau - self.beta * omega - self.k * theta) / self.J

    def inverse(self, theta, omega, accel):
        return self.J * accel + self.beta * omega + self.k * theta


@pytest.fixture(scope="module")
def inputs():
    from benchmarks.reference import capture_inputs, select
    plan = Plan("default", trials=4, seed=21)
    d = capture_inputs(plan, 0, plan.n_trials)[0]
    rows = np.arange(0, np.asarray(d["alpha"]).size, 3)  # 12 trials over the 9 tasks
    return select(d, rows)


def reference_ballistic(plant, psi, alpha, lam, t_max=10.0):
    """(t_switch, theta_s, omega_s, stalled, grid) with grid[k] = (theta, omega) at k / RATE
    for k / RATE < t_switch, by RK4 with step H_REF; all trials at once."""
    psi = np.asarray(psi, float)
    zg = np.linspace(0.0, 1.0, psi.size)

    def acc(th, om):
        return plant.forward(th, om, lam * alpha * np.interp(np.clip(th / alpha, 0, 1), zg, psi))

    n = alpha.size
    th, om, t = np.zeros(n), np.zeros(n), 0.0
    done = np.zeros(n, bool)
    t_s, th_s, om_s, stalled = np.full(n, np.nan), np.zeros(n), np.zeros(n), np.zeros(n, bool)
    per_sample = round(1.0 / (RATE * H_REF))
    grid = [(th.copy(), om.copy())]
    step = 0
    while not done.all() and t < t_max:
        k1v, k1a = om, acc(th, om)
        k2v, k2a = om + 0.5 * H_REF * k1a, acc(th + 0.5 * H_REF * k1v, om + 0.5 * H_REF * k1a)
        k3v, k3a = om + 0.5 * H_REF * k2a, acc(th + 0.5 * H_REF * k2v, om + 0.5 * H_REF * k2a)
        k4v, k4a = om + H_REF * k3a, acc(th + H_REF * k3v, om + H_REF * k3a)
        th1 = th + H_REF / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        om1 = om + H_REF / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
        cross = ~done & (th1 >= alpha)
        stop = ~done & ~cross & (om1 <= 0) & (step > 0)
        for sel, target in ((cross, "theta"), (stop, "omega")):
            for i in np.flatnonzero(sel):
                # cubic Hermite on [t, t + h] through (theta, omega) at both ends; bisection
                lo, hi = 0.0, 1.0
                for _ in range(60):
                    s = 0.5 * (lo + hi)
                    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
                    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
                    x = h00 * th[i] + h10 * H_REF * om[i] + h01 * th1[i] + h11 * H_REF * om1[i]
                    v = ((6 * s**2 - 6 * s) * th[i] + (3 * s**2 - 4 * s + 1) * H_REF * om[i]
                         + (-6 * s**2 + 6 * s) * th1[i] + (3 * s**2 - 2 * s) * H_REF * om1[i]) / H_REF
                    past = x >= alpha[i] if target == "theta" else v <= 0
                    lo, hi = (lo, s) if past else (s, hi)
                t_s[i] = t + hi * H_REF
                th_s[i], om_s[i] = x, v
                stalled[i] = target == "omega"
        done |= cross | stop
        th, om = np.where(done, th, th1), np.where(done, om, om1)
        t += H_REF
        step += 1
        if step % per_sample == 0:
            grid.append((th.copy(), om.copy()))
    return t_s, th_s, om_s, stalled, grid


@pytest.mark.parametrize("plant", [Rotary(), Spring(), Gravity()], ids=["linear", "spring", "generic"])
def test_engine_equals_an_independent_rk4(inputs, plant):
    psi = np.asarray(inputs["psi"], float)
    alpha = np.asarray(inputs["alpha"], float)
    lam = np.asarray(inputs["lam"], float)
    # two more trials that stall: too little drive to reach alpha (the profile's lam sit just
    # above the stall threshold; a fraction of the smallest is below it)
    alpha = np.r_[alpha, 0.4, 0.8]
    lam = np.r_[lam, 0.5 * lam.min(), 0.3 * lam.min()]
    n = alpha.size
    run = dict(inputs, plant=plant, alpha=alpha, lam=lam, D=np.r_[inputs["D"], 0.5, 0.9],
               W=np.r_[inputs["W"], 0.1, 0.1],
               uniforms=np.r_[inputs["uniforms"], inputs["uniforms"][:2]])
    tr, sa = engine.simulate(**run)
    t_s, th_s, om_s, stalled, grid = reference_ballistic(plant, psi, alpha, lam)

    assert stalled[-2:].all() and np.sum(~stalled) >= 4  # stalls and switches, both seen
    assert np.array_equal(tr["status"] == 2, stalled)
    # the engine's accuracy (benchmarks/bench_engine.py: ~1e-7 of alpha) is the bound; the
    # reference itself is ~1e-10 s and ~1e-8 alpha from its own half-step solution
    assert np.max(np.abs(tr["t_ballistic"] - t_s)) <= 3e-7
    off = np.r_[0, np.cumsum(tr["n_samples"])]
    for i in range(n):
        s = slice(off[i], off[i + 1])
        t, th, om, acc, tau, ph = (sa[k][s] for k in ("t", "theta", "omega", "accel",
                                                      "torque", "phase"))
        nb = int(np.sum(ph == engine.PHASE_BALLISTIC)) - 1  # grid samples before the switch
        ref_th = np.array([g[0][i] for g in grid[:nb]])
        ref_om = np.array([g[1][i] for g in grid[:nb]])
        assert np.array_equal(t[:nb], np.arange(nb) / RATE)
        assert np.max(np.abs(th[:nb] - ref_th)) <= 5e-7 * alpha[i], i
        # grid samples between zeta nodes are interpolated (quintic Hermite): omega ~1e-5
        assert np.max(np.abs(om[:nb] - ref_om)) <= 5e-5 * alpha[i], i
        # the switch sample: exact time, theta = alpha (or the stall point), the reference's
        # velocity
        assert t[nb] == tr["t_ballistic"][i] and ph[nb] == engine.PHASE_BALLISTIC
        assert abs(th[nb] - th_s[i]) <= 1e-9 * alpha[i] and abs(om[nb] - om_s[i]) <= 5e-7 * alpha[i]
        if not stalled[i]:
            assert th[nb] == alpha[i]
        # ballistic torque is the scaled DNAP; acceleration is the plant's response to it
        drive = lam[i] * alpha[i] * lookup(psi, th[:nb + 1] / alpha[i])
        np.testing.assert_allclose(tau[:nb + 1], drive, rtol=1e-12, atol=1e-12 * np.max(np.abs(drive)))
        np.testing.assert_allclose(acc[:nb + 1], plant.forward(th[:nb + 1], om[:nb + 1], drive),
                                   rtol=1e-12, atol=1e-12 * np.max(np.abs(acc)))
    # corrective samples: the corrector's reference, actuated by the plant's inverse of it
    corr = inputs["corrector"]
    acc_s = plant.forward(tr["theta_ballistic"], tr["omega_ballistic"],
                          lam * alpha * lookup(psi, tr["theta_ballistic"] / alpha))
    plan = corr.plan(t_switch=tr["t_ballistic"], theta=tr["theta_ballistic"],
                     omega=tr["omega_ballistic"], accel=acc_s, D=run["D"], W=run["W"],
                     uniforms=run["uniforms"], plant=plant, t_max=10.0)
    c = sa["phase"] == engine.PHASE_CORRECTIVE
    rows = sa["trial_local"][c]
    th, om, ac = corr.reference(plan, rows, sa["t"][c])
    assert np.array_equal(sa["theta"][c], th) and np.array_equal(sa["omega"][c], om)
    assert np.array_equal(sa["accel"][c], ac)
    np.testing.assert_allclose(sa["torque"][c], plant.inverse(th, om, ac), rtol=1e-12,
                               atol=1e-12 * np.max(np.abs(sa["torque"][c])))
    assert np.array_equal(tr["mt"], np.maximum(np.minimum(corr.end_time(plan), 10.0),
                                               tr["t_ballistic"]))

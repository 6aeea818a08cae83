"""The integrated corrective path: a feedback law of the delayed observed state, integrated
with the plant by the engine, against an independent integrator (scipy DOP853, method of
steps for the delay)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import dnapgen
from dnapgen import engine
from dnapgen.generate import Plan
from tests.plants import Gravity, Rotary


class PD:
    """tau = kp (D - theta_obs) - kd omega_obs, the state observed ``delay`` s earlier."""

    name = "pd"
    closed_form = False
    n_uniforms = 1

    def __init__(self, kp=1.5, kd=0.25, delay=0.06, T=1.0):
        self.kp, self.kd, self.delay, self.T = kp, kd, delay, T

    def plan(self, *, t_switch, theta, omega, accel, D, W, uniforms, plant=None, t_max=np.inf):
        return {"D": np.asarray(D, float), "end": t_switch + self.T}

    def end_time(self, plan):
        return plan["end"]

    def reference(self, plan, trial, t):
        raise AssertionError("a feedback corrector has no reference")

    def torque(self, plan, trial, t, theta, omega):
        return self.kp * (plan["D"][trial] - theta) - self.kd * omega

    def settings(self):
        return {}


def _inputs(plant, n=24):
    plan = Plan("default", tasks=[(0.5, 0.1), (1.0, 0.05)], trials=n // 2, seed=4)
    from benchmarks.reference import capture_inputs
    inp = capture_inputs(plan, 0, plan.n_trials)[0]
    if plant is not None:
        inp["plant"] = plant
    return inp


def _dde_reference(plant, law, D, ts, th0, om0, delay, t_end, t_eval):
    """Method of steps: on [ts + k d, ts + (k + 1) d] the delayed state is known (the
    previous piece's dense output; before ts the switch state)."""
    pieces = []

    def observed(t):
        tq = t - delay
        if tq <= ts:
            return th0, om0
        for (a, b, sol) in pieces:
            if a <= tq <= b:
                y = sol(tq)
                return y[0], y[1]
        raise AssertionError("history not yet available")

    y0 = [th0, om0]
    a = ts
    while a < t_end:
        b = min(a + delay, t_end)

        def rhs(t, y):
            tho, omo = observed(t)
            tau = law(D, tho, omo)
            return [y[1], float(plant.forward(np.array(y[0]), np.array(y[1]), np.array(tau)))]

        sol = solve_ivp(rhs, (a, b), y0, method="DOP853", rtol=1e-12, atol=1e-13,
                        dense_output=True)
        pieces.append((a, b, sol.sol))
        y0 = list(sol.y[:, -1])
        a = b
    out = []
    for t in t_eval:
        for (a, b, sol) in pieces:
            if a <= t <= b:
                out.append(sol(t))
                break
    return np.array(out)


@pytest.mark.parametrize("plant", [None, Gravity()], ids=["linear", "gravity"])
def test_pd_with_delay_matches_an_independent_integrator(plant):
    inp = _inputs(plant)
    corr = PD()
    inp["corrector"] = corr
    tr, sa = engine.simulate(**inp)
    pl = inp["plant"]
    checked = 0
    for i in (0, 5, 13, 20):
        rows = sa["trial_local"] == i
        ph = sa["phase"][rows]
        t = sa["t"][rows][ph == 1]
        th = sa["theta"][rows][ph == 1]
        om = sa["omega"][rows][ph == 1]
        ts, th0, om0 = tr["t_ballistic"][i], tr["theta_ballistic"][i], tr["omega_ballistic"][i]
        ref = _dde_reference(pl, lambda D, a, b: corr.kp * (D - a) - corr.kd * b,
                             inp["D"][i], ts, th0, om0, corr.delay, t[-1] + 1e-12, t)
        D = inp["D"][i]
        assert np.max(np.abs(th - ref[:, 0])) <= 1e-7 * D
        assert np.max(np.abs(om - ref[:, 1])) <= 1e-6 * D
        checked += t.size
    assert checked > 1000
    # the torque obeys the plant equation on every corrective sample
    c = sa["phase"] == 1
    resid = pl.inverse(sa["theta"][c], sa["omega"][c], sa["accel"][c]) - sa["torque"][c]
    assert np.max(np.abs(resid)) <= 1e-9 * np.max(np.abs(sa["torque"]))


def test_pd_without_delay_and_chunk_invariance():
    inp = _inputs(Rotary(), n=12)
    inp["corrector"] = PD(delay=0.0)
    tr, sa = engine.simulate(**inp)
    half = {k: (v[:6] if isinstance(v, np.ndarray) and v.shape[:1] == (12,) else v)
            for k, v in inp.items()}
    tr2, sa2 = engine.simulate(**half)
    n6 = int(tr["n_samples"][:6].sum())
    assert np.array_equal(sa["theta"][:n6], sa2["theta"])
    # no delay: an ordinary ODE, against DOP853
    pl, corr = inp["plant"], inp["corrector"]
    i = 3
    rows = (sa["trial_local"] == i) & (sa["phase"] == 1)
    t = sa["t"][rows]
    D = inp["D"][i]
    sol = solve_ivp(lambda _t, y: [y[1], float(pl.forward(np.array(y[0]), np.array(y[1]),
                                                          np.array(corr.kp * (D - y[0]) - corr.kd * y[1])))],
                    (tr["t_ballistic"][i], t[-1]), [tr["theta_ballistic"][i], tr["omega_ballistic"][i]],
                    method="DOP853", rtol=1e-12, atol=1e-13, t_eval=t)
    assert np.max(np.abs(sa["theta"][rows] - sol.y[0])) <= 1e-8 * D


def test_a_delay_shorter_than_a_sample_is_refused():
    inp = _inputs(None, n=4)
    inp["corrector"] = PD(delay=0.001)
    with pytest.raises(dnapgen.DnapgenError, match="delay must be 0 or at least"):
        engine.simulate(**inp)

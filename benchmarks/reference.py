"""Per-trial reference for the engine: ``scipy.integrate.solve_ivp`` one trial at a time.

This is the paper's own approach (an ODE solver per trial; every derivative call looks up
the torque from the current displacement), written as plainly as possible so that it can
serve as ground truth:

- ballistic phase: ``solve_ivp`` (DOP853, ``rtol=1e-12``, ``atol=1e-14 * alpha``) on
  ``theta' = omega, omega' = plant.forward(theta, omega, lam * alpha * psi(theta / alpha))``
  from rest, with the same linear table lookup as the engine (:func:`dnapgen.dnap.lookup`),
  a terminal event at ``theta = alpha`` (and one at ``omega = 0``: a stall), dense output for
  the grid samples ``k / rate`` before the switch;
- corrective phase: the same corrector (plan from the state at the switch, closed-form
  reference, torque by ``plant.inverse``), one trial at a time.

Samples are laid out exactly as :func:`dnapgen.engine.simulate` lays them out (grid points
strictly before the switch, the switch, grid points in ``(t_switch, t_end]`` and one more at
rest when the movement ends between grid points), so the two can
be compared sample by sample. Run by hand; never a timed test.
"""

from __future__ import annotations

import math
from unittest import mock

import numpy as np
from scipy.integrate import solve_ivp

from dnapgen.dnap import lookup

RTOL = 1e-12
ATOL_REL = 1e-14  # times alpha


def ballistic_trial(plant, psi, alpha, lam, *, t_max=10.0, rtol=RTOL, atol_rel=ATOL_REL,
                    method="DOP853"):
    """One trial's ballistic phase; returns (solution, t_switch, theta_s, omega_s, stalled,
    timeout)."""
    alpha = float(alpha)
    lam = float(lam)

    def rhs(t, y):
        th, om = y
        tau = lam * alpha * lookup(psi, th / alpha)
        return (om, plant.forward(th, om, tau))

    def reach(t, y):
        return y[0] - alpha
    reach.terminal = True
    reach.direction = 1

    def stall(t, y):
        return y[1] if t > 0 else 1.0
    stall.terminal = True
    stall.direction = -1

    sol = solve_ivp(rhs, (0.0, t_max), [0.0, 0.0], method=method, rtol=rtol,
                    atol=atol_rel * alpha, events=(reach, stall), dense_output=True)
    if sol.t_events[0].size:
        ts = float(sol.t_events[0][0])
        return sol, ts, alpha, float(sol.y_events[0][0][1]), False, False
    if sol.t_events[1].size:
        ts = float(sol.t_events[1][0])
        return sol, ts, float(sol.y_events[1][0][0]), 0.0, True, False
    return sol, float(sol.t[-1]), float(sol.y[0, -1]), float(sol.y[1, -1]), False, True


def simulate_trial(*, plant, psi, corrector, D, W, alpha, lam, uniforms, rate=500.0,
                   t_max=10.0):
    """One trial, both phases; returns (trial dict, samples dict) like ``engine.simulate``
    for a batch of one."""
    sol, ts, ths, oms, stalled, timeout = ballistic_trial(plant, psi, alpha, lam, t_max=t_max)
    a1 = np.array([alpha], float)
    l1 = np.array([lam], float)
    th1 = np.array([ths])
    om1 = np.array([oms])
    tau_s = l1 * a1 * lookup(psi, th1 / a1)
    acc_s = plant.forward(th1, om1, tau_s)
    plan = corrector.plan(t_switch=np.array([ts]), theta=th1, omega=om1, accel=acc_s,
                          D=np.array([D], float), W=np.array([W], float),
                          uniforms=np.atleast_2d(uniforms), plant=plant, t_max=t_max)
    t_end = min(float(corrector.end_time(plan)[0]), t_max)
    t_end = ts if timeout else max(t_end, ts)
    nb = max(1, math.floor(ts * rate) + 1)
    if (nb - 1) / rate >= ts:
        nb -= 1
    nb = max(nb, 1)
    if timeout or t_end >= t_max:  # cut by the guard: the last grid point <= t_end
        ne = math.floor(t_end * rate + 1e-9) + 1
    else:  # the first grid point at or after t_end, so the last sample shows the end state
        k = math.ceil(t_end * rate)
        if k > 0 and (k - 1) / rate >= t_end:
            k -= 1
        if k / rate < t_end:
            k += 1
        ne = k + 1
    tb = np.arange(nb) / rate
    yb = sol.sol(tb) if tb.size else np.zeros((2, 0))
    yb[:, 0] = 0.0  # exactly at rest at t = 0
    tc = np.arange(nb, max(ne, nb)) / rate
    if tc.size:
        rt, ro, ra = corrector.reference(plan, np.zeros(tc.size, np.int64), tc)
    else:
        rt = ro = ra = np.zeros(0)
    t = np.concatenate([tb, [ts], tc])
    theta = np.concatenate([yb[0], [ths], rt])
    omega = np.concatenate([yb[1], [oms], ro])
    nbs = nb + 1
    tau = np.empty(t.size)
    accel = np.empty(t.size)
    tau[:nbs] = lam * alpha * lookup(psi, theta[:nbs] / alpha)
    accel[:nbs] = plant.forward(theta[:nbs], omega[:nbs], tau[:nbs])
    accel[nbs:] = ra
    tau[nbs:] = plant.inverse(rt, ro, ra)
    phase = np.zeros(t.size, np.int8)
    phase[nbs:] = 1
    trial = dict(t_ballistic=ts, theta_ballistic=ths, omega_ballistic=oms, mt=t_end,
                 stalled=stalled, timeout=timeout, n_samples=t.size, nfev=sol.nfev)
    samples = dict(t=t, theta=theta, omega=omega, accel=accel, torque=tau, phase=phase)
    return trial, samples


def capture_inputs(plan, start, stop):
    """The exact ``engine.simulate`` keyword arguments that ``plan.chunk(start, stop)`` uses
    (one dict per subject part), without depending on how generate.py builds them."""
    import importlib

    gen = importlib.import_module("dnapgen.generate")  # the module (the package re-exports
    # a function of the same name)

    calls = []
    real = gen.simulate

    def spy(**kw):
        calls.append(kw)
        return real(**kw)

    with mock.patch.object(gen, "simulate", spy):
        plan.chunk(start, stop)
    return calls


def select(inputs, rows):
    """The engine inputs restricted to trial rows ``rows`` (per-trial arrays only)."""
    rows = np.asarray(rows)
    out = dict(inputs)
    for k in ("D", "W", "alpha", "lam", "uniforms"):
        out[k] = np.asarray(inputs[k])[rows]
    return out


def simulate_reference(inputs, rows=None):
    """Run the per-trial reference on ``rows`` of one ``capture_inputs`` dict; a list of
    (trial, samples) pairs."""
    n = np.asarray(inputs["alpha"]).size
    rows = range(n) if rows is None else rows
    out = []
    for i in rows:
        out.append(simulate_trial(plant=inputs["plant"], psi=inputs["psi"],
                                  corrector=inputs["corrector"], D=inputs["D"][i],
                                  W=inputs["W"][i], alpha=inputs["alpha"][i],
                                  lam=inputs["lam"][i], uniforms=inputs["uniforms"][i],
                                  rate=inputs.get("rate", 500.0),
                                  t_max=inputs.get("t_max", 10.0)))
    return out

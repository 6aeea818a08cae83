"""The corrective phase of a feedback-law corrector (``closed_form = False``): the law of
the delayed observed state, integrated with the plant."""

from __future__ import annotations

import math

import numpy as np

from ..errors import DnapgenError
from .grid import substeps
from .kernels import rk4_step


class History:
    """The corrective-phase states of every trial on its step grid (step 0 at the switch
    ``ts``, step 1 at the first output grid point ``g``, then every ``h``), read back at any
    earlier time by cubic Hermite interpolation (theta from theta and omega, omega from omega
    and accel: fourth order, like the RK4 that wrote them). Before the switch the observed
    state is the switch state (the history is held)."""

    def __init__(self, steps, ts, g, h, th0, om0):
        n = ts.size
        self.TH = np.zeros((steps + 1, n))
        self.OM = np.zeros((steps + 1, n))
        self.AC = np.zeros((steps + 1, n))
        self.TH[0], self.OM[0] = th0, om0
        self.ts, self.g, self.h = ts, g, h
        self.cols = np.arange(n)

    def time(self, j):
        return self.ts if j == 0 else self.g + (j - 1) * self.h

    def at(self, tq, last):
        """(theta, omega) at times ``tq`` (shape (..., n)) from the complete nodes 0..last
        (a later time is read at node ``last``)."""
        ts, g, h = self.ts, self.g, self.h
        tq = np.maximum(tq, ts)
        first = tq < g
        x = np.where(first, 0.0, 1.0 + (tq - g) / h)
        upto = max(last, 0)
        j0 = np.minimum(np.floor(x).astype(np.int64), max(upto - 1, 0))
        t0 = np.where(j0 == 0, ts, g + (j0 - 1) * h)
        t1 = g + j0 * h
        dt = t1 - t0
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(dt > 0, (tq - t0) / dt, 0.0)
        j1 = np.minimum(j0 + 1, upto)
        u = np.where(j1 == j0, 0.0, np.clip(u, 0.0, 1.0))
        c = np.broadcast_to(self.cols, tq.shape)
        h00 = (1 + 2 * u) * (1 - u) ** 2
        h10 = u * (1 - u) ** 2
        h01 = u * u * (3 - 2 * u)
        h11 = u * u * (u - 1)
        th = (h00 * self.TH[j0, c] + h10 * dt * self.OM[j0, c] + h01 * self.TH[j1, c]
              + h11 * dt * self.OM[j1, c])
        om = (h00 * self.OM[j0, c] + h10 * dt * self.AC[j0, c] + h01 * self.OM[j1, c]
              + h11 * dt * self.AC[j1, c])
        return th, om


def feedback_path(plant, corrector, plan, ts, ths, oms, nb, nc, rate):
    """The corrective phase of a feedback-law corrector (``closed_form = False``),
    integrated with the plant: classical RK4 in time (:func:`kernels.rk4_step`), vectorised over trials, a first step
    from the switch to the first output grid point, then ``substeps(rate)`` steps per output
    sample. The torque is ``corrector.torque(plan, trial, t, theta_obs, omega_obs)``, the law
    of the state observed ``corrector.delay`` s earlier (0: the current state; otherwise at
    least one step), read from the integrated history (:class:`History`). Returns the packed
    corrective samples (theta, omega, accel, torque), trial by trial, ``nc`` per trial."""
    n = ts.size
    m = substeps(rate)
    h = 1.0 / (rate * m)
    delay = float(getattr(corrector, "delay", 0.0))
    if not (math.isfinite(delay) and (delay == 0.0 or delay >= 1.0 / rate + h)):
        raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: delay must be 0 or "
                           f"at least {1.0 / rate + h:g} s (one sample and one step at "
                           f"{rate:g} Hz), got {delay}")
    nmax = int(nc.max()) if n else 0
    if nmax == 0:
        e = np.empty(0)
        return e, e, e, e
    g = nb / rate
    steps = 1 + (nmax - 1) * m
    hist = History(steps, ts, g, h, ths, oms)
    rows = np.arange(n)
    law = corrector.torque

    def accel(j, t, th, om):  # the plant's acceleration under the law at step j
        if delay == 0.0:
            tho, omo = th, om
        else:
            tho, omo = hist.at(t - delay, j - 1)
        tq = np.asarray(law(plan, rows, t, tho, omo), float)
        return np.asarray(plant.forward(th, om, tq), float)

    th, om = ths.copy(), oms.copy()
    for j in range(steps):
        dt = (g - ts) if j == 0 else h
        th, om, hist.AC[j] = rk4_step(accel, j, hist.time(j), th, om, dt)
        hist.TH[j + 1], hist.OM[j + 1] = th, om
    hist.AC[steps] = accel(steps, hist.time(steps), th, om)
    # output grid point q (q < nc) of every trial is step 1 + q m
    q = np.arange(nmax)
    step_of = 1 + q * m
    keep = (q[None, :] < nc[:, None])  # trial-major
    r_ = np.broadcast_to(rows[:, None], keep.shape)[keep]
    jj = np.broadcast_to(step_of[None, :], keep.shape)[keep]
    t_out = g[r_] + (jj - 1) * h
    th_out = hist.TH[jj, r_]
    om_out = hist.OM[jj, r_]
    if delay == 0.0:
        tho, omo = th_out, om_out
    else:
        a, b = hist.at(g[None, :] + (step_of[:, None] - 1) * h - delay, steps)
        tho, omo = a.T[keep], b.T[keep]
    tq_out = np.asarray(law(plan, r_, t_out, tho, omo), float)
    ac_out = np.asarray(plant.forward(th_out, om_out, tq_out), float)
    return th_out, om_out, ac_out, tq_out

"""The ballistic phase in time, vectorised over trials with numpy: the path of generic
plants (any ``plant.forward``), and the reference the compiled time-domain kernel
(:func:`kernels.k_tlin`) follows operation for operation.

Classical RK4 with a fixed step ``h = 1 / (rate * m)``, one table segment at a time: the
step that reaches the next table point is re-taken with a Newton-refined length so that it
ends on it (no step straddles a kink of psi), and the same refinement lands the switch on
``theta = alpha`` or on ``omega = 0`` (a stall); a step that would pass ``t_max`` ends on it.
"""

from __future__ import annotations

import numpy as np

from .grid import substeps
from .kernels import rk4_step
from .sources import Samples


def _autonomous(acc, t, th, om):
    return acc(th, om)


def rk4(acc, th, om, h):
    """One RK4 step (:func:`kernels.rk4_step`) of ``omega' = acc(theta, omega)``."""
    th1, om1, _ = rk4_step(_autonomous, acc, 0.0, th, om, h)
    return th1, om1


def refine(acc, target, th, om, th1, om1, crossed, h, iters=6):
    """Length ``s`` in (0, h] of the RK4 step from (th, om) that ends on theta = target
    (crossed) or omega = 0 (stall); Newton on the step length, vectorised, at most
    ``iters`` iterations. It stops early once an iteration leaves every ``s`` unchanged: the
    iteration is a function of ``s`` alone, so the remaining ones would repeat it bit for
    bit (the compiled kernel, which always runs ``iters``, gives the same lengths)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s_cross = h * (target - th) / (th1 - th)
        s_stall = h * om / (om - om1)
    s = np.where(crossed, s_cross, s_stall)
    # NaN -> h; +-inf are clipped to h and 0 as nan_to_num's largest floats would be
    s = np.clip(np.where(np.isnan(s), h, s), 0.0, h)
    for _ in range(iters):
        ths, oms = rk4(acc, th, om, s)
        accs = acc(ths, oms)
        g = np.where(crossed, ths - target, oms)
        dg = np.where(crossed, oms, accs)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(dg != 0, g / dg, 0.0)
        s_next = np.clip(s - np.where(np.isnan(step), 0.0, step), 0.0, h)
        if np.array_equal(s_next, s):  # a fixed point: the remaining iterations repeat it
            break
        s = s_next
    ths, oms = rk4(acc, th, om, s)
    ths = np.where(crossed, target, ths)  # exact on the crossing (residual ~1e-15)
    oms = np.where(crossed, oms, 0.0)
    return ths, oms, s


def tdomain(make_acc, target, th0, om0, t0, rate, m, t_max, samples, labels=None):
    """RK4 in time for the trials of a batch, each from its own state (th0, om0) at its own
    time t0, until theta >= target (per trial), omega <= 0 (stall) or t_max.

    ``make_acc(sel)`` returns ``acc(theta, omega)`` for batch rows ``sel``. Steps end on the
    multiples of ``h``; the state at every multiple of ``m h`` (an output sample) after t0
    is appended to ``samples`` as (rows, k, theta, omega). Returns (t_end, theta_end,
    omega_end, stalled, timeout) per row. ``labels`` (default: the rows themselves) names
    the rows in ``samples``.
    """
    out = []
    res = _tdomain_(make_acc, target, th0, om0, t0, rate, m, t_max, out)
    if labels is None:
        samples.extend(out)
    else:
        samples.extend((labels[r], k, a, b) for r, k, a, b in out)
    return res


def _tdomain_(make_acc, target, th0, om0, t0, rate, m, t_max, samples):
    n = th0.size
    h = 1.0 / (rate * m)
    t_end = np.zeros(n)
    th_end = np.zeros(n)
    om_end = np.zeros(n)
    stalled = np.zeros(n, bool)
    timeout = np.zeros(n, bool)
    if n == 0:
        return t_end, th_end, om_end, stalled, timeout
    # first step: from t0 to the next multiple of h (a full step when t0 is one)
    k = np.floor(t0 / h).astype(np.int64) + 1
    hs = k * h - t0
    # a grid point within rounding of t0 that the caller's samples (k / rate < t0) miss
    k0 = k - 1
    at0 = (t0 > 0) & (k0 % m == 0) & ((k0 // m) / rate >= t0)
    if at0.any():
        r = np.flatnonzero(at0)
        samples.append((r, k0[r] // m, np.asarray(th0, float)[r], np.asarray(om0, float)[r]))
    idx = np.arange(n)
    th, om, tg = np.asarray(th0, float), np.asarray(om0, float), np.asarray(target, float)
    tprev = np.asarray(t0, float)
    late0 = tprev >= t_max  # already at the duration guard
    if late0.any():
        g = np.flatnonzero(late0)
        timeout[g] = True
        t_end[g] = tprev[g]
        th_end[g] = th[g]
        om_end[g] = om[g]
        keep = np.flatnonzero(~late0)
        idx, th, om, tg, k, hs, tprev = (x[keep] for x in (idx, th, om, tg, k, hs, tprev))
    acc = make_acc(idx)
    first = True
    fin = []  # (rows, t at step start, state before, state after, step length, crossed, k)
    while idx.size:
        # steps end on k h; the one that would pass the guard t_max ends on t_max instead
        if not first:
            tprev = (k - 1) * h
        beyond = k * h > t_max
        if beyond.any():
            hs = np.where(beyond, t_max - tprev, hs)
        th1, om1 = rk4(acc, th, om, hs)
        crossed = th1 >= tg
        stall = ~crossed & (om1 <= 0.0)
        over = ~crossed & ~stall & beyond
        done = crossed | stall | over
        if done.any():
            dd = np.flatnonzero(crossed | stall)
            if dd.size:
                hd = hs[dd] if np.ndim(hs) else np.full(dd.size, h)
                fin.append((idx[dd], tprev[dd], th[dd], om[dd], th1[dd], om1[dd], hd,
                            crossed[dd], k[dd]))
            do = np.flatnonzero(over)
            if do.size:
                g = idx[do]
                timeout[g] = True
                t_end[g] = t_max
                th_end[g] = th1[do]
                om_end[g] = om1[do]
            keep = np.flatnonzero(~done)
            idx, th1, om1, tg, k = idx[keep], th1[keep], om1[keep], tg[keep], k[keep]
            beyond = beyond[keep]
            if np.ndim(hs):
                hs = hs[keep]
            acc = make_acc(idx)
        th, om = th1, om1
        rec = (k % m == 0) & ~beyond
        if rec.all():
            samples.append((idx, k // m, th, om))
        elif rec.any():
            r = np.flatnonzero(rec)
            samples.append((idx[r], k[r] // m, th[r], om[r]))
        k = k + 1
        first = False
        hs = h
    if fin:  # the crossing / stalling steps, re-taken with refined lengths, all at once
        g, tp, a, b, a1, b1, hd, cr, kc = (np.concatenate(x) for x in zip(*fin))
        ths, oms, s = refine(make_acc(g), np.asarray(target, float)[g], a, b, a1, b1, cr, hd)
        te = tp + s
        t_end[g] = te
        th_end[g] = ths
        om_end[g] = oms
        stalled[g] = ~cr
        # a grid point at the end of the crossing step that is still before t_end (the
        # crossing fell on the step end within rounding): the end state is its sample
        late = (kc % m == 0) & ((kc // m) / rate < te) & (kc * h <= t_max)
        if late.any():
            r = np.flatnonzero(late)
            samples.append((g[r], kc[r] // m, ths[r], oms[r]))
    return t_end, th_end, om_end, stalled, timeout


def segments(make_acc, scale, L, th0, om0, t0, rate, m, t_max, samples):
    """:func:`tdomain` one table segment at a time, so that no RK4 step straddles a kink
    of psi: each pass integrates every row from its state to the next table point
    ``scale * (k + 1) / L`` (a refined step lands on it), with the segment's own linear
    psi (``make_acc(sel, kseg)``), until theta = scale (the switch), a stall or t_max.
    Returns (t_end, theta_end, omega_end, stalled, timeout)."""
    n = th0.size
    t_end = np.zeros(n)
    th_end = np.zeros(n)
    om_end = np.zeros(n)
    stalled = np.zeros(n, bool)
    timeout = np.zeros(n, bool)
    rows = np.arange(n)
    th, om, t = np.asarray(th0, float), np.asarray(om0, float), np.asarray(t0, float)
    kseg = np.clip(np.floor(th / scale * L + 1e-9).astype(np.int64), 0, L - 1)
    sc = scale
    while rows.size:
        target = sc * ((kseg + 1) / L)
        last = kseg == L - 1
        target[last] = sc[last]
        ks = kseg
        te, ze, ve, st, to = tdomain(lambda sel: make_acc(rows[sel], ks[sel]), target, th, om,
                                      t, rate, m, t_max, samples, rows)
        fin = st | to | last
        g = rows[fin]
        t_end[g] = te[fin]
        th_end[g] = ze[fin]
        om_end[g] = ve[fin]
        stalled[g] = st[fin]
        timeout[g] = to[fin]
        keep = ~fin
        rows, th, om, t = rows[keep], ze[keep], ve[keep], te[keep]
        kseg, sc = kseg[keep] + 1, sc[keep]
    return t_end, th_end, om_end, stalled, timeout


def generic_ballistic(plant, psi, alpha, lam, rate, t_max):
    """Ballistic phase of a generic plant: (t_switch, theta_s, omega_s, stalled, timeout,
    sources of the grid samples)."""
    m = substeps(rate)
    dpsi = np.diff(psi)
    L = psi.size - 1

    def make_acc(sel, kseg):  # psi linear on segment kseg (extrapolated past its ends)
        a_, la = alpha[sel], lam[sel] * alpha[sel]
        p0, sl = psi[kseg] - kseg * dpsi[kseg], dpsi[kseg] * L

        def acc(th, om):
            return plant.forward(th, om, la * (p0 + sl * (th / a_)))
        return acc

    src = []
    zeros = np.zeros(alpha.size)
    ts, ths, oms, st, to = segments(make_acc, alpha, L, zeros, zeros, zeros, rate, m, t_max,
                                    src)
    sources = [Samples(*(np.concatenate(x) for x in zip(*src)))] if src else []
    return ts, ths, oms, st, to, sources

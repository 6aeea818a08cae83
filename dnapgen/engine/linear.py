"""The ballistic phase of linear plants (``plant.linear = True``, ``forward`` affine in
(theta, omega, tau) with no offset, checked by probing).

The normalized dynamics ``zeta'' = f(zeta, zeta', lam psi(zeta))`` do not depend on alpha,
so each trial is integrated once in ``zeta`` and scaled by alpha: the first table segment in
time (:func:`kernels.k_tlin`), then RK4 with ``zeta`` as the independent variable on a node
grid aligned with the table points (:func:`kernels.k_zeta`; state ``e = zeta'^2`` and ``t``),
and slow trials back in time from their last good node.
"""

from __future__ import annotations

import math

import numpy as np

from ..dnap import lookup
from .grid import DT_NODE_MAX, DZ_MAX, DZ_START, H_SLOW, ZETA_START, substeps
from .kernels import k_tlin, k_zeta, kernel
from .sources import NodeSamples, Samples


def linear_coefficients(plant):
    """(c_theta, c_omega, c_tau) with ``plant.forward(th, om, tau) == c_theta th + c_omega om
    + c_tau tau``, or None when the plant is not declared linear or does not behave so."""
    if not getattr(plant, "linear", False):
        return None
    try:
        pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
                        [0.37, -1.3, 2.9], [-2.1, 0.6, -0.45]])
        a = np.asarray(plant.forward(pts[:, 0], pts[:, 1], pts[:, 2]), float)
    except Exception:
        return None
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        return None
    c = a[1:4] - a[0]
    scale = np.abs(c).max()
    if not scale > 0 or abs(a[0]) > 1e-12 * scale:
        return None
    pred = pts[4:] @ c
    if np.any(np.abs(pred - a[4:]) > 1e-10 * scale * (1 + np.abs(pts[4:]).sum(1))):
        return None
    if not c[2] > 0:
        return None
    return float(c[0]), float(c[1]), float(c[2])


def zeta_nodes(L: int) -> np.ndarray:
    """The zeta grid of the linear path: every table point from 1/L to 1, each segment cut
    into equal steps of at most DZ_MAX (DZ_START below ZETA_START)."""
    zs = [np.array([1.0 / L])]
    for k in range(1, L):
        z0 = k / L
        dz = DZ_START if z0 < ZETA_START - 1e-12 else DZ_MAX
        s = max(1, math.ceil((1.0 / L) / dz - 1e-9))
        zs.append(z0 + np.arange(1, s + 1) / (L * s))
    z = np.concatenate(zs)
    z[-1] = 1.0
    return z


def linear_ballistic(coef, psi, alpha, lam, rate, t_max):
    """Ballistic phase of a linear plant, integrated normalized (alpha = 1) and scaled by
    alpha; returns (t_switch, theta_s, omega_s, stalled, timeout, sources)."""
    c_th, c_om, c_tau = coef
    L = psi.size - 1
    n = lam.size
    g = c_tau * lam  # zeta'' = c_th zeta + c_om zeta' + g psi(zeta)
    m = substeps(rate)
    dpsi = np.diff(psi)

    # 1. first table segment, in time, from rest
    za = 1.0 / L
    zeros = np.zeros(n)
    t_sw, z_sw, v_sw = np.empty(n), np.empty(n), np.empty(n)
    stalled, timeout = np.empty(n, bool), np.empty(n, bool)
    with np.errstate(divide="ignore", invalid="ignore"):  # samples: ~ the time to za at g psi(0)
        est = np.sqrt(2.0 * za / (g * psi[0])) * rate + 2.0
    cap = int(np.minimum(np.nan_to_num(est, nan=0.0, posinf=0.0), t_max * rate + 2).sum()) + 64
    r, kk, zz, vv = kernel(k_tlin)(g, float(c_th), float(c_om), psi, dpsi, zeros, zeros,
                                     zeros, np.zeros(n, np.int64), True, za, float(rate), m,
                                     float(t_max), t_sw, z_sw, v_sw, stalled, timeout, cap)
    sources = [Samples(r, kk, zz, vv, scale=alpha)] if r.size else []
    go = np.flatnonzero(~stalled & ~timeout)
    if go.size:
        _zeta_grid(go, g, c_th, c_om, psi, L, rate, t_max, t_sw, z_sw, v_sw, stalled, timeout,
                   sources, alpha)
    return t_sw, alpha * z_sw, alpha * v_sw, stalled, timeout, sources


def _zeta_grid(go, g, c_th, c_om, psi, L, rate, t_max, t_sw, z_sw, v_sw, stalled, timeout,
               sources, alpha):
    """From zeta = 1/L to 1 on the zeta nodes (rows ``go``); updates the switch arrays."""
    zs = zeta_nodes(L)
    ps = lookup(psi, zs)
    pm = lookup(psi, 0.5 * (zs[:-1] + zs[1:]))
    g2 = 2.0 * g[go]
    c2 = 2.0 * c_om
    nn = zs.size
    ng = go.size
    Vt = np.empty((ng, nn))  # trial-major node arrays: zeta' and t
    Tt = np.empty((ng, nn))
    last = np.empty(ng, np.int64)
    v0 = v_sw[go]
    kernel(k_zeta)(zs, ps, pm, g2, c2, float(c_th), v0 * v0, t_sw[go], float(t_max),
                     DT_NODE_MAX, Vt, Tt, last)
    ok = last == nn - 1
    done = go[ok]
    t_sw[done] = Tt[ok, -1]
    z_sw[done] = 1.0
    v_sw[done] = Vt[ok, -1]
    # node-interval samples: grid points in [T_j, T_{j+1}) for j < last, written on demand
    sources.append(NodeSamples(go, Vt, Tt, last, zs, ps, float(c_om), float(c_th), g2, rate,
                                alpha))
    # slow trials: in time, from their last good node
    slow = np.flatnonzero(~ok)
    if slow.size:
        rows = go[slow]
        jl = last[slow]
        ms = substeps(rate, H_SLOW)
        ns = rows.size
        z0 = zs[jl]
        kseg = np.clip(np.floor(z0 / np.ones(ns) * L + 1e-9).astype(np.int64), 0, L - 1)
        te, ze, ve = np.empty(ns), np.empty(ns), np.empty(ns)
        st, to = np.empty(ns, bool), np.empty(ns, bool)
        # buffer estimate: up to 1 s of samples per row (a slow trial's remaining motion is
        # typically shorter; the kernel grows its buffers when it is not)
        cap = 64 + ns * int(rate * min(t_max, 1.0))
        r, kk, zz, vv = kernel(k_tlin)(g[rows], float(c_th), float(c_om), psi, np.diff(psi),
                                         z0, Vt[slow, jl], Tt[slow, jl], kseg, False, 0.0,
                                         float(rate), ms, float(t_max), te, ze, ve, st, to,
                                         cap)
        if r.size:
            sources.append(Samples(rows[r], kk, zz, vv, scale=alpha))
        t_sw[rows] = te
        z_sw[rows] = ze
        v_sw[rows] = ve
        stalled[rows] = st
        timeout[rows] = to

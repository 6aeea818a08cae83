"""A batch of trials through both phases: the ballistic phase (the linear or the generic
path), the corrector's plan, the corrective samples (the reference in blocks, or the
integrated feedback law), and the output columns assembled in place."""

from __future__ import annotations

import math

import numpy as np

from ..dnap import lookup
from ..errors import DnapgenError
from ..layout import STATUS
from .feedback import feedback_path
from .grid import BLOCK_FWD, BLOCK_REF, count_before, substeps
from .kernels import (k_assemble, k_moving_times, k_put_moving, k_runs_fill, k_runs_get,
                      k_runs_put, kernel)
from .linear import linear_ballistic, linear_coefficients
from .timedomain import generic_ballistic


def _ballistic_core(plant, psi, alpha, lam, rate, t_max):
    """Switch state per trial and the ballistic grid samples (k / rate < t_switch, k >= 1)
    as sources with ``n`` and ``get(a, b) -> (rows, k, theta, omega)``."""
    coef = linear_coefficients(plant)
    if coef is not None:
        return linear_ballistic(coef, psi, alpha, lam, rate, t_max)
    return generic_ballistic(plant, psi, alpha, lam, rate, t_max)


def _check_inputs(alpha, lam, rate, t_max):
    """Direct API callers get a one-line error, not an IndexError deep in the lookup."""
    if alpha.size and not (np.all(np.isfinite(alpha)) and np.all(alpha > 0)):
        raise DnapgenError("engine: every alpha must be a finite number > 0")
    if lam.size and not np.all(np.isfinite(lam)):  # lam <= 0: a trial that never starts
        raise DnapgenError("engine: every lam must be a finite number")
    if not (math.isfinite(rate) and rate > 0 and math.isfinite(t_max) and t_max > 0):
        raise DnapgenError("engine: rate (Hz) and t_max (s) must be finite and > 0")


def ballistic(plant, psi, alpha, lam, *, rate=500.0, t_max=10.0, record=True):
    """Integrate the ballistic phase of every trial.

    Returns a dict with ``t_switch``, ``theta_s``, ``omega_s`` (state at the switch),
    ``stalled`` and ``timeout`` flags, and with ``record`` the grid states ``theta_grid``,
    ``omega_grid`` (output steps x trials; valid where ``k / rate < t_switch``, the state at
    the switch after it).
    """
    alpha = np.asarray(alpha, float).ravel()
    lam = np.ascontiguousarray(np.broadcast_to(np.asarray(lam, float), alpha.shape))
    psi = np.asarray(psi, float)
    _check_inputs(alpha, lam, rate, t_max)
    m = substeps(rate)
    ts, ths, oms, st, to, sources = _ballistic_core(plant, psi, alpha, lam, rate, t_max)
    out = dict(t_switch=ts, theta_s=ths, omega_s=oms, stalled=st, timeout=to,
               substeps=m, h=1.0 / (rate * m))
    if record:
        nb = count_before(ts, rate)
        rows = int(nb.max()) if alpha.size else 1
        gth = np.broadcast_to(ths, (rows, alpha.size)).copy()
        gom = np.broadcast_to(oms, (rows, alpha.size)).copy()
        gth[0] = 0.0
        gom[0] = 0.0
        base = np.arange(alpha.size, dtype=np.int64)  # gth[k, r]: r + k * n
        for src in sources:
            src.write(base, alpha.size, nb, gth.reshape(-1), gom.reshape(-1), None,
                      lam * alpha, psi, alpha)
        out["theta_grid"] = gth
        out["omega_grid"] = gom
    return out


def _moving_counts(corrector, plan, kc, nc, n, rate):
    """Corrective samples per trial that need the reference (the rest are at rest at
    ``theta_rest``: the corrector's optional ``rest(plan)``), ``theta_rest`` (or None) and
    ``t_rest`` (inf without one).
    ``kc``: the first corrective grid index of each trial, ``nc``: its corrective samples."""
    rest = getattr(corrector, "rest", None)
    if rest is None:
        return nc, None, np.full(n, np.inf)
    t_rest, theta_rest = (np.asarray(x, float) for x in rest(plan))
    if t_rest.shape != (n,) or theta_rest.shape != (n,):
        raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: rest(plan) must "
                           f"return two arrays of one value per trial, got {t_rest.shape} and "
                           f"{theta_rest.shape}")
    # grid points k / rate < t_rest are moving (count_before; t_rest past the end: all)
    ok = np.isfinite(t_rest) & (t_rest > 0)
    tr = np.where(ok, np.minimum(t_rest, (kc + nc + 1) / rate), (kc + nc + 1) / rate)
    km = count_before(tr, rate)
    km += km / rate < tr  # first k with k / rate >= t_rest, exactly as the engine's t
    nm = np.clip(km - kc, 0, nc)
    return nm, theta_rest, np.where(ok, t_rest, np.inf)


def simulate(*, plant, psi, corrector, D, W, alpha, lam, uniforms, rate=500.0, t_max=10.0):
    """Simulate a batch of trials; returns (per-trial dict, per-sample dict).

    ``uniforms`` (trials x k) feeds the corrector's own randomness (aim point, timing).
    """
    D = np.asarray(D, float)
    W = np.asarray(W, float)
    alpha = np.asarray(alpha, float)
    lam = np.asarray(lam, float)
    psi = np.asarray(psi, float)
    _check_inputs(alpha, lam, rate, t_max)
    n = D.size
    ts, ths, oms, stalled, timeout, sources = _ballistic_core(plant, psi, alpha, lam, rate,
                                                              t_max)
    tau_s = lam * alpha * lookup(psi, ths / alpha)
    acc_s = plant.forward(ths, oms, tau_s)
    plan = corrector.plan(t_switch=ts, theta=ths, omega=oms, accel=acc_s, D=D, W=W,
                          uniforms=uniforms, plant=plant, t_max=t_max)
    t_end = np.minimum(corrector.end_time(plan), t_max)
    t_end = np.where(timeout, ts, np.maximum(t_end, ts))

    # per trial: grid points k/rate < t_switch, the switch, grid points k/rate in (ts, t_end]
    # (moving: the reference evaluated; at rest: the corrector's constant tail)
    nb = count_before(ts, rate)
    # a switch exactly on a grid point (a timeout at t_max, or a crossing that lands on the
    # grid) is that grid point: the corrective grid starts after it, so no time repeats
    kc = nb + (nb / rate <= ts)
    # grid points up to the first one at or after t_end: a movement that ends between two
    # grid points is sampled once more, at rest, so its last sample shows the end state
    # (velocity and acceleration zero where the corrector rests by its end time); a trial
    # cut by the max_duration guard (or a ballistic timeout) ends at the last point <= t_end
    cut = timeout | (t_end >= t_max)
    ne = np.where(cut, np.floor(t_end * rate + 1e-9).astype(np.int64) + 1,
                  count_before(t_end, rate) + 1)
    nc = np.maximum(ne - kc, 0)
    nm, theta_rest, t_rest = _moving_counts(corrector, plan, kc, nc, n, rate)
    counts = nb + 1 + nc
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    total = int(offsets[-1])
    zeros = np.zeros(n)

    t = np.empty(total)
    theta = np.empty(total)
    omega = np.empty(total)
    accel = np.empty(total)
    tau = np.empty(total)
    phase = np.empty(total, np.int8)
    trial_local = np.empty(total, np.int64)
    cols = (t, theta, omega, accel, tau, phase, trial_local)
    # the ballistic samples (grid k < nb, then the switch) straight into the output: theta,
    # omega and the DNAP torque; their acceleration from plant.forward on packed blocks
    o0 = offsets[:-1]
    nb1 = nb + 1
    kernel(k_runs_fill)(offsets, nb1, np.nan, theta)  # a sample never written would show
    theta[o0] = 0.0  # k = 0, at rest
    omega[o0] = 0.0
    tau[o0] = lam * alpha * psi[0]
    sw = o0 + nb
    theta[sw] = ths
    omega[sw] = oms
    tau[sw] = tau_s
    la = lam * alpha
    for src in sources:  # grid samples k >= 1
        src.write(o0, 1, nb, theta, omega, tau, la, psi, alpha)
    bcum = np.zeros(n + 1, np.int64)
    np.cumsum(nb1, out=bcum[1:])
    get, setr = kernel(k_runs_get), kernel(k_runs_put)
    finite = True  # every value written so far is finite (checked block by block, see below)
    buf = np.empty((3, min(int(bcum[-1]), BLOCK_FWD + int(nb1.max()) if n else 0)))
    i0 = 0
    while i0 < n:
        i1 = int(np.searchsorted(bcum, bcum[i0] + BLOCK_FWD, side="right")) - 1
        i1 = min(max(i1, i0 + 1), n)
        m_ = int(bcum[i1] - bcum[i0])
        th_, om_, tq_ = buf[0, :m_], buf[1, :m_], buf[2, :m_]
        get(i0, i1, offsets, nb1, theta, omega, tau, th_, om_, tq_)
        ab = np.ascontiguousarray(plant.forward(th_, om_, tq_), float).reshape(-1)
        if ab.size != m_:
            raise DnapgenError(f"plant {getattr(plant, 'name', '?')!r}: forward() must "
                               "return one value per sample")
        setr(i0, i1, offsets, nb1, ab, accel)
        finite = finite and _all_finite(th_, om_, tq_, ab)  # every ballistic sample
        i0 = i1

    if not getattr(corrector, "closed_form", True):  # a feedback law, integrated
        nm, theta_rest = nc, None
        rt, ro, ra, tq = feedback_path(plant, corrector, plan, ts, ths, oms, nb, nc, rate)
        kernel(k_put_moving)(0, n, nb, nm, offsets, rt, ro, ra, tq, theta, omega, accel, tau)
        finite = finite and _all_finite(rt, ro, ra, tq)
        n_ref = 0  # nothing left for the reference loop below
    else:
        n_ref = n
    # the moving corrective samples: the reference in blocks of whole trials
    ccum = np.zeros(n + 1, np.int64)
    np.cumsum(nm, out=ccum[1:])
    put, times = kernel(k_put_moving), kernel(k_moving_times)
    size = min(int(ccum[-1]), BLOCK_REF + int(nm.max())) if n_ref else 0
    rows_buf, tc_buf = np.empty(size, np.int64), np.empty(size)
    i0 = 0
    while i0 < n_ref:
        i1 = int(np.searchsorted(ccum, ccum[i0] + BLOCK_REF, side="right")) - 1
        i1 = min(max(i1, i0 + 1), n)
        c0, c1 = int(ccum[i0]), int(ccum[i1])
        if c1 > c0:
            rows, tc = rows_buf[:c1 - c0], tc_buf[:c1 - c0]
            times(i0, i1, nm, kc, float(rate), rows, tc)
            rt, ro, ra = (np.ascontiguousarray(x, float).reshape(-1)
                          for x in corrector.reference(plan, rows, tc))
            tq = np.ascontiguousarray(plant.inverse(rt, ro, ra), float).reshape(-1)
            if not rt.size == ro.size == ra.size == tq.size == c1 - c0:
                raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: "
                                   f"reference() must return one value per sample")
            put(i0, i1, nb, nm, offsets, rt, ro, ra, tq, theta, omega, accel, tau)
            finite = finite and _all_finite(rt, ro, ra, tq)
        i0 = i1
    if theta_rest is not None:
        theta_rest = np.asarray(theta_rest, float)
        tau_rest = np.asarray(plant.inverse(theta_rest, zeros, zeros), float)
        finite = finite and _all_finite(theta_rest, tau_rest)  # the samples at rest
    else:
        theta_rest = tau_rest = zeros  # no samples at rest
    kernel(k_assemble)(nb, kc, nm, nc, offsets, ts, float(rate), theta_rest, tau_rest, *cols)

    theta_end = theta[offsets[1:] - 1]
    hit = np.abs(theta_end - D) <= W / 2
    status = np.where(timeout | (t_end >= t_max), STATUS.index("timeout"),
                      np.where(stalled, STATUS.index("stalled"),
                               np.where(hit, STATUS.index("ok"), STATUS.index("miss")))
                      ).astype(np.int8)
    latency = _latency(corrector, plan, n)
    trials = dict(t_ballistic=ts, theta_ballistic=ths, omega_ballistic=oms,
                  latency=latency, mt=latency + t_end if latency.any() else t_end,
                  theta_end=theta_end, hit=hit, status=status, n_samples=counts,
                  t_rest=t_rest)
    samples = dict(trial_local=trial_local, t=t, theta=theta, omega=omega, accel=accel,
                   torque=tau, phase=phase)
    if not finite:
        _check_finite(samples)
    return trials, samples


def _latency(corrector, plan, n):
    """Rest before movement onset per trial (s): the corrector's optional ``latency(plan)``
    (0 without it). The samples start at onset (t = 0); the trial's MT counts the latency
    too (a GoFitts MT runs from the previous selection)."""
    fn = getattr(corrector, "latency", None)
    if fn is None:
        return np.zeros(n)
    lat = np.asarray(fn(plan), float)
    if lat.shape != (n,) or not np.all(np.isfinite(lat) & (lat >= 0)):
        raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: latency(plan) must "
                           "return one finite value >= 0 (s) per trial")
    return lat


def _all_finite(*arrays):
    """Whether every value of ``arrays`` is finite: one reduction each, on blocks the engine
    has just written and still holds in cache (a pass over the finished output columns
    costs a tenth of the simulation, as they are read back from memory). The blocks cover
    every sample: the ballistic ones as packed for ``plant.forward``, the moving corrective
    ones as the corrector returned them, the ones at rest by their per-trial values."""
    return all(math.isfinite(float(np.add.reduce(a, axis=None))) for a in arrays)


def _check_finite(samples):
    """One-line error when a state or torque overflowed (e.g. ``J = 1e308`` in a profile, or a
    lam model giving 1e308), called when :func:`_all_finite` found a block that is not: the
    first column whose sum is not finite (a sum is finite exactly when all its values are,
    or when a sum of finite values overflowed, which needs values near 1e300 anyway) and its
    first bad sample."""
    for name in ("theta", "omega", "accel", "torque"):
        col = samples[name]
        if math.isfinite(float(np.add.reduce(col))):
            continue
        bad = np.flatnonzero(~np.isfinite(col))
        where = (f"trial {int(samples['trial_local'][bad[0]])} of the batch, t = "
                 f"{float(samples['t'][bad[0]]):.4g} s" if bad.size else "values near 1e308")
        raise DnapgenError(f"the simulation produced non-finite {name} ({where}): the plant "
                           "parameters or the alpha/lam models of the profile overflow; check "
                           "their magnitudes (e.g. J, beta, lam_model)")

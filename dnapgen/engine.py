"""The vectorised DNAP engine: ballistic phase (eq. 7) then the corrective phase.

Ballistic phase: ``plant.forward(theta, omega, Psi(theta))`` with the scaled DNAP
``Psi(theta) = lam * alpha * psi(theta / alpha)`` (eq. 6), integrated from rest by classical
RK4 with a fixed step ``h = 1 / (rate * m)`` (``m`` substeps per output sample, h <= 1 ms),
all trials of a batch at once. The step that crosses ``theta = alpha`` is re-taken with a
Newton-refined length so the switch lands exactly on the crossing (the same for a stall,
where ``omega`` reaches 0 first). The corrective phase is planned by the corrector from the
full state at the switch and evaluated in closed form; its torque is ``plant.inverse`` of the
reference, so actuation is continuous across the switch.

Samples: the uniform grid ``t = k / rate`` up to the end of the movement, plus one sample at
the exact switch time (phase ``ballistic``).
"""

from __future__ import annotations

import math

import numpy as np

from .dnap import lookup

H_MAX = 1e-3  # s, largest RK4 step
PHASE_BALLISTIC = 0
PHASE_CORRECTIVE = 1
STATUS = ("ok", "miss", "stalled", "timeout")


def substeps(rate: float, h_max: float = H_MAX) -> int:
    return max(1, math.ceil(1.0 / (rate * h_max) - 1e-9))


def _rk4(plant, psi, alpha, lam, th, om, h):
    def acc(t_, o_):
        tau = lam * alpha * lookup(psi, t_ / alpha)
        return plant.forward(t_, o_, tau)

    k1v = om
    k1a = acc(th, om)
    k2v = om + 0.5 * h * k1a
    k2a = acc(th + 0.5 * h * k1v, k2v)
    k3v = om + 0.5 * h * k2a
    k3a = acc(th + 0.5 * h * k2v, k3v)
    k4v = om + h * k3a
    k4a = acc(th + h * k3v, k4v)
    th1 = th + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    om1 = om + (h / 6.0) * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
    return th1, om1


def ballistic(plant, psi, alpha, lam, *, rate=500.0, t_max=10.0, record=True):
    """Integrate the ballistic phase of every trial.

    Returns a dict with ``t_switch``, ``theta_s``, ``omega_s`` (state at the switch),
    ``stalled`` and ``timeout`` flags, and with ``record`` the grid states ``theta_grid``,
    ``omega_grid`` (output steps x trials; valid where ``k / rate < t_switch``).
    """
    alpha = np.asarray(alpha, float)
    lam = np.asarray(lam, float)
    n = alpha.size
    m = substeps(rate)
    h = 1.0 / (rate * m)
    theta = np.zeros(n)
    omega = np.zeros(n)
    t_switch = np.full(n, np.nan)
    theta_s = np.zeros(n)
    omega_s = np.zeros(n)
    stalled = np.zeros(n, bool)
    timeout = np.zeros(n, bool)
    idx = np.arange(n)
    grid_th = [theta.copy()] if record else None
    grid_om = [omega.copy()] if record else None
    n_steps = int(math.ceil(t_max / h - 1e-9))
    k = 0
    while idx.size and k < n_steps:
        a_ = alpha[idx]
        l_ = lam[idx]
        th, om = theta[idx], omega[idx]
        th1, om1 = _rk4(plant, psi, a_, l_, th, om, h)
        crossed = th1 >= a_
        stall = ~crossed & (om1 <= 0.0)
        done = crossed | stall
        if done.any():
            d = np.flatnonzero(done)
            ths, oms, s = _refine(plant, psi, a_[d], l_[d], th[d], om[d], th1[d], om1[d],
                                  crossed[d], h)
            gi = idx[d]
            t_switch[gi] = k * h + s
            theta_s[gi] = ths
            omega_s[gi] = oms
            stalled[gi] = ~crossed[d]
        keep = ~done
        theta[idx[keep]] = th1[keep]
        omega[idx[keep]] = om1[keep]
        idx = idx[keep]
        k += 1
        if record and k % m == 0:
            grid_th.append(theta.copy())
            grid_om.append(omega.copy())
    if idx.size:  # duration guard
        timeout[idx] = True
        t_switch[idx] = k * h
        theta_s[idx] = theta[idx]
        omega_s[idx] = omega[idx]
    out = dict(t_switch=t_switch, theta_s=theta_s, omega_s=omega_s, stalled=stalled,
               timeout=timeout, substeps=m, h=h)
    if record:
        out["theta_grid"] = np.array(grid_th)
        out["omega_grid"] = np.array(grid_om)
    return out


def _refine(plant, psi, alpha, lam, th, om, th1, om1, crossed, h, iters=6):
    """Length ``s`` in (0, h] of the RK4 step from (th, om) that ends on theta = alpha
    (crossed) or omega = 0 (stall); Newton on the step length, vectorised."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s_cross = h * (alpha - th) / (th1 - th)
        s_stall = h * om / (om - om1)
    s = np.where(crossed, s_cross, s_stall)
    s = np.clip(np.nan_to_num(s, nan=h), 0.0, h)
    for _ in range(iters):
        ths, oms = _rk4(plant, psi, alpha, lam, th, om, s)
        tau = lam * alpha * lookup(psi, ths / alpha)
        accs = plant.forward(ths, oms, tau)
        g = np.where(crossed, ths - alpha, oms)
        dg = np.where(crossed, oms, accs)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(dg != 0, g / dg, 0.0)
        s = np.clip(s - np.nan_to_num(step), 0.0, h)
    ths, oms = _rk4(plant, psi, alpha, lam, th, om, s)
    ths = np.where(crossed, alpha, ths)  # exact on the crossing (residual is ~1e-15 alpha)
    oms = np.where(crossed, oms, 0.0)
    return ths, oms, s


def simulate(*, plant, psi, corrector, D, W, alpha, lam, uniforms, rate=500.0, t_max=10.0):
    """Simulate a batch of trials; returns (per-trial dict, per-sample dict).

    ``uniforms`` (trials x k) feeds the corrector's own randomness (aim point, timing).
    """
    D = np.asarray(D, float)
    W = np.asarray(W, float)
    n = D.size
    b = ballistic(plant, psi, alpha, lam, rate=rate, t_max=t_max, record=True)
    ts, ths, oms = b["t_switch"], b["theta_s"], b["omega_s"]
    tau_s = lam * alpha * lookup(psi, ths / alpha)
    acc_s = plant.forward(ths, oms, tau_s)
    plan = corrector.plan(t_switch=ts, theta=ths, omega=oms, accel=acc_s, D=D, W=W,
                          uniforms=uniforms, plant=plant, t_max=t_max)
    t_end = np.minimum(corrector.end_time(plan), t_max)
    t_end = np.where(b["timeout"], ts, np.maximum(t_end, ts))

    # sample counts: ballistic grid points k/rate < t_switch, the switch, corrective k/rate in (ts, t_end]
    nb = np.floor(ts * rate).astype(np.int64) + 1
    nb = np.where((nb - 1) / rate >= ts, nb - 1, nb)  # grid points strictly before the switch
    nb = np.maximum(nb, 1)
    ne = np.floor(t_end * rate + 1e-9).astype(np.int64) + 1  # grid points <= t_end
    nc = np.maximum(ne - nb, 0)
    nb = np.minimum(nb, b["theta_grid"].shape[0])
    counts = nb + 1 + nc
    offsets = np.concatenate([[0], np.cumsum(counts)])
    total = int(offsets[-1])
    trial_local = np.repeat(np.arange(n), counts)
    pos_in = np.arange(total) - offsets[trial_local]
    k_grid = np.where(pos_in < nb[trial_local], pos_in, pos_in - 1)
    is_switch = pos_in == nb[trial_local]
    is_ball = pos_in < nb[trial_local]
    t = np.where(is_switch, ts[trial_local], k_grid / rate)
    theta = np.empty(total)
    omega = np.empty(total)
    # ballistic grid samples
    kb = k_grid[is_ball]
    lb = trial_local[is_ball]
    theta[is_ball] = b["theta_grid"][kb, lb]
    omega[is_ball] = b["omega_grid"][kb, lb]
    theta[is_switch] = ths
    omega[is_switch] = oms
    corr = ~is_ball & ~is_switch
    if corr.any():
        rt, ro, ra = corrector.reference(plan, trial_local[corr], t[corr])
        theta[corr] = rt
        omega[corr] = ro
    ball_or_switch = ~corr
    tl = trial_local[ball_or_switch]
    tau = np.empty(total)
    accel = np.empty(total)
    tau[ball_or_switch] = lam[tl] * alpha[tl] * lookup(psi, theta[ball_or_switch] / alpha[tl])
    accel[ball_or_switch] = plant.forward(theta[ball_or_switch], omega[ball_or_switch],
                                          tau[ball_or_switch])
    if corr.any():
        accel[corr] = ra
        tau[corr] = plant.inverse(theta[corr], omega[corr], ra)
    phase = np.where(corr, PHASE_CORRECTIVE, PHASE_BALLISTIC).astype(np.int8)

    theta_end = theta[offsets[1:] - 1]
    hit = np.abs(theta_end - D) <= W / 2
    status = np.where(b["timeout"] | (t_end >= t_max), 3,
                      np.where(b["stalled"], 2, np.where(hit, 0, 1))).astype(np.int8)
    trials = dict(t_ballistic=ts, theta_ballistic=ths, omega_ballistic=oms, mt=t_end,
                  theta_end=theta_end, hit=hit, status=status, n_samples=counts)
    samples = dict(trial_local=trial_local, t=t, theta=theta, omega=omega, accel=accel,
                   torque=tau, phase=phase)
    return trials, samples

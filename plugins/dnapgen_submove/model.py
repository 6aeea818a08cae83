"""The submovement chain of ``submove``: onsets, durations and amplitudes, vectorised over
trials (one pass per submovement, at most ``K`` passes). Shared by the corrector's plan and
its calibration, so both see the same model."""

from __future__ import annotations

import numpy as np


def _quintic_shape(A, v0, a0, T):
    """(qmin, gmax, tol) of the quintic from ``(0, v0, a0)`` to rest at ``A`` over ``T``: in
    normalised time ``u = t / T`` its velocity is ``(1 - u)^2 q(u) / T`` with ``q(u) = c0 +
    c1 u + c2 u^2``, ``c0 = v0 T``, ``c1 = 2 v0 T + a0 T^2``, ``c2 = 30 A - 15 v0 T - 5 a0
    T^2 / 2``, and its derivative ``(1 - u) g(u) / T^2`` with ``g(u) = (1 - u) q'(u) - 2
    q(u)``; ``qmin``, ``gmax`` are their extremes on [0, 1] (the ends and the vertex)."""
    c0 = v0 * T
    c1 = 2.0 * v0 * T + a0 * T * T
    c2 = 30.0 * A - 15.0 * v0 * T - 2.5 * a0 * T * T
    tol = 1e-12 * (np.abs(c0) + np.abs(c1) + np.abs(c2))
    g0, g1, g2 = c1 - 2.0 * c0, 2.0 * c2 - 3.0 * c1, -4.0 * c2
    with np.errstate(divide="ignore", invalid="ignore"):
        uq = -c1 / (2.0 * c2)
        qmin = np.minimum(np.minimum(c0, c0 + c1 + c2),
                          np.where((c2 > 0) & (uq > 0) & (uq < 1), c0 - c1 * c1 / (4.0 * c2),
                                   np.inf))
        ug = -g1 / (2.0 * g2)
        gmax = np.maximum(np.maximum(g0, g0 + g1 + g2),
                          np.where((g2 < 0) & (ug > 0) & (ug < 1), g0 - g1 * g1 / (4.0 * g2),
                                   -np.inf))
    return qmin, gmax, tol


def carry_feasible(A, v0, a0, T):
    """Whether the first submovement over ``T`` (s), a quintic from the switch state ``(0,
    v0, a0)`` to rest at ``A``, makes one movement (bool, broadcast): it moves one way
    (no reversal), and its speed never rises again beyond what a positive inherited
    acceleration makes at the start: the same quintic with only the braking part
    ``min(a0, 0)`` of ``a0`` has a speed that never rises (:func:`_quintic_shape`)."""
    qmin, _, tq = _quintic_shape(A, v0, a0, T)
    _, gmax, tg = _quintic_shape(A, v0, np.minimum(a0, 0.0), T)
    return (qmin >= -tq) & (gmax <= tg)


CARRY_GRID = np.geomspace(0.05, 20.0, 96)  # durations scanned, in units of A / v0
CARRY_STEPS = 30  # bisection halvings refining each end of the window


def carry_window(A, v0, a0):
    """(lo, hi), s: the durations for which the first submovement, a quintic from the
    switch state ``(v0, a0)`` to rest at ``A`` ahead, makes one movement
    (:func:`carry_feasible`). NaN where there is none (the endpoint behind the switch, the
    hand at rest, or too little distance left for the speed carried). In units of ``A /
    v0`` the window depends on ``a0 A / v0^2`` alone; with ``a0 = 0`` it is [5/3, 5/2]
    ``A / v0``: a submovement whose mean speed is that of the speed carried. Scanned on :data:`CARRY_GRID`, each end refined by
    bisection; vectorised over trials."""
    A, v0, a0 = np.broadcast_arrays(*(np.asarray(x, float) for x in (A, v0, a0)))
    ok = (A > 0) & (v0 > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        unit = np.where(ok, A / v0, 1.0)[..., None]
    Tg = CARRY_GRID * unit
    f = carry_feasible(A[..., None], v0[..., None], a0[..., None], Tg)
    ok &= f.any(axis=-1)
    first = np.argmax(f, axis=-1)
    last = f.shape[-1] - 1 - np.argmax(f[..., ::-1], axis=-1)
    take = lambda i: np.take_along_axis(Tg, np.clip(i, 0, Tg.shape[-1] - 1)[..., None], -1)[..., 0]
    ends = []
    for inside, outside in ((take(first), np.where(first > 0, take(first - 1), 0.0)),
                            (take(last), take(last + 1))):
        for _ in range(CARRY_STEPS):
            mid = 0.5 * (inside + outside)
            m = carry_feasible(A, v0, a0, mid)
            inside, outside = np.where(m, mid, inside), np.where(m, outside, mid)
        ends.append(inside)
    lo, hi = ends
    hi = np.where(last == f.shape[-1] - 1, np.inf, hi)  # feasible to the scan's end
    return np.where(ok, lo, np.nan), np.where(ok, hi, np.nan)


def carry_duration(A, v0, a0, T):
    """The first submovement's duration: the law's ``T`` (s) brought into
    :func:`carry_window`. A hand still moving at the switch that is given the duration of a
    movement from rest over the distance left either brakes to a stop and comes back (too
    long for the speed carried) or re-accelerates into a second speed peak (too short); the
    window is where the carried speed and the distance left make one movement. Where there
    is no window the law's ``T`` stays (that submovement overshoots and returns)."""
    lo, hi = carry_window(A, v0, a0)
    T = np.asarray(T, float)
    return np.where(np.isnan(lo), T, np.clip(T, lo, hi))


def chain(E0, t0, D, W, s, z, k_max, omega0=None, accel0=None):
    """Submovements planned from the switch position ``E0`` at time ``t0`` (arrays of n;
    position and time from movement onset, where the primary movement starts at rest).

    ``s``: settings (gain, speed_sd, aim_sd, accept, see_sd, dur_a, dur_b, dur_sd, dur_min,
    delay_median, delay_sd; optional accept_exp, accept_w_ref: see :func:`zone`); ``z``: standard normals (n, K, 5): aim, execution noise, delay,
    duration of each submovement, and the error with which its endpoint is seen. Returns ``S`` onsets, ``T`` durations, ``A`` amplitudes,
    ``active`` (all (K, n)); inactive rows have ``A = 0``, ``T = 1``, ``S = t0``. With the
    switch velocity and acceleration ``omega0``, ``accel0`` the first duration is limited to
    what the carried speed allows (:func:`carry_duration`).

    Each submovement is planned to travel ``gain (aim - E)`` over a duration set by that
    planned amplitude; it ends off its plan by a normal error of SD ``speed_sd`` times the
    mean speed of the movement it completes (Meyer et al. 1988: endpoint SD proportional to
    distance / time). The first submovement completes the primary movement, so its speed is
    that of the whole primary (from onset to the first submovement's end); later ones are
    movements of their own (amplitude / duration).

    The next submovement is made when the endpoint, as seen (off by ``see_sd`` target widths,
    a normal error), lies outside ``accept`` half widths of the target centre: a subject
    who sees the cursor inside selects, so an endpoint just outside is sometimes selected
    (a miss) and one just inside sometimes corrected."""
    half_zone = zone(W, s)
    n, K = E0.size, z.shape[1]
    S = np.empty((K, n))
    T = np.empty((K, n))
    A = np.empty((K, n))
    active = np.empty((K, n), bool)
    E = np.array(E0, float)
    on = np.ones(n, bool)
    t = np.array(t0, float)
    half = np.zeros(n)
    for k in range(K):
        if k > 0:
            seen = E + s["see_sd"] * W * z[:, k - 1, 4]
            on &= np.abs(seen - D) > half_zone
            if k >= k_max:
                on[:] = False
            t = t + half + s["delay_median"] * np.exp(s["delay_sd"] * z[:, k, 2])
        aim = D + s["aim_sd"] * W * z[:, k, 0]
        plan = (aim - E) * s["gain"]
        # lognormal factor of mean 1: the law gives the mean duration
        sd = s["dur_sd"]
        dur = ((s["dur_a"] + s["dur_b"] * np.log2(1 + np.abs(plan) / W))
               * np.exp(sd * z[:, k, 3] - 0.5 * sd * sd))
        dur = np.maximum(dur, s["dur_min"])
        if k == 0:
            speed = np.abs(E + plan) / (t + dur)
        else:
            speed = np.abs(plan) / dur
        amp = plan + s["speed_sd"] * speed * z[:, k, 1]
        if k == 0 and omega0 is not None:
            dur = carry_duration(amp, omega0, accel0, dur)
        A[k] = np.where(on, amp, 0.0)
        T[k] = np.where(on, dur, 1.0)
        S[k] = np.where(on, t, t0)
        active[k] = on
        E = E + A[k]
        half = 0.5 * dur
    return S, T, A, active


def zone(W, s):
    """Half-width of the acceptance zone (an endpoint seen farther than this from the target
    centre is corrected), in the units of ``W``: ``accept W / 2 (W / accept_w_ref) ^
    accept_exp``. The share of the target a subject accepts is a power law of its width: a
    subject who is more careful with small targets than with large ones (exponent > 0)
    accepts a smaller share of a small target, so makes more corrections there and ends
    closer to the centre. Exponent 0 (the default) is one share at every width."""
    q = s.get("accept_exp", 0.0)
    if q == 0.0:
        return s["accept"] * W / 2
    return s["accept"] * W / 2 * (W / s["accept_w_ref"]) ** q

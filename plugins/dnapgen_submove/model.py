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


def one_way(A, v0, a0, T):
    """Whether the first submovement over ``T`` (s), a quintic from the switch state ``(0,
    v0, a0)`` to rest at ``A``, moves one way: its velocity has no interior zero, so it
    does not overshoot its endpoint and come back (bool, broadcast;
    :func:`_quintic_shape`)."""
    qmin, _, tol = _quintic_shape(A, v0, a0, T)
    return qmin >= -tol


CARRY_STEPS = 40  # bisection halvings of the duration bracket


def carry_duration(A, v0, a0, T):
    """The first submovement's duration: the law's ``T`` (s) where its quintic from the
    switch state ``(v0, a0)`` to rest at ``A`` moves one way (:func:`one_way`), else the
    longest shorter duration for which it does. The law gives the duration of a movement
    from rest over the distance left; a hand still moving at the switch, given that long,
    carries its speed past the endpoint and comes back: two speed peaks from one planned
    movement. The one-way durations form an interval from zero (for ``A > 0``, a short
    quintic is dominated by its ``30 A u^2`` term), so its upper end is found by bisection,
    vectorised. Where no duration is one way (the endpoint behind the switch) the law's
    ``T`` stays: that submovement reverses by plan."""
    A, v0, a0, T = np.broadcast_arrays(*(np.asarray(x, float) for x in (A, v0, a0, T)))
    ok = one_way(A, v0, a0, T)
    lo = T * 2.0 ** -CARRY_STEPS
    cap = ~ok & one_way(A, v0, a0, lo)
    hi = T.copy()
    for _ in range(CARRY_STEPS):
        mid = 0.5 * (lo + hi)
        f = one_way(A, v0, a0, mid)
        lo = np.where(f, mid, lo)
        hi = np.where(f, hi, mid)
    return np.where(cap, lo, T)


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

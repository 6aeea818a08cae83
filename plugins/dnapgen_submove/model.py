"""The submovement chain of ``submove``: onsets, durations and amplitudes, vectorised over
trials (one pass per submovement, at most ``K`` passes). Shared by the corrector's plan and
its calibration, so both see the same model."""

from __future__ import annotations

import numpy as np


def chain(E0, t0, D, W, s, z, k_max):
    """Submovements planned from the switch position ``E0`` at time ``t0`` (arrays of n;
    position and time from movement onset, where the primary movement starts at rest).

    ``s``: settings (gain, speed_sd, aim_sd, accept, see_sd, dur_a, dur_b, dur_sd, dur_min,
    delay_median, delay_sd; optional accept_exp, accept_w_ref: see :func:`zone`); ``z``: standard normals (n, K, 5): aim, execution noise, delay,
    duration of each submovement, and the error with which its endpoint is seen. Returns ``S`` onsets, ``T`` durations, ``A`` amplitudes,
    ``active`` (all (K, n)); inactive rows have ``A = 0``, ``T = 1``, ``S = t0``.

    Each submovement is planned to travel ``gain (aim - E)`` over a duration set by that
    planned amplitude; it ends off its plan by a normal error of SD ``speed_sd`` times the
    mean speed of the movement it completes (Meyer et al. 1988: endpoint SD proportional to
    distance / time). The first submovement completes the primary movement, so its speed is
    that of the whole primary (from onset to the first submovement's end); later ones are
    movements of their own (amplitude / duration).

    The next submovement is made when the endpoint, as seen (off by a normal error of SD
    ``see_sd``, in the unit of ``D``: what the eye can tell of where the cursor is does not
    grow with the target), lies outside the acceptance zone of the target centre
    (:func:`zone`, ``accept`` half widths at the width ``accept_w_ref``, a power law of W): a subject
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
            seen = E + s["see_sd"] * z[:, k - 1, 4]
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
    closer to the centre. Exponent 0 (the default) is one share at every width.

    The law's share stops at the larger of ``accept`` and the whole target: a law fitted on
    narrower targets, carried to a wider one, would otherwise accept endpoints seen outside
    it, which a subject who corrects what it sees does not."""
    q = s.get("accept_exp", 0.0)
    if q == 0.0:
        return s["accept"] * W / 2
    share = s["accept"] * (W / s["accept_w_ref"]) ** q
    return np.minimum(share, max(s["accept"], 1.0)) * W / 2

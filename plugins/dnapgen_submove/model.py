"""The submovement chain of ``submove``: onsets, durations and amplitudes, vectorised over
trials (one pass per submovement, at most ``K`` passes). Shared by the corrector's plan and
its calibration, so both see the same model."""

from __future__ import annotations

import numpy as np


def chain(E0, t0, D, W, s, z, k_max):
    """Submovements planned from the switch position ``E0`` at time ``t0`` (arrays of n).

    ``s``: settings (gain, amp_sd, aim_sd, accept, dur_a, dur_b, dur_sd, dur_min,
    delay_median, delay_sd); ``z``: standard normals (n, K, 4): aim, amplitude noise, delay,
    duration of each submovement. Returns ``S`` onsets, ``T`` durations, ``A`` amplitudes,
    ``active`` (all (K, n)); inactive rows have ``A = 0``, ``T = 1``, ``S = t0``."""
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
            on &= np.abs(E - D) > s["accept"] * W / 2
            if k >= k_max:
                on[:] = False
            t = t + half + s["delay_median"] * np.exp(s["delay_sd"] * z[:, k, 2])
        aim = D + s["aim_sd"] * W * z[:, k, 0]
        amp = (aim - E) * (s["gain"] + s["amp_sd"] * z[:, k, 1])
        # lognormal factor of mean 1: the law gives the mean duration
        sd = s["dur_sd"]
        dur = ((s["dur_a"] + s["dur_b"] * np.log2(1 + np.abs(amp) / W))
               * np.exp(sd * z[:, k, 3] - 0.5 * sd * sd))
        dur = np.maximum(dur, s["dur_min"])
        A[k] = np.where(on, amp, 0.0)
        T[k] = np.where(on, dur, 1.0)
        S[k] = np.where(on, t, t0)
        active[k] = on
        E = E + A[k]
        half = 0.5 * dur
    return S, T, A, active

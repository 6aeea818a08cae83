"""The submovement chain of ``submove``: onsets, durations and amplitudes, vectorised over
trials (one pass per submovement, at most ``K`` passes). Shared by the corrector's plan and
its calibration, so both see the same model."""

from __future__ import annotations

import numpy as np


def first_plan(intended, v0, s):
    """Planned amplitude of the first submovement: ``gain1 x intended + carry_s x v0``. The
    first submovement completes the primary, so besides the part of the remaining distance
    it covers (``gain1``) it carries the primary's momentum on: the speed at the switch
    ``v0`` continues for ``carry_s`` seconds' worth of distance. On P50 the carried term is
    about six standard errors from zero: from the same place, a slow hand-over ends further
    short of the target than a fast one. Without these settings (or without ``v0``) the
    plan is ``gain x intended`` like every later submovement."""
    if s.get("gain1") is None or v0 is None:
        return intended * s["gain"]
    return intended * s["gain1"] + s["carry_s"] * v0


def first_path(intended, v0, s):
    """The distance the first submovement's duration law is read at: what it covers
    toward its endpoint plus the momentum it brakes, ``|gain1 x intended| + carry_s x
    |v0|``. When the speed at the switch points toward the endpoint this is ``|plan|``;
    when the primary has carried past it, the submovement must stop that speed and come
    back, and its duration accounts for both legs (a duration from the net amplitude alone
    would reverse the carried momentum in a few tens of milliseconds with a large jerk)."""
    if s.get("gain1") is None or v0 is None:
        return np.abs(intended * s["gain"])
    return np.abs(intended * s["gain1"]) + s["carry_s"] * np.abs(v0)


def chain(E0, t0, D, W, s, z, k_max, v0=None):
    """Submovements planned from the switch position ``E0`` at time ``t0`` (arrays of n;
    position and time from movement onset, where the primary movement starts at rest).

    ``s``: settings (gain, speed_sd, aim_sd, accept, see_sd, dur_a, dur_b, dur_sd, dur_min,
    delay_median, delay_sd; optional gain1, carry_s); ``z``: standard normals (n, K, 5): aim, execution noise, delay,
    duration of each submovement, and the error with which its endpoint is seen. Returns ``S`` onsets, ``T`` durations, ``A`` amplitudes,
    ``active`` (all (K, n)); inactive rows have ``A = 0``, ``T = 1``, ``S = t0``. ``v0``:
    the velocity at the switch (the first submovement carries it on, see :func:`first_plan`).

    Each submovement is planned to travel ``gain (aim - E)`` (the first: :func:`first_plan`,
    the primary's momentum carried on) over a duration set by that planned amplitude (the
    first: :func:`first_path`); it ends off its plan by a normal error of SD ``speed_sd``
    times its own mean speed, planned amplitude / duration (Meyer et al. 1988: endpoint SD
    proportional to distance / time of the submovement).

    The next submovement is made when the endpoint, as seen (off by ``see_sd`` target widths,
    a normal error), lies outside ``accept`` half widths of the target centre: a subject
    who sees the cursor inside selects, so an endpoint just outside is sometimes selected
    (a miss) and one just inside sometimes corrected."""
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
            on &= np.abs(seen - D) > s["accept"] * W / 2
            if k >= k_max:
                on[:] = False
            t = t + half + s["delay_median"] * np.exp(s["delay_sd"] * z[:, k, 2])
        aim = D + s["aim_sd"] * W * z[:, k, 0]
        plan = first_plan(aim - E, v0, s) if k == 0 else (aim - E) * s["gain"]
        # lognormal factor of mean 1: the law gives the mean duration
        sd = s["dur_sd"]
        path = first_path(aim - E, v0, s) if k == 0 else np.abs(plan)
        dur = ((s["dur_a"] + s["dur_b"] * np.log2(1 + path / W))
               * np.exp(sd * z[:, k, 3] - 0.5 * sd * sd))
        dur = np.maximum(dur, s["dur_min"])
        speed = np.abs(plan) / dur
        amp = plan + s["speed_sd"] * speed * z[:, k, 1]
        A[k] = np.where(on, amp, 0.0)
        T[k] = np.where(on, dur, 1.0)
        S[k] = np.where(on, t, t0)
        active[k] = on
        E = E + A[k]
        half = 0.5 * dur
    return S, T, A, active

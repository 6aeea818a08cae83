"""The signal chain from a recorded trial to the per-trial quantities of the method (method
note, section 3), shared by the fit and the validation report: resampling to a uniform
grid, zero-phase low-pass, velocity, movement onset and the end of the ballistic phase
``k_f``, and the checks that reject a trial with one line naming why.

Detection rules (``rules="robust"``, default, or ``"literal"``):
- onset, literal: first sample where acceleration exceeds ``onset_frac`` of its peak;
  robust: walking back from the peak acceleration of the primary (before peak velocity)
  to the last sample below that level (zero-phase ringing before onset cannot trip it);
- k_f, literal: first upward zero crossing of acceleration after onset; robust: first
  upward crossing after the primary deceleration's minimum (the most negative acceleration
  between peak velocity and the time velocity falls below ``decel_frac`` of its peak), so
  that the 10-15 Hz jitter within the deceleration does not end the phase.
"""

from __future__ import annotations

import numpy as np

from ..errors import RecordingError

ONSET_SPEED_LIMIT = 0.2  # onset speed / peak speed above which the start is not recorded
MAX_TRIAL_SECONDS = 120.0  # a longer "trial" is a unit mistake (ms read as s) or a corrupt time


def check_trial(tr, *, fs, order, **_):
    """The checks of one trial that need no filtering (shapes, finite values, time order,
    duration, task, length for the filter): ``(t, unique t, inverse index)`` or a
    RecordingError. Cheap: run on every trial before any is preprocessed, so that a file
    without enough usable trials fails at once."""
    t = np.asarray(tr.t, float)
    if t.size < 4:
        raise RecordingError(f"{tr.label}: only {t.size} samples")
    for what, arr in (("displacement", tr.theta), ("velocity", tr.omega), ("acceleration", tr.accel)):
        if arr is not None and np.shape(arr) != t.shape:
            raise RecordingError(f"{tr.label}: {np.size(arr)} {what} values for {t.size} timestamps")
        if arr is not None and not np.all(np.isfinite(arr)):
            raise RecordingError(f"{tr.label}: {what} has NaN or infinite values")
    if not np.all(np.isfinite(t)):
        raise RecordingError(f"{tr.label}: timestamps have NaN or infinite values")
    if np.any(np.diff(t) < 0):
        raise RecordingError(f"{tr.label}: timestamps go backwards")
    if t[-1] - t[0] > MAX_TRIAL_SECONDS:
        raise RecordingError(f"{tr.label}: lasts {t[-1] - t[0]:.4g} s (more than "
                             f"{MAX_TRIAL_SECONDS:g} s): timestamps must be in seconds")
    if not (np.isfinite(tr.D) and np.isfinite(tr.W) and 0 < tr.W < 2 * tr.D):
        raise RecordingError(f"{tr.label}: task D={tr.D:g} W={tr.W:g} needs 0 < W < 2 D "
                             "(index of difficulty log2(2D/W) > 0)")
    tu, inv = np.unique(t, return_inverse=True)
    if tu.size < 4:
        raise RecordingError(f"{tr.label}: fewer than 4 distinct timestamps")
    pad = 3 * (2 * ((order + 1) // 2) + 1)  # scipy's sosfiltfilt padding for butter(order)
    if int(np.ceil((tu[-1] + 0.5 / fs - tu[0]) * fs)) <= pad:  # samples of the 1/fs grid
        raise RecordingError(f"{tr.label}: too short ({tu[-1] - tu[0]:.3f} s) for the "
                             f"{order}th-order filter; need more than {pad / fs:.3f} s")
    return t, tu, inv


def preprocess(tr, plant, *, scale=1.0, fs, order, cutoff, onset_frac, decel_frac, rules, **_):
    """One trial -> dict of per-trial quantities, or raises RecordingError naming the problem."""
    from scipy import signal  # here, not at import: every command's start-up would pay ~0.4 s
    t, tu, inv = check_trial(tr, fs=fs, order=order)
    th = np.asarray(tr.theta, float) * scale
    cnt = np.bincount(inv)
    thu = np.bincount(inv, weights=th) / cnt  # duplicated timestamps: mean
    grid = np.arange(tu[0], tu[-1] + 0.5 / fs, 1.0 / fs)
    n = grid.size
    sos = signal.butter(order, cutoff, fs=fs, output="sos")
    thg = signal.sosfiltfilt(sos, np.interp(grid, tu, thu))
    vd = np.gradient(thg, 1.0 / fs)
    if tr.accel is not None:
        ag = np.interp(grid, tu, np.bincount(inv, weights=np.asarray(tr.accel) * scale) / cnt)
        ag = signal.sosfiltfilt(sos, ag - ag.mean())  # accelerometer drift: zero mean
        vi = np.concatenate([[0.0], np.cumsum(0.5 * (ag[1:] + ag[:-1]) / fs)])
        v = 0.5 * (vd + vi)  # fusion of integrated acceleration and differentiated displacement
        a = ag
    else:
        v = vd
        a = np.gradient(v, 1.0 / fs)
    if tr.omega is not None and tr.accel is None:
        vr = np.interp(grid, tu, np.bincount(inv, weights=np.asarray(tr.omega) * scale) / cnt)
        v = 0.5 * (vd + signal.sosfiltfilt(sos, vr))
    ipv = int(np.argmax(v))
    if v[ipv] <= 0:
        raise RecordingError(f"{tr.label}: no forward movement")
    ipa = int(np.argmax(a[: ipv + 1]))
    pa = a[ipa]
    if pa <= 0:
        raise RecordingError(f"{tr.label}: no positive acceleration before peak velocity")
    if rules == "literal":
        on = int(np.argmax(a > onset_frac * pa))
        s = np.arange(on, n - 1)
    else:
        # the primary movement starts from rest: the acceleration pulse that carries the
        # velocity through onset_frac of its peak for the last time before peak velocity (a
        # pause between submovements ends the search), walked back to its start (the last
        # sample with acceleration at most onset_frac of the peak that follows). Walking back
        # from the largest acceleration instead stops in any dip of acceleration during the
        # movement and leaves its kinetic energy uncounted at onset.
        rest = np.flatnonzero(v[: ipv + 1] <= onset_frac * v[ipv])
        r0 = int(rest[-1]) if rest.size else 0
        pa = float(a[r0: ipv + 1].max())
        if pa <= 0:
            raise RecordingError(f"{tr.label}: no positive acceleration before peak velocity")
        thr = onset_frac * pa
        on = r0
        if a[on] > thr:
            while on > 0 and a[on] > thr:
                on -= 1
        else:
            on = max(r0, r0 + int(np.argmax(a[r0: ipv + 1] > thr)) - 1)
        if v[on] > ONSET_SPEED_LIMIT * v[ipv]:
            raise RecordingError(f"{tr.label}: already moving at {v[on] / v[ipv]:.0%} of peak "
                                 "speed where the recording starts; the movement's start is "
                                 "not recorded")
        below = np.flatnonzero(v[ipv:] < decel_frac * v[ipv])
        stop = ipv + (below[0] if below.size else n - 1 - ipv)
        imin = ipv + int(np.argmin(a[ipv:stop + 1]))
        s = np.arange(imin, n - 1)
    up = s[(a[s] < 0) & (a[s + 1] >= 0)]
    if not up.size:
        raise RecordingError(f"{tr.label}: acceleration never crosses zero upwards after the "
                             "primary deceleration (no end of the ballistic phase)")
    kf = int(up[0] + 1)
    if kf <= on + 2:
        raise RecordingError(f"{tr.label}: ballistic phase too short")
    theta = thg[on:] - thg[on]
    alpha = theta[kf - on]
    if not alpha > 0:
        raise RecordingError(f"{tr.label}: the trial moves backwards (alpha <= 0)")
    vv, aa = v[on:], a[on:]
    tau = plant.inverse(theta, vv, aa)
    nb = kf - on + 1
    taumax = tau[:nb].max()
    if not taumax > 0:
        raise RecordingError(f"{tr.label}: no positive actuation in the ballistic phase")
    jump = float(np.max(np.abs(np.diff(a))) / np.max(np.abs(a)))
    return dict(label=tr.label, D=tr.D * scale, accel_jump=jump, W=tr.W * scale, index=tr.index,
                target=tr.target_distance * scale - thg[on] + thg[0],
                t_on=grid[on] - grid[0], t_b=(kf - on) / fs, alpha=alpha,
                v_b=vv[kf - on], zeta=theta[:nb] / alpha, tau_bar=tau[:nb] / taumax,
                taumax=taumax, duration=tr.duration, end=theta[-1],
                t_settle=_settle(vv, kf - on, fs), grid_theta=thg - thg[0], i_on=on, i_kf=kf)


def _settle(v, kf, fs, frac=0.05):
    """Time (s, after k_f) of the last sample faster than ``frac`` of peak speed."""
    fast = np.flatnonzero(np.abs(v) > frac * np.abs(v).max())
    last = fast[-1] if fast.size else kf
    return max(0.0, (last - kf) / fs)

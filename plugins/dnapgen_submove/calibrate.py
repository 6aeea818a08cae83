"""Calibration of ``submove`` from the recording's corrective phases.

Per recorded trial (the fit's filtered displacement on its uniform grid), with the motion
metrics' conventions (:mod:`dnapgen.motion`): speed after a 10 Hz low-pass; end of motion =
last sample above 5 % of peak speed; the corrective phase runs from the switch ``k_f`` to
the end of motion. Its speed peaks (maxima above 10 % of peak, split by dips below 70 % of
the smaller one) are its submovements, bounded by the switch, the dips and the end of
motion. Each submovement gives its onset (its start bound), duration (bound to bound),
intended amplitude (target - position at onset) and travelled amplitude.

* ``gain``: median of travelled / intended amplitude (over submovements with an intended
  amplitude of at least W / 4, where the ratio is defined well);
* ``aim_sd``, ``speed_sd``: maximum likelihood of the residuals travelled - gain x intended
  of all resolved submovements, an aim spread in target widths plus motor noise
  proportional to the speed of the movement each completes (:func:`_noise_fit`);
* ``dur_a``, ``dur_b``, ``dur_sd``: least squares of duration on log2(1 + |A| / W), log-SD
  of the residual ratio; ``dur_min``: the 2nd percentile of durations; segments shorter
  than half a period of the 10 Hz low-pass (a switch right beside a dip) are not
  resolved and left out;
* ``delay_median``, ``delay_sd``: from successive submovements, the time from the peak
  speed of one to the onset of the next;
* ``accept``, ``accept_exp``, ``accept_w_ref``: the acceptance zone as a power law of the
  target width, by maximum likelihood over all tasks of the recorded number of corrections
  after the first (each trial) and the final endpoints of the recorded hits, the model run
  from the recorded switch positions with the settings above (common random numbers); the
  simulated count is the one the segmentation finds in the simulated trials, so both sides
  are counted alike; at most the whole target at every recorded width;
* ``see_sd``: the error of seeing that makes as many selections outside the target as
  recorded (bisection), alternating with the zone's fit; before it, ``aim_sd`` and
  ``speed_sd`` are scaled down by one factor when with them the model, seeing exactly,
  already misses more often than the recording allows (:func:`_miss_tolerance`);
* ``delay_*``: lognormal with the mean and SD of the recorded delays;
* ``early_a``, ``early_b``: the trials whose measured rest after the motion is 0 (the
  selection came while the speed was above 5 % of its peak), a logistic law of ID by
  maximum likelihood; its odds divided by the share of early selections that the model's
  continuations show as a rest of 0 (those made before the speed falls under 5 %);
* ``dwell_*``: over the other trials, the rest after the end of motion until the trial's
  end, less the part of it the model's own last submovements fill (their slow end below 5 % of peak speed,
  measured on the model's continuation of each recorded trial after its switch); its mean
  ``exp(dwell_a + dwell_b ID)`` by Poisson quasi-likelihood and ``dwell_sd`` from the
  spread of rest / mean (:func:`_dwell_fit`);
* ``dur_sd`` and ``delay_sd`` are then scaled by one factor (at most 1) so that the
  simulated time from the recorded switches to the selection spreads within tasks as the
  recorded one (:func:`calibration_warnings` says when that factor falls below
  :data:`TIMING_FACTOR_LOW`);
* ``latency_*``: lognormal (mean and SD) of the rest before onset (first sample above 5 % of peak speed)
  less the time the simulated ballistic phase of the same trial takes to pass 5 % of its
  peak speed (the engine starts at the DNAP's onset); 0 when the recording shows no rest
  before onset.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from dnapgen import motion

from . import _last, early_draw, early_lead, early_share, mj_left
from .model import chain

ONSET = motion.ONSET_FRAC
MIN_SEGMENT = 0.5 / motion.PEAK_CUTOFF  # s: half a period of the 10 Hz low-pass
SEE_MAX = 0.25  # the error of seeing's bound, in narrowest recorded widths (see ``see_for``)


def _robust_sd(x):
    x = np.asarray(x, float)
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else 0.0


def _lognormal_fit(x, floor):
    """(median, log-SD) of the lognormal with the mean and SD of ``x`` (moments: the log of
    near-zero rests would inflate a log-domain SD)."""
    x = np.maximum(np.asarray(x, float), floor)
    m, sd = float(np.mean(x)), float(np.std(x, ddof=1)) if x.size > 1 else 0.0
    q = 1.0 + (sd / m) ** 2
    return m / math.sqrt(q), math.sqrt(math.log(q))


def _noise_fit(r, speed, W):
    """(aim_sd, speed_sd) by maximum likelihood from the residuals ``r`` = travelled -
    gain x intended of recorded submovements: the endpoint of a submovement is taken normal
    about its plan with variance ``(aim_sd W)^2 + (speed_sd v)^2``, ``v`` the
    mean speed of the movement it completes: an aim spread in target widths plus motor noise
    proportional to speed (Meyer et al. 1988). Estimating the two together keeps each out of
    the other (the residual of a small, slow submovement is mostly aim spread)."""
    from scipy import optimize

    r, v, W = (np.asarray(x, float) for x in (r, speed, W))
    if r.size < 3:
        return 0.2, 0.05

    def nll(p):
        a, b = np.exp(p)
        var = (a * W) ** 2 + (b * v) ** 2 + 1e-18
        return 0.5 * float(np.sum(np.log(var) + r * r / var))

    res = optimize.minimize(nll, [math.log(0.2), math.log(0.05)], method="Nelder-Mead",
                            options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 4000})
    a, b = np.exp(res.x)
    return float(min(a, 10.0)), float(min(b, 10.0))


def _dwell_fit(rest, ID):
    """Selection dwell whose mean grows with the task's difficulty: ``mean = exp(a + b ID)``
    (Poisson quasi-likelihood by Newton steps: unbiased for the mean and unharmed by rests
    of zero), and the log-SD of the lognormal factor of mean 1 with the SD of ``rest /
    mean``. The recording shows the rest after the end of motion growing with ID (the
    endpoint is checked against a smaller target before the selection)."""
    y, x = np.asarray(rest, float), np.asarray(ID, float)
    X = np.c_[np.ones_like(x), x]
    if y.size < 3 or not np.any(y > 0):
        return math.log(max(float(np.mean(y)) if y.size else 0.0, 1e-3)), 0.0, 0.0
    beta = np.array([math.log(max(float(np.mean(y)), 1e-3)), 0.0])
    if np.ptp(x) > 0:
        for _ in range(50):
            m = np.exp(X @ beta)
            step = np.linalg.solve(X.T @ (X * m[:, None]), X.T @ (y - m))
            beta = beta + step
            if np.max(np.abs(step)) < 1e-12:
                break
    m = np.exp(X @ beta)
    q = 1.0 + float(np.var(y / m, ddof=1))
    return float(beta[0]), float(beta[1]), math.sqrt(math.log(q))


def segments(x, fs, i_kf, peak_frac=motion.PEAK_FRAC, dip_frac=motion.DIP_FRAC):
    """Submovements of one trial's corrective phase: list of (start, peak, end) grid
    indices, and the end-of-motion index. ``x``: displacement on the grid."""
    X = x[None, :]
    S = motion.speed(motion.lowpass(X, motion.PEAK_CUTOFF, fs), fs)[0][: x.size]
    pk = S.max()
    fast = np.flatnonzero(S > ONSET * pk)
    end = int(fast[-1]) if fast.size else x.size - 1
    end = min(max(end, i_kf + 1), x.size - 1)  # a switch on the last sample: no phase
    thr = peak_frac * pk
    j = np.arange(max(i_kf, 1), min(end, x.size - 1))
    mx = j[(S[j] > thr) & (S[j] > S[j - 1]) & (S[j] >= S[j + 1])]
    peaks = []
    for m in mx:  # merge maxima whose dip stays above dip_frac of the smaller
        if peaks and S[peaks[-1]:m + 1].min() >= dip_frac * min(S[peaks[-1]], S[m]):
            if S[m] > S[peaks[-1]]:
                peaks[-1] = int(m)
            continue
        peaks.append(int(m))
    bounds = [i_kf]
    for a, b in zip(peaks[:-1], peaks[1:]):
        bounds.append(a + int(np.argmin(S[a:b + 1])))
    bounds.append(end)
    if not peaks:
        peaks = [i_kf + int(np.argmax(S[i_kf:end + 1]))]
    return [(bounds[k], peaks[k], bounds[k + 1]) for k in range(len(peaks))], end


SEGMENT_KEYS = ("ratio", "intended", "travelled", "W", "speed", "amp_w", "dur", "delays")


def _segment_rows(x, segs, i_on, target, W, fs, out):
    """Append what the resolved segments ``segs`` of one trial (grid displacement ``x``,
    onset index ``i_on``, absolute ``target``, width ``W``) show to the lists of ``out``
    (:data:`SEGMENT_KEYS`): travelled / intended amplitude (intended at least W / 4), the
    intended and travelled amplitudes, the width, the speed of the movement each completes
    (the primary for the first), log2(1 + |travelled| / W), durations (bound to bound) and
    the delays from one segment's peak to the next one's onset."""
    for k, (a, m, b) in enumerate(segs):
        intended = target - x[a]
        travelled = x[b] - x[a]
        if (b - a) / fs < MIN_SEGMENT:  # not resolved by the 10 Hz speed
            continue
        if abs(intended) >= W / 4:
            out["ratio"].append(travelled / intended)
        out["intended"].append(intended)
        out["travelled"].append(travelled)
        out["W"].append(W)
        out["speed"].append(abs(x[b] - x[i_on]) / ((b - i_on) / fs) if k == 0
                            else abs(travelled) / ((b - a) / fs))
        out["amp_w"].append(math.log2(1 + abs(travelled) / W))
        out["dur"].append((b - a) / fs)
        if k + 1 < len(segs):
            out["delays"].append((segs[k + 1][0] - m) / fs)


def _segment_settings(seg, fs):
    """The settings the segments show, read off them directly (gain, aim_sd, speed_sd, the
    duration law and the delays: the module's docstring)."""
    ratio, dur, amp_w = (np.array(seg[k], float) for k in ("ratio", "dur", "amp_w"))
    intended, travelled = np.array(seg["intended"], float), np.array(seg["travelled"], float)
    X = np.c_[np.ones_like(amp_w), amp_w]
    (da, db), *_ = np.linalg.lstsq(X, dur, rcond=None)
    pred = np.maximum(X @ [da, db], 1e-3)
    gain = float(np.median(ratio)) if ratio.size else 1.0
    aim_sd, speed_sd = _noise_fit(travelled - gain * intended, seg["speed"], seg["W"])
    s = {"gain": gain, "speed_sd": speed_sd, "aim_sd": aim_sd,
         "dur_a": float(da), "dur_b": float(db),
         "dur_sd": float(_robust_sd(np.log(dur / pred))),
         "dur_min": float(max(np.percentile(dur, 2), MIN_SEGMENT))}
    if len(seg["delays"]) >= 3:
        s["delay_median"], s["delay_sd"] = _lognormal_fit(seg["delays"], 1.0 / fs)
    else:
        s["delay_median"], s["delay_sd"] = float(np.median(dur)) / 2, 0.3
    return s


def _time_to_onset(data):
    """Per trial, the time (s) the simulated ballistic phase (recorded alpha, fitted lam)
    takes to pass 5 % of its peak speed; None without the DNAP and lam."""
    if data.psi is None or data.lam is None:
        return None
    from dnapgen.engine import ballistic

    alpha = np.array([p["alpha"] for p in data.trials])
    b = ballistic(data.plant, data.psi, alpha, np.asarray(data.lam, float), rate=data.fs,
                  t_max=10.0)
    om = b["omega_grid"]
    ok = ~(b["stalled"] | b["timeout"])
    first = np.argmax(om > ONSET * om.max(axis=0), axis=0) / data.fs
    return np.where(ok, first, np.nan)


def _simulate_tail(x0, t0, D, W, s, z, zd, ue):
    """Per trial, the simulated time (s) from the switch at ``x0`` to the selection: the
    submovements, then the dwell (normals ``zd``), or an early selection in the last
    submovement (uniforms ``ue``: below the early share, as the corrector draws it)."""
    S, T, A, active = chain(x0, t0, D, W, s, z, s["k_max"])
    ends = np.where(active, S + T, -np.inf).max(axis=0) - t0
    sd = s["dwell_sd"]
    ID = np.log2(2 * D / W)
    early, v = early_draw(ue, early_share(s["early_a"], s["early_b"], ID))
    return np.where(early, ends - early_lead(T, A, active, W, v),
                    ends + np.exp(s["dwell_a"] + s["dwell_b"] * ID - 0.5 * sd * sd + sd * zd))


def _early_fit(rest, ID):
    """(early_a, early_b): the share of selections made while the speed is still above 5 %
    of its peak (a measured rest of 0) as a logistic law of ID, ``1 / (1 + exp(-(a + b
    ID)))``, by maximum likelihood (Newton steps, a small ridge so that a share of 0 or 1
    at the extremes stays finite); (0, 0) when there are none."""
    e = (np.asarray(rest, float) <= 0.0).astype(float)
    x = np.asarray(ID, float)
    if not e.any():
        return 0.0, 0.0
    X = np.c_[np.ones_like(x), x - x.mean()] if np.ptp(x) > 0 else np.ones((x.size, 1))
    beta = np.zeros(X.shape[1])
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-(X @ beta)))
        H = X.T @ (X * (p * (1 - p))[:, None]) + 1e-3 * np.eye(X.shape[1])
        step = np.linalg.solve(H, X.T @ (e - p) - 1e-3 * beta)
        beta = beta + step
        if np.max(np.abs(step)) < 1e-10:
            break
    if X.shape[1] == 1:
        return float(beta[0]), 0.0
    return float(beta[0] - beta[1] * x.mean()), float(beta[1])


def _detected(rec, fs, s, z):
    """Corrections after the first that the segmentation finds in simulated trials, per
    simulated trial (:func:`_counts`)."""
    return _counts(rec, _continued(rec, fs, s, z), fs)[0]


class Continued(NamedTuple):
    """The recorded trials continued by the model (:func:`_continued`)."""

    x: list
    """Per trial, the displacement from its first sample on the recording's grid."""
    i_end: np.ndarray
    """Per trial, the grid index where its last submovement ends."""
    active: np.ndarray
    """(K, n): the submovements made."""
    T: np.ndarray
    """(K, n): their durations, s."""
    A: np.ndarray
    """(K, n): their amplitudes."""
    W: np.ndarray
    """Per trial, the target width."""


def _continued(rec, fs, s, z):
    """Each recorded trial (``rec``: grid displacement, onset and switch indices, target and
    switch state) continued after its switch by the corrector's own reference (the first
    submovement a quintic from the recorded switch state, then the superposed minimum-jerk
    corrections), on the recording's grid, to 0.2 s after its last submovement, with the
    model's submovements (:class:`Continued`)."""
    from dnapgen.method.submovement import quintic

    from . import _reference_numpy

    x0 = np.array([r["x0"] for r in rec])
    t0 = np.array([r["t0"] for r in rec])
    D = np.array([r["D"] for r in rec])
    W = np.array([r["W"] for r in rec])
    S, T, A, active = chain(x0, t0, D, W, s, z, s["k_max"])
    e1 = x0 + A[0]
    coef = quintic(x0, np.array([r["om"] for r in rec]), np.array([r["ac"] for r in rec]),
                   e1, T[0])
    ends = np.where(active, S + T, -np.inf).max(axis=0)
    # every trial's samples from its switch to 0.2 s after its last submovement, in one call
    n = np.ceil((ends - t0) * fs).astype(int) + int(0.2 * fs) + 1
    trial = np.repeat(np.arange(len(rec)), n)
    start = np.cumsum(n) - n
    t = t0[trial] + (np.arange(trial.size) - start[trial]) / fs
    plan = {"t0": t0, "S": S, "T": T, "A": A, "coef": coef, "e1": e1}
    th = np.split(_reference_numpy(plan, trial, t)[0], np.cumsum(n)[:-1])
    x = [np.r_[r["pre"], th_i + r["base"]] for r, th_i in zip(rec, th)]
    i_end = np.array([r["pre"].size for r in rec]) + np.round((ends - t0) * fs).astype(int)
    return Continued(x, i_end, active, T, A, W)


def _counts(rec, cont, fs):
    """``(found, planned)`` per simulated trial (``cont``: :func:`_continued` of ``rec``):
    the corrections after the first that the segmentation finds, and those the model
    planned. Each continued
    trial is segmented exactly as a recorded trial is. Submovements that overlap, or are
    slower than 10 % of the trial's peak speed, make no peak of their own, so the model's
    planned count and the count measured on a recording are not the same quantity; the
    likelihood compares like with like through this."""
    x, active = cont.x, cont.active
    found = np.array([len(segments(x_i, fs, r["pre"].size)[0]) - 1
                      for r, x_i in zip(rec, x)], float)
    return found, active[1:].sum(axis=0)


def _still_before_rest(cont, fs):
    """Per simulated trial (``cont``: :func:`_continued`), the time (s) from where its speed (18 Hz,
    as the motion metrics measure it) last exceeds 5 % of its peak to where its last
    submovement ends: what the measured rest after the motion holds before the dwell
    starts (the slow end of the last submovement, and whole corrections too slow to pass
    the threshold)."""
    x, i_end = cont.x, cont.i_end
    out = np.empty(len(x))
    for k, x_i in enumerate(x):  # a calibration of a few hundred trials, not a hot path
        S = motion.speed(motion.lowpass(x_i[None, :], motion.CUTOFF, fs), fs)[0]
        fast = np.flatnonzero(S > ONSET * S.max())
        out[k] = max(i_end[k] - (fast[-1] if fast.size else i_end[k]), 0) / fs
    return out


def _early_shows(cont, fs, v):
    """Per simulated trial (``cont``: :func:`_continued`), whether an early selection at the
    share ``v`` (uniforms) of its window (:func:`early_window`) would be measured as a rest of
    0 after the motion: the trial cut there, filtered and thresholded as a recording is, is
    still above 5 % of its peak speed at its last sample."""
    x = cont.x
    cut = cont.i_end - np.round(early_lead(cont.T, cont.A, cont.active, cont.W, v) * fs).astype(int)
    out = np.empty(len(x), bool)
    for k, x_i in enumerate(x):  # a calibration of a few hundred trials, not a hot path
        x_k = x_i[: max(int(cut[k]), 2) + 1]
        S = motion.speed(motion.lowpass(x_k[None, :], motion.CUTOFF, fs), fs)[0]
        out[k] = S[-1] > ONSET * S.max()
    return out


def _zone_nll(x0, t0, D, W, s, z, task, n_rec, task_rec, e_hit, task_hit, ratio=None):
    """Negative log-likelihood of the recorded corrective behaviour under the model run from
    the recorded switches with settings ``s``, summed over tasks: the number of corrections
    after the first of every recorded trial (Poisson about the task's simulated mean) and the
    final endpoint of every recorded hit, in target widths (normal about the task's simulated
    hits' mean and SD). Misses are left to the error of seeing: one gross miss would
    otherwise set a task's spread."""
    _, _, A, active = chain(x0, t0, D, W, s, z, s["k_max"])
    n = active[1:].sum(axis=0)
    e = (x0 + A.sum(axis=0) - D) / W
    hit = np.abs(e) <= 0.5
    nll = 0.0
    for g in np.unique(task_rec):
        sel = task == g
        mu = max(float(n[sel].mean()) * (1.0 if ratio is None else ratio[g]), 1e-3)
        y = n_rec[task_rec == g]
        nll += float(np.sum(mu - y * math.log(mu)))
        eh = e[sel & hit]
        y = e_hit[task_hit == g]
        if y.size and eh.size > 2:
            m, sd = float(eh.mean()), max(float(eh.std()), 1e-3)
            nll += float(np.sum(math.log(sd) + 0.5 * ((y - m) / sd) ** 2))
    return nll


def _zone_law(x0, t0, D, W, s, z, task, n_rec, task_rec, e_hit, task_hit, ratio=None):
    """(accept, accept_exp, accept_w_ref): the acceptance zone as a power law of the target
    width, by maximum likelihood (:func:`_zone_nll`) over all tasks jointly. Parametrised by
    the accepted share at the smallest and at the largest recorded width, each at most the
    whole target (an endpoint seen outside the target is corrected); with one width, one
    share. ``accept_w_ref`` is the geometric mean of the recorded widths, where ``accept``
    is the share."""
    widths = np.unique(W)
    w_ref = float(np.exp(np.mean(np.log(widths))))
    lo_w, hi_w = float(widths.min()), float(widths.max())
    span = math.log(hi_w / lo_w) if hi_w > lo_w else 0.0

    def law(p):
        a_lo = min(math.exp(p[0]), 1.0)
        a_hi = min(math.exp(p[-1]), 1.0)
        q = math.log(a_hi / a_lo) / span if span > 0 else 0.0
        return a_lo * (w_ref / lo_w) ** q, q

    def f(p):
        a, q = law(p)
        return _zone_nll(x0, t0, D, W, {**s, "accept": a, "accept_exp": q,
                                         "accept_w_ref": w_ref},
                         z, task, n_rec, task_rec, e_hit, task_hit, ratio)

    # a grid, then a finer one about its best (under common random numbers the likelihood
    # is a step function of the zone, on which a simplex search stalls)
    grid = np.linspace(math.log(0.25), 0.0, 15)
    step = float(grid[1] - grid[0])
    pts = [(u, v) for u in grid for v in grid] if span > 0 else [(u,) for u in grid]
    best = min((f(p), p) for p in pts)
    fine = np.arange(-3, 4) * step / 4
    pts = ([(best[1][0] + i, best[1][1] + j) for i in fine for j in fine] if span > 0
           else [(best[1][0] + i,) for i in fine])
    best = min(best, min((f(p), p) for p in pts))
    a, q = law(best[1])
    return float(a), float(q), w_ref


def _bisect_below(f, want, lo, hi, steps):
    """``(lo, hi)`` after ``steps`` halvings of ``[lo, hi]`` toward where the increasing
    ``f`` crosses ``want`` (``f(lo) <= want < f(hi)`` kept)."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if f(mid) > want:
            hi = mid
        else:
            lo = mid
    return lo, hi


def _within_sd(x, groups):
    """SD within groups (pooled variance over groups of 2 or more)."""
    num, den = 0.0, 0
    for g in np.unique(groups):
        v = x[groups == g]
        if v.size > 1:
            num += float(np.sum((v - v.mean()) ** 2))
            den += v.size - 1
    return math.sqrt(num / den) if den else 0.0


def calibrate(data) -> dict:
    """Settings of ``submove`` from a :class:`dnapgen.interfaces.CalibrationData`."""
    fs = float(data.fs)
    seg = {k: [] for k in SEGMENT_KEYS}
    n_after, x_switch, ID_, t_switch = [], [], [], []
    rest_after, rest_before, D_, W_, T_, err, tail_T = [], [], [], [], [], [], []
    rec = []
    for p in data.trials:
        x = np.asarray(p["grid_theta"], float)
        i_kf = int(p["i_kf"])
        segs, end = segments(x, fs, i_kf)
        # the fit's target is relative to the ballistic onset; the grid starts at the first sample
        i_on = int(p["i_on"])
        target, W = float(p["target"]) + x[i_on], float(p["W"])
        n_after.append(len(segs) - 1)
        v = np.gradient(x) * fs
        rec.append({"pre": x[:i_kf], "base": x[i_on], "x0": x[i_kf] - x[i_on],
                    "t0": (i_kf - i_on) / fs, "D": target - x[i_on], "W": W,
                    "om": v[i_kf], "ac": np.gradient(v)[i_kf] * fs})
        x_switch.append(x[i_kf] - x[i_on])
        t_switch.append((i_kf - i_on) / fs)
        _segment_rows(x, segs, i_on, target, W, fs, seg)
        S = motion.speed(motion.lowpass(x[None, :], motion.CUTOFF, fs), fs)[0]
        fast = np.flatnonzero(S > ONSET * S.max())
        # the measured rest: from where speed last exceeds 5 % of peak to the trial's end
        rest_after.append((x.size - 1 - fast[-1]) / fs)
        rest_before.append(fast[0] / fs)
        tail_T.append((x.size - 1 - i_kf) / fs)
        D_.append(p["D"])
        W_.append(W)
        ID_.append(math.log2(2 * p["D"] / W))
        T_.append(target - x[i_on])
        err.append((x[-1] - target) / W)
    s = _segment_settings(seg, fs)
    dur = np.array(seg["dur"])
    t5 = _time_to_onset(data)
    lat = np.array(rest_before) - (np.nan_to_num(t5, nan=0.0) if t5 is not None else 0.0)
    if np.median(lat) > 1.0 / fs:
        s["latency_median"], s["latency_sd"] = _lognormal_fit(lat, 1.0 / fs)
    else:
        s["latency_median"], s["latency_sd"] = 0.0, 0.0
    # acceptance zone: as many corrections after the first as recorded
    x0 = np.array(x_switch)
    Tg, Wg = np.array(T_), np.array(W_)
    reps = 50
    # common random numbers (a fixed stream: the calibration is deterministic)
    z = np.random.default_rng(20140401).standard_normal((reps * x0.size, 6, 5)).clip(-4, 4)
    x0r, t0r, Dr, Wr = (np.tile(v, reps) for v in (x0, np.array(t_switch), Tg, Wg))
    want = float(np.mean(n_after))
    s["k_max"] = 6
    task = np.unique(np.c_[D_, W_], axis=0, return_inverse=True)[1].ravel()
    taskr = np.tile(task, reps)
    n_rec, e_rec = np.array(n_after, float), np.array(err)
    hit_rec = np.abs(e_rec) <= 0.5

    def law_for(see_sd, ratio):
        """The acceptance zone's law fitted with this error of seeing and these detection
        ratios."""
        a, q, w_ref = _zone_law(x0r, t0r, Dr, Wr, {**s, "see_sd": see_sd}, z, taskr, n_rec,
                                task, e_rec[hit_rec], task[hit_rec], ratio)
        return {"accept": a, "accept_exp": q, "accept_w_ref": w_ref}

    reps_det = 8
    z_det = np.random.default_rng(20140403).standard_normal((reps_det * len(rec), 6, 5))
    z_det = z_det.clip(-4, 4)
    task_det = np.tile(task, reps_det)

    rec_det = rec * reps_det
    last = {}  # the latest continuation of the recorded trials (the dwell's fit reuses it)

    def detection_ratio(st):
        """Per task: corrections the segmentation finds in simulated trials over those the
        model planned (the same draws), 1 where none were planned."""
        last["cont"] = _continued(rec_det, fs, st, z_det)
        found, planned = _counts(rec_det, last["cont"], fs)
        out = {}
        for g in np.unique(task):
            sel = task_det == g
            out[g] = float(found[sel].mean() / planned[sel].mean()) if planned[sel].any() else 1.0
        return out

    ue_miss = np.random.default_rng(20140406).uniform(size=x0r.size)
    IDr = np.log2(2 * Dr / Wr)

    def miss_rate(see_sd, law):
        """Share of the simulated trials selected outside the target: at the final endpoint,
        or for an early selection (once its law is fitted) that endpoint less the last
        submovement's minimum-jerk share still to go."""
        st = {**s, **law, "see_sd": see_sd}
        _, T, A, act = chain(x0r, t0r, Dr, Wr, st, z, 6)
        end = x0r + A.sum(axis=0)
        p = early_share(st.get("early_a", 0.0), st.get("early_b", 0.0), IDr)
        if p.any():
            early, v = early_draw(ue_miss, p)
            u = 1.0 - early_lead(T, A, act, Wr, v) / _last(T, act)
            end = np.where(early, end - mj_left(u) * _last(A, act), end)
        return float(np.mean(np.abs(end - Dr) > Wr / 2))

    def see_for(law):
        """The error of seeing that selects outside the target as often as recorded
        (bisection; 0 when the recording never misses), at most :data:`SEE_MAX` of the
        narrowest recorded width: a cursor at that target's centre is then seen outside it
        in under 5 % of looks. A subject who saw worse would correct centred endpoints at
        random, and its corrective phase would follow the error of seeing rather than the
        endpoint (with a bound of half the narrowest width, MT of the fitted subject rose by
        a quarter where its recording missed often)."""
        lo, hi = 0.0, SEE_MAX * float(Wg.min())
        if want_miss == 0:
            return 0.0
        if miss_rate(hi, law) <= want_miss:
            return hi
        lo, hi = _bisect_below(lambda v: miss_rate(v, law), want_miss, lo, hi, 20)
        return 0.5 * (lo + hi)

    def noise_for(law):
        """The share of the segments' endpoint noise (aim and speed, one factor) with which
        the model, seeing exactly, misses no more often than the recording allows (at most
        :func:`_miss_tolerance` above its miss rate), by bisection; 1 when the measured noise
        already does. Too much noise for the zone makes corrections that do not converge
        within ``k_max`` submovements, and each such trial ends outside the target."""
        def misses(f):
            s["aim_sd"], s["speed_sd"] = f * noise0[0], f * noise0[1]
            return miss_rate(0.0, law)

        if misses(1.0) <= miss_limit:
            return 1.0
        lo, _ = _bisect_below(misses, want_miss, 0.0, 1.0, 20)
        misses(lo)
        return lo

    # the zone and the error of seeing, alternately (each given the other), the second and
    # third time with the count compared as the segmentation finds it; where the measured
    # endpoint noise makes the model miss more often than the recording, the noise is
    # scaled down first (then the error of seeing adds no misses)
    want_miss = float(np.mean(~hit_rec))
    miss_tol = _miss_tolerance(want_miss, hit_rec.size)
    miss_limit = want_miss + miss_tol
    noise0 = (s["aim_sd"], s["speed_sd"])
    noise_f = 1.0
    ratio = None
    s["see_sd"] = 0.0
    for _ in range(3):
        law = law_for(s["see_sd"], ratio)
        noise_f = noise_for(law)
        s["see_sd"] = see_for(law)
        ratio = detection_ratio({**s, **law})
    s.update(law)
    sim_miss = miss_rate(s["see_sd"], law)
    # the dwell starts where the last submovement ends; the measured rest starts earlier,
    # where speed falls below 5 % of peak: the dwell is the recorded rest less that part,
    # taken from the model's own continuation of each recorded trial (its mean over draws),
    # the one the last detection ratio was measured on: its settings are the final ones
    still = _still_before_rest(last["cont"], fs).reshape(reps_det, -1).mean(axis=0)
    # selections made before the motion ends (a measured rest of 0) are early selections;
    # the dwell is fitted on the others. An early selection shows as a rest of 0 only when
    # it comes before the speed falls below 5 % of peak: the odds planned are the odds
    # measured over the share of early selections that do on the model's continuations,
    # cut where each would be made and measured as a recording (weighted by the measured
    # law at each trial's ID; exact where the share is small)
    ra = np.array(rest_after)
    a_e, b_e = _early_fit(ra, ID_)
    s["early_a"], s["early_b"] = a_e, b_e
    if (a_e, b_e) != (0.0, 0.0):
        wt = early_share(a_e, b_e, np.tile(np.array(ID_), reps_det))
        v = np.random.default_rng(20140405).uniform(size=wt.size)
        shows = float(np.sum(wt * _early_shows(last["cont"], fs, v)) / np.sum(wt))
        s["early_a"] = a_e - math.log(max(shows, 0.2))
        # early selections miss too: the error of seeing again
        s["see_sd"] = see_for(law)
        sim_miss = miss_rate(s["see_sd"], law)
    late = ra > 0.0
    s["dwell_a"], s["dwell_b"], s["dwell_sd"] = _dwell_fit(
        np.maximum(ra[late] - still[late], 0.0), np.array(ID_)[late])
    zd = np.random.default_rng(20140402).standard_normal(x0r.size).clip(-4, 4)
    ue = np.random.default_rng(20140404).uniform(size=x0r.size)
    # timing noise: the spread of segment durations and delays measured bound to bound
    # overstates it (neighbouring segments share a boundary, so an error in where the speed
    # dip falls lengthens one and shortens the next, and drawn independently those errors
    # add up); both log-SDs are scaled by one factor so that the simulated time from the
    # recorded switches to the selection spreads within tasks as the recorded one
    rec_sd = _within_sd(np.array(tail_T), task)
    sd0 = (s["dur_sd"], s["delay_sd"])

    def spread(c):
        s.update(dur_sd=c * sd0[0], delay_sd=c * sd0[1])
        return _within_sd(_simulate_tail(x0r, t0r, Dr, Wr, s, z, zd, ue), taskr)

    lo, hi = 0.0, 1.0
    if spread(hi) <= rec_sd:
        lo = hi
    elif spread(lo) >= rec_sd:
        hi = lo
    lo, hi = _bisect_below(spread, rec_sd, lo, hi, 30 if lo < hi else 0)
    c = 0.5 * (lo + hi)
    s.update(dur_sd=c * sd0[0], delay_sd=c * sd0[1])
    sim = _simulate_tail(x0r, t0r, Dr, Wr, s, z, zd, ue)
    _, _, _, act = chain(x0r, t0r, Dr, Wr, s, z, 6)
    s["diagnostics"] = {"recorded_corrections_after_first": want,
                        "detected_over_planned_corrections": {
                            f"{D_[int(np.flatnonzero(task == g)[0])]:.6g},"
                            f"{W_[int(np.flatnonzero(task == g)[0])]:.6g}": v
                            for g, v in ratio.items()},
                        "simulated_corrections_after_first": float(act[1:].sum(axis=0).mean()),
                        "segments": int(dur.size),
                        "recorded_miss_rate": want_miss, "simulated_miss_rate": sim_miss,
                        "recorded_within_task_sd_switch_to_end_s":
                            _within_sd(np.array(tail_T), task),
                        "simulated_within_task_sd_switch_to_end_s": _within_sd(sim, taskr),
                        "timing_sd_factor": c,
                        "endpoint_noise_factor": noise_f,
                        "recorded_mean_switch_to_end_s": float(np.mean(tail_T)),
                        "simulated_mean_switch_to_end_s": float(np.mean(sim))}
    warnings = calibration_warnings(c, sd0, _within_sd(sim, taskr), rec_sd, want_miss,
                                    sim_miss, s["see_sd"], noise_f, noise0, miss_tol)
    if warnings:
        s["diagnostics"]["warnings"] = warnings
    return s


TIMING_FACTOR_LOW = 0.25  # below this share of the measured timing log-SDs, say so


def _miss_tolerance(rate, n):
    """How far from a recorded miss rate ``rate`` (of ``n`` trials) a simulated one may lie
    before it is not the same subject: two binomial standard errors, at a rate of at least
    one miss in ``n``."""
    p = max(rate, 1.0 / max(n, 1))
    return 2.0 * math.sqrt(p * (1.0 - p) / max(n, 1))


def calibration_warnings(c, sd0, sim_sd, rec_sd, want_miss=0.0, sim_miss=0.0, see_sd=0.0,
                         noise_f=1.0, noise0=(0.0, 0.0), miss_tol=1.0):
    """One line per figure of this calibration a user should know of (``dnapgen fit``
    prints them and keeps them in the profile's ``diagnostics.warnings``):

    * the timing log-SDs scaled far below what the segments measure, with the measured
      values beside them. That happens when the corrections the model makes already spread
      the time from switch to selection as much as (or more than) the recording's, so the
      subject's own variability of submovement durations and delays is mostly not in the
      profile;
    * a recorded miss rate the error of seeing cannot reach within one binomial standard
      error (``miss_tol / 2``; it stops at its bound, a quarter of the narrowest recorded
      target width): the profile then misses less often than its subject;
    * the endpoint noise scaled below what the segments measure, with the measured values
      beside it: with the measured noise the model's corrections did not converge inside
      the target within ``k_max`` submovements as often as the recording's did;
    * a simulated miss rate still above the recorded one by more than ``miss_tol`` (two
      binomial standard errors, :func:`_miss_tolerance`)."""
    out = []
    if c < TIMING_FACTOR_LOW:
        out.append(f"submovement timing noise scaled to {c:.2f} of what the recording's "
                   f"segments measure (dur_sd {c * sd0[0]:.3f}, raw {sd0[0]:.3f}; delay_sd "
                   f"{c * sd0[1]:.3f}, raw {sd0[1]:.3f}): the simulated time from switch to "
                   f"selection spreads {sim_sd:.3f} s within tasks against the recorded "
                   f"{rec_sd:.3f} s" + (" even with none" if c == 0 else ""))
    if sim_miss < want_miss - 0.5 * miss_tol:
        out.append(f"miss rate {sim_miss:.3f} against the recorded {want_miss:.3f} with the "
                   f"error of seeing at its bound ({see_sd:.3g} in the profile's unit, a quarter "
                   "of the narrowest target): the recorded misses are farther outside the target than "
                   "a subject who corrects what it sees would leave them (gross misses are not "
                   "modelled)")
    if noise_f < 1.0:
        out.append(f"submovement endpoint noise scaled to {noise_f:.2f} of what the recording's "
                   f"segments measure (aim_sd {noise_f * noise0[0]:.3f}, raw {noise0[0]:.3f}; "
                   f"speed_sd {noise_f * noise0[1]:.3f}, raw {noise0[1]:.3f}): with the measured "
                   "noise the model's corrections ended outside the target more often than the "
                   f"recorded {want_miss:.3f} of trials")
    if sim_miss > want_miss + miss_tol:
        out.append(f"miss rate {sim_miss:.3f} against the recorded {want_miss:.3f}: the profile "
                   "misses more often than its subject")
    return out

"""Calibration of ``submove`` from the recording's corrective phases.

Per recorded trial (the fit's filtered displacement on its uniform grid), with the motion
metrics' conventions (:mod:`dnapgen.motion`): speed after a 10 Hz low-pass; end of motion =
last sample above 5 % of peak speed; the corrective phase runs from the switch ``k_f`` to
the end of motion. Its speed peaks (maxima above 10 % of peak, split by dips below 70 % of
the smaller one) are its submovements, bounded by the switch, the dips and the end of
motion. Each submovement gives its onset (its start bound), duration (bound to bound),
intended amplitude (target - position at onset) and travelled amplitude.

* ``gain``, ``amp_sd``: median and robust SD of travelled / intended amplitude (over
  submovements with an intended amplitude of at least W / 4, where the ratio is defined
  well);
* ``dur_a``, ``dur_b``, ``dur_sd``: least squares of duration on log2(1 + |A| / W), log-SD
  of the residual ratio; ``dur_min``: the 2nd percentile of durations; segments shorter
  than half a period of the 10 Hz low-pass (a switch right beside a dip) are not
  resolved and left out;
* ``delay_median``, ``delay_sd``: from successive submovements, the time from the peak
  speed of one to the onset of the next;
* ``aim_sd``: robust SD of the final endpoint error in target widths (the spread left when
  the corrections stop);
* ``accept``: the acceptance zone (in half widths) for which the model, run from the
  recorded switch positions with the settings above, makes as many submovements after the
  first as the recording (bisection; common random numbers, so the count is monotone),
  at most 1 (an endpoint seen outside the target is corrected);
* ``dwell_*``, ``delay_*``: lognormals with the mean and SD of the recorded values;
  ``dwell``: the rest after the end of motion until the trial's end;
* ``latency_*``: lognormal (mean and SD) of the rest before onset (first sample above 5 % of peak speed)
  less the time the simulated ballistic phase of the same trial takes to pass 5 % of its
  peak speed (the engine starts at the DNAP's onset); 0 when the recording shows no rest
  before onset.
"""

from __future__ import annotations

import math

import numpy as np
from dnapgen import motion

from .model import chain

ONSET = motion.ONSET_FRAC
MIN_SEGMENT = 0.5 / motion.PEAK_CUTOFF  # s: half a period of the 10 Hz low-pass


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
    gain x intended of recorded submovements: the model's endpoint of a submovement is
    normal about its plan with variance ``(gain aim_sd W)^2 + (speed_sd v)^2``, ``v`` the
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
    end = max(end, i_kf + 1)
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


def _tail(A, T, v):
    """Time before the end of a minimum-jerk submovement of amplitude ``A`` and duration
    ``T`` during which its speed 30 A / T s^2 (1 - s)^2 stays below ``v``."""
    if A <= 0 or T <= 0:
        return 0.0
    c = min(v * T / A, 1.875) / 30.0  # s (1 - s) = sqrt(c), smaller root
    return float(T * 0.5 * (1.0 - math.sqrt(max(1.0 - 4.0 * math.sqrt(c), 0.0))))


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


def _simulate_count(x0, t0, D, W, s, accept, z, k_max):
    """Mean number of submovements after the first, from switch positions ``x0``."""
    _, _, _, active = chain(x0, t0, D, W, {**s, "accept": accept}, z, k_max)
    return float(active[1:].sum(axis=0).mean())


def _simulate_tail(x0, t0, D, W, s, z, zd):
    """Per trial, the simulated time (s) from the switch at ``x0`` to the selection: the
    submovements, then the dwell (normals ``zd``)."""
    S, T, _, active = chain(x0, t0, D, W, s, z, s["k_max"])
    ends = np.where(active, S + T, -np.inf).max(axis=0) - t0
    sd = s["dwell_sd"]
    ID = np.log2(2 * D / W)
    return ends + np.exp(s["dwell_a"] + s["dwell_b"] * ID - 0.5 * sd * sd + sd * zd)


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
    ratio, amp_w, dur, delays, n_after, x_switch = [], [], [], [], [], []
    intended_, travelled_, seg_W_, ID_, speed_, t_switch = [], [], [], [], [], []
    rest_after, rest_before, D_, W_, T_, err, tail_T = [], [], [], [], [], [], []
    for p in data.trials:
        x = np.asarray(p["grid_theta"], float)
        i_kf = int(p["i_kf"])
        segs, end = segments(x, fs, i_kf)
        # the fit's target is relative to the ballistic onset; the grid starts at the first sample
        i_on = int(p["i_on"])
        target, W = float(p["target"]) + x[i_on], float(p["W"])
        n_after.append(len(segs) - 1)
        x_switch.append(x[i_kf] - x[i_on])
        t_switch.append((i_kf - i_on) / fs)
        for k, (a, m, b) in enumerate(segs):
            intended = target - x[a]
            travelled = x[b] - x[a]
            if (b - a) / fs < MIN_SEGMENT:  # not resolved by the 10 Hz speed
                continue
            if abs(intended) >= W / 4:
                ratio.append(travelled / intended)
            intended_.append(intended)
            travelled_.append(travelled)
            seg_W_.append(W)
            # the speed of the movement this one completes (the primary for the first)
            speed_.append(abs(x[b] - x[i_on]) / ((b - i_on) / fs) if k == 0
                          else abs(travelled) / ((b - a) / fs))
            amp_w.append(math.log2(1 + abs(travelled) / W))
            dur.append((b - a) / fs)
            if k + 1 < len(segs):
                delays.append((segs[k + 1][0] - m) / fs)
        S = motion.speed(motion.lowpass(x[None, :], motion.CUTOFF, fs), fs)[0]
        fast = np.flatnonzero(S > ONSET * S.max())
        # the dwell starts where the last (minimum-jerk) submovement ends exactly; the
        # recorded rest starts where speed falls below 5 % of peak, the tail of that
        # submovement earlier
        a, _, b = segs[-1]
        rest_after.append((x.size - 1 - fast[-1]) / fs
                          - _tail(abs(x[b] - x[a]), (b - a) / fs, ONSET * S.max()))
        rest_before.append(fast[0] / fs)
        tail_T.append((x.size - 1 - i_kf) / fs)
        D_.append(p["D"])
        W_.append(W)
        ID_.append(math.log2(2 * p["D"] / W))
        T_.append(target - x[i_on])
        err.append((x[-1] - target) / W)
    ratio, dur, amp_w = np.array(ratio), np.array(dur), np.array(amp_w)
    intended, travelled, seg_W = np.array(intended_), np.array(travelled_), np.array(seg_W_)
    speed = np.array(speed_)
    X = np.c_[np.ones_like(amp_w), amp_w]
    (da, db), *_ = np.linalg.lstsq(X, dur, rcond=None)
    pred = np.maximum(X @ [da, db], 1e-3)
    gain = float(np.median(ratio)) if ratio.size else 1.0
    aim_sd, speed_sd = _noise_fit(travelled - gain * intended, speed, seg_W)
    s = {"gain": gain, "speed_sd": speed_sd, "aim_sd": aim_sd,
         "dur_a": float(da), "dur_b": float(db),
         "dur_sd": float(_robust_sd(np.log(dur / pred))),
         "dur_min": float(max(np.percentile(dur, 2), MIN_SEGMENT))}
    if len(delays) >= 3:
        s["delay_median"], s["delay_sd"] = _lognormal_fit(delays, 1.0 / fs)
    else:
        s["delay_median"], s["delay_sd"] = float(np.median(dur)) / 2, 0.3
    s["dwell_a"], s["dwell_b"], s["dwell_sd"] = _dwell_fit(np.maximum(rest_after, 0.0), ID_)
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

    def accept_for(see_sd):
        """The acceptance zone that makes as many submovements after the first as recorded
        (bisection; common random numbers, so the count is monotone), at most 1 (an
        endpoint seen outside the target is corrected)."""
        lo, hi = 0.0, 10.0
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if _simulate_count(x0r, t0r, Dr, Wr, {**s, "see_sd": see_sd}, mid, z, 6) > want:
                lo = mid
            else:
                hi = mid
        return float(min(0.5 * (lo + hi), 1.0))

    def miss_rate(see_sd):
        acc = accept_for(see_sd)
        _, _, A, _ = chain(x0r, t0r, Dr, Wr, {**s, "see_sd": see_sd, "accept": acc}, z, 6)
        return float(np.mean(np.abs(x0r + A.sum(axis=0) - Dr) > Wr / 2)), acc

    # the error of seeing: as many selections outside the target as recorded
    want_miss = float(np.mean(np.abs(np.array(err)) > 0.5))
    see_lo, see_hi = 0.0, 2.0
    if want_miss > 0 and miss_rate(see_hi)[0] > want_miss:
        for _ in range(20):
            mid = 0.5 * (see_lo + see_hi)
            if miss_rate(mid)[0] > want_miss:
                see_hi = mid
            else:
                see_lo = mid
        s["see_sd"] = 0.5 * (see_lo + see_hi)
    else:
        s["see_sd"] = 0.0 if want_miss == 0 else see_hi
    sim_miss, s["accept"] = miss_rate(s["see_sd"])
    task = np.unique(np.c_[D_, W_], axis=0, return_inverse=True)[1].ravel()
    taskr = np.tile(task, reps)
    zd = np.random.default_rng(20140402).standard_normal(x0r.size).clip(-4, 4)
    # timing noise: the spread of segment durations and delays measured bound to bound
    # overstates it (neighbouring segments share a boundary, so an error in where the speed
    # dip falls lengthens one and shortens the next, and drawn independently those errors
    # add up); both log-SDs are scaled by one factor so that the simulated time from the
    # recorded switches to the selection spreads within tasks as the recorded one
    rec_sd = _within_sd(np.array(tail_T), task)
    sd0 = (s["dur_sd"], s["delay_sd"])

    def spread(c):
        s.update(dur_sd=c * sd0[0], delay_sd=c * sd0[1])
        return _within_sd(_simulate_tail(x0r, t0r, Dr, Wr, s, z, zd), taskr)

    lo, hi = 0.0, 1.0
    if spread(hi) <= rec_sd:
        lo = hi
    elif spread(lo) >= rec_sd:
        hi = lo
    for _ in range(30 if lo < hi else 0):
        mid = 0.5 * (lo + hi)
        if spread(mid) > rec_sd:
            hi = mid
        else:
            lo = mid
    c = 0.5 * (lo + hi)
    s.update(dur_sd=c * sd0[0], delay_sd=c * sd0[1])
    sim = _simulate_tail(x0r, t0r, Dr, Wr, s, z, zd)
    s["diagnostics"] = {"recorded_corrections_after_first": want, "segments": int(dur.size),
                        "recorded_miss_rate": want_miss, "simulated_miss_rate": sim_miss,
                        "recorded_within_task_sd_switch_to_end_s":
                            _within_sd(np.array(tail_T), task),
                        "simulated_within_task_sd_switch_to_end_s": _within_sd(sim, taskr),
                        "timing_sd_factor": c,
                        "recorded_mean_switch_to_end_s": float(np.mean(tail_T)),
                        "simulated_mean_switch_to_end_s": float(np.mean(sim))}
    return s

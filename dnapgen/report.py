"""Validation report: is this population human? (method note, section 1; paper Figs. 2, 6-8).

A population (generated, or read back through an exporter's ``read``) and/or recorded trials
(read through the reader components, preprocessed by :func:`dnapgen.fit.preprocess`) are put
on a common representation, :class:`TraceSet`: arrays ``(n_trials, n_samples)`` (population
axis first) of displacement, velocity and acceleration on a uniform 500 Hz grid from movement
onset (``t = 0``), NaN after each trial's end, plus per-trial quantities (task, MT, end of the
ballistic phase ``t_b``, ballistic limit ``alpha``, velocity at the hand-over). Every metric is
a vectorised function of a TraceSet, so the same code measures simulated and real trials.

Characteristics (method note, section 1) and how they are measured here:

C1 acceleration: per trial the largest jump of acceleration between consecutive 500 Hz samples
   relative to the trial's peak |acceleration| (whole movement); the correlation of the
   acceleration over the ballistic phase ``[0, t_b]`` with the least-squares one-period sine
   ``A sin(2 pi t / t_b) + B cos(2 pi t / t_b) + C``; the ratio of the acceleration period
   (onset to peak velocity) to the deceleration period (peak velocity to ``t_b``).
C2 uniqueness: per task, pairwise RMS distance between displacement trajectories (each held
   at its final value after it ends), the minimum relative to D, and the count of exactly
   identical trials.
C3 positional variance: per task, the variance over trials of the position at time t (each
   trial held at its end point after it ends; for recordings the position along the axis
   with the target centre at D, since their start points scatter around the previous
   target); its peak over its endpoint value (the variance of the final positions) and the
   peak time over the task's median MT.
C4 velocity (ballistic phase ``[0, t_b]``): share of single-peaked traces (no rise or fall
   against the trend larger than 5 % of the peak velocity), skewness of v(t) read as a
   distribution over t, time-to-peak over ``t_b``.
C5 Fitts' law: least squares of the per-task mean MT on ID (a, b, r^2), throughput (mean over
   tasks of ID / mean MT, bit/s), relative spread of the mean MT across D at equal ID.
C6 temporal variability: coefficient of variation of MT per task, MT percentiles.
Energy: the balance of method note section 5 along every ballistic phase (the profile's psi
   from the manifest; plants that give their stored energy and dissipated power, see
   :class:`dnapgen.interfaces.Plant`).
Hand-over: velocity at the end of the ballistic phase over ``alpha / t_b``; share of stalled
   trials.

MT is the trial's movement time as the generator defines it (onset to selection, the
recorded latency before onset included as a dwell) and, for recordings, the trial duration
(GoFitts: selection to selection), the quantity the profile's timing was calibrated on; the
timing metrics (C5, C6, MT tests) use every recorded trial read, also those whose k_f could
not be detected. ``t_b`` is the engine's ballistic phase for simulated trials and onset to
k_f (:func:`dnapgen.fit.preprocess`, robust rules) for recorded ones.

Every threshold, with the reason for its value, is in :data:`THRESHOLDS`; each
characteristic's object in ``metrics.json`` repeats the threshold it was held to.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import signal, stats

from . import __version__
from .errors import DnapgenError, RecordingError
from .validate import positive, whole

RATE = 500.0  # Hz: the grid every metric is measured on (the paper's and the filter's rate)
MAX_PER_TASK = 2000  # trajectories kept per task (timing metrics use every trial)

THRESHOLDS = {
    "C1": {
        "max_jump_rel": 0.25,
        "sine_r_median": 0.9,
        "accel_decel_ratio_median": [0.5, 2.0],
        "why": "acceleration jumps between 500 Hz samples no larger than the recorded trials "
               "show after the paper's filter (15-25 % of peak on the shipped recording, "
               "issue 2): the largest over all trials <= the largest recorded one (the "
               "recordings given, else the profile's fit diagnostics, else 0.25); a "
               "one-period sine fits the "
               "ballistic acceleration (median r >= 0.9; a square or trapezoidal profile "
               "reaches about 0.9 only with a discontinuity, which the jump test catches); "
               "'about equal' acceleration and deceleration periods: median ratio in "
               "[0.5, 2]",
    },
    "C2": {
        "identical_pairs": 0,
        "min_distance_rel_gt": 0.0,
        "why": "every trial unique (method note C2): no two trials of a task identical, "
               "smallest pairwise RMS distance > 0",
    },
    "C3": {
        "peak_endpoint_ratio_min": 3.0,
        "applies_to_ID_ge": 3.0,
        "peak_location": [0.05, 0.9],
        "why": "issue 2 acceptance: for tasks with ID >= 3 the positional variance peaks "
               "mid-movement at >= 3x its endpoint value; mid-movement: the peak lies "
               "between 5 % and 90 % of the task's median MT (it rises and falls)",
    },
    "C4": {
        "single_peak_share_min": 0.9,
        "time_to_peak_median": [0.3, 0.7],
        "skewness_median_abs_max": 1.0,
        "why": "bell-shaped primary velocity: >= 90 % of traces single-peaked (5 % "
               "tolerance), peak in the middle part of the primary movement (median "
               "time-to-peak / t_b in [0.3, 0.7]) and a moderately skewed bell "
               "(|median skewness| <= 1)",
    },
    "C5": {
        "r2_min": 0.9,
        "slope_min": 0.05,
        "equal_ID_spread_max": 0.2,
        "why": "issue 2 acceptance: mean MT vs ID linear with r^2 >= 0.9; MT grows with ID "
               "(slope >= 0.05 s/bit, a tenth of the recorded 0.365 s/bit); equal ID with "
               "different D gives equal MT within 20 % (the recorded task means carry "
               "6-12 % standard error each, so recorded equal-ID tasks differ by up to "
               "~18 %)",
    },
    "C6": {
        "cv_range": [0.03, 0.40],
        "why": "issue 2 acceptance: MT varies from trial to trial, coefficient of variation "
               "between 3 % and 40 % for every task",
    },
    "energy": {
        "max_rel_residual": 1e-3,
        "why": "issue 2 acceptance: the energy balance of method note section 5 holds along "
               "every ballistic phase within 1e-3 of the energy added",
    },
    "handover": {
        "stalled_share_max": 0.05,
        "why": "issue 2 acceptance: median hand-over velocity ratio inside the recorded "
               "interquartile range (the recordings given, else the profile's fit "
               "diagnostics); fewer than 5 % stalled trials",
    },
}

CHARACTERISTICS = {
    "C1": "acceleration roughly sinusoidal, continuous, equal accel/decel periods",
    "C2": "every trial unique",
    "C3": "positional variance rises and falls",
    "C4": "velocity bell-shaped",
    "C5": "Fitts' law",
    "C6": "movement durations vary",
    "energy": "energy balance along the ballistic phase",
    "handover": "hand-over velocity at the end of the ballistic phase",
}


# -- data -----------------------------------------------------------------------------------
class TraceSet:
    """Trials on a common 500 Hz grid from onset (population axis first).

    Attributes: ``theta``, ``omega``, ``accel`` (n, m) NaN after each trial's last sample;
    ``n_valid`` (n,); per trial ``task`` (index into ``tasks``), ``D``, ``W``, ``ID``, ``mt``,
    ``t_b``, ``alpha``, ``v_b``, ``stalled``, ``theta_end``; ``tasks`` list of (D, W);
    ``label``, ``unit``; ``extra`` dict of optional per-trial arrays (lam, eps_*);
    ``offset`` per trial, added to ``theta`` to give the position along the movement axis
    with the target centre at D (zero for generated trials, which start at 0 and aim at D;
    ``D - target`` for recorded trials, whose start points scatter around the previous
    target).
    """

    def __init__(self, *, label, unit, theta, omega, accel, n_valid, D, W, mt, t_b, alpha,
                 v_b, stalled, theta_end, extra=None, tasks=None, skipped=0, offset=None):
        self.label, self.unit = label, unit
        self.theta, self.omega, self.accel = theta, omega, accel
        self.n_valid = np.asarray(n_valid, np.int64)
        self.D, self.W = np.asarray(D, float), np.asarray(W, float)
        self.ID = np.log2(2 * self.D / self.W)
        self.mt, self.t_b = np.asarray(mt, float), np.asarray(t_b, float)
        self.alpha, self.v_b = np.asarray(alpha, float), np.asarray(v_b, float)
        self.stalled = np.asarray(stalled, bool)
        self.theta_end = np.asarray(theta_end, float)
        self.extra = extra or {}
        self.skipped = skipped
        self.offset = np.zeros(self.D.size) if offset is None else np.asarray(offset, float)
        if tasks is None:
            keys = sorted({(float(d), float(w)) for d, w in zip(self.D, self.W)})
            tasks = keys
        self.tasks = [tuple(map(float, t)) for t in tasks]
        self.task = task_index(self.tasks, self.D, self.W)
        self.timing = (self.task, self.mt)

    def set_timing(self, D, W, mt):
        """MT observations for the timing metrics (C5, C6, MT tests) when they cover more
        trials than the trajectories (recorded trials whose k_f was not found still have a
        valid movement time)."""
        self.timing = (task_index(self.tasks, np.asarray(D, float), np.asarray(W, float)),
                       np.asarray(mt, float))

    def mts(self, k):
        """Movement times of task ``k`` (s)."""
        task, mt = self.timing
        return mt[task == k]

    @property
    def n(self):
        return self.theta.shape[0]

    @property
    def t(self):
        return np.arange(self.theta.shape[1]) / RATE

    def select(self, mask) -> "TraceSet":
        mask = np.asarray(mask, bool)
        m = int(self.n_valid[mask].max()) if mask.any() else 1
        return TraceSet(label=self.label, unit=self.unit, theta=self.theta[mask, :m],
                        omega=self.omega[mask, :m], accel=self.accel[mask, :m],
                        n_valid=self.n_valid[mask], D=self.D[mask], W=self.W[mask],
                        mt=self.mt[mask], t_b=self.t_b[mask], alpha=self.alpha[mask],
                        v_b=self.v_b[mask], stalled=self.stalled[mask],
                        theta_end=self.theta_end[mask],
                        extra={k: v[mask] for k, v in self.extra.items()}, tasks=self.tasks,
                        offset=self.offset[mask])

    def held(self, x):
        """``x`` (n, m) with each trial held at its last valid value after it ends."""
        return _held(x, self.n_valid)


def task_index(tasks, D, W):
    Dt = np.array([t[0] for t in tasks])
    Wt = np.array([t[1] for t in tasks])
    hit = np.isclose(D[:, None], Dt[None, :], rtol=1e-6) & np.isclose(W[:, None], Wt[None, :], rtol=1e-6)
    idx = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
    return idx


def task_label(D, W):
    return f"D={D:g} W={W:g}"


REQUIRED_TRIAL_COLS = ("trial", "D", "W", "mt", "t_ballistic")
REQUIRED_SAMPLE_COLS = ("trial", "t", "theta", "omega", "accel")


def from_population(trials: pd.DataFrame, samples: pd.DataFrame, manifest: dict | None = None,
                    label="population", max_per_task=None) -> TraceSet:
    """A TraceSet from a population's trials and samples tables (see
    :class:`dnapgen.population.Population`). The engine's extra sample at the exact switch
    time (off the k / rate grid) gives the hand-over velocity and is left out of the grid.

    ``max_per_task``: keep the trajectories of at most this many trials per task (the
    lowest trial ids; bounds memory on large populations); the timing metrics still use the
    movement times of every trial."""
    manifest = manifest or {}
    all_trials = trials
    if max_per_task is not None and len(trials):
        rank = trials.sort_values("trial", kind="stable").groupby(["D", "W"], sort=False).cumcount()
        keep = rank.reindex(trials.index) < int(max_per_task)
        if not keep.all():
            trials = trials[keep.to_numpy()]
            samples = samples[samples["trial"].isin(trials["trial"]).to_numpy()]
    for name, df, cols in (("trials", trials, REQUIRED_TRIAL_COLS),
                           ("samples", samples, REQUIRED_SAMPLE_COLS)):
        missing = [c for c in cols if c not in df.columns]
        if missing:
            raise DnapgenError(f"population {name} table lacks column(s) {', '.join(missing)}; "
                               "is this a dnapgen population?")
    if len(trials) == 0 or len(samples) == 0:
        raise DnapgenError("the population is empty (no trials or no samples)")
    if not trials["trial"].is_monotonic_increasing:
        trials = trials.sort_values("trial", kind="stable").reset_index(drop=True)
    tid = trials["trial"].to_numpy()
    s_tid = samples["trial"].to_numpy()
    if np.any(np.diff(s_tid) < 0) or np.any((np.diff(samples["t"].to_numpy()) < 0) & (np.diff(s_tid) == 0)):
        samples = samples.sort_values(["trial", "t"], kind="stable").reset_index(drop=True)
        s_tid = samples["trial"].to_numpy()
    row = np.searchsorted(tid, s_tid)
    row = np.clip(row, 0, len(tid) - 1)
    if np.any(tid[row] != s_tid):
        raise DnapgenError("population samples refer to trials missing from the trials table")
    n = len(tid)
    t = samples["t"].to_numpy(float)
    rate = float(manifest.get("rate") or 0) or _infer_rate(t, row)
    th, om, ac = (samples[c].to_numpy(float) for c in ("theta", "omega", "accel"))
    if "phase" in samples.columns:
        ball = (samples["phase"] == "ballistic").to_numpy()
    else:
        ball = t <= trials["t_ballistic"].to_numpy(float)[row] + 1e-12
    # hand-over velocity: the last ballistic sample of each trial (the exact switch sample)
    idx_b = np.flatnonzero(ball)
    v_b = np.full(n, np.nan)
    if idx_b.size:
        last = np.flatnonzero(np.r_[row[idx_b][1:] != row[idx_b][:-1], True])
        v_b[row[idx_b][last]] = om[idx_b][last]
    k = t * rate
    on = np.abs(k - np.round(k)) < 1e-6
    kk = np.round(k[on]).astype(np.int64)
    r_on = row[on]
    m = int(kk.max()) + 1
    grids = []
    for x in (th, om, ac):
        g = np.full((n, m), np.nan)
        g[r_on, kk] = x[on]
        grids.append(g)
    n_valid = np.zeros(n, np.int64)
    np.maximum.at(n_valid, r_on, kk + 1)
    if rate != RATE:
        grids, n_valid = _regrid(grids, n_valid, rate)
    last_idx = np.r_[np.flatnonzero(row[1:] != row[:-1]), len(row) - 1]
    theta_end = np.full(n, np.nan)
    theta_end[row[last_idx]] = th[last_idx]
    if "theta_end" in trials.columns:
        theta_end = trials["theta_end"].to_numpy(float)
    t_b = trials["t_ballistic"].to_numpy(float)
    if "alpha" in trials.columns:
        alpha = trials["alpha"].to_numpy(float)
    else:  # displacement at the end of the ballistic phase
        H = _held(grids[0], n_valid)
        kb = np.clip(np.round(t_b * RATE).astype(np.int64), 0, H.shape[1] - 1)
        alpha = H[np.arange(n), kb]
    stalled = (trials["status"] == "stalled").to_numpy() if "status" in trials.columns \
        else np.zeros(n, bool)
    extra = {c: trials[c].to_numpy(float) for c in ("lam", "eps_alpha", "eps_lambda", "alpha")
             if c in trials.columns}
    extra["trial"] = tid
    tasks = None
    if manifest.get("tasks"):
        tasks = [tuple(map(float, x)) for x in manifest["tasks"]]
    ts = TraceSet(label=label, unit=str(manifest.get("unit", "unit")), theta=grids[0],
                  omega=grids[1], accel=grids[2], n_valid=n_valid, D=trials["D"], W=trials["W"],
                  mt=trials["mt"], t_b=t_b, alpha=alpha, v_b=v_b, stalled=stalled,
                  theta_end=theta_end, extra=extra, tasks=tasks)
    if np.any(ts.task < 0):
        ts = TraceSet(label=label, unit=ts.unit, theta=grids[0], omega=grids[1], accel=grids[2],
                      n_valid=n_valid, D=trials["D"], W=trials["W"], mt=trials["mt"], t_b=t_b,
                      alpha=alpha, v_b=v_b, stalled=stalled, theta_end=theta_end, extra=extra)
    if len(all_trials) != len(trials):
        ts.set_timing(all_trials["D"].to_numpy(float), all_trials["W"].to_numpy(float),
                      all_trials["mt"].to_numpy(float))
    ts.n_total = len(all_trials)
    return ts


def _held(x, n_valid):
    last = x[np.arange(x.shape[0]), np.maximum(n_valid - 1, 0)]
    cols = np.arange(x.shape[1])
    return np.where(cols[None, :] < n_valid[:, None], x, last[:, None])


def _infer_rate(t, row):
    d = np.diff(t)[row[1:] == row[:-1]]
    d = d[d > 1e-9]
    if not d.size:
        raise DnapgenError("cannot infer the sampling rate of the population (one sample per trial)")
    return float(np.round(1.0 / np.median(d), 6))


def _regrid(grids, n_valid, rate):
    """Linear resampling of (n, m) arrays from ``rate`` to :data:`RATE`."""
    m = grids[0].shape[1]
    t_end = (n_valid - 1) / rate
    m2 = int(math.floor(t_end.max() * RATE + 1e-9)) + 1
    x = np.arange(m2) * rate / RATE
    k = np.minimum(np.floor(x).astype(np.int64), m - 2) if m > 1 else np.zeros(m2, np.int64)
    f = x - k
    out = [g[:, k] * (1 - f) + g[:, np.minimum(k + 1, m - 1)] * f for g in grids]
    nv = np.floor(t_end * RATE + 1e-9).astype(np.int64) + 1
    cols = np.arange(m2)
    out = [np.where(cols[None, :] < nv[:, None], o, np.nan) for o in out]
    return out, nv


def recorded_traceset(files, plant, *, scale=1.0, unit="recording unit", options=None,
                      label="recorded") -> TraceSet:
    """A TraceSet of recorded trials: ``files`` as :func:`dnapgen.fit.read_recordings` returns
    them. Onset, end of the ballistic phase, alpha and the hand-over velocity come from
    :func:`dnapgen.fit.preprocess`; the trajectories are the same resampled, zero-phase
    filtered signals (theta from onset, velocity fused as preprocess does)."""
    from .fit import DEFAULTS, preprocess

    opts = {**DEFAULTS, **(options or {})}
    if float(opts["fs"]) != RATE:
        opts["fs"] = RATE
    rows, skipped, per, timing = [], [], [], []
    skipped.extend(m for f in files for m in f[3])
    for _path, _reader, trials, _ in files:
        for tr in trials:
            timing.append((tr.D * scale, tr.W * scale, tr.duration))
            try:
                p = preprocess(tr, plant, scale=scale, **opts)
            except RecordingError as exc:
                skipped.append(str(exc))
                continue
            th, v, a = _filtered(tr, scale, opts)
            on = int(round(p["t_on"] * RATE))
            rows.append((th[on:] - th[on], v[on:], a[on:]))
            per.append(p)
    if not per:
        raise RecordingError(f"no usable recorded trial (skipped {len(skipped)}: "
                             f"{skipped[:1]})")
    m = max(r[0].size for r in rows)
    n = len(rows)
    grids = [np.full((n, m), np.nan) for _ in range(3)]
    n_valid = np.array([r[0].size for r in rows])
    for i, r in enumerate(rows):
        for g, x in zip(grids, r):
            g[i, :x.size] = x
    get = lambda k: np.array([p[k] for p in per], float)
    ts = TraceSet(label=label, unit=unit, theta=grids[0], omega=grids[1], accel=grids[2],
                  n_valid=n_valid, D=get("D"), W=get("W"), mt=get("duration"), t_b=get("t_b"),
                  alpha=get("alpha"), v_b=get("v_b"), stalled=np.zeros(n, bool),
                  theta_end=get("end"), skipped=len(skipped), offset=get("D") - get("target"),
                  extra={"index": get("index"), "target": get("target"), "t_on": get("t_on")})
    ts.per_trial = per
    D_all, W_all, mt_all = np.array(timing).T
    ts.set_timing(D_all, W_all, mt_all)
    ts.skipped_messages = skipped
    return ts


def _filtered(tr, scale, opts):
    """The uniform-grid, zero-phase filtered theta, velocity and acceleration of a recorded
    trial, exactly as :func:`dnapgen.fit.preprocess` computes them."""
    fs = float(opts["fs"])
    t = np.asarray(tr.t, float)
    th = np.asarray(tr.theta, float) * scale
    tu, inv = np.unique(t, return_inverse=True)
    cnt = np.bincount(inv)
    mean = lambda x: np.bincount(inv, weights=np.asarray(x, float) * scale) / cnt
    grid = np.arange(tu[0], tu[-1] + 0.5 / fs, 1.0 / fs)
    sos = signal.butter(int(opts["order"]), float(opts["cutoff"]), fs=fs, output="sos")
    thg = signal.sosfiltfilt(sos, np.interp(grid, tu, np.bincount(inv, weights=th) / cnt))
    vd = np.gradient(thg, 1.0 / fs)
    if tr.accel is not None:
        ag = np.interp(grid, tu, mean(tr.accel))
        ag = signal.sosfiltfilt(sos, ag - ag.mean())
        vi = np.concatenate([[0.0], np.cumsum(0.5 * (ag[1:] + ag[:-1]) / fs)])
        v, a = 0.5 * (vd + vi), ag
    else:
        v = vd
        a = np.gradient(v, 1.0 / fs)
    if tr.omega is not None and tr.accel is None:
        v = 0.5 * (vd + signal.sosfiltfilt(sos, np.interp(grid, tu, mean(tr.omega))))
    return thg, v, a


# -- metrics --------------------------------------------------------------------------------
def _stat(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return {"n": 0}
    return {"n": int(x.size), "median": float(np.median(x)), "mean": float(np.mean(x)),
            "p5": float(np.percentile(x, 5)), "p95": float(np.percentile(x, 95)),
            "min": float(np.min(x)), "max": float(np.max(x))}


def _f(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _ballistic_mask(ts: TraceSet):
    """Samples of the ballistic phase ``[0, t_b]`` (for recorded trials: onset to k_f)."""
    t = ts.t
    return (t[None, :] <= np.nan_to_num(ts.t_b, nan=-1.0)[:, None] + 1e-12) & \
        (np.arange(t.size)[None, :] < ts.n_valid[:, None])


BLOCK = 1024  # trials per block of the per-trial metrics (bounds temporary memory)


def _blocked(fn):
    """Apply a per-trial metric ``fn(ts)`` block by block and concatenate its arrays."""
    def wrapper(ts, *args, **kw):
        if ts.n <= BLOCK:
            return fn(ts, *args, **kw)
        parts = [fn(ts.select(np.isin(np.arange(ts.n), np.arange(a, min(a + BLOCK, ts.n)))),
                    *args, **kw) for a in range(0, ts.n, BLOCK)]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    wrapper.__doc__ = fn.__doc__
    wrapper.__name__ = fn.__name__
    return wrapper


@_blocked
def c1_per_trial(ts: TraceSet) -> dict:
    """Per trial: largest acceleration jump / peak, sine correlation over the ballistic
    phase, acceleration / deceleration period ratio."""
    a = ts.accel
    jump = np.nanmax(np.abs(np.diff(a, axis=1)), axis=1, initial=0.0, where=np.isfinite(np.diff(a, axis=1)))
    peak = np.nanmax(np.abs(np.nan_to_num(a)), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        jump_rel = np.where(peak > 0, jump / peak, np.nan)
    mb = _ballistic_mask(ts)
    t = ts.t[None, :]
    t_p = ts.t_b
    tb = np.where(t_p > 0, t_p, np.nan)[:, None]
    ph = 2 * np.pi * t / tb
    B = np.stack([np.sin(ph), np.cos(ph), np.ones_like(ph)], axis=-1)  # n, m, 3
    B = np.where(mb[..., None], np.nan_to_num(B), 0.0)
    y = np.where(mb, np.nan_to_num(a), 0.0)
    G = np.einsum("nmi,nmj->nij", B, B)
    r = np.einsum("nmi,nm->ni", B, y)
    ok = np.abs(np.linalg.det(G)) > 1e-12
    G[~ok] = np.eye(3)
    coef = np.linalg.solve(G, r[..., None])[..., 0]
    fit = np.einsum("nmi,ni->nm", B, coef)
    cnt = mb.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ym = y.sum(axis=1) / cnt
        fm = np.where(mb, fit, 0).sum(axis=1) / cnt
        dy = np.where(mb, y - ym[:, None], 0)
        df = np.where(mb, fit - fm[:, None], 0)
        sine_r = (dy * df).sum(axis=1) / np.sqrt((dy ** 2).sum(axis=1) * (df ** 2).sum(axis=1))
    sine_r = np.where(ok & (cnt >= 5), sine_r, np.nan)
    vb = np.where(mb, np.nan_to_num(ts.omega, nan=-np.inf), -np.inf)
    ipv = np.argmax(vb, axis=1)
    t_pv = ipv / RATE
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(t_p - t_pv > 0, t_pv / (t_p - t_pv), np.nan)
    return {"max_jump_rel": jump_rel, "sine_r": sine_r, "accel_decel_ratio": ratio}


@_blocked
def c4_per_trial(ts: TraceSet, tol=0.05) -> dict:
    """Per trial over the ballistic phase: single-peaked (``tol`` of peak), skewness of v(t),
    time-to-peak / t_b, peak velocity."""
    mb = _ballistic_mask(ts)
    v = np.where(mb, np.nan_to_num(ts.omega), np.nan)
    vneg = np.where(mb, np.nan_to_num(ts.omega), -np.inf)
    ipv = np.argmax(vneg, axis=1)
    vpk = vneg[np.arange(ts.n), ipv]
    cols = np.arange(v.shape[1])[None, :]
    before = mb & (cols <= ipv[:, None])
    after = mb & (cols >= ipv[:, None])
    # rising part: largest drop below the running maximum; falling part: largest rise above
    # the running minimum (both relative to the peak)
    vb = np.where(before, v, -np.inf)
    va = np.where(after, v, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        drop = np.where(before, np.maximum.accumulate(vb, axis=1) - vb, 0.0).max(axis=1)
        rise = np.where(after, va - np.minimum.accumulate(va, axis=1), 0.0).max(axis=1)
        single = (np.maximum(drop, rise) <= tol * vpk) & (vpk > 0)
        w = np.where(mb, np.clip(np.nan_to_num(v), 0, None), 0.0)
        tt = np.broadcast_to(np.arange(v.shape[1]) / RATE, v.shape)
        s0 = w.sum(axis=1)
        mu = (w * tt).sum(axis=1) / s0
        var = (w * (tt - mu[:, None]) ** 2).sum(axis=1) / s0
        skew = (w * (tt - mu[:, None]) ** 3).sum(axis=1) / s0 / var ** 1.5
        ttp = np.where(ts.t_b > 0, (ipv / RATE) / ts.t_b, np.nan)
    return {"single_peaked": single, "skewness": skew, "time_to_peak_rel": ttp,
            "peak_velocity": vpk}


def _task_entries(ts, fn):
    out = []
    for k, (D, W) in enumerate(ts.tasks):
        sel = ts.task == k
        if not sel.any():
            continue
        e = {"task": task_label(D, W), "D": D, "W": W, "ID": float(np.log2(2 * D / W)),
             "n": int(sel.sum())}
        e.update(fn(sel, k))
        out.append(e)
    return out


def metric_c1(ts, th=THRESHOLDS["C1"], jump_reference=None, jump_source=None):
    """``jump_reference``: the largest acceleration jump of recorded trials (relative to
    peak); when given it replaces the fixed ``max_jump_rel`` bound ("no jump larger than the
    recorded trials show")."""
    p = c1_per_trial(ts)
    th = dict(th)
    if jump_reference is not None and np.isfinite(jump_reference):
        th["max_jump_rel"] = float(jump_reference)
        th["max_jump_rel_source"] = jump_source or "recordings"
    else:
        th["max_jump_rel_source"] = "fixed (recorded 15-25 % of peak, issue 2)"

    def judge(sel, _k=None):
        j, r, q = p["max_jump_rel"][sel], p["sine_r"][sel], p["accel_decel_ratio"][sel]
        mj = np.nanmax(j) if np.isfinite(j).any() else np.nan
        rm = np.nanmedian(r) if np.isfinite(r).any() else np.nan
        qm = np.nanmedian(q) if np.isfinite(q).any() else np.nan
        ok = (mj <= th["max_jump_rel"]) and (rm >= th["sine_r_median"]) and \
            (th["accel_decel_ratio_median"][0] <= qm <= th["accel_decel_ratio_median"][1])
        return {"max_jump_rel": _stat(j), "sine_r": _stat(r), "accel_decel_ratio": _stat(q),
                "pass": bool(ok)}

    overall = judge(np.ones(ts.n, bool))
    return {"overall": overall, "per_task": _task_entries(ts, judge), "pass": overall["pass"],
            "threshold": th}


def pairwise_min_distance(X):
    """Smallest pairwise RMS distance between rows of X (n, m) and the count of exactly
    identical pairs. Gram-matrix search, the closest pair recomputed exactly."""
    n = X.shape[0]
    if n < 2:
        return np.nan, 0, (0, 0)
    _, inv, counts = np.unique(X, axis=0, return_inverse=True, return_counts=True)
    identical = int(np.sum(counts * (counts - 1) // 2))
    sq = np.einsum("ij,ij->i", X, X)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (X @ X.T)
    d2[np.diag_indices(n)] = np.inf
    i, j = np.unravel_index(np.argmin(d2), d2.shape)
    dmin = float(np.sqrt(np.mean((X[i] - X[j]) ** 2)))
    if identical:
        dmin = 0.0
    return dmin, identical, (int(i), int(j))


def metric_c2(ts, th=THRESHOLDS["C2"]):
    H = np.nan_to_num(ts.held(ts.theta))

    def judge(sel, k):
        d, ident, _ = pairwise_min_distance(H[sel])
        D = ts.tasks[k][0]
        ok = ident == th["identical_pairs"] and (np.isnan(d) or d / D > th["min_distance_rel_gt"])
        return {"min_distance": _f(d), "min_distance_rel_D": _f(d / D), "identical_pairs": ident,
                "pass": bool(ok)}

    per = _task_entries(ts, judge)
    return {"overall": {"identical_pairs": int(sum(e["identical_pairs"] for e in per)),
                        "min_distance_rel_D": _f(min((e["min_distance_rel_D"] if e["min_distance_rel_D"] is not None else np.inf) for e in per)),
                        "pass": all(e["pass"] for e in per)},
            "per_task": per, "pass": all(e["pass"] for e in per)}


def variance_curve(ts, sel):
    """Variance over the trials ``sel`` of the position (theta + offset) at each time."""
    m = int(ts.n_valid[sel].max())
    H = ts.held(ts.theta)[sel][:, :m] + ts.offset[sel][:, None]
    return np.var(H, axis=0)


def metric_c3(ts, th=THRESHOLDS["C3"]):
    def judge(sel, k):
        var = variance_curve(ts, sel)
        end = float(np.var(ts.theta_end[sel] + ts.offset[sel]))
        ip = int(np.argmax(var))
        peak = float(var[ip])
        floor = (1e-9 * ts.tasks[k][0]) ** 2  # below this, variance is rounding noise
        ratio = peak / max(end, floor) if peak > floor else 0.0
        loc = (ip / RATE) / float(np.median(ts.mt[sel]))
        ok = bool(ratio >= th["peak_endpoint_ratio_min"] and
                  th["peak_location"][0] <= loc <= th["peak_location"][1])
        ID = float(np.log2(2 * ts.tasks[k][0] / ts.tasks[k][1]))
        return {"peak_variance": peak, "endpoint_variance": end, "peak_endpoint_ratio": _f(ratio),
                "peak_time": ip / RATE, "peak_location_rel_mt": _f(loc), "pass": ok,
                "required": ID >= th["applies_to_ID_ge"]}

    per = _task_entries(ts, judge)
    req = [e for e in per if e["required"]]
    ok = bool(req) and all(e["pass"] for e in req)
    ratios = [e["peak_endpoint_ratio"] for e in req if e["peak_endpoint_ratio"] is not None]
    return {"overall": {"tasks_assessed": len(req),
                        "min_peak_endpoint_ratio_ID_ge_3": _f(min(ratios)) if ratios else None,
                        "pass": ok},
            "per_task": per, "pass": ok}


def metric_c4(ts, th=THRESHOLDS["C4"]):
    p = c4_per_trial(ts)

    def judge(sel, _k=None):
        defined = sel & (p["peak_velocity"] > 0)
        share = float(np.mean(p["single_peaked"][defined])) if defined.any() else np.nan
        sk, tp = p["skewness"][sel], p["time_to_peak_rel"][sel]
        skm = np.nanmedian(sk) if np.isfinite(sk).any() else np.nan
        tpm = np.nanmedian(tp) if np.isfinite(tp).any() else np.nan
        ok = (share >= th["single_peak_share_min"] and abs(skm) <= th["skewness_median_abs_max"]
              and th["time_to_peak_median"][0] <= tpm <= th["time_to_peak_median"][1])
        return {"single_peak_share": share, "skewness": _stat(sk), "time_to_peak_rel": _stat(tp),
                "peak_velocity": _stat(p["peak_velocity"][sel]), "pass": bool(ok)}

    overall = judge(np.ones(ts.n, bool))
    return {"overall": overall, "per_task": _task_entries(ts, judge), "pass": overall["pass"]}


def fitts(ts):
    ks = [k for k in range(len(ts.tasks)) if ts.mts(k).size]
    ID = np.array([np.log2(2 * ts.tasks[k][0] / ts.tasks[k][1]) for k in ks])
    D = np.array([ts.tasks[k][0] for k in ks])
    mt = np.array([ts.mts(k).mean() for k in ks])
    sd = np.array([ts.mts(k).std(ddof=1) if ts.mts(k).size > 1 else np.nan for k in ks])
    if len(ks) >= 2 and np.ptp(ID) > 0:
        b, a = np.polyfit(ID, mt, 1)
        ss = np.sum((mt - mt.mean()) ** 2)
        r2 = 1 - np.sum((mt - (a + b * ID)) ** 2) / ss if ss > 0 else np.nan
    else:
        a = b = r2 = np.nan
    return ks, ID, D, mt, sd, float(a), float(b), float(r2)


def metric_c5(ts, th=THRESHOLDS["C5"]):
    ks, ID, D, mt, sd, a, b, r2 = fitts(ts)
    tp = float(np.mean(ID / mt))
    groups = []
    rid = np.round(ID, 6)
    for v in np.unique(rid):
        g = rid == v
        if len(np.unique(D[g])) >= 2:
            groups.append({"ID": float(v), "D": D[g].tolist(), "mean_mt": mt[g].tolist(),
                           "spread_rel": float(np.ptp(mt[g]) / mt[g].mean())})
    spread = max((g["spread_rel"] for g in groups), default=np.nan)
    ok = bool(np.isfinite(r2) and r2 >= th["r2_min"] and b >= th["slope_min"]
              and (not groups or spread <= th["equal_ID_spread_max"]))
    per = []
    for k, i, m, s in zip(ks, ID, mt, sd):
        D_, W_ = ts.tasks[k]
        per.append({"task": task_label(D_, W_), "D": D_, "W": W_, "ID": float(i),
                    "mean_mt": float(m), "sd_mt": _f(s),
                    "deviation_from_line_rel": _f(m / (a + b * i) - 1) if np.isfinite(b) else None})
    return {"overall": {"a": _f(a), "b": _f(b), "r2": _f(r2), "throughput_bits_per_s": _f(tp),
                        "equal_ID_groups": groups, "equal_ID_spread_max": _f(spread), "pass": ok},
            "per_task": per, "pass": ok}


def metric_c6(ts, th=THRESHOLDS["C6"]):
    lo, hi = th["cv_range"]

    def judge(sel, k):
        x = ts.mts(k)
        cv = float(x.std(ddof=1) / x.mean()) if x.size > 1 else np.nan
        return {"cv": _f(cv), "n_mt": int(x.size), "mt": _stat(x),
                "skewness": _f(stats.skew(x)) if x.size > 2 and np.ptp(x) > 0 else None,
                "pass": bool(lo <= cv <= hi)}

    per = _task_entries(ts, judge)
    cvs = [e["cv"] for e in per if e["cv"] is not None]
    ok = bool(per) and all(e["pass"] for e in per)
    return {"overall": {"cv_min": min(cvs) if cvs else None, "cv_max": max(cvs) if cvs else None,
                        "mt": _stat(ts.timing[1]), "pass": ok},
            "per_task": per, "pass": ok}


def energy_residual(samples: pd.DataFrame, trials: pd.DataFrame, psi, plant):
    """Per-trial largest |E_in - E_stored - E_diss| / max E_in along the ballistic phase
    (method note eq. 12): E_in = lam alpha^2 int_0^zeta psi (exact for the linear
    interpolation of psi), E_stored = ``plant.energy(theta, omega)``, E_diss = the integral
    of ``plant.dissipation(theta, omega)`` over time (trapezoid over the samples, the last
    interval ending at the exact switch)."""
    psi = np.asarray(psi, float)
    L = psi.size - 1
    C = np.concatenate([[0.0], np.cumsum(0.5 * (psi[1:] + psi[:-1]) / L)])
    s = samples[(samples["phase"] == "ballistic").to_numpy()]
    if np.any(np.diff(s["trial"].to_numpy()) < 0):
        s = s.sort_values(["trial", "t"], kind="stable")
    tr = trials.set_index("trial")
    tid = s["trial"].to_numpy()
    lam = tr.loc[tid, "lam"].to_numpy(float)
    alpha = tr.loc[tid, "alpha"].to_numpy(float)
    th, om, t = (s[c].to_numpy(float) for c in ("theta", "omega", "t"))
    x = np.clip(th / alpha, 0, 1) * L
    k = np.minimum(x.astype(np.int64), L - 1)
    f = x - k
    ipsi = C[k] + (psi[k] * f + 0.5 * f * f * (psi[k + 1] - psi[k])) / L
    e_in = lam * alpha ** 2 * ipsi
    e_kin = np.asarray(plant.energy(th, om), float)
    p_diss = np.asarray(plant.dissipation(th, om), float)
    first = np.r_[True, tid[1:] != tid[:-1]]
    inc = np.r_[0.0, 0.5 * (p_diss[1:] + p_diss[:-1]) * np.diff(t)]
    inc[first] = 0.0
    cs = np.cumsum(inc)
    start = np.maximum.accumulate(np.where(first, np.arange(len(cs)), 0))
    e_diss = cs - cs[start]
    res = np.abs(e_in - e_kin - e_diss)
    u, inv = np.unique(tid, return_inverse=True)
    emax = np.zeros(u.size)
    np.maximum.at(emax, inv, e_in)
    rmax = np.zeros(u.size)
    np.maximum.at(rmax, inv, res)
    return u, np.where(emax > 0, rmax / emax, np.nan)


def metric_energy(population, th=THRESHOLDS["energy"], manager=None):
    if population is None:
        return {"applicable": False, "reason": "recorded trials have no DNAP actuation", "pass": None}
    from .components import make_plant
    from .interfaces import optional
    from .plugins import get_manager

    trials, samples, manifest = population
    prof = manifest.get("profile") if manifest else None
    if isinstance(prof, list):
        prof = prof[0] if len({json.dumps(p.get("dnap"), sort_keys=True) for p in prof}) == 1 else None
    spec = (manifest or {}).get("plant", {})
    plant = None
    if spec.get("name"):
        plant = make_plant(manager or get_manager(), spec["name"], spec.get("params", {}))
    need = {"lam", "alpha"} - set(trials.columns)
    if not prof or "dnap" not in prof or plant is None or optional(plant, "energy") is None \
            or optional(plant, "dissipation") is None or need or "phase" not in samples.columns:
        return {"applicable": False, "pass": None,
                "reason": "needs the profile's psi in the manifest (one DNAP), a plant with "
                          "energy() and dissipation(), per-trial lam and alpha and the sample "
                          "phase"}
    u, r = energy_residual(samples, trials, prof["dnap"]["psi"], plant)
    mx = float(np.nanmax(r))
    tr = trials.set_index("trial").loc[u]
    per = []
    for (D, W), g in pd.DataFrame({"D": tr["D"].to_numpy(), "W": tr["W"].to_numpy(), "r": r}).groupby(["D", "W"]):
        per.append({"task": task_label(D, W), "D": float(D), "W": float(W),
                    "ID": float(np.log2(2 * D / W)), "n": int(len(g)),
                    "max_rel_residual": float(g["r"].max()),
                    "pass": bool(g["r"].max() <= th["max_rel_residual"])})
    return {"applicable": True, "max_rel_residual": mx, "rel_residual": _stat(r),
            "per_task": per, "pass": bool(mx <= th["max_rel_residual"])}


def handover_ratio(ts):
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ts.v_b / (ts.alpha / ts.t_b)
    return np.where(ts.stalled, np.nan, r)


def metric_handover(ts, reference_iqr=None, reference_source=None, th=THRESHOLDS["handover"]):
    r = handover_ratio(ts)
    share = float(np.mean(ts.stalled))
    med = float(np.nanmedian(r)) if np.isfinite(r).any() else np.nan
    out = {"ratio": _stat(r),
           "iqr": [float(np.nanpercentile(r, 25)), float(np.nanpercentile(r, 75))] if np.isfinite(r).any() else None,
           "stalled_share": share, "reference_iqr": reference_iqr,
           "reference": reference_source}
    ok = share < th["stalled_share_max"]
    if reference_iqr is not None:
        ok = ok and reference_iqr[0] <= med <= reference_iqr[1]
    out["pass"] = bool(ok)

    def judge(sel, _k):
        x = r[sel]
        fin = np.isfinite(x)
        return {"ratio": _stat(x), "stalled_share": float(np.mean(ts.stalled[sel])),
                "iqr": [float(np.percentile(x[fin], 25)), float(np.percentile(x[fin], 75))]
                if fin.any() else None}

    out["per_task"] = _task_entries(ts, judge)
    return out


def characteristics(ts: TraceSet, population=None, reference_iqr=None, reference_source=None,
                    jump_reference=None, jump_source=None, manager=None):
    """Every characteristic of ``ts``: one object each with its figures (``overall`` and
    ``per_task`` where it applies), its ``threshold`` and ``pass``. ``population`` =
    (trials, samples, manifest) enables the energy balance; the references are the recorded
    hand-over IQR and largest acceleration jump."""
    out = {"C1": metric_c1(ts, jump_reference=jump_reference, jump_source=jump_source),
           "C2": metric_c2(ts), "C3": metric_c3(ts), "C4": metric_c4(ts), "C5": metric_c5(ts),
           "C6": metric_c6(ts), "energy": metric_energy(population, manager=manager),
           "handover": metric_handover(ts, reference_iqr, reference_source)}
    for k, v in out.items():
        v.setdefault("threshold", dict(THRESHOLDS[k]))
    out["handover"]["threshold"]["median_in"] = reference_iqr
    return out


def comparison(sim: TraceSet, rec: TraceSet, nominal=None) -> dict:
    """Simulated against recorded, task by task (tasks matched by D and W). ``nominal``:
    {(D, W): (t, theta)} of the nominal simulation (eps = 0), compared as in paper Fig. 6."""
    out = []
    n200 = int(round(0.2 * RATE)) + 1
    ks_all = []
    for k, (D, W) in enumerate(sim.tasks):
        s = sim.task == k
        r = task_index(rec.tasks, np.array([D]), np.array([W]))[0]
        if r < 0 or not s.any():
            continue
        rr = rec.task == r
        ms = np.nanmean(sim.held(sim.theta)[s][:, :n200], axis=0)
        mr = np.nanmean(rec.held(rec.theta)[rr][:, :n200], axis=0)
        m = min(ms.size, mr.size)
        err = float(np.mean(np.abs(ms[:m] - mr[:m])))
        err_nom = None
        if nominal and (D, W) in nominal:
            tn, thn = nominal[(D, W)]
            tt = np.arange(mr.size) / RATE
            err_nom = float(np.mean(np.abs(np.interp(tt, tn, thn) - mr)))
        ms_, mr_ = sim.mts(k), rec.mts(r)
        ks = stats.ks_2samp(ms_, mr_)
        vs, vr = variance_curve(sim, s), variance_curve(rec, rr)
        ps, pr = c4_per_trial(sim.select(s)), c4_per_trial(rec.select(rr))
        out.append({"task": task_label(D, W), "D": D, "W": W, "ID": float(np.log2(2 * D / W)),
                    "n_sim": int(s.sum()), "n_rec": int(rr.sum()),
                    "mean_abs_displacement_error_200ms": err,
                    "mean_abs_displacement_error_200ms_rel_D": err / D,
                    "nominal_mean_abs_displacement_error_200ms_rel_D":
                        err_nom / D if err_nom is not None else None,
                    "mt_mean_sim": float(ms_.mean()), "mt_mean_rec": float(mr_.mean()),
                    "mt_ks_statistic": float(ks.statistic), "mt_ks_pvalue": float(ks.pvalue),
                    "variance_peak_sim": float(vs.max()), "variance_peak_rec": float(vr.max()),
                    "variance_peak_time_sim": float(np.argmax(vs) / RATE),
                    "variance_peak_time_rec": float(np.argmax(vr) / RATE),
                    "peak_velocity_median_sim": float(np.median(ps["peak_velocity"])),
                    "peak_velocity_median_rec": float(np.median(pr["peak_velocity"]))})
        # pooled test on MT relative to each task's recorded mean (tasks weigh alike)
        ks_all.append((ms_ / mr_.mean(), mr_ / mr_.mean()))
    pooled = None
    if ks_all:
        a = np.concatenate([x[0] for x in ks_all])
        b = np.concatenate([x[1] for x in ks_all])
        t = stats.ks_2samp(a, b)
        pooled = {"statistic": float(t.statistic), "pvalue": float(t.pvalue),
                  "note": "MT over the task's recorded mean MT, all matched tasks pooled"}
    return {"per_task": out, "mt_ks_pooled": pooled,
            "mean_abs_displacement_error_200ms_rel_D_mean":
                float(np.mean([e["mean_abs_displacement_error_200ms_rel_D"] for e in out])) if out else None,
            "tasks_matched": len(out)}


# -- inputs ---------------------------------------------------------------------------------
def _exporter_reader(path: Path, fmt, manager):
    """The ``read`` of the exporter that wrote ``path`` (``fmt``, else by suffix; a plain
    directory is the exporter registered for ``/``)."""
    table = manager.components["exporter"]
    if fmt:
        comp = manager.get("exporter", fmt)
    else:
        suffix = path.suffix.lower()
        cands = [c for c in table.values() if suffix and suffix in c.suffixes]
        if not cands and path.is_dir():
            cands = [c for c in table.values() if "/" in c.suffixes]
        if not cands:
            known = ", ".join(f"{c.name} ({' '.join(c.suffixes)})" for c in table.values())
            raise DnapgenError(f"cannot tell which exporter wrote {str(path)!r}; pass --format "
                               f"(known: {known})")
        comp = cands[0]
    read = getattr(comp.obj, "read", None)
    if not callable(read):
        raise DnapgenError(f"exporter {comp.name!r} cannot read its output back (no read()); "
                           "report on a CSV or Parquet population instead")
    return comp.name, read


def load_run(run, *, trials=200, seed=0, tasks=None, rate=RATE, fmt=None, manager=None,
             unit=None):
    """(trials, samples, manifest, description) of RUN: an exported population (read back
    through its exporter) or a profile name/path generated with the given options."""
    from .generate import generate
    from .plugins import get_manager

    manager = manager or get_manager()
    p = Path(str(run))
    if p.exists() and not (p.is_file() and p.suffix.lower() == ".json"):
        name, read = _exporter_reader(p, fmt, manager)
        try:
            tr, sa, manifest = read(p)
        except DnapgenError:
            raise
        except (OSError, ValueError, KeyError, TypeError) as exc:
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DnapgenError(f"cannot read population {str(p)!r} with the {name} exporter's "
                               f"reader ({type(exc).__name__}: {msg}); is it a complete dnapgen "
                               "output?") from None
        _check_population(tr, sa, p)
        return tr, sa, manifest or {}, f"population {p} ({name})"
    from .profile import shipped_profiles
    if not p.exists() and str(run) not in shipped_profiles():
        shipped = ", ".join(sorted(shipped_profiles())) or "none"
        raise DnapgenError(f"{str(run)!r} does not exist: RUN is an exported population (a CSV "
                           "directory, a .parquet dataset, ...), a profile JSON file or a "
                           f"shipped profile name ({shipped})")
    pop = generate(str(run), tasks=tasks, trials=trials, seed=seed, rate=rate, manager=manager,
                   unit=unit)
    desc = (f"profile {run!r}, {trials} trials per task x {len(pop.manifest['tasks'])} tasks, "
            f"seed {seed}")
    return pop.trials, pop.samples, pop.manifest, desc


def _check_population(tr, sa, p):
    """A population read back must be whole: the columns of the export, finite numbers,
    unique trials, and samples for exactly the trials listed (an edited or truncated file
    otherwise yields silently wrong metrics or a crash deep in a metric)."""
    from .population import SAMPLE_COLUMNS, TRIAL_COLUMNS

    def bad(why):
        return DnapgenError(f"population {str(p)!r} is damaged: {why}; regenerate it "
                            "(dnapgen writes complete outputs only)")
    for frame, cols, what in ((tr, TRIAL_COLUMNS, "trials"), (sa, SAMPLE_COLUMNS, "samples")):
        if not isinstance(frame, pd.DataFrame):
            raise bad(f"its {what} are not a table")
        missing = [c for c in cols if c not in frame.columns]
        if missing:
            raise bad(f"{what} lack column(s) {', '.join(missing)}")
        num = [c for c in cols if c not in ("phase", "status", "hit")]
        vals = frame[num].apply(pd.to_numeric, errors="coerce").to_numpy(float)
        if not np.all(np.isfinite(vals)):
            r, c = np.argwhere(~np.isfinite(vals))[0]
            raise bad(f"{what} row {int(r)}: {num[c]} is missing or not a finite number")
    if tr["trial"].duplicated().any():
        raise bad(f"trial {tr['trial'][tr['trial'].duplicated()].iloc[0]} is listed twice")
    have, listed = set(pd.unique(sa["trial"])), set(tr["trial"])
    if have != listed:
        odd = sorted(have ^ listed)[:3]
        raise bad(f"samples and trials disagree on trial(s) {odd} (truncated file?)")


def _manifest_profile(manifest):
    from .profile import Profile

    prof = (manifest or {}).get("profile")
    if isinstance(prof, list):
        prof = prof[0] if prof else None
    if not isinstance(prof, dict):
        return None
    try:
        return Profile.from_dict(prof, "manifest profile")
    except DnapgenError:
        return None


# -- figures --------------------------------------------------------------------------------
def _plt():
    try:
        import matplotlib
    except ImportError:
        raise DnapgenError("the report's figures need matplotlib, which is not installed; "
                           "install the extra: pip install 'dnapgen[report]'") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _grid(plt, n, size=3.0):
    cols = min(3, n)
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols + 1, size * rows * 0.8 + 0.8),
                             squeeze=False, sharex=False)
    for a in axes.flat[n:]:
        a.set_visible(False)
    return fig, axes.flat


def _task_order(ts):
    return [k for k in range(len(ts.tasks)) if np.any(ts.task == k)]


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)


def fig_dnap(plt, path, psi=None, rec=None, L=100):
    fig, ax = plt.subplots(figsize=(7, 4.5))
    zg = np.linspace(0, 1, L + 1)
    if rec is not None:
        from .fit import build_dnap
        try:
            psi_rec, P, _, psi_mean = build_dnap(rec.per_trial, L)
        except DnapgenError:
            psi_rec, P, psi_mean = None, None, None
        if P is not None:
            scale = P.mean(axis=0).max()
            Pn = P / scale
            m, sd = Pn.mean(axis=0), Pn.std(axis=0)
            ax.fill_between(zg, m - sd, m + sd, color="0.85", label="recorded, all trials: mean ± 1 SD")
            cfg = sorted({(p["D"], p["W"]) for p in rec.per_trial})
            keys = np.array([cfg.index((p["D"], p["W"])) for p in rec.per_trial])
            cmap = plt.get_cmap("viridis", len(cfg))
            for i, (D, W) in enumerate(cfg):
                ax.plot(zg, Pn[keys == i].mean(axis=0), color=cmap(i), lw=0.9,
                        label=f"recorded mean, {task_label(D, W)}")
            ax.plot(zg, psi_mean, "k:", lw=1.2, label="smoothed mean of these recordings")
            ax.plot(zg, psi_rec, "k--", lw=1.5, label="DNAP of these recordings (8-knot spline)")
    if psi is not None:
        psi = np.asarray(psi)
        ax.plot(np.linspace(0, 1, psi.size), psi, "C3", lw=2.5, label="profile DNAP ψ (generator)")
    ax.axhline(0, color="0.5", lw=0.6)
    ax.set_xlabel("normalized displacement ζ = θ / α (–)")
    ax.set_ylabel("normalized actuation τ / max τ (–)")
    ax.set_title("DNAP and per-configuration normalized actuation (cf. paper Fig. 2)")
    ax.legend(fontsize=6.5, ncol=2, loc="upper right")
    _save(fig, path)


def fig_trajectories(plt, path, sim=None, rec=None, nominal=None):
    base = sim if sim is not None else rec
    ks = _task_order(base)
    fig, axes = _grid(plt, len(ks))
    for a, k in zip(axes, ks):
        D, W = base.tasks[k]
        tmax = 0.0
        for ts, color, name in ((sim, "C0", "simulated"), (rec, "C1", "recorded")):
            if ts is None:
                continue
            kk = task_index(ts.tasks, np.array([D]), np.array([W]))[0]
            sel = ts.task == kk
            if kk < 0 or not sel.any():
                continue
            H = ts.held(ts.theta)[sel]
            m = min(H.shape[1], int(np.percentile(ts.n_valid[sel], 90)))
            t = np.arange(m) / RATE
            mu, sd = H[:, :m].mean(axis=0), H[:, :m].std(axis=0)
            a.plot(t, mu, color=color, lw=1.8, label=f"{name} mean (n={sel.sum()})")
            a.fill_between(t, mu - sd, mu + sd, color=color, alpha=0.2, lw=0)
            tmax = max(tmax, t[-1])
        if nominal and (D, W) in nominal:
            tn, thn = nominal[(D, W)]
            a.plot(tn, thn, "k--", lw=1, label="nominal simulation (ε = 0)")
        a.axvline(0.2, color="0.4", ls=":", lw=1, label="200 ms")
        a.axhspan(D - W / 2, D + W / 2, color="0.9", zorder=0, label="target")
        a.set_title(task_label(D, W) + f" (ID {np.log2(2 * D / W):.2f})", fontsize=9)
        a.set_xlabel("time from onset (s)")
        a.set_ylabel(f"displacement θ ({base.unit})")
        a.set_xlim(0, tmax or 1)
    axes[0].legend(fontsize=7, loc="lower right")
    who = " vs ".join(n for ts, n in ((sim, "simulated"), (rec, "recorded")) if ts is not None)
    fig.suptitle(f"Mean trajectories ± 1 SD per task, {who} (cf. paper Fig. 6)")
    _save(fig, path)


def fig_variance(plt, path, task, sim_var=None, n_sim=0, rec=None, sim=None):
    D, W = task
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    unit = (sim or rec).unit
    if sim_var is not None:
        a1.plot(np.arange(sim_var.size) / RATE, sim_var, "C0", lw=2, label=f"simulated, {n_sim} trials")
    if rec is not None:
        kk = task_index(rec.tasks, np.array([D]), np.array([W]))[0]
        if kk >= 0 and np.any(rec.task == kk):
            v = variance_curve(rec, rec.task == kk)
            a1.plot(np.arange(v.size) / RATE, v, "C1", lw=1.5,
                    label=f"recorded, {int(np.sum(rec.task == kk))} trials")
    a1.set_xlabel("time from onset (s)")
    a1.set_ylabel(f"positional variance ({unit}²)")
    a1.set_title(f"{task_label(D, W)} (ID {np.log2(2 * D / W):.2f}) (cf. paper Fig. 7)", fontsize=10)
    a1.legend(fontsize=8)
    base = sim if sim is not None else rec
    cmap = plt.get_cmap("viridis", len(base.tasks))
    for k in _task_order(base):
        v = variance_curve(base, base.task == k)
        Dk, Wk = base.tasks[k]
        a2.plot(np.arange(v.size) / RATE, v / v.max(), color=cmap(k), lw=1,
                label=f"{task_label(Dk, Wk)}")
    a2.set_xlabel("time from onset (s)")
    a2.set_ylabel("variance / its peak (–)")
    a2.set_title(f"every task, {base.label}", fontsize=10)
    a2.legend(fontsize=6, ncol=2)
    _save(fig, path)


def fig_velocity(plt, path, task, traces=None, rec=None, unit="unit"):
    """``traces``: list of (t, omega, label, is_extreme)."""
    D, W = task
    if not traces or rec is None:  # one panel for what there is: no empty axes
        fig, a2 = plt.subplots(figsize=(6.5, 4.2))
        a1 = a2
    else:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    n_ext = 0
    for t, om, label, ext in traces or ():
        if ext:
            a1.plot(t, om, lw=2, color="C3" if n_ext == 0 else "C2", label=label)
            n_ext += 1
        else:
            a1.plot(t, om, lw=0.9, color="C0", alpha=0.7, label=label)
    if traces:
        a1.set_title(f"simulated, {task_label(D, W)}", fontsize=10)
    if rec is not None:
        kk = task_index(rec.tasks, np.array([D]), np.array([W]))[0]
        idx = np.flatnonzero(rec.task == kk) if kk >= 0 else []
        for j, i in enumerate(idx):
            n = rec.n_valid[i]
            a2.plot(np.arange(n) / RATE, rec.omega[i, :n], color="C1", lw=0.9, alpha=0.8,
                    label="recorded trials" if j == 0 else None)
        a2.set_title(f"recorded, {task_label(D, W)} ({len(idx)} trials)", fontsize=10)
        a2.legend(fontsize=8)
    for a in {a1, a2}:
        a.set_xlabel("time from onset (s)")
        a.axhline(0, color="0.5", lw=0.6)
    a1.set_ylabel(f"velocity ω ({unit}/s)")
    if traces:
        a1.legend(fontsize=7)
    fig.suptitle("Velocity traces" + (", extremes at ε = ±2σ" if traces else "") +
                 " (cf. paper Fig. 8)")
    _save(fig, path)


def fig_fitts(plt, path, sim=None, rec=None):
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for ts, color, name, mk in ((sim, "C0", "simulated", "o"), (rec, "C1", "recorded", "s")):
        if ts is None:
            continue
        ks, ID, D, mt, sd, a, b, r2 = fitts(ts)
        ax.errorbar(ID, mt, yerr=sd, fmt=mk, color=color, capsize=3, ms=5,
                    label=f"{name}: task mean ± 1 SD")
        if np.isfinite(b):
            x = np.linspace(0, ID.max() * 1.05, 10)
            ax.plot(x, a + b * x, color=color, lw=1.2,
                    label=f"{name}: MT = {a:.3f} s + {b:.3f} s/bit · ID (r² = {r2:.3f})")
    ax.set_xlabel("index of difficulty ID = log2(2D/W) (bit)")
    ax.set_ylabel("movement time MT (s)")
    ax.set_title("Fitts' law")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7.5)
    _save(fig, path)


def fig_mt_hist(plt, path, sim=None, rec=None):
    base = sim if sim is not None else rec
    ks = _task_order(base)
    fig, axes = _grid(plt, len(ks))
    for a, k in zip(axes, ks):
        D, W = base.tasks[k]
        data = []
        for ts, color, name in ((sim, "C0", "simulated"), (rec, "C1", "recorded")):
            if ts is None:
                continue
            kk = task_index(ts.tasks, np.array([D]), np.array([W]))[0]
            if kk >= 0 and ts.mts(kk).size:
                data.append((ts.mts(kk), color, name))
        lo = min(d[0].min() for d in data)
        hi = max(d[0].max() for d in data)
        bins = np.linspace(lo, hi if hi > lo else lo + 1e-3, 25)
        for x, color, name in data:
            a.hist(x, bins=bins, density=True, color=color, alpha=0.5,
                   label=f"{name} (n={x.size})")
        a.set_title(task_label(D, W) + f" (ID {np.log2(2 * D / W):.2f})", fontsize=9)
        a.set_xlabel("movement time MT (s)")
        a.set_ylabel("density (1/s)")
    axes[0].legend(fontsize=7)
    fig.suptitle("Movement-time distributions per task")
    _save(fig, path)


def nominal_trajectories(profile, plant, corrector, tasks, rate=RATE):
    """{(D, W): (t, theta)}: one trial per task with eps_alpha = eps_lambda = 0 and nominal
    corrector draws (uniforms 0.5): the paper's "nominal simulated displacement" (Fig. 6)."""
    from .engine import simulate

    D = np.array([t[0] for t in tasks])
    W = np.array([t[1] for t in tasks])
    u = np.full((D.size, getattr(corrector, "n_uniforms", 4)), 0.5)
    _, sa = simulate(plant=plant, psi=profile.dnap.psi, corrector=corrector, D=D, W=W,
                     alpha=profile.alpha_hat(D, W), lam=profile.lam_hat(D, W), uniforms=u,
                     rate=rate, t_max=profile.max_duration)
    out = {}
    for i, task in enumerate(tasks):
        sel = sa["trial_local"] == i
        out[tuple(task)] = (sa["t"][sel], sa["theta"][sel])
    return out


def eps_traces(profile, plant, corrector, task, n=10, rate=RATE):
    """Velocity traces of ``n`` trials with eps_alpha = eps_lambda = z sigma, z evenly from -2
    to +2 (each clipped to its truncation bounds), nominal corrector draws (uniforms 0.5)."""
    from .engine import simulate

    D, W = task
    nz = profile.noise
    z = np.linspace(-2.0, 2.0, n)
    ea = np.clip(z * nz.sigma_alpha, nz.alpha_bounds[0] * nz.sigma_alpha, nz.alpha_bounds[1] * nz.sigma_alpha)
    el = np.clip(z * nz.sigma_lambda, nz.lambda_bounds[0] * nz.sigma_lambda, nz.lambda_bounds[1] * nz.sigma_lambda)
    Dv, Wv = np.full(n, D), np.full(n, W)
    alpha = profile.alpha_hat(Dv, Wv) * (1 + ea)
    lam = profile.lam_hat(Dv, Wv) * (1 + el)
    u = np.full((n, getattr(corrector, "n_uniforms", 4)), 0.5)
    _, sa = simulate(plant=plant, psi=profile.dnap.psi, corrector=corrector, D=Dv, W=Wv,
                     alpha=alpha, lam=lam, uniforms=u, rate=rate, t_max=profile.max_duration)
    out = []
    for i in range(n):
        sel = sa["trial_local"] == i
        ext = i in (0, n - 1)
        label = (f"ε_α = {ea[i]:+.3f}, ε_λ = {el[i]:+.3f} (z = {z[i]:+.0f})" if ext else
                 ("intermediate ε" if i == 1 else None))
        out.append((sa["t"][sel], sa["omega"][sel], label, ext))
    return out


# -- the report -----------------------------------------------------------------------------
def _fmt(x, nd=3):
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        return "–"
    if x != 0 and (abs(x) < 1e-2 or abs(x) >= 1e4):
        return f"{x:.2e}"
    return f"{x:.{nd}g}"


def _fmt3(x):
    return "–" if x is None else f"{x:.3f}"


def key_figures(name, m):
    """One line of the figures that decide characteristic ``name``."""
    if m is None:
        return "–"
    o = m.get("overall", m)
    if name == "C1":
        return (f"max jump {_fmt(o['max_jump_rel']['max'])} of peak (median "
                f"{_fmt(o['max_jump_rel']['median'])}); sine r median {_fmt(o['sine_r'].get('median'))}; "
                f"accel/decel {_fmt(o['accel_decel_ratio'].get('median'))}")
    if name == "C2":
        return (f"identical pairs {o['identical_pairs']}; min distance "
                f"{_fmt(o['min_distance_rel_D'])} D")
    if name == "C3":
        per = [e for e in m["per_task"] if e["required"]]
        locs = [e["peak_location_rel_mt"] for e in per if e["peak_location_rel_mt"] is not None]
        return (f"peak/endpoint min {_fmt(o['min_peak_endpoint_ratio_ID_ge_3'])} (ID ≥ 3, "
                f"{o['tasks_assessed']} tasks); peak at {_fmt(min(locs) if locs else None, 2)}–"
                f"{_fmt(max(locs) if locs else None, 2)} MT")
    if name == "C4":
        return (f"single-peaked {_fmt(o['single_peak_share'])}; skewness "
                f"{_fmt(o['skewness'].get('median'))}; time-to-peak {_fmt(o['time_to_peak_rel'].get('median'))} t_b")
    if name == "C5":
        return (f"MT = {_fmt(o['a'])} s + {_fmt(o['b'])} s/bit·ID, r² {_fmt(o['r2'])}; "
                f"TP {_fmt(o['throughput_bits_per_s'])} bit/s; equal-ID spread "
                f"{_fmt(o['equal_ID_spread_max'])}")
    if name == "C6":
        return f"CV {_fmt(o['cv_min'])}–{_fmt(o['cv_max'])}"
    if name == "energy":
        if not m.get("applicable"):
            return "n/a"
        return f"max residual {_fmt(m['max_rel_residual'])} of energy added"
    if name == "handover":
        iqr = m.get("iqr") or [None, None]
        return (f"median {_fmt(m['ratio'].get('median'))} (IQR {_fmt(iqr[0])}–{_fmt(iqr[1])}); "
                f"stalled {_fmt(m['stalled_share'])}")
    return ""


def threshold_text(name, ref_iqr=None, c1=None):
    T = THRESHOLDS
    if name == "C1":
        t = c1 or T["C1"]
        src = (" (recorded max)" if t.get("max_jump_rel_source") in
               ("recordings", "profile fit diagnostics") else "")
        return (f"max jump ≤ {_fmt(t['max_jump_rel'])}{src}; sine r ≥ {t['sine_r_median']}; "
                f"ratio in {t['accel_decel_ratio_median']}")
    if name == "C2":
        return "no identical pair; min distance > 0"
    if name == "C3":
        t = T["C3"]
        return (f"peak/endpoint ≥ {t['peak_endpoint_ratio_min']:g} and peak in "
                f"{t['peak_location']} MT, tasks ID ≥ {t['applies_to_ID_ge']:g}")
    if name == "C4":
        t = T["C4"]
        return (f"share ≥ {t['single_peak_share_min']}; \\|skew\\| ≤ {t['skewness_median_abs_max']:g}; "
                f"time-to-peak in {t['time_to_peak_median']}")
    if name == "C5":
        t = T["C5"]
        return f"r² ≥ {t['r2_min']}; b ≥ {t['slope_min']} s/bit; spread ≤ {t['equal_ID_spread_max']}"
    if name == "C6":
        return f"CV in {T['C6']['cv_range']} per task"
    if name == "energy":
        return f"≤ {T['energy']['max_rel_residual']:g}"
    return ((f"median in {_fmt(ref_iqr[0])}–{_fmt(ref_iqr[1])}; " if ref_iqr else "")
            + f"stalled < {T['handover']['stalled_share_max']}")


def _verdict(v):
    return "–" if v is None else ("**pass**" if v else "**FAIL**")


def verdict_lines(result) -> list[str]:
    """One verdict per side: the simulated population, and the recorded humans held to
    the same thresholds (they can fail a characteristic the population passes: the
    thresholds describe the idealised characteristic)."""
    out = []
    pop, rec = result.get("population"), result.get("recorded")
    if pop is not None:
        failed = [k for k, v in pop.items() if v.get("pass") is False]
        out.append("Verdict: every characteristic passes (the simulated population)." if not failed
                   else f"Verdict: fails {', '.join(failed)} (the simulated population).")
    if rec is not None:
        failed = [k for k, v in rec.items() if v.get("pass") is False]
        out.append("Recorded humans: every characteristic passes under the same thresholds."
                   if not failed else
                   f"Recorded humans: fail {', '.join(failed)} under the same thresholds.")
    return out


def sampling_note(rec_info) -> str | None:
    """What the recordings' own sampling does to their metrics, from the data: the
    sentence is written only when they are sampled slower than 250 Hz or irregularly."""
    smp = (rec_info or {}).get("sampling")
    if not smp:
        return None
    med, p10, p90 = smp["median_interval_ms"], smp["interval_p10_ms"], smp["interval_p90_ms"]
    irregular = p90 > 1.5 * p10
    if med <= 4.0 and not irregular:
        return None
    how = (f"sampled {'irregularly ' if irregular else ''}every {med:.1f} ms (median; "
           f"10-90 % of the intervals {p10:.1f}-{p90:.1f} ms)")
    step = smp.get("smallest_step")
    res = (f", in displacement steps of about {step:.3g} {rec_info['unit']}"
           if step is not None else "")
    return (f"The recorded traces are {how}{res}: after the {rec_info['cutoff_hz']:g} Hz low-pass "
            "filter their acceleration keeps a jitter from that sampling, which lowers the "
            "sine correlation (C1) and the single-peaked share (C4) of the real trials; the "
            "thresholds describe the idealised characteristic of the method note.")


def recording_sampling(files, scale) -> dict | None:
    """Median and 10/90 % sampling interval (ms) of the raw recorded samples (repeated
    timestamps left out) and the median smallest non-zero displacement step."""
    dts, steps = [], []
    for _path, _reader, trials, _ in files:
        for tr in trials:
            t = np.asarray(tr.t, float)
            d = np.diff(t)
            d = d[d > 0]
            if d.size:
                dts.append(d)
            dth = np.abs(np.diff(np.asarray(tr.theta, float))) * scale
            dth = dth[dth > 0]
            if dth.size:
                steps.append(dth.min())
    if not dts:
        return None
    d = np.concatenate(dts) * 1e3
    return {"median_interval_ms": float(np.median(d)),
            "interval_p10_ms": float(np.percentile(d, 10)),
            "interval_p90_ms": float(np.percentile(d, 90)),
            "smallest_step": float(np.median(steps)) if steps else None}


def write_markdown(path, result, figures):
    pop, rec = result.get("population"), result.get("recorded")
    lines = ["# dnapgen validation report", ""]
    if result.get("run"):
        lines.append(f"Population: {result['run']}.  ")
    if result.get("recordings"):
        r = result["recordings"]
        lines.append(f"Recorded: {', '.join(r['files'])}: {r['trials_used']} trials "
                     f"({r['trials_skipped']} skipped), displacement × {r['scale']:g} → {r['unit']}.  ")
    lines.append(f"dnapgen {__version__}; metrics on a {RATE:g} Hz grid from movement onset; "
                 "all numbers in `metrics.json`.")
    lines.append("")
    for line in verdict_lines(result):
        lines += [f"**{line}**", ""]
    ref = (pop or {}).get("handover", {}).get("reference_iqr")
    c1t = ((pop or rec or {}).get("C1") or {}).get("threshold")
    head = "| | characteristic | threshold |"
    sep = "|---|---|---|"
    if pop is not None:
        head += " population | pass |"
        sep += "---|---|"
    if rec is not None:
        head += " recorded | pass |"
        sep += "---|---|"
    lines += [head, sep]
    for k in CHARACTERISTICS:
        row = f"| {k} | {CHARACTERISTICS[k]} | {threshold_text(k, ref, c1t)} |"
        if pop is not None:
            row += f" {key_figures(k, pop[k])} | {_verdict(pop[k].get('pass'))} |"
        if rec is not None:
            row += f" {key_figures(k, rec[k])} | {_verdict(rec[k].get('pass'))} |"
        lines.append(row)
    lines.append("")
    cmp_ = result.get("comparison")
    if cmp_ and cmp_["per_task"]:
        lines += ["| task | ID | mean MT sim / rec (s) | KS D (p) | mean \\|Δθ\\| 0-200 ms / D, "
                  "population mean (nominal) | var. peak time sim / rec (s) |",
                  "|---|---|---|---|---|---|"]
        for e in cmp_["per_task"]:
            lines.append(f"| {e['task']} | {e['ID']:.2f} | {e['mt_mean_sim']:.3f} / {e['mt_mean_rec']:.3f} "
                         f"| {e['mt_ks_statistic']:.2f} ({e['mt_ks_pvalue']:.2f}) "
                         f"| {e['mean_abs_displacement_error_200ms_rel_D']:.3f} "
                         f"({_fmt3(e['nominal_mean_abs_displacement_error_200ms_rel_D'])}) "
                         f"| {e['variance_peak_time_sim']:.2f} / {e['variance_peak_time_rec']:.2f} |")
        p = cmp_["mt_ks_pooled"]
        lines += ["", f"MT distributions, two-sample Kolmogorov-Smirnov, all tasks pooled (MT over "
                      f"the task's recorded mean): D = {p['statistic']:.3f}, p = {p['pvalue']:.3g}.", ""]
    note = sampling_note(result.get("recordings")) if rec is not None else None
    if note:
        lines += [note, ""]
    for name, title in figures:
        lines.append(f"![{title}]({name})")
    lines.append("")
    Path(path).write_text("\n".join(lines))


REPORT_STEPS = 10  # progress units of make_report: its stages, weighted by their usual cost


REPORT_FORMAT = "dnapgen-report"
"""``metrics.json``'s ``format``: how ``report --force`` recognises a report directory."""


def owns_report(path) -> bool:
    """Whether directory ``path`` is a report (metrics.json of this format) holding nothing
    but metrics.json, report.md and the figures metrics.json lists."""
    from .outputs import only_files, read_json_marker
    m = read_json_marker(Path(path) / "metrics.json")
    if m is None or m.get("format") != REPORT_FORMAT:
        return False
    figs = m.get("figures", [])
    if not (isinstance(figs, list) and all(isinstance(f, str) and "/" not in f for f in figs)):
        return False
    return only_files(path, {"metrics.json", "report.md", *figs})


def make_report(out, run=None, *, recordings=(), trials=200, seed=0, tasks=None, rate=RATE,
                fmt=None, reader=None, scale=None, unit=None, fig_trials=2000, force=False,
                manager=None, command=None, population=None, run_unit=None,
                progress=None) -> dict:
    """Write ``metrics.json``, ``report.md`` and the PNG figures to the directory ``out``.

    ``run``: an exported population (CSV directory, Parquet dataset, ... read back through
    its exporter's ``read``) or a profile name/path generated with ``trials`` per task,
    ``seed``, ``tasks`` and ``rate``; or ``population=(trials, samples, manifest)`` directly.
    ``recordings``: recording files (read with the reader components, preprocessed by
    :func:`dnapgen.fit.preprocess`, displacement times ``scale``: by default the run's
    profile's fit scale, else 1). Returns the metrics dictionary.
    """
    from .fit import DEFAULTS, read_recordings
    from .outputs import Output
    from .components import make_corrector, make_plant
    from .generate import generate
    from .plugins import get_manager

    plt = _plt()
    manager = manager or get_manager()
    recordings = list(recordings or ())
    if run is None and population is None and not recordings:
        raise DnapgenError("nothing to report on: give a population/profile RUN and/or "
                           "--recordings FILE")
    for f in recordings:  # fail before generating anything
        if not Path(f).is_file():
            raise RecordingError(f"recording {str(f)!r} does not exist or is not a file")
    fig_trials = whole(fig_trials, "fig_trials", minimum=0)
    atomic = Output(out, is_dir=True, force=force, owned=owns_report,
                    inputs=[run, *recordings] if run is not None else recordings)
    tick = progress.update if callable(getattr(progress, "update", None)) else (lambda *a: None)
    steps = REPORT_STEPS
    try:
        desc = None
        tick(0, steps, "reading or generating the population")
        if population is not None:
            tr_df, sa_df, manifest = population
            desc = "population given in memory"
        elif run is not None:
            tr_df, sa_df, manifest, desc = load_run(run, trials=trials, seed=seed, tasks=tasks,
                                                    rate=rate, fmt=fmt, manager=manager,
                                                    unit=run_unit)
        else:
            tr_df = sa_df = manifest = None
        prof = _manifest_profile(manifest) if manifest else None
        plant_spec = (manifest or {}).get("plant") or {"name": manager.default("plant").name,
                                                        "params": {}}
        sim = (from_population(tr_df, sa_df, manifest, label="simulated", max_per_task=MAX_PER_TASK)
               if tr_df is not None else None)

        rec = None
        rec_info = None
        tick(1, steps, "reading the recordings")
        if recordings:
            plant = make_plant(manager, plant_spec["name"], plant_spec.get("params", {}))
            prov = prof.provenance if prof is not None else {}
            if scale is None:
                scale = float(prov.get("scale", 1.0))
            scale = positive(scale, "scale")
            unit = unit or (prof.unit if prof is not None and scale != 1.0 else
                            ("recording unit" if scale == 1.0 else "scaled unit"))
            opts = {k: v for k, v in (prov.get("options") or {}).items() if k in DEFAULTS}
            files = read_recordings(recordings, manager, reader)
            rec = recorded_traceset(files, plant, scale=scale, unit=unit, options=opts)
            rec_info = {"files": [str(f[0]) for f in files], "readers": [f[1] for f in files],
                        "trials_used": rec.n, "trials_skipped": rec.skipped,
                        "skipped": rec.skipped_messages[:20], "scale": scale, "unit": unit,
                        "plant": plant_spec, "sampling": recording_sampling(files, scale),
                        "cutoff_hz": float(opts.get("cutoff", DEFAULTS["cutoff"]))}
            if sim is not None and not np.any(task_index(rec.tasks, np.array([t[0] for t in sim.tasks]),
                                                         np.array([t[1] for t in sim.tasks])) >= 0):
                warnings.warn("no recorded task matches a simulated task (D, W); check --scale "
                              f"(used {scale:g})", stacklevel=2)

        tick(2, steps, "metrics")
        result = {"dnapgen_version": __version__, "command": command, "run": desc,
                  "recordings": rec_info, "grid_rate_hz": RATE, "thresholds": THRESHOLDS,
                  "trajectories_per_task_max": MAX_PER_TASK,
                  "population_trials": getattr(sim, "n_total", None),
                  "population_trials_with_trajectories": sim.n if sim is not None else None}
        ref_iqr = ref_src = jump_ref = jump_src = None
        rec_metrics = None
        if rec is not None:
            jump_ref = float(np.nanmax(c1_per_trial(rec)["max_jump_rel"]))
            jump_src = "recordings"
            rec_metrics = characteristics(rec, None, None, None, jump_ref, jump_src)
            ref_iqr, ref_src = rec_metrics["handover"]["iqr"], "recordings"
        elif prof is not None:
            h = prof.diagnostics.get("handover_velocity_ratio", {})
            if h.get("recorded_iqr"):
                ref_iqr, ref_src = list(h["recorded_iqr"]), "profile fit diagnostics"
            j = prof.diagnostics.get("recorded_accel_jump", {})
            if isinstance(j, dict) and j.get("max") is not None:
                jump_ref, jump_src = float(j["max"]), "profile fit diagnostics"
        if sim is not None:
            result["population"] = characteristics(sim, (tr_df, sa_df, manifest), ref_iqr, ref_src,
                                                   jump_ref, jump_src, manager=manager)
        result["recorded"] = rec_metrics
        nominal = plant_obj = corr = None
        if sim is not None and prof is not None:
            plant_obj = make_plant(manager, plant_spec["name"], plant_spec.get("params", {}))
            corr = make_corrector(manager, prof.corrector["name"], prof.corrector.get("settings", {}))
            nominal = nominal_trajectories(prof, plant_obj, corr, sim.tasks)
        result["comparison"] = (comparison(sim, rec, nominal)
                                if (sim is not None and rec is not None) else None)
        if sim is not None:
            failed = [k for k, v in result["population"].items() if v.get("pass") is False]
            result["summary"] = {"population_pass": not failed, "failed": failed}
        mo = _motion(tr_df, sa_df, files if recordings else None, scale)
        result["motion"] = mo["result"]
        if rec_metrics is not None:
            rfailed = [k for k, v in rec_metrics.items() if v.get("pass") is False]
            result.setdefault("summary", {}).update(recorded_pass=not rfailed,
                                                    recorded_failed=rfailed)
        result["verdict"] = verdict_lines(result)

        # figures
        tick(4, steps, "figures")
        tmp = atomic.tmp
        figures = []
        L = (prof.dnap.psi.size - 1) if prof is not None else int(DEFAULTS["L"])
        if prof is not None or rec is not None:
            fig_dnap(plt, tmp / "dnap.png", prof.dnap.psi if prof is not None else None, rec, L)
            figures.append(("dnap.png", "DNAP"))
        fig_trajectories(plt, tmp / "trajectories.png", sim, rec, nominal)
        figures.append(("trajectories.png", "Mean trajectories per task"))
        base = sim if sim is not None else rec
        # Figs. 7 and 8 on one task: the highest-ID task (recorded too, if any)
        ks = _task_order(base)
        if rec is not None and sim is not None:
            ks = [k for k in ks if task_index(rec.tasks, np.array([base.tasks[k][0]]),
                                              np.array([base.tasks[k][1]]))[0] >= 0] or ks
        kf = max(ks, key=lambda k: (np.log2(2 * base.tasks[k][0] / base.tasks[k][1]), base.tasks[k][0]))
        task = base.tasks[kf]
        sim_var, n_var = None, 0
        traces = None
        if sim is not None:
            if prof is not None and fig_trials > 0:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    big = generate(prof, tasks=[task], trials=fig_trials,
                                   seed=int((manifest or {}).get("seed", seed)),
                                   plant=plant_spec["name"], plant_params=plant_spec.get("params", {}),
                                   allow_plant_mismatch=True, manager=manager)
                bts = from_population(big.trials, big.samples, big.manifest)
                sim_var, n_var = variance_curve(bts, np.ones(bts.n, bool)), bts.n
                traces = eps_traces(prof, plant_obj, corr, task)
            else:
                sel = sim.task == kf
                sim_var, n_var = variance_curve(sim, sel), int(sel.sum())
                traces = _population_traces(sim, sel)
            result["figure_7"] = {"task": task_label(*task), "simulated_trials": n_var,
                                  "simulated_peak_variance": float(sim_var.max()),
                                  "simulated_peak_time": float(np.argmax(sim_var) / RATE),
                                  "simulated_endpoint_variance": float(sim_var[-1])}
        tick(6, steps, "figures")
        fig_variance(plt, tmp / "variance.png", task, sim_var, n_var, rec, sim)
        figures.append(("variance.png", "Positional variance"))
        fig_velocity(plt, tmp / "velocity.png", task, traces, rec, base.unit)
        figures.append(("velocity.png", "Velocity traces"))
        tick(8, steps, "figures")
        fig_fitts(plt, tmp / "fitts.png", sim, rec)
        figures.append(("fitts.png", "Fitts' law"))
        fig_mt_hist(plt, tmp / "mt_hist.png", sim, rec)
        figures.append(("mt_hist.png", "MT histograms"))
        fig_speed_traces(plt, tmp / "speed_traces.png", mo)
        figures.append(("speed_traces.png", "Speed traces, recorded vs generated"))
        from .report2d import markdown as markdown_2d, report_section
        sec2d = report_section(prof, files if recordings else None, scale if recordings else 1.0,
                               int((manifest or {}).get("seed", seed)))
        if sec2d is not None:
            result["pointing_2d"] = sec2d
        result["figures"] = [f[0] for f in figures]
        result["format"] = REPORT_FORMAT
        (tmp / "metrics.json").write_text(json.dumps(_jsonable(result), indent=1, allow_nan=False) + "\n")
        write_markdown(tmp / "report.md", result, figures)
        with open(tmp / "report.md", "a") as fh:  # the motion section, after the rest
            fh.write("\n" + _motion_markdown(result["motion"]))
        if sec2d is not None:
            with open(tmp / "report.md", "a") as f:
                f.write("\n" + markdown_2d(sec2d))
        atomic.commit()
        tick(steps, steps, "done")
    except BaseException:
        atomic.abort()
        raise
    return result


def _motion(tr_df, sa_df, files, scale):
    """Motion metrics (:mod:`dnapgen.motion`) of the population and of the recordings,
    side by side per task and overall (thresholds relative to the recorded subject), and
    the speed traces for the figure."""
    from . import motion

    out = {"result": None, "sim": None, "rec": None}
    res = {}
    if tr_df is not None:
        X, nv, D, W, tg = motion.from_population(tr_df, sa_df)
        per = motion.measure(X, nv, D=D, W=W, target=tg)
        res["generated"] = motion.summary(per, D, W)
        out["sim"] = (per, D, W)
    if files:
        trials = [t for f in files for t in f[2]]
        X, nv, D, W, tg = motion.from_recorded(trials, float(scale or 1.0))
        per = motion.measure(X, nv, D=D, W=W, target=tg)
        res["recorded"] = motion.summary(per, D, W)
        out["rec"] = (per, D, W)
    if "generated" in res and "recorded" in res:
        res["comparison"] = motion.compare(res["recorded"], res["generated"])
    for k in ("generated", "recorded"):  # JSON: task keys as "D,W"
        if k in res:
            res[k] = {"overall": res[k]["overall"],
                      "tasks": {f"{d:g},{w:g}": v for (d, w), v in res[k]["tasks"].items()}}
    out["result"] = res or None
    return out


def _motion_markdown(res):
    from . import motion

    if not res:
        return ""
    if "comparison" in res:
        return motion.markdown(res["comparison"])
    which = "generated" if "generated" in res else "recorded"
    o = res[which]["overall"]
    keys = ("motion_time", "latency", "rest_after", "peaks", "single_peaked", "overshoot",
            "corr_mt_motion", "mt_cv")
    return ("## Motion (independent method, dnapgen.motion), " + which + "\n\n| "
            + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n| "
            + " | ".join(f"{o[k]:.3g}" for k in keys) + " |\n")


def fig_speed_traces(plt, path, mo, n=3):
    """A few speed traces (18 Hz, from each trial's start) per task: recorded (black) and
    generated (red), the same tasks side by side."""
    sets = [(mo[k], c, lab) for k, c, lab in (("rec", "k", "recorded"), ("sim", "tab:red", "generated"))
            if mo.get(k) is not None]
    tasks = sorted({(float(d), float(w)) for per, c, lab in sets for d, w in zip(per[1], per[2])})
    if sets and len(sets) == 2:
        rec_tasks = {(float(d), float(w)) for d, w in zip(sets[0][0][1], sets[0][0][2])}
        tasks = [t for t in tasks if t in rec_tasks] or tasks
    fig, axes = _grid(plt, max(1, len(tasks)))
    axes = list(axes)
    for ax, (d, w) in zip(axes, tasks):
        for (per, D, W), color, label in sets:
            idx = np.flatnonzero((D == d) & (W == w))[:n]
            for j, i in enumerate(idx):
                sp = per["speed"][i, :per["n_valid"][i]]
                ax.plot(np.arange(sp.size) / 500.0, sp, color=color, lw=0.8, alpha=0.8,
                        label=label if j == 0 else None)
        ax.set_title(f"D {d:g}, W {w:g}", fontsize=8)
        ax.set_xlabel("t from trial start, s", fontsize=7)
        ax.tick_params(labelsize=6)
    if tasks:
        axes[0].legend(fontsize=6)
    _save(fig, path)


def _population_traces(ts, sel, n=10):
    """Ten traces of a population without a profile: the two with the most extreme combined
    eps (or MT), eight evenly spaced by rank in between."""
    idx = np.flatnonzero(sel)
    if "eps_alpha" in ts.extra and "eps_lambda" in ts.extra:
        ea, el = ts.extra["eps_alpha"][idx], ts.extra["eps_lambda"][idx]
        score = ea / (np.std(ea) or 1) + el / (np.std(el) or 1)
    else:
        score = ts.mt[idx]
    order = idx[np.argsort(score)]
    pick = order[np.unique(np.linspace(0, order.size - 1, min(n, order.size)).round().astype(int))]
    out = []
    for j, i in enumerate(pick):
        nv = ts.n_valid[i]
        ext = j in (0, len(pick) - 1)
        out.append((np.arange(nv) / RATE, ts.omega[i, :nv],
                    ("most extreme trial" if j == 0 else None) if ext else
                    ("intermediate" if j == 1 else None), ext))
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x

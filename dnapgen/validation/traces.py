"""The common representation of the report, :class:`TraceSet`: generated populations and
recorded trials on one uniform grid from movement onset, so one metric code measures both."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import signal

from ..errors import DnapgenError, RecordingError
from .thresholds import RATE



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
    from ..fit import DEFAULTS, preprocess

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

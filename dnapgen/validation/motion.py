"""Motion metrics of aimed movements, recorded or generated, by one independent method.

Every trial, whatever its source, is treated the same way: displacement along the movement
axis resampled on a uniform ``fs`` (500 Hz) grid from the trial's start (for GoFitts: the
previous selection) to its end (the selection), the paper's zero-phase low-pass (9th-order
Butterworth, 18 Hz, ``sosfiltfilt``), speed = |velocity| (central differences). From it:

* onset / end of motion: first / last sample above ``onset_frac`` (5 %) of the trial's
  peak speed; ``latency`` = onset - start (rest before the motion), ``motion_time`` = end -
  onset, ``rest_after`` = (trial end - end of motion) / MT;
* speed peaks: local maxima above ``peak_frac`` (10 %) of the peak speed, two successive
  maxima counted apart only when the dip between them falls below ``dip_frac`` (70 %) of the
  smaller of the two (otherwise they merge into the higher one); counted on the 18 Hz speed
  (``peaks18``, single-peaked share) and after a second low-pass at ``peak_cutoff`` (10 Hz,
  ``peaks``: at 18 Hz integer-pixel jitter of a mouse adds maxima that are not movement);
* ``overshoot``: the largest displacement passes the far edge of the target (target centre
  + W/2; the centre is the trial's own start-to-target distance, D for generated trials);
  ``peak_speed`` (unit/s); ``hit``: final displacement within W/2 of the target centre;
  ``end_err``: final displacement minus the target centre, in target widths (its SD within
  a task is the summary's ``end_sd_w``, the endpoint spread).

Trials of different lengths are processed together as the rows of one matrix, each row
continued at its last value after its end (a trial that ends at rest: the filter sees the
rest continuing, as it would in a longer recording; one that ends at a selection made while
still moving is continued alike, recorded or generated); speed samples past a row's end are
ignored.
Summaries are per task (mean over the task's trials) and the mean over tasks, as in
:func:`summary`; ``corr_mt_motion`` is the within-task correlation of MT with motion time.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import signal

FS = 500.0
CUTOFF = 18.0
ORDER = 9
PEAK_CUTOFF = 10.0
ONSET_FRAC = 0.05
PEAK_FRAC = 0.10
DIP_FRAC = 0.70

METRICS = ("mt", "latency", "motion_time", "rest_after", "peaks", "peaks18", "single_peaked",
           "overshoot", "peak_speed", "hit")


def grid_matrix(row, t, theta, start, stop, fs=FS):
    """Displacements of many trials on uniform grids, one row per trial.

    ``row`` (int, non-decreasing), ``t``, ``theta``: the samples of all trials concatenated
    (t increasing within a row); ``start``/``stop`` (s, per row): the span of each row's grid
    ``start + k / fs`` (k = 0.. while <= stop). Before a row's first sample the displacement
    is its first value, after its last the last one (linear interpolation between). Returns
    ``(X, n_valid)``."""
    row = np.asarray(row, np.int64)
    t = np.asarray(t, float)
    theta = np.asarray(theta, float)
    start = np.asarray(start, float)
    stop = np.asarray(stop, float)
    n = start.size
    nv = np.floor((stop - start) * fs + 1e-9).astype(np.int64) + 1
    m = int(nv.max()) if n else 1
    if n == 0:
        return np.zeros((0, m)), nv
    first = np.searchsorted(row, np.arange(n), side="left")
    last = np.searchsorted(row, np.arange(n), side="right") - 1
    if np.any(last < first):
        raise ValueError("every trial needs at least one sample")
    # one interpolation over all rows: row r's times live in [r * span, (r + 1) * span)
    lo, hi = t[first], t[last]
    span = float(np.max(np.maximum(hi, stop) - np.minimum(lo, start))) + 2.0
    off = np.arange(n) * span - np.minimum(lo, start)
    xp = t + off[row]
    q = start[:, None] + np.arange(m)[None, :] / fs
    q = np.clip(q, lo[:, None], hi[:, None]) + off[:, None]
    X = np.interp(q.ravel(), xp, theta).reshape(n, m)
    return X, nv


def _hold_last(X, nv):
    """Each row continued at its value at ``nv - 1`` (rest after the trial's end)."""
    m = X.shape[1]
    idx = np.minimum(np.arange(m)[None, :], (nv - 1)[:, None])
    return np.take_along_axis(X, idx, axis=1)


def lowpass(X, cutoff, fs=FS, order=ORDER):
    """Zero-phase Butterworth low-pass along each row."""
    sos = signal.butter(order, cutoff, fs=fs, output="sos")
    pad = 3 * (2 * sos.shape[0] + 1)
    if X.shape[1] <= pad:  # a row this short: extend it at rest so the filter can run
        X = np.concatenate([X, np.repeat(X[:, -1:], pad + 1 - X.shape[1], axis=1)], axis=1)
    return signal.sosfiltfilt(sos, X, axis=1)


def speed(X, fs=FS):
    return np.abs(np.gradient(X, 1.0 / fs, axis=1)) if X.shape[1] > 1 else np.zeros_like(X)


def _count_peaks_loop(S, nv, peak_frac, dip_frac, out):
    for r in range(S.shape[0]):
        n = nv[r]
        pk = 0.0
        for j in range(n):
            if S[r, j] > pk:
                pk = S[r, j]
        thr = peak_frac * pk
        count = 0
        last = 0.0  # height of the current (merged) peak
        dip = 0.0  # lowest speed since it
        for j in range(1, n - 1):
            s = S[r, j]
            if count > 0 and s < dip:
                dip = s
            if s > thr and s > S[r, j - 1] and s >= S[r, j + 1]:
                if count == 0:
                    count = 1
                    last = s
                    dip = s
                elif dip < dip_frac * min(last, s):
                    count += 1
                    last = s
                    dip = s
                elif s > last:
                    last = s
                    dip = s
        out[r] = count


_COMPILED = []


def count_peaks(S, nv, peak_frac=PEAK_FRAC, dip_frac=DIP_FRAC):
    """Speed peaks per row (see the module docstring); one compiled loop over samples."""
    if not _COMPILED:
        import numba

        _COMPILED.append(numba.njit(cache=True, nogil=True)(_count_peaks_loop))
    out = np.zeros(S.shape[0], np.int64)
    _COMPILED[0](np.ascontiguousarray(S, float), np.asarray(nv, np.int64), float(peak_frac),
                 float(dip_frac), out)
    return out


def measure(X, nv, *, D, W, target=None, fs=FS, cutoff=CUTOFF, peak_cutoff=PEAK_CUTOFF,
            onset_frac=ONSET_FRAC, peak_frac=PEAK_FRAC, dip_frac=DIP_FRAC):
    """Per-trial metrics (dict of arrays, see :data:`METRICS`) of the rows of ``X``
    (displacement on a uniform ``fs`` grid from the trial's start; ``nv`` valid samples)."""
    nv = np.asarray(nv, np.int64)
    D = np.asarray(D, float)
    W = np.asarray(W, float)
    target = D if target is None else np.asarray(target, float)
    Xh = _hold_last(X, nv)
    F = lowpass(Xh, cutoff, fs)
    S = speed(F, fs)
    m = X.shape[1]
    valid = np.arange(S.shape[1])[None, :] < nv[:, None]
    Sv = np.where(valid, S, 0.0)
    pk = Sv.max(axis=1)
    above = Sv > onset_frac * pk[:, None]
    on = np.argmax(above, axis=1)
    end = S.shape[1] - 1 - np.argmax(above[:, ::-1], axis=1)
    mt = (nv - 1) / fs
    latency = on / fs
    motion = (end - on) / fs
    with np.errstate(invalid="ignore", divide="ignore"):
        rest_after = np.where(mt > 0, ((nv - 1) - end) / fs / mt, np.nan)
    S10 = speed(lowpass(F, peak_cutoff, fs), fs)
    peaks = count_peaks(S10, nv, peak_frac, dip_frac)
    peaks18 = count_peaks(S, nv, peak_frac, dip_frac)
    Fv = np.where(valid[:, :m], F[:, :m], -np.inf)
    overshoot = Fv.max(axis=1) > target + W / 2
    x_end = X[np.arange(X.shape[0]), nv - 1]
    hit = np.abs(x_end - target) <= W / 2
    return dict(end_err=(x_end - target) / W, mt=mt, latency=latency, motion_time=motion, rest_after=rest_after,
                peaks=peaks.astype(float), peaks18=peaks18.astype(float),
                single_peaked=(peaks18 == 1).astype(float), overshoot=overshoot.astype(float),
                peak_speed=pk, hit=hit.astype(float), speed=S, n_valid=nv)


def _corr(x, y):
    if x.size < 3 or np.std(x) == 0 or np.std(y) == 0:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def summary(per_trial, D, W):
    """Per task (keys ``(D, W)``) and overall (mean over tasks): mean of every metric, MT
    coefficient of variation ``mt_cv`` and the within-task ``corr_mt_motion`` (NaN where a
    metric is undefined for every trial, e.g. trials that never move)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return _summary(per_trial, D, W)


def _summary(per_trial, D, W):
    D = np.asarray(D, float)
    W = np.asarray(W, float)
    tasks = sorted({(float(d), float(w)) for d, w in zip(D, W)})
    out = {}
    for d, w in tasks:
        sel = (D == d) & (W == w)
        row = {k: float(np.nanmean(per_trial[k][sel])) for k in METRICS}
        mt = per_trial["mt"][sel]
        row["mt_cv"] = float(np.std(mt, ddof=1) / np.mean(mt)) if sel.sum() > 1 else float("nan")
        row["corr_mt_motion"] = _corr(mt, per_trial["motion_time"][sel])
        if "end_err" in per_trial:
            row["end_sd_w"] = (float(np.std(per_trial["end_err"][sel], ddof=1))
                               if sel.sum() > 1 else float("nan"))
        row["n"] = int(sel.sum())
        row["ID"] = math.log2(2 * d / w)
        out[(d, w)] = row
    keys = [k for k in next(iter(out.values())) if k != "n"] if out else []
    overall = {k: float(np.nanmean([r[k] for r in out.values()])) for k in keys}
    overall["n"] = int(sum(r["n"] for r in out.values()))
    X = np.c_[np.ones(len(out)), [r["ID"] for r in out.values()]]
    if len(out) >= 2:
        coef, *_ = np.linalg.lstsq(X, [r["mt"] for r in out.values()], rcond=None)
        overall["fitts_a"], overall["fitts_b"] = float(coef[0]), float(coef[1])
    return {"tasks": out, "overall": overall}


# ------------------------------------------------------------------------------ sources

def from_recorded(trials, scale=1.0, fs=FS):
    """Grid matrix and task arrays of :class:`dnapgen.recording.RecordedTrial` objects (each
    trial from its first to its last timestamp; duplicated timestamps averaged)."""
    rows, ts, ths, start, stop, D, W, target = [], [], [], [], [], [], [], []
    for i, tr in enumerate(trials):
        t = np.asarray(tr.t, float)
        tu, inv = np.unique(t, return_inverse=True)
        th = np.bincount(inv, weights=np.asarray(tr.theta, float) * scale) / np.bincount(inv)
        rows.append(np.full(tu.size, i, np.int64))
        ts.append(tu)
        ths.append(th)
        start.append(tu[0])
        stop.append(tu[-1])
        D.append(tr.D * scale)
        W.append(tr.W * scale)
        target.append(tr.target_distance * scale)
    X, nv = grid_matrix(np.concatenate(rows), np.concatenate(ts), np.concatenate(ths),
                        np.array(start), np.array(stop), fs)
    return X, nv, np.array(D), np.array(W), np.array(target)


def from_population(trials, samples, fs=FS):
    """Grid matrix and task arrays of a generated population (pandas frames as in
    :class:`dnapgen.population.Population`). The samples start at movement onset (t = 0);
    a ``latency`` trial column (s), when present, is rest before it, and the grid of each
    trial then starts ``latency`` earlier (the trial's MT counts from there)."""
    tid = trials["trial"].to_numpy()
    st = samples["trial"].to_numpy()
    order = np.argsort(st, kind="stable")
    st = st[order]
    row = np.searchsorted(tid, st)
    if not np.array_equal(tid[np.clip(row, 0, tid.size - 1)], st):
        raise ValueError("samples of trials missing from the trials table")
    t = samples["t"].to_numpy()[order]
    th = samples["theta"].to_numpy()[order]
    lat = (trials["latency"].to_numpy(float) if "latency" in trials.columns
           else np.zeros(tid.size))
    last = np.searchsorted(row, np.arange(tid.size), side="right") - 1
    stop = t[last]
    X, nv = grid_matrix(row, t, th, -lat, stop, fs)
    D = trials["D"].to_numpy(float)
    W = trials["W"].to_numpy(float)
    return X, nv, D, W, D


def population_summary(trials, samples, fs=FS):
    """:func:`summary` of a generated population (its trials and samples frames)."""
    X, nv, D, W, tg = from_population(trials, samples, fs)
    return summary(measure(X, nv, D=D, W=W, target=tg, fs=fs), D, W)


def recorded_summary(trials, scale=1.0, fs=FS):
    """:func:`summary` of recorded trials (:class:`dnapgen.recording.RecordedTrial`)."""
    X, nv, D, W, tg = from_recorded(trials, scale, fs)
    return summary(measure(X, nv, D=D, W=W, target=tg, fs=fs), D, W)


def table(rec, sim, rec_label="recorded", sim_label="generated"):
    """The overall comparison as Markdown rows (metric, recorded, generated, ratio)."""
    names = [("motion time (onset to end of motion), s", "motion_time"),
             ("latency (rest before onset), s", "latency"),
             ("rest after the motion, share of MT", "rest_after"),
             ("speed peaks per trial (10 Hz)", "peaks"),
             ("speed peaks per trial (18 Hz)", "peaks18"),
             ("single-peaked trials (18 Hz)", "single_peaked"),
             ("within-task corr(MT, motion time)", "corr_mt_motion"),
             ("MT coefficient of variation", "mt_cv"),
             ("overshoot share (max > D + W/2)", "overshoot"),
             ("peak speed, unit/s", "peak_speed"),
             ("hit rate", "hit"),
             ("endpoint SD within a task, target widths", "end_sd_w"),
             ("MT, s", "mt"),
             ("Fitts slope, s/bit", "fitts_b")]
    lines = [f"| per task, mean over tasks | {rec_label} | {sim_label} | ratio |",
             "|---|---|---|---|"]
    for label, k in names:
        a = rec["overall"].get(k, float("nan")) if rec else float("nan")
        b = sim["overall"].get(k, float("nan"))
        r = b / a if a and np.isfinite(a) and np.isfinite(b) else float("nan")
        lines.append(f"| {label} | {a:.3g} | {b:.3g} | {r:.2f} |")
    return "\n".join(lines)


# ------------------------------------------------------------------------ checks vs a subject

# (metric, kind, bounds): "ratio" generated / recorded inside [lo, hi]; "points" generated -
# recorded inside +-lo (shares); "half" generated >= lo x recorded
CHECKS = (("motion_time", "ratio", (0.85, 1.15)),
          ("peaks", "ratio", (0.8, 1.25)),
          ("rest_after", "ratio", (0.67, 1.5)),
          ("mt_cv", "ratio", (0.67, 1.5)),
          ("overshoot", "ratio", (0.5, 2.0)),
          ("peak_speed", "ratio", (0.8, 1.2)),
          ("hit", "points", (0.05,)),
          ("corr_mt_motion", "half", (0.5,)),
          ("mt", "ratio", (0.85, 1.15)))


def _judge(kind, bounds, rec, sim):
    if not (np.isfinite(rec) and np.isfinite(sim)):
        return None
    if kind == "ratio":
        if rec == 0:
            return None
        return bool(bounds[0] <= sim / rec <= bounds[1])
    if kind == "points":
        return bool(abs(sim - rec) <= bounds[0])
    return bool(sim >= bounds[0] * rec)


def compare(rec, sim):
    """Generated vs recorded summaries (:func:`summary`) per task present in both and
    overall, with the checks of :data:`CHECKS` (thresholds relative to the recorded subject;
    a recorded value of 0, e.g. no overshoot in a task, is not judged as a ratio)."""
    out = {"tasks": {}, "checks": [list(c[:2]) + [list(c[2])] for c in CHECKS]}
    both = [k for k in sim["tasks"] if k in rec["tasks"]]
    for key, r, s in ([(k, rec["tasks"][k], sim["tasks"][k]) for k in both]
                      + [("overall", rec["overall"], sim["overall"])]):
        row = {}
        for name, kind, bounds in CHECKS:
            row[name] = {"recorded": r.get(name), "generated": s.get(name),
                         "pass": _judge(kind, bounds, r.get(name, np.nan), s.get(name, np.nan))}
        for name in ("latency", "peaks18", "single_peaked"):
            row[name] = {"recorded": r.get(name), "generated": s.get(name)}
        if key == "overall":
            out["overall"] = row
        else:
            out["tasks"][f"{key[0]:g},{key[1]:g}"] = row
    judged = [v["pass"] for row in [out["overall"], *out["tasks"].values()]
              for v in row.values() if v.get("pass") is not None]
    out["pass"] = bool(all(judged)) if judged else None
    out["failed"] = sorted({f"{name} ({label})" for label, row in
                            [("overall", out["overall"]), *out["tasks"].items()]
                            for name, v in row.items() if v.get("pass") is False})
    return out


def markdown(cmp):
    """A Markdown section of :func:`compare`'s result (overall, then per task)."""
    names = [n for n, _, _ in CHECKS] + ["latency", "peaks18", "single_peaked"]
    lines = ["## Motion (independent method, dnapgen.motion)", "",
             "Recorded / generated; thresholds relative to the recorded subject "
             "(" + "; ".join(f"{n} {k} {list(b)}" for n, k, b in CHECKS) + ").", "",
             "| task | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]

    def cell(v):
        r, g = v.get("recorded"), v.get("generated")
        txt = f"{r:.3g} / {g:.3g}" if r is not None and g is not None else "-"
        return txt + (" FAIL" if v.get("pass") is False else "")

    for label, row in [("overall", cmp["overall"]), *cmp["tasks"].items()]:
        lines.append(f"| {label} | " + " | ".join(cell(row[n]) for n in names) + " |")
    lines.append("")
    lines.append("Motion checks: " + ("all pass" if cmp["pass"] else
                                      "fail: " + ", ".join(cmp["failed"])))
    return "\n".join(lines) + "\n"

"""Variants of the shipped P50 GoFitts recording, as other subjects' files come.

Each function writes a file into a directory the caller owns and returns its path. They
change the file's form (header, sampling, time base) or the movement itself (direction,
braking) in a way whose effect on a correct fit is known, so tests and
``benchmarks/fit_variants.py`` can check the fit against it.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pandas as pd

from dnapgen.examples import P50

LEGACY = ["App", "Participant", "Condition", "Session", "Group", "TaskType", "SelectionMethod",
          "Block", "Sequence", "A", "W", "Trial", "from_x", "from_y", "to_x", "to_y"]


def p50_trials(src=P50):
    """The P50 trials as dicts: header fields by name and the t (ms), x, y series."""
    lines = [ln for ln in Path(src).read_text().splitlines() if ln.strip()]
    out = []
    for i in range(2, len(lines), 3):
        rows = [ln.split(",") for ln in lines[i:i + 3]]
        f = dict(zip(LEGACY, rows[0][:16]))
        f["t"], f["x"], f["y"] = (np.array([float(v) for v in r[17:] if v.strip()]) for r in rows)
        out.append(f)
    return out


def write_sd3(trials, path, columns=None, extra=None):
    """A ``.sd3`` with ``columns`` (default legacy) in that order; ``extra`` maps a column
    name to its (constant) value for columns not in the legacy set."""
    columns = columns or LEGACY
    extra = extra or {}
    lines = ["TRACE DATA", ",".join(columns) + ",{t_x_y}"]
    for f in trials:
        head = ",".join(str(f.get(c, extra.get(c, ""))) for c in columns)
        for k in ("t", "x", "y"):
            lines.append(head + f",{k}=," + ",".join(f"{v:.10g}" for v in f[k]))
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def header_variant(kind, path):
    """``interaction``: InteractionMethod after SelectionMethod (GoFitts 2025); ``cursor``:
    that plus a Cursor column; ``extra``: unknown columns inserted and appended;
    ``shuffled``: the legacy columns in another order."""
    cols = list(LEGACY)
    if kind in ("interaction", "cursor"):
        cols.insert(cols.index("SelectionMethod") + 1, "InteractionMethod")
    if kind == "cursor":
        cols.insert(cols.index("Trial") + 1, "Cursor")
    if kind == "extra":
        cols.insert(3, "Hand")
        cols.append("Notes")
    if kind == "shuffled":
        cols = cols[::-1]
    return write_sd3(p50_trials(), path, cols,
                     {"InteractionMethod": "Dwell", "Cursor": "arrow", "Hand": "R", "Notes": "x"})


def retimed(path, factor):
    """Every trial's clock stretched by ``factor`` (a slower, or faster, subject)."""
    tr = p50_trials()
    for f in tr:
        f["t"] = f["t"] * factor
    return write_sd3(tr, path)


def mirrored(path, width=3840.0):
    """Every trial mirrored left-right (x -> width - x, from/to too): movements run the other
    way along the screen; projected on their from->to axis they are unchanged."""
    tr = p50_trials()
    for f in tr:
        f["x"] = width - f["x"]
        for c in ("from_x", "to_x"):
            f[c] = f"{width - float(f[c]):g}"
    return write_sd3(tr, path)


def braking(path, factor=0.6):
    """Strong braking: each trial's clock after its peak speed runs ``factor`` times as long
    (< 1: the same path decelerated faster), the rest of the trial shifted to follow."""
    tr = p50_trials()
    for f in tr:
        t, x, y = f["t"], f["x"], f["y"]
        d = np.hypot(x - x[0], y - y[0])
        tu, iu = np.unique(t, return_index=True)
        du = d[iu]
        v = np.gradient(np.convolve(du, np.ones(5) / 5, mode="same"), tu)
        tp = tu[int(np.argmax(v))]
        f["t"] = np.where(t <= tp, t, tp + (t - tp) * factor)
    return write_sd3(tr, path)


def dropped(path, share, seed=5):
    """Each trial with a ``share`` of its samples lost at random (a logger that misses
    events); the first and last samples kept."""
    rng = np.random.default_rng(seed)
    tr = p50_trials()
    for f in tr:
        keep = np.r_[True, rng.uniform(size=f["t"].size - 2) >= share, True]
        for k in ("t", "x", "y"):
            f[k] = f[k][keep]
    return write_sd3(tr, path)


def jittered(path, ms, seed=5):
    """Every timestamp moved by a uniform error of up to ``ms`` milliseconds either way (a
    coarse or irregular clock), kept non-decreasing."""
    rng = np.random.default_rng(seed)
    tr = p50_trials()
    for f in tr:
        f["t"] = np.maximum.accumulate(f["t"] + rng.uniform(-ms, ms, f["t"].size))
    return write_sd3(tr, path)


def first_per_task(path, n):
    """Only the first ``n`` trials of every task (a short session)."""
    count, out = {}, []
    for f in p50_trials():
        key = (f["A"], f["W"])
        count[key] = count.get(key, 0) + 1
        if count[key] <= n:
            out.append(f)
    return write_sd3(out, path)


def cursor_log(path, rate=60.0, dwell=0.0, integer=True, shift=0.0, src=P50):
    """The P50 trials as a long-CSV cursor log sampled at ``rate`` frames per second (sample
    and hold of the latest pointer position, as a display loop logs it), pixels rounded to
    integers, the nominal distance A as ``D``, ``dwell`` seconds of holding still in the
    target appended (dwell selection), time ``shift`` s per trial offset (a session clock,
    not per-trial zero)."""
    rows = []
    for k, f in enumerate(p50_trials(src)):
        t = f["t"] / 1000.0
        tf = np.arange(t[0], t[-1] + dwell + 1e-9, 1.0 / rate)
        i = np.clip(np.searchsorted(t, tf, side="right") - 1, 0, t.size - 1)
        x, y = f["x"][i], f["y"][i]
        if integer:
            x, y = np.round(x), np.round(y)
        t0 = k * shift
        for a, b, c in zip(tf, x, y):
            rows.append([k, f"{t0 + a:.6f}", f"{b:g}", f"{c:g}", f["from_x"], f["from_y"],
                         f["to_x"], f["to_y"], f["W"], f["A"]])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["trial", "t", "x", "y", "start_x", "start_y", "target_x", "target_y", "W", "D"])
        w.writerows(rows)
    return Path(path)


def population_log(pop, path, px, angle=-20.0, origin=(1500.0, 700.0), clock=3.0,
                   integer=False):
    """A generated population (``pop``: trials and samples frames) as a long-CSV cursor log:
    displacement ``theta / px`` pixels along a screen axis at ``angle`` degrees from
    ``origin``, each trial's clock starting ``clock`` s after the previous one's (a session
    clock), pixels rounded to integers with ``integer``; per-trial start and target
    columns and ``W`` in pixels."""
    ang, (sx, sy) = math.radians(angle), origin
    s = pop.samples.merge(pop.trials[["trial", "D", "W"]], on="trial")
    c, si = math.cos(ang), math.sin(ang)
    x, y = sx + s.theta / px * c, sy + s.theta / px * si
    if integer:
        x, y = np.round(x), np.round(y)
    pd.DataFrame({"trial": s.trial, "t": s.t + clock * s.trial, "x": x, "y": y,
                  "start_x": sx, "start_y": sy, "target_x": sx + s.D / px * c,
                  "target_y": sy + s.D / px * si, "W": s.W / px}).to_csv(path, index=False)
    return Path(path)

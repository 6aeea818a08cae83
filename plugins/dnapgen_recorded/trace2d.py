"""2-D traces of GoFitts ``.sd3`` files: every trial's samples in the frame of the line from
its first sample to its target centre (along, perp), for the perpendicular channel
(:func:`dnapgen.lateral.fit_lateral`) and the 2-D validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dnapgen.errors import RecordingError
from dnapgen.lateral import frame

from .readers import SD3_FIELDS


def read_sd3_2d(path, scale=1.0):
    """One dict per readable trial: t (s), x, y, along, perp (recording unit x ``scale``),
    D (start -> target centre), A (the task's amplitude) and W (x ``scale``), from/to
    points, index. Trials whose lines are malformed are skipped (the 1-D reader names
    them)."""
    path = Path(path)
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    if len(lines) < 2 or not lines[0].startswith("TRACE DATA"):
        raise RecordingError(f"{path}: not a GoFitts trace file (first line must be 'TRACE DATA')")
    head = [h.strip() for h in lines[1].split(",")]
    if head[:16] != list(SD3_FIELDS):
        raise RecordingError(f"{path}: unexpected header; expected {','.join(SD3_FIELDS)},{{t_x_y}}")
    out = []
    body = lines[2:]
    for i in range(0, len(body) - 2, 3):
        rows = [ln.split(",") for ln in body[i:i + 3]]
        try:
            if [r[16].strip() for r in rows] != ["t=", "x=", "y="]:
                continue
            t, x, y = (np.array([float(v) for v in r[17:] if v.strip()]) for r in rows)
            A, W = float(rows[0][9]), float(rows[0][10])
            fx, fy, tx, ty = (float(v) for v in rows[0][12:16])
            idx = int(rows[0][11])
        except (ValueError, IndexError):
            continue
        if not (t.size == x.size == y.size and t.size >= 4 and np.all(np.isfinite(x + y + t))):
            continue
        x, y = x * scale, y * scale
        start = (x[0], y[0])
        try:
            along, perp, D = frame(x, y, start, (tx * scale, ty * scale))
        except RecordingError:
            continue
        out.append(dict(t=t / 1000.0, x=x, y=y, along=along, perp=perp, D=D, A=A * scale,
                        W=W * scale, start=start, origin=(fx * scale, fy * scale),
                        target=(tx * scale, ty * scale), index=idx))
    return out

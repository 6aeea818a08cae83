"""BVH of a planar arm (manifest field ``arm``, written by ``dnapgen point --arm``).

Skeleton, lengths in the chosen unit (metres by default; ``cm`` or ``mm``)::

    ROOT Shoulder   CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
      JOINT Elbow   OFFSET L1 along +X        CHANNELS 3 Zrotation Xrotation Yrotation
        JOINT Wrist OFFSET forearm along +X   CHANNELS 3 Zrotation Xrotation Yrotation
          End Site  OFFSET rest of L2 (the hand point)

Rotations (degrees) are about the arm plane's normal only: the shoulder channel is q1, the
elbow's q2, the wrist's 0 (held). The arm plane and the up axis (``up`` Y or Z, ``plane``
horizontal or vertical) choose that normal and the sign, so that the arm's planar coordinates
(x, y) map to world axes as:

    up Y, horizontal: normal Y, (x, y) -> (X, -Z)    up Y, vertical: normal Z, (x, y) -> (X, Y)
    up Z, horizontal: normal Z, (x, y) -> (X, Y)     up Z, vertical: normal Y, (x, y) -> (X, Z)

Frames are the samples on the grid k / rate (the off-grid hand-over sample dropped, as the
1-DOF exporter does). ``takes = "hold"``: one file; between consecutive trials ``hold_s``
seconds of frames move every channel from the last pose of one trial to the first of the
next by a minimum-jerk blend (no jump). ``takes = "trial"``: the output is a directory with
one file per trial (``trial_NNNNNNN.bvh``). A trial list gives, per trial, its first frame,
frame count, task (from, to, width) and status: with ``"hold"`` the sidecar
``<name>.trials.json`` beside the output, with ``"trial"`` ``trials.json`` inside the
directory (each entry also naming its file).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from dnapgen.errors import DnapgenError
from dnapgen.export import AtomicPath

UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
PLANES = {("Y", "horizontal"): ("Y", 1.0), ("Y", "vertical"): ("Z", 1.0),
          ("Z", "horizontal"): ("Z", 1.0), ("Z", "vertical"): ("Y", -1.0)}
ORDER = ("Z", "X", "Y")  # rotation channel order of every joint
N_CHANNELS = 12
FOREARM_FRACTION = 0.146 / (0.146 + 0.506 * 0.108)  # Winter: wrist on the elbow-hand link


def options(manifest) -> dict:
    o = dict(manifest["arm"].get("bvh") or {})
    o.setdefault("unit", "m")
    o.setdefault("up", "Y")
    o.setdefault("plane", "horizontal")
    o.setdefault("takes", "hold")
    o.setdefault("hold_s", 0.25)
    if o["unit"] not in UNITS:
        raise DnapgenError(f"BVH unit {o['unit']!r}: choose one of {', '.join(UNITS)}")
    if (o["up"], o["plane"]) not in PLANES:
        raise DnapgenError(f"BVH up axis {o['up']!r} / plane {o['plane']!r}: up is Y or Z, "
                           "plane horizontal or vertical")
    if o["takes"] not in ("hold", "trial"):
        raise DnapgenError(f"BVH takes {o['takes']!r}: choose hold or trial")
    if not (o["hold_s"] >= 0 and math.isfinite(o["hold_s"])):
        raise DnapgenError(f"BVH hold {o['hold_s']!r} s must be >= 0")
    return o


def hierarchy(manifest, o) -> str:
    p = manifest["arm"]["params"]
    k = UNITS[o["unit"]]
    L1, L2 = p["L1"] * k, p["L2"] * k
    Lf = L2 * FOREARM_FRACTION
    rot = "Zrotation Xrotation Yrotation"
    return (f"HIERARCHY\nROOT Shoulder\n{{\n\tOFFSET 0 0 0\n"
            f"\tCHANNELS 6 Xposition Yposition Zposition {rot}\n"
            f"\tJOINT Elbow\n\t{{\n\t\tOFFSET {L1!r} 0 0\n\t\tCHANNELS 3 {rot}\n"
            f"\t\tJOINT Wrist\n\t\t{{\n\t\t\tOFFSET {Lf!r} 0 0\n\t\t\tCHANNELS 3 {rot}\n"
            f"\t\t\tEnd Site\n\t\t\t{{\n\t\t\t\tOFFSET {L2 - Lf!r} 0 0\n\t\t\t}}\n"
            f"\t\t}}\n\t}}\n}}\n")


def frames(q1, q2, o) -> np.ndarray:
    """(n, 12) channel values for joint angles (rad)."""
    axis, sign = PLANES[(o["up"], o["plane"])]
    col = ORDER.index(axis)
    out = np.zeros((q1.size, N_CHANNELS))
    out[:, 3 + col] = sign * np.degrees(q1)
    out[:, 6 + col] = sign * np.degrees(q2)
    return out


def _blend(a, b, n):
    u = (np.arange(1, n + 1) / (n + 1))[:, None]
    w = u ** 3 * (10 - 15 * u + 6 * u ** 2)
    return a + (b - a) * w


def _lines(F):
    return "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in F)


class ArmBVHWriter:
    """Collects the arm's grid frames per trial and writes the take(s) at close (frames
    are small: 12 numbers at the output rate)."""

    def __init__(self, path, manifest, force=False):
        self.o = options(manifest)
        self.manifest = manifest
        self.path = Path(path)
        self.atomic = AtomicPath(path, is_dir=self.o["takes"] == "trial", force=force)
        side = self.path.with_name(self.path.name.rstrip("/") + ".trials.json") \
            if self.o["takes"] == "hold" else None
        self.side = AtomicPath(side, is_dir=False, force=force) if side else None
        self.rate = float(manifest["rate"])
        self.trials = []  # (trial, task, status, frames)

    def write(self, chunk):
        from dnapgen_bvh import grid_mask
        s, t = chunk.samples, chunk.trials
        joints = self.manifest["arm"]["joints"]
        keep = grid_mask(s["trial"], s["t"], self.rate)
        tr = s["trial"][keep]
        F = frames(s[f"q_{joints[0]}"][keep], s[f"q_{joints[1]}"][keep], self.o)
        starts = np.searchsorted(tr, t["trial"])
        ends = np.r_[starts[1:], tr.size]
        for i, (a, b) in enumerate(zip(starts, ends)):
            self.trials.append((int(t["trial"][i]), int(t["task"][i]), int(t["status"][i]),
                                F[a:b]))

    def close(self):
        from dnapgen.engine import STATUS
        dt = 1.0 / self.rate
        head = hierarchy(self.manifest, self.o)
        tasks = self.manifest.get("tasks_2d", [])
        side = []
        if self.o["takes"] == "trial":
            for trial, task, status, F in self.trials:
                name = f"trial_{trial:07d}.bvh"
                with open(self.atomic.tmp / name, "w") as f:
                    f.write(head + f"MOTION\nFrames: {len(F)}\nFrame Time: {dt!r}\n" + _lines(F))
                side.append({"trial": trial, "file": name, "start_frame": 0,
                             "frames": int(len(F)), "task": tasks[task] if tasks else task,
                             "status": STATUS[status]})
            (self.atomic.tmp / "trials.json").write_text(json.dumps(side, indent=1) + "\n")
            self.atomic.commit()
            return
        n_hold = int(round(self.o["hold_s"] * self.rate))
        parts, frame = [], 0
        for i, (trial, task, status, F) in enumerate(self.trials):
            if i and n_hold and len(F) and len(parts[-1]):
                gap = _blend(parts[-1][-1], F[0], n_hold)
                parts.append(gap)
                frame += n_hold
            side.append({"trial": trial, "start_frame": frame, "frames": int(len(F)),
                         "task": tasks[task] if tasks else task, "status": STATUS[status]})
            parts.append(F)
            frame += len(F)
        F = np.concatenate(parts) if parts else np.zeros((0, N_CHANNELS))
        with open(self.atomic.tmp, "w") as f:
            f.write(head + f"MOTION\nFrames: {len(F)}\nFrame Time: {dt!r}\n" + _lines(F))
        self.side.tmp.write_text(json.dumps({"frame_time": dt, "hold_frames": n_hold,
                                             "trials": side}, indent=1) + "\n")
        self.atomic.commit()
        self.side.commit()

    def abort(self):
        self.atomic.abort()
        if self.side is not None:
            self.side.abort()

"""Built-in exporter ``bvh``: Biovision Hierarchy motion for animation tools (``--out run.bvh``).

Skeleton (offsets in centimetres, arm along +X, Y up)::

    ROOT Shoulder        (6 channels: position + rotation; all zero)
      JOINT UpperArm     offset 12 0 0  (shoulder girdle)
        JOINT ForeArm    offset 30 0 0  (upper arm; this is the elbow, it follows theta)
          JOINT Hand     offset 30 0 0  (forearm, same length as the MCAP link)
            End Site     offset  8 0 0  (hand)

Every joint but the root has the channels ``Zrotation Xrotation Yrotation``; the elbow's
``Zrotation`` is ``theta`` in degrees (theta is taken as radians, as for the rotary default
plant), so the forearm swings in the XY plane; every other channel is 0. A frame line has
15 values and the elbow angle is the 10th.

One take holds all trials, one after another in trial order, with no gap frames: trial
``i`` occupies ``n_i = ceil(e_i * rate) + 1`` consecutive frames, ``e_i`` the end of its
movement (``mt - latency``; its samples on the grid ``t = k / rate``, ``k = 0 .. n_i - 1``,
the last at or after the end), so its first frame is the sum of the ``n`` of the
trials before it. ``Frame Time`` is ``1 / manifest["rate"]``.

The engine adds to every trial one sample at the exact end of the ballistic phase, off the
``k / rate`` grid; BVH has a fixed frame time, so that sample is dropped (as is, in the
rare case the switch falls exactly on a grid time, the second of two samples with the same
grid index). Angles are written with the shortest decimal that round-trips exactly.

The file is streamed chunk by chunk under a temporary name (the frame count in the header
is patched in place at the end) and renamed when complete. ``--force`` recognises a file
this exporter wrote by its skeleton header (:func:`owns`).
"""

from __future__ import annotations

import math


import numpy as np

import dnapgen
from dnapgen.errors import DnapgenError
from dnapgen.export import AtomicPath, warn_if_not_radians

__version__ = dnapgen.__version__

UPPER_ARM_CM = 30.0
FOREARM_CM = 30.0
HAND_CM = 8.0
GIRDLE_CM = 12.0
N_CHANNELS = 15
ELBOW_CHANNEL = 9  # 0-based index of ForeArm Zrotation in a frame line
_FRAMES_FIELD = 20  # width reserved for the frame count

HIERARCHY = f"""HIERARCHY
ROOT Shoulder
{{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT UpperArm
\t{{
\t\tOFFSET {GIRDLE_CM:g} 0 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT ForeArm
\t\t{{
\t\t\tOFFSET {UPPER_ARM_CM:g} 0 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tJOINT Hand
\t\t\t{{
\t\t\t\tOFFSET {FOREARM_CM:g} 0 0
\t\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\t\tEnd Site
\t\t\t\t{{
\t\t\t\t\tOFFSET {HAND_CM:g} 0 0
\t\t\t\t}}
\t\t\t}}
\t\t}}
\t}}
}}
"""

_PREFIX = " ".join(["0"] * ELBOW_CHANNEL) + " "
_SUFFIX = " " + " ".join(["0"] * (N_CHANNELS - ELBOW_CHANNEL - 1))


def owns(path) -> bool:
    """Whether ``path`` is a BVH file with this exporter's skeleton and motion header."""
    head = (HIERARCHY + "MOTION\nFrames: ").encode()
    try:
        with open(path, "rb") as f:
            return f.read(len(head)) == head
    except OSError:
        return False


def grid_mask(trial, t, rate: float) -> np.ndarray:
    """Samples kept as frames: on the ``k / rate`` grid, first of each (trial, k)."""
    trial = np.asarray(trial)
    t = np.asarray(t, float)
    x = t * rate
    k = np.rint(x)
    keep = np.abs(x - k) <= 1e-6
    # drop a repeated grid index inside a trial (switch exactly on a grid time)
    idx = np.flatnonzero(keep)
    if idx.size > 1:
        dup = (trial[idx[1:]] == trial[idx[:-1]]) & (k[idx[1:]] == k[idx[:-1]])
        keep[idx[1:][dup]] = False
    return keep


class BVHWriter:
    def __init__(self, path, manifest, force=False):
        try:
            self.rate = float(manifest["rate"])
        except (KeyError, TypeError, ValueError):
            raise DnapgenError("manifest has no numeric 'rate'; BVH needs the frame rate "
                               "(generate with --rate HZ)") from None
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise DnapgenError(f"manifest rate {self.rate} is not a positive number; "
                               "generate with --rate HZ")
        warn_if_not_radians(manifest, "BVH")
        self.atomic = AtomicPath(path, is_dir=False, force=force, owned=owns)
        self.frames = 0
        try:
            self._f = open(self.atomic.tmp, "w", newline="\n")
        except OSError as exc:
            raise DnapgenError(f"cannot create output {str(self.atomic.tmp)!r}: {exc.strerror}") from None
        self._f.write(HIERARCHY)
        self._f.write("MOTION\nFrames: ")
        self._frames_at = self._f.tell()
        self._f.write(" " * _FRAMES_FIELD + "\n")
        self._f.write(f"Frame Time: {1.0 / self.rate!r}\n")

    def write(self, chunk):
        s = chunk.samples
        keep = grid_mask(s["trial"], s["t"], self.rate)
        deg = np.degrees(np.asarray(s["theta"], float)[keep])
        if deg.size == 0:
            return
        if not np.all(np.isfinite(deg)):
            raise DnapgenError("a sample has a non-finite theta; BVH cannot store it "
                               "(check the profile and plant)")
        self._f.write("".join([_PREFIX + x + _SUFFIX + "\n" for x in map(repr, deg.tolist())]))
        self.frames += int(deg.size)

    def close(self):
        self._f.seek(self._frames_at)
        self._f.write(str(self.frames).ljust(_FRAMES_FIELD))
        self._f.close()
        self.atomic.commit()

    def abort(self):
        try:
            self._f.close()
        except Exception:
            pass
        self.atomic.abort()


class BVHExporter:
    name = "bvh"
    arm_output = True  # a manifest with an arm: shoulder, elbow, wrist channels
    bytes_per_sample = 55  # on disk, for the run's disk estimate (~47 measured)
    elbow_channel = ELBOW_CHANNEL
    owns = staticmethod(owns)

    def open(self, path, manifest, force=False):
        if "arm" in manifest:  # a multi-DOF arm: shoulder, elbow, wrist channels
            from .arm import ArmBVHWriter
            return ArmBVHWriter(path, manifest, force)
        return BVHWriter(path, manifest, force)


@dnapgen.hookimpl
def dnapgen_register_exporters(register):
    register.exporter("bvh", BVHExporter, suffixes=(".bvh",))

"""MCAP of 2-D pointing (``dnapgen point``), with a planar arm when the manifest has one
(field ``arm``, ``dnapgen point --arm``).

Without an arm: ``/cursor`` and, per trial, ``/scene`` with entities ``cursor_path`` (the
trial's cursor path as a line strip) and ``target`` (a disk of the target width) in frame
``screen``, whose unit is the output unit (e.g. px; the y axis as given).

The arm's plane is the world XY plane (shoulder at the origin, metres). Topics, official
Foxglove schemas (protobuf):

``/tf`` -- ``foxglove.FrameTransforms``, one per sample: ``world`` -> ``upper_arm``
    (rotation about z by the shoulder angle q1) and ``upper_arm`` -> ``forearm``
    (translation L1 along x, rotation about z by the elbow angle q2). Angle = 2 atan2(z, w).
``/arm/joint_states`` -- ``foxglove.JointStates``, one per sample: joints ``shoulder`` and
    ``elbow`` with position (rad), velocity (rad/s), acceleration (rad/s^2), effort (N m).
``/cursor`` -- ``foxglove.Point2``, one per sample: the cursor (x, y) in the output unit (a
    2-D plane view: the Plot panel in XY mode, ``/cursor.x`` against ``/cursor.y``).
``/scene`` -- ``foxglove.SceneUpdate``, one per trial at its start: entities
    ``upper_arm`` and ``forearm`` (cubes of the link lengths, frame-locked to their frames),
    ``hand_path`` (the trial's hand path as a line strip in ``world``) and ``target`` (a disk
    of the target width at the target centre, in ``world``).

Timeline as the 1-DOF exporter's: trials one after another, each followed by a gap
(exporter option ``gap``, default 0.5 s); a sample at time t of trial i is logged at
start_ns(i) + round(t 1e9).
"""

from __future__ import annotations

import json
import math

import numpy as np

from dnapgen.errors import DnapgenError
from dnapgen.export import AtomicPath

_NS = 1_000_000_000
LINK_WIDTH = 0.04  # m: drawn thickness of the links
FOREARM_FRACTION = 0.146 / (0.146 + 0.506 * 0.108)


def _stamp(msg, ns):
    msg.seconds, msg.nanos = divmod(int(ns), _NS)


def _quat_z(q, angle):
    q.x, q.y, q.z, q.w = 0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)


class ArmMCAPWriter:
    def __init__(self, path, manifest, force=False, gap=0.5):
        from . import _ProtobufMcap
        self.manifest = manifest
        self.arm = manifest.get("arm")
        self.gap_ns = int(round(gap * _NS))
        self.atomic = AtomicPath(path, is_dir=False, force=force)
        try:
            self._file = open(self.atomic.tmp, "wb")
        except OSError as exc:
            self.atomic.abort()
            raise DnapgenError(f"cannot create output {str(self.atomic.tmp)!r}: {exc.strerror}") from None
        self._w = _ProtobufMcap(self._file)
        self._w.add_metadata("dnapgen", {"manifest": json.dumps(manifest, allow_nan=False),
                                         "gap_s": repr(gap)})
        self.next_ns = 0

    def _hand(self, x, y):
        c = np.asarray(self.arm["path_centre"], float)
        o = np.asarray(self.arm["hand_origin_m"], float)
        m = float(self.arm["m_per_unit"])
        sy = -1.0 if self.arm["y_down"] else 1.0
        return o[0] + m * (np.asarray(x) - c[0]), o[1] + sy * m * (np.asarray(y) - c[1])

    def _scene(self, ns, tr, i, hx, hy):
        from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        up = SceneUpdate()
        if self.arm is None:
            frame, path_id = "screen", "cursor_path"
            tx, ty, d = tr["target_x"][i], tr["target_y"][i], float(tr["width"][i])
            links = ()
        else:
            frame, path_id = "world", "hand_path"
            tx, ty = self._hand(tr["target_x"][i], tr["target_y"][i])
            d = float(tr["width"][i]) * float(self.arm["m_per_unit"])
            p = self.arm["params"]
            links = (("upper_arm", p["L1"], (0.2, 0.5, 0.9, 1.0)),
                     ("forearm", p["L2"], (0.9, 0.6, 0.2, 1.0)))
        for name, L, color in links:
            e = up.entities.add(id=name, frame_id=name, frame_locked=True)
            _stamp(e.timestamp, ns)
            cube = e.cubes.add()
            cube.pose.position.x = L / 2
            cube.pose.orientation.w = 1.0
            cube.size.x, cube.size.y, cube.size.z = L, LINK_WIDTH, LINK_WIDTH
            cube.color.r, cube.color.g, cube.color.b, cube.color.a = color
        e = up.entities.add(id=path_id, frame_id=frame)
        _stamp(e.timestamp, ns)
        line = e.lines.add(type=LinePrimitive.LINE_STRIP, thickness=0.003)
        line.pose.orientation.w = 1.0
        for a, b in zip(hx, hy):
            line.points.add(x=float(a), y=float(b), z=0.0)
        line.color.r, line.color.g, line.color.b, line.color.a = 1.0, 1.0, 1.0, 0.8
        e = up.entities.add(id="target", frame_id=frame)
        _stamp(e.timestamp, ns)
        disk = e.cylinders.add()
        disk.pose.position.x, disk.pose.position.y = float(tx), float(ty)
        disk.pose.orientation.w = 1.0
        disk.size.x, disk.size.y, disk.size.z = d, d, 0.002
        disk.color.r, disk.color.g, disk.color.b, disk.color.a = 0.1, 0.8, 0.3, 0.6
        return up

    def write(self, chunk):
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
        from foxglove_schemas_protobuf.Point2_pb2 import Point2

        s, tr = chunk.samples, chunk.trials
        arm = self.arm is not None
        if arm:
            j0, j1 = self.arm["joints"]
            L1 = float(self.arm["params"]["L1"])
        first = np.searchsorted(s["trial"], tr["trial"])
        end = np.r_[first[1:], s["trial"].size]
        for i, (a, b) in enumerate(zip(first, end)):
            start = self.next_ns
            ns = start + np.round(s["t"][a:b] * _NS).astype(np.int64)
            hx, hy = ((s["hand_x_m"][a:b], s["hand_y_m"][a:b]) if arm else
                      (s["x"][a:b], s["y"][a:b]))
            self._w.write_message("/scene", self._scene(start, tr, i, hx, hy), start, start)
            for k in range(a, b):
                t = int(ns[k - a])
                self._w.write_message("/cursor", Point2(x=float(s["x"][k]), y=float(s["y"][k])), t, t)
                if not arm:
                    continue
                tf = FrameTransforms()
                for parent, child, ang, dx in (("world", "upper_arm", s[f"q_{j0}"][k], 0.0),
                                               ("upper_arm", "forearm", s[f"q_{j1}"][k], L1)):
                    m = tf.transforms.add(parent_frame_id=parent, child_frame_id=child)
                    _stamp(m.timestamp, t)
                    m.translation.x = dx
                    _quat_z(m.rotation, float(ang))
                self._w.write_message("/tf", tf, t, t)
                js = JointStates()
                _stamp(js.timestamp, t)
                for name in (j0, j1):
                    jj = js.joints.add(name=name)
                    jj.position = float(s[f"q_{name}"][k])
                    jj.velocity = float(s[f"qd_{name}"][k])
                    jj.acceleration = float(s[f"qdd_{name}"][k])
                    jj.effort = float(s[f"tau_{name}"][k])
                self._w.write_message("/arm/joint_states", js, t, t)
            self.next_ns = int(ns[-1]) + self.gap_ns if b > a else start + self.gap_ns

    def close(self):
        self._w.finish()
        self._file.close()
        self.atomic.commit()

    def abort(self):
        try:
            self._file.close()
        except Exception:
            pass
        self.atomic.abort()

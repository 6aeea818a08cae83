"""Built-in exporter ``mcap``: an MCAP file for Foxglove (``--out run.mcap``).

Messages are the official Foxglove schemas from ``foxglove-schemas-protobuf`` (protobuf
encoding, schemas registered by ``mcap-protobuf-support``; the ``mcap`` writer, zstd-compressed
1 MiB chunks, with summary section). The two per-sample messages are serialised for a block
of samples at once by :mod:`dnapgen_mcap._wire` (numpy; the same bytes as the official
classes' ``SerializeToString``, which the tests check); the per-trial ones are built with the
official classes.

Topics:

``/tf`` -- ``foxglove.FrameTransform``, one per sample
    ``world`` -> ``link``, zero translation, rotation about z by ``theta`` (quaternion
    ``(0, 0, sin(theta/2), cos(theta/2))``; theta is taken as radians, as for the rotary
    default plant). ``theta = 2 atan2(z, w)``.
``/arm/joint_states`` -- ``foxglove.JointStates``, one per sample, for the Plot panel
    joint ``elbow``: ``position`` theta, ``velocity`` omega, ``acceleration`` accel,
    ``effort`` torque (exact doubles); joint ``phase``: ``position`` 0 (ballistic) or
    1 (corrective). Plot e.g. ``/arm/joint_states.joints[0].position``.
``/scene`` -- ``foxglove.SceneUpdate``, one per trial at the trial's start
    entity ``link``: a cube of the link length (default 0.3 m; ``DNAPGEN_MCAP_LINK_LENGTH``
    in m) in frame ``link``, frame-locked, so the 3D panel animates it with ``/tf``;
    entity ``target``: the target zone ``D +- W/2`` drawn in ``world`` (two edge lines and
    an arc); entity ``label``: a text with the trial number, task and outcome.
``/trials`` -- ``foxglove.Log``, one per trial at the trial's start
    ``name`` ``dnapgen.trial``, level INFO (WARNING if the trial is not ``ok``),
    ``message`` a JSON object of the trial's row (``trial, subject, task, D, W, ID, alpha,
    lam, eps_alpha, eps_lambda, t_ballistic, mt, theta_end, hit, status``; floats written
    with the shortest repr that round-trips exactly) plus ``start_ns``, the log time of
    the trial's ``t = 0``.

Timeline: trials are laid one after another in trial order, each followed by a gap of
``DNAPGEN_MCAP_GAP`` seconds (default 0.5 s) during which the link rests at its final
angle. The first trial starts at log time 0. Trial ``i`` starts at ``start_ns(i) =
start_ns(i-1) + t_last_ns(i-1) + gap_ns``, where ``t_last_ns`` is its last sample's time;
a sample at time ``t`` of trial ``i`` is logged at ``start_ns(i) + round(t * 1e9)``
(integer nanoseconds). Every message's ``timestamp`` (or each scene entity's) equals its
log time and publish time. All samples are written, including the engine's extra sample at
the exact end of the ballistic phase (off the ``k / rate`` grid; MCAP has no fixed rate), so
the message count of ``/tf`` and ``/arm/joint_states`` equals the number of samples.

A metadata record ``dnapgen`` holds ``profile`` (name), ``plant``, ``corrector`` (JSON),
``seed``, ``dnapgen_version``, ``rate``, ``unit``, ``tasks``, ``link_length_m``, ``gap_s``,
``command`` and ``manifest`` (the full manifest, JSON).

The file is streamed chunk by chunk under a temporary name and renamed when complete.
``--force`` recognises a file this exporter wrote by its ``dnapgen`` metadata record, found
through the summary section (:func:`owns`).
"""

from __future__ import annotations

import json
import math
import os


import numpy as np

import dnapgen
from dnapgen.engine import STATUS
from dnapgen.errors import DnapgenError
from dnapgen.export import AtomicPath, warn_if_not_radians
from dnapgen.population import TRIAL_COLUMNS

from . import _wire

__version__ = dnapgen.__version__

ENV_LINK = "DNAPGEN_MCAP_LINK_LENGTH"
ENV_GAP = "DNAPGEN_MCAP_GAP"
DEFAULT_LINK = 0.3
DEFAULT_GAP = 0.5
TOPIC_TF = "/tf"
TOPIC_STATE = "/arm/joint_states"
TOPIC_SCENE = "/scene"
TOPIC_TRIALS = "/trials"
LINK_WIDTH = 0.02
BLOCK_SAMPLES = 1 << 16   # samples encoded at once (whole trials; ~10 MB of scratch)
_NS = 1_000_000_000


def _setting(value, env, default, what, lo, hi):
    if value is None:
        raw = os.environ.get(env)
        if raw is None or raw.strip() == "":
            return float(default)
        value, src = raw, f"{env}={raw!r}"
    else:
        src = f"{what}={value!r}"
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DnapgenError(f"{src} is not a number; give {what} in {lo}..{hi}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise DnapgenError(f"{src} is out of range; give {what} in {lo}..{hi}")
    return v


def _num(x):
    """JSON value of a numpy scalar, exact for floats (shortest round-trip repr)."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return x if math.isfinite(x) else None


class _ProtobufMcap:
    """The official ``mcap`` writer with protobuf schemas registered by ``mcap_protobuf``
    (zstd chunks of 1 MiB, as ``mcap_protobuf.writer.Writer``); channels are looked up once
    per topic so the per-sample path is ``add_message`` of already serialised bytes."""

    def __init__(self, f):
        from mcap.writer import CompressionType, Writer as McapWriter

        self.mcap = McapWriter(f, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        self.mcap.start(profile="", library=f"dnapgen {dnapgen.__version__}")
        self.channels = {}

    def channel(self, topic, message_class) -> int:
        ch = self.channels.get(topic)
        if ch is None:
            from mcap_protobuf.schema import register_schema

            schema_id = register_schema(self.mcap, message_class)
            ch = self.mcap.register_channel(topic=topic, message_encoding="protobuf",
                                            schema_id=schema_id)
            self.channels[topic] = ch
        return ch

    def write_message(self, topic, message, log_time, publish_time):
        self.mcap.add_message(self.channel(topic, type(message)), log_time,
                              message.SerializeToString(), publish_time)

    def add_metadata(self, name, data):
        self.mcap.add_metadata(name, data)

    def finish(self):
        self.mcap.finish()


def owns(path) -> bool:
    """Whether ``path`` is an MCAP file whose summary indexes a ``dnapgen`` metadata record
    (every file this exporter writes has one)."""
    from mcap.reader import make_reader
    try:
        with open(path, "rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                return False
            f.seek(0)
            summary = make_reader(f).get_summary()
    except Exception:  # anything unreadable is not ours
        return False
    return summary is not None and any(
        getattr(m, "name", None) == "dnapgen" for m in summary.metadata_indexes)


def _encode_samples(ns, theta, omega, accel, torque, phase):
    """The ``/tf`` and ``/arm/joint_states`` messages of a run of samples (log times ``ns``,
    int64 nanoseconds), serialised by the vectorised encoder (:mod:`dnapgen_mcap._wire`):
    two lists of ``bytes``, the same bytes ``SerializeToString`` gives."""
    ts = _wire.encode_timestamps(ns // _NS, ns % _NS)
    half = 0.5 * theta
    tf = _wire.encode_frame_transforms(ts, np.sin(half), np.cos(half))
    js = _wire.encode_joint_states(ts, theta, omega, accel, torque, phase)
    return _wire.split_rows(tf), _wire.split_rows(js)


class MCAPWriter:
    def __init__(self, path, manifest, force=False, link_length=None, gap=None):
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
        self.link = _setting(link_length, ENV_LINK, DEFAULT_LINK, "link length (m)", 1e-6, 1e6)
        self.gap = _setting(gap, ENV_GAP, DEFAULT_GAP, "gap between trials (s)", 0.0, 1e6)
        self.gap_ns = int(round(self.gap * _NS))
        warn_if_not_radians(manifest, "MCAP")
        self.manifest = manifest
        self.atomic = AtomicPath(path, is_dir=False, force=force, owned=owns)
        self._file = None
        self._w = None
        try:
            self._file = open(self.atomic.tmp, "wb")
            self._w = _ProtobufMcap(self._file)
            self._w.add_metadata("dnapgen", self._metadata())
        except OSError as exc:
            self.abort()
            raise DnapgenError(f"cannot create output {str(self.atomic.tmp)!r}: {exc.strerror}") from None
        except BaseException:
            self.abort()
            raise
        self.next_start_ns = 0
        self.count = 0
        self._FrameTransform, self._JointStates = FrameTransform, JointStates
        self._scenes = {}   # (D, W) -> reusable SceneUpdate

    def _metadata(self) -> dict:
        m = self.manifest
        prof = m.get("profile")
        if isinstance(prof, dict):
            pname = str(prof.get("name", ""))
        elif isinstance(prof, list):
            pname = ",".join(str(p.get("name", "")) for p in prof if isinstance(p, dict))
        else:
            pname = str(prof or "")
        js = lambda v: json.dumps(v, allow_nan=False, sort_keys=True)  # noqa: E731
        try:
            return {
                "profile": pname,
                "plant": js(m.get("plant")),
                "corrector": js(m.get("corrector")),
                "seed": str(m.get("seed")),
                "dnapgen_version": str(m.get("dnapgen_version", dnapgen.__version__)),
                "rate": repr(float(m["rate"])) if "rate" in m else "",
                "unit": str(m.get("unit", "")),
                "tasks": js(m.get("tasks")),
                "link_length_m": repr(self.link),
                "gap_s": repr(self.gap),
                "timeline": "trials one after another, each followed by gap_s; first at 0 ns",
                "command": str(m.get("command") or ""),
                "manifest": json.dumps(m, allow_nan=False),
            }
        except (TypeError, ValueError) as exc:
            raise DnapgenError(f"manifest cannot be stored as MCAP metadata: {exc}; "
                               "it must be JSON-serialisable without NaN") from None

    def _scene(self, ns, tr):
        """The trial's ``SceneUpdate``. One message per task (D, W) is built once and reused:
        only the entities' timestamps and the label text change from trial to trial (the
        returned object is serialised before the next call)."""
        D, W = float(tr["D"]), float(tr["W"])
        up = self._scenes.get((D, W))
        if up is None:
            up = self._scenes[(D, W)] = self._scene_template(D, W)
        sec, nsec = divmod(ns, _NS)
        for e in up.entities:
            e.timestamp.seconds, e.timestamp.nanos = sec, nsec
        up.entities[2].texts[0].text = (
            f"trial {int(tr['trial'])}  D {D:g} W {W:g}  mt {float(tr['mt']):.3f} s  "
            f"{STATUS[int(tr['status'])]}")
        return up

    def _scene_template(self, D, W):
        from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        L = self.link
        up = SceneUpdate()
        link = up.entities.add(id="link", frame_id="link", frame_locked=True)
        link.timestamp.SetInParent()
        cube = link.cubes.add()
        cube.pose.position.x = L / 2
        cube.pose.orientation.w = 1.0
        cube.size.x, cube.size.y, cube.size.z = L, LINK_WIDTH, LINK_WIDTH
        cube.color.r, cube.color.g, cube.color.b, cube.color.a = 0.2, 0.5, 0.9, 1.0
        tgt = up.entities.add(id="target", frame_id="world")
        tgt.timestamp.SetInParent()
        green = (0.1, 0.8, 0.3, 0.9)
        edges = tgt.lines.add(type=LinePrimitive.LINE_LIST, thickness=0.004)
        edges.pose.orientation.w = 1.0
        R = 1.15 * L
        for a in (D - W / 2, D + W / 2):
            edges.points.add(x=0.0, y=0.0, z=0.0)
            edges.points.add(x=R * math.cos(a), y=R * math.sin(a), z=0.0)
        edges.color.r, edges.color.g, edges.color.b, edges.color.a = green
        arc = tgt.lines.add(type=LinePrimitive.LINE_STRIP, thickness=0.004)
        arc.pose.orientation.w = 1.0
        for a in np.linspace(D - W / 2, D + W / 2, 17):
            arc.points.add(x=L * math.cos(a), y=L * math.sin(a), z=0.0)
        arc.color.r, arc.color.g, arc.color.b, arc.color.a = green
        lab = up.entities.add(id="label", frame_id="world")
        lab.timestamp.SetInParent()
        text = lab.texts.add(billboard=True, font_size=14.0, scale_invariant=True)
        text.pose.position.y = -0.25 * L
        text.pose.orientation.w = 1.0
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        return up

    def _log(self, ns, tr):
        from foxglove_schemas_protobuf.Log_pb2 import Log

        row = {k: _num(tr[k]) for k in TRIAL_COLUMNS}
        row["status"] = STATUS[int(tr["status"])]
        row["start_ns"] = ns
        sec, nsec = divmod(ns, _NS)
        log = Log(level=Log.INFO if row["status"] == "ok" else Log.WARNING,
                  name="dnapgen.trial", message=json.dumps(row, allow_nan=False))
        log.timestamp.seconds, log.timestamp.nanos = sec, nsec
        return log

    def write(self, chunk):
        s, t = chunk.samples, chunk.trials
        trial_ids = np.asarray(t["trial"])
        n_tr = trial_ids.size
        if n_tr == 0:
            return
        st = np.asarray(s["trial"])
        tt = np.asarray(s["t"], float)
        theta = np.asarray(s["theta"], float)
        if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(theta))):
            raise DnapgenError("a sample has a non-finite t or theta; MCAP cannot place it "
                               "(check the profile and plant)")
        # samples of trial j are the contiguous run starts[j]:ends[j] (chunks are trial-ordered)
        starts = np.searchsorted(st, trial_ids, side="left")
        ends = np.searchsorted(st, trial_ids, side="right")
        if st.size and (np.any(np.diff(st) < 0) or ends[-1] != st.size or starts[0] != 0):
            raise DnapgenError("chunk samples are not grouped by trial in trial order; "
                               "chunks must come from dnapgen.generate or Population.chunks")
        t_ns = np.rint(tt * _NS).astype(np.int64)
        last = np.where(ends > starts, t_ns[np.maximum(ends - 1, 0)], 0)
        trial_start = self.next_start_ns + np.concatenate(
            [[0], np.cumsum(last + self.gap_ns)[:-1]]).astype(np.int64)
        self.next_start_ns = int(trial_start[-1] + last[-1] + self.gap_ns)
        local = np.repeat(np.arange(n_tr), ends - starts)
        ns = trial_start[local] + t_ns
        cols = (theta, np.asarray(s["omega"], float), np.asarray(s["accel"], float),
                np.asarray(s["torque"], float), np.asarray(s["phase"]).astype(float))
        tstarts = trial_start.tolist()
        w = self._w.write_message
        add = self._w.mcap.add_message
        ch_tf = self._w.channel(TOPIC_TF, self._FrameTransform)
        ch_js = self._w.channel(TOPIC_STATE, self._JointStates)
        bnd = np.append(starts, ends[-1])
        bounds = bnd.tolist()
        j = 0
        while j < n_tr:
            # a block of whole trials, about BLOCK_SAMPLES samples (bounds the encoder's memory)
            k = int(np.searchsorted(bnd, bounds[j] + BLOCK_SAMPLES, side="right")) - 1
            k = min(max(k, j + 1), n_tr)
            a, b = bounds[j], bounds[k]
            tf_msgs, js_msgs = _encode_samples(ns[a:b], *(c[a:b] for c in cols))
            ns_l = ns[a:b].tolist()
            for i in range(j, k):
                tr = {key: t[key][i] for key in TRIAL_COLUMNS}
                t0 = tstarts[i]
                w(TOPIC_SCENE, self._scene(t0, tr), t0, t0)
                w(TOPIC_TRIALS, self._log(t0, tr), t0, t0)
                lo, hi = bounds[i] - a, bounds[i + 1] - a
                for n_, x_, y_ in zip(ns_l[lo:hi], tf_msgs[lo:hi], js_msgs[lo:hi]):
                    add(ch_tf, n_, x_, n_)
                    add(ch_js, n_, y_, n_)
            j = k
        self.count += int(ends[-1])

    def close(self):
        try:
            self._w.finish()
            self._file.close()
        except BaseException:
            self.abort()
            raise
        self.atomic.commit()

    def abort(self):
        if self._file is not None:
            try:
                self._file.close()
            except Exception:
                pass
        self.atomic.abort()


class MCAPExporter:
    """``MCAPExporter(link_length=None, gap=None)``; ``None`` takes ``DNAPGEN_MCAP_LINK_LENGTH``
    / ``DNAPGEN_MCAP_GAP`` or the defaults 0.3 m and 0.5 s."""

    name = "mcap"
    topics = (TOPIC_TF, TOPIC_STATE, TOPIC_SCENE, TOPIC_TRIALS)
    owns = staticmethod(owns)

    def __init__(self, link_length=None, gap=None):
        self.link_length = link_length
        self.gap = gap

    def open(self, path, manifest, force=False):
        return MCAPWriter(path, manifest, force, self.link_length, self.gap)


@dnapgen.hookimpl
def dnapgen_register_exporters(register):
    register.exporter("mcap", MCAPExporter, suffixes=(".mcap",))

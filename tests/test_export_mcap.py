"""MCAP exporter: official Foxglove classes, exact values, timeline, summary, metadata, abort."""

import json
import math
import struct

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import dnapgen
from dnapgen.errors import DnapgenError
from dnapgen.export import write_chunks
from dnapgen.population import TRIAL_COLUMNS

OFFICIAL = {c.DESCRIPTOR.full_name: c for c in (FrameTransform, JointStates, Log, SceneUpdate)}
TOPICS = {"/tf": "foxglove.FrameTransform", "/arm/joint_states": "foxglove.JointStates",
          "/scene": "foxglove.SceneUpdate", "/trials": "foxglove.Log"}


@pytest.fixture(scope="module")
def pop():
    return dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.05)], trials=3, seed=1)


@pytest.fixture(scope="module")
def decoded(pop, tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    assert dnapgen.export(pop, path, chunk_size=2) == "mcap"
    out = {k: [] for k in TOPICS}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            assert TOPICS[channel.topic] == schema.name
            msg = OFFICIAL[schema.name].FromString(message.data)
            out[channel.topic].append((message.log_time, message.publish_time, msg))
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    with open(path, "rb") as f:  # the mcap-protobuf decoder (dynamic classes) agrees
        n_dyn = sum(1 for _ in make_reader(f, decoder_factories=[DecoderFactory()])
                    .iter_decoded_messages())
    return dict(path=path, msgs=out, summary=summary, metadata=metadata, n_dyn=n_dyn)


def _ns(ts):
    return ts.seconds * 1_000_000_000 + ts.nanos


def test_counts_summary_and_metadata(pop, decoded):
    ns, nt = len(pop.samples), len(pop.trials)
    m = decoded["msgs"]
    assert len(m["/tf"]) == ns and len(m["/arm/joint_states"]) == ns
    assert len(m["/scene"]) == nt and len(m["/trials"]) == nt
    assert decoded["n_dyn"] == 2 * ns + 2 * nt
    s = decoded["summary"]
    assert s is not None and s.statistics.message_count == 2 * ns + 2 * nt
    by_topic = {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()}
    assert by_topic == {"/tf": ns, "/arm/joint_states": ns, "/scene": nt, "/trials": nt}
    assert {sc.name for sc in s.schemas.values()} == set(TOPICS.values())
    md = decoded["metadata"]["dnapgen"]
    man = pop.manifest
    assert md["profile"] == "default" and md["seed"] == "1"
    assert json.loads(md["plant"]) == man["plant"]
    assert json.loads(md["corrector"]) == man["corrector"]
    assert md["dnapgen_version"] == dnapgen.__version__
    assert float(md["rate"]) == man["rate"] and float(md["link_length_m"]) == 0.3
    assert json.loads(md["manifest"]) == json.loads(json.dumps(man))


def test_timestamps_equal_log_time_and_timeline(pop, decoded):
    m = decoded["msgs"]
    for topic, rows in m.items():
        for log_time, pub, msg in rows:
            assert isinstance(log_time, int) and log_time == pub
            if topic == "/scene":
                assert msg.entities and all(_ns(e.timestamp) == log_time for e in msg.entities)
            else:
                assert _ns(msg.timestamp) == log_time
    starts = [json.loads(msg.message)["start_ns"] for _, _, msg in m["/trials"]]
    assert [lt for lt, _, _ in m["/trials"]] == starts
    s = pop.samples
    trial = s["trial"].to_numpy()
    t_log = np.array([lt for lt, _, _ in m["/tf"]], dtype=np.int64)
    start = np.array(starts, dtype=np.int64)[trial]  # trials are 0..n-1 here
    assert np.max(np.abs((t_log - start) / 1e9 - s["t"].to_numpy())) <= 1e-9
    # trials one after another, gap 0.5 s after each trial's last sample
    last = s.groupby("trial")["t"].max().to_numpy()
    gaps = (start_arr := np.array(starts))[1:] - (start_arr[:-1] + np.rint(last[:-1] * 1e9))
    assert starts[0] == 0 and np.all(gaps == 500_000_000)
    assert np.all(np.diff(t_log) >= 0)


def test_displacement_state_and_phase(pop, decoded):
    s = pop.samples
    tf = [msg for _, _, msg in decoded["msgs"]["/tf"]]
    js = [msg for _, _, msg in decoded["msgs"]["/arm/joint_states"]]
    assert all(x.parent_frame_id == "world" and x.child_frame_id == "link" for x in tf)
    q = np.array([[x.rotation.x, x.rotation.y, x.rotation.z, x.rotation.w] for x in tf])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, :2] == 0.0)
    theta_tf = 2 * np.arctan2(q[:, 2], q[:, 3])
    assert np.max(np.abs(theta_tf - s["theta"].to_numpy())) <= 1e-9
    assert all([j.name for j in x.joints] == ["elbow", "phase"] for x in js)
    el = np.array([[x.joints[0].position, x.joints[0].velocity, x.joints[0].acceleration,
                    x.joints[0].effort] for x in js])
    np.testing.assert_array_equal(el, s[["theta", "omega", "accel", "torque"]].to_numpy())
    phase = np.array([x.joints[1].position for x in js])
    np.testing.assert_array_equal(phase, s["phase"].cat.codes.to_numpy().astype(float))


def test_trial_summaries_and_scene(pop, decoded):
    logs = [msg for _, _, msg in decoded["msgs"]["/trials"]]
    rows = pop.trials.astype({"status": object}).to_dict("records")
    assert len(rows) == len(logs)
    for row, log in zip(rows, logs):
        d = json.loads(log.message)
        assert log.name == "dnapgen.trial"
        assert log.level == (Log.INFO if row["status"] == "ok" else Log.WARNING)
        assert {k: d[k] for k in TRIAL_COLUMNS} == row  # exact floats
    for (_, row), (_, _, up) in zip(pop.trials.iterrows(), decoded["msgs"]["/scene"]):
        ent = {e.id: e for e in up.entities}
        link = ent["link"]
        assert link.frame_id == "link" and link.frame_locked
        assert link.cubes[0].size.x == pytest.approx(0.3, abs=1e-12)
        assert link.cubes[0].pose.position.x == pytest.approx(0.15, abs=1e-12)
        edges = ent["target"].lines[0].points
        angles = sorted(math.atan2(p.y, p.x) for p in edges if p.x or p.y)
        assert angles == pytest.approx([row.D - row.W / 2, row.D + row.W / 2], abs=1e-12)
        assert f"trial {row.trial} " in ent["label"].texts[0].text


def test_link_length_and_gap_options(pop, tmp_path, monkeypatch):
    monkeypatch.setenv("DNAPGEN_MCAP_LINK_LENGTH", "0.5")
    monkeypatch.setenv("DNAPGEN_MCAP_GAP", "0")
    p = tmp_path / "opt.mcap"
    dnapgen.export(pop, p)
    with open(p, "rb") as f:
        r = make_reader(f)
        md = next(r.iter_metadata()).metadata
        scene = [SceneUpdate.FromString(m.data) for _, _, m in r.iter_messages(topics=["/scene"])]
        logs = [json.loads(Log.FromString(m.data).message)
                for _, _, m in r.iter_messages(topics=["/trials"])]
    assert float(md["link_length_m"]) == 0.5 and float(md["gap_s"]) == 0.0
    assert scene[0].entities[0].cubes[0].size.x == pytest.approx(0.5, abs=1e-12)
    last = pop.samples.groupby("trial")["t"].max().to_numpy()
    assert np.diff([d["start_ns"] for d in logs]).tolist() == np.rint(last[:-1] * 1e9).astype(int).tolist()
    for bad in ("abc", "-1", "nan"):
        monkeypatch.setenv("DNAPGEN_MCAP_LINK_LENGTH", bad)
        with pytest.raises(DnapgenError, match="DNAPGEN_MCAP_LINK_LENGTH"):
            dnapgen.export(pop, tmp_path / "bad.mcap")
        assert not (tmp_path / "bad.mcap").exists()


def test_interrupt_leaves_nothing(pop, tmp_path):
    def chunks():
        it = pop.chunks(2)
        yield next(it)
        raise KeyboardInterrupt

    final = tmp_path / "int.mcap"
    with pytest.raises(KeyboardInterrupt):
        write_chunks(chunks(), final, pop.manifest)
    assert list(tmp_path.iterdir()) == []


def test_cli_writes_mcap_by_suffix(tmp_path):
    from dnapgen.cli import main

    out = tmp_path / "cli.mcap"
    assert main(["generate", "--task", "0.5,0.1", "--trials", "1", "--out", str(out),
                 "--quiet"]) == 0
    with open(out, "rb") as f:
        r = make_reader(f)
        counts = {r.get_summary().channels[c].topic: n
                  for c, n in r.get_summary().statistics.channel_message_counts.items()}
        md = next(r.iter_metadata()).metadata
    assert counts["/trials"] == 1 and counts["/tf"] == counts["/arm/joint_states"] > 100
    assert md["command"].startswith("dnapgen generate")


def test_killed_cli_leaves_no_final_output(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    exe = Path(sys.executable).with_name("dnapgen")
    proc = subprocess.Popen([str(exe), "generate", "--task", "0.5,0.1", "--trials", "200000",
                             "--chunk-size", "100", "--out", "k.mcap", "--quiet"],
                            cwd=tmp_path, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:  # wait until message chunks are being written
        part = list(tmp_path.glob(".k.mcap.partial-*"))
        if part and part[0].stat().st_size > 50_000:
            break
        time.sleep(0.05)
    else:
        proc.kill()
        raise AssertionError("export never started")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=20)
    assert not (tmp_path / "k.mcap").exists()
    assert all(p.name.startswith(".k.mcap.partial-") or p.name == ".k.mcap.lock"
               for p in tmp_path.iterdir())


# --- the vectorised wire encoder (dnapgen_mcap._wire) against the official serializer ---

def _official(sec, nsec, qz, qw, el, ph):
    """The two messages built field by field with the official classes (a fresh object per
    sample, every field the exporter writes set explicitly)."""
    tf = FrameTransform(parent_frame_id="world", child_frame_id="link")
    tf.timestamp.seconds, tf.timestamp.nanos = sec, nsec
    tf.rotation.z, tf.rotation.w = qz, qw
    js = JointStates()
    js.timestamp.seconds, js.timestamp.nanos = sec, nsec
    e = js.joints.add(name="elbow")
    e.position, e.velocity, e.acceleration, e.effort = el
    js.joints.add(name="phase").position = ph
    return tf, js


def _bits(x):
    return struct.pack("<d", x)


def _wire_cases():
    """Random samples (timestamps over the whole int64 seconds / nanos range, doubles as
    random bit patterns: every sign, exponent, subnormal, inf and NaN payload) plus edge
    values, as columns."""
    rng = np.random.default_rng(6)
    n = 3000
    sec = rng.integers(0, 2**62, n) >> rng.integers(0, 62, n)
    nsec = rng.integers(0, 10**9, n) >> rng.integers(0, 30, n)
    dbl = rng.integers(0, 2**63, (5, n), dtype=np.int64)
    dbl[:, ::2] |= np.int64(-2**63)  # set the sign bit of every other value
    el = dbl.view(np.float64)
    theta = rng.normal(0.0, 2.0, n)
    # edges: varint boundaries of seconds and nanos (0 omits the field; 127/128,
    # 2^14, 2^21, 2^28: one byte more), zero / signed zero / huge / tiny doubles,
    # theta 0 (qz = +0.0 omitted), phase 0 and 1
    e_sec = [0, 0, 0, 1, 127, 128, 16383, 16384, 2**31 - 1, 2**31, 2**35, 2**62, 2**63 - 1]
    e_nsec = [0, 1, 999_999_999, 0, 127, 128, 2**14 - 1, 2**14, 2**21 - 1, 2**21,
              2**28 - 1, 2**28, 500_000_000]
    m = len(e_sec)
    specials = np.array([0.0, -0.0, 1.7976931348623157e308, -1.7976931348623157e308,
                         5e-324, -5e-324, 2.2250738585072014e-308, 1e-300, 1.0, -1.0,
                         np.inf, -np.inf, np.nan])
    e_el = np.stack([np.roll(specials, k) for k in range(5)])[:, :m]
    e_theta = np.array([0.0, -0.0, np.pi, -np.pi, 2 * np.pi, 1e-300, -5e-324, 1e300,
                        0.0, 3.0, -3.0, 1e-8, 0.5])
    e_phase = np.array([0.0, 1.0] * 7)[:m]
    sec = np.concatenate([e_sec, sec]).astype(np.int64)
    nsec = np.concatenate([e_nsec, nsec]).astype(np.int64)
    theta = np.concatenate([e_theta, theta])
    el = np.concatenate([e_el, el], axis=1)
    el[0] = theta            # the exporter's position is theta
    phase = np.concatenate([e_phase, rng.integers(0, 2, n).astype(float)])
    qz, qw = np.sin(0.5 * theta), np.cos(0.5 * theta)
    # quaternion components that are exactly zero or -0.0 (not produced by sin/cos of a
    # finite theta except qz at theta = 0): every present / omitted combination
    qz[m:m + 4], qw[m:m + 4] = [0.0, 0.0, -0.0, 0.3], [0.0, -0.0, 0.0, 0.0]
    return sec, nsec, qz, qw, el, phase


def test_wire_encoder_is_byte_identical_to_serialize_to_string():
    """Property held: byte identity with the official serializer (upb), for every sample;
    and the bytes parse back with the official classes to bit-identical field values."""
    from dnapgen_mcap import _wire

    sec, nsec, qz, qw, el, phase = _wire_cases()
    assert (qz == 0).sum() >= 4 and np.signbit(qz[qz == 0]).any()  # the cases exist
    ts = _wire.encode_timestamps(sec, nsec)
    tf_b = _wire.split_rows(_wire.encode_frame_transforms(ts, qz, qw))
    js_b = _wire.split_rows(_wire.encode_joint_states(ts, *el[:4], phase))
    assert len(tf_b) == len(js_b) == sec.size
    for i in range(sec.size):
        vals = [float(v) for v in el[:4, i]]
        tf, js = _official(int(sec[i]), int(nsec[i]), float(qz[i]), float(qw[i]), vals,
                           float(phase[i]))
        assert tf_b[i] == tf.SerializeToString(), i
        assert js_b[i] == js.SerializeToString(), i
        # parsed with the official classes: the same field values, bit for bit
        ptf, pjs = FrameTransform.FromString(tf_b[i]), JointStates.FromString(js_b[i])
        for p in (ptf, pjs):
            assert p.HasField("timestamp")
            assert (p.timestamp.seconds, p.timestamp.nanos) == (sec[i], nsec[i])
        assert (ptf.parent_frame_id, ptf.child_frame_id) == ("world", "link")
        assert ptf.HasField("rotation") and not ptf.HasField("translation")
        r = ptf.rotation
        assert (_bits(r.x), _bits(r.y)) == (_bits(0.0), _bits(0.0))
        # implicit presence: +0.0 is omitted and parses back as +0.0; -0.0 is kept
        assert (_bits(r.z), _bits(r.w)) == (_bits(qz[i]), _bits(qw[i]))
        assert [j.name for j in pjs.joints] == ["elbow", "phase"]
        e, ph = pjs.joints
        for f, v in zip(("position", "velocity", "acceleration", "effort"), vals):
            assert e.HasField(f) and _bits(getattr(e, f)) == _bits(v)
        assert ph.HasField("position") and _bits(ph.position) == _bits(phase[i])
        for f in ("velocity", "acceleration", "effort"):
            assert not ph.HasField(f)


def test_wire_encoder_empty_and_known_bytes():
    from dnapgen_mcap import _wire

    ts = _wire.encode_timestamps(np.zeros(0, np.int64), np.zeros(0, np.int64))
    assert _wire.split_rows(_wire.encode_frame_transforms(ts, [], [])) == []
    assert _wire.split_rows(_wire.encode_joint_states(ts, [], [], [], [], [])) == []
    # one message written out by hand from the encoding rules (tag = field << 3 | type)
    ts = _wire.encode_timestamps([1], [300])
    got = _wire.split_rows(_wire.encode_frame_transforms(ts, [0.0], [1.0]))[0]
    assert got.hex(" ") == ("0a 05 08 01 10 ac 02 "          # timestamp {1 s, 300 ns}
                            "12 05 77 6f 72 6c 64 1a 04 6c 69 6e 6b "   # "world", "link"
                            "2a 09 21 00 00 00 00 00 00 f0 3f")       # rotation {w: 1.0}


def test_file_messages_are_the_official_serialization(pop, decoded):
    """Every /tf and /arm/joint_states message in the exported file is byte-identical to
    the official classes' serialization of the expected values."""
    s = pop.samples
    raw = {"/tf": [], "/arm/joint_states": []}
    with open(decoded["path"], "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=list(raw), log_time_order=False):
            raw[ch.topic].append((m.log_time, m.data))
    theta = s["theta"].to_numpy()
    el = s[["theta", "omega", "accel", "torque"]].to_numpy()
    phase = s["phase"].cat.codes.to_numpy().astype(float)
    assert len(raw["/tf"]) == len(raw["/arm/joint_states"]) == len(s)
    for i, ((lt, tfb), (lt2, jsb)) in enumerate(zip(raw["/tf"], raw["/arm/joint_states"])):
        assert lt == lt2
        sec, nsec = divmod(lt, 1_000_000_000)
        tf, js = _official(sec, nsec, math.sin(0.5 * theta[i]), math.cos(0.5 * theta[i]),
                           [float(v) for v in el[i]], float(phase[i]))
        assert tfb == tf.SerializeToString() and jsb == js.SerializeToString(), i


def test_encoder_block_size_does_not_change_the_file(pop, tmp_path, monkeypatch):
    import dnapgen_mcap

    ref = tmp_path / "ref.mcap"
    dnapgen.export(pop, ref, chunk_size=4)
    assert dnapgen_mcap.BLOCK_SAMPLES > len(pop.samples)  # the reference is one block a chunk
    for block in (1, 700):  # one trial per block; blocks of a few trials
        monkeypatch.setattr(dnapgen_mcap, "BLOCK_SAMPLES", block)
        p = tmp_path / f"b{block}.mcap"
        dnapgen.export(pop, p, chunk_size=4)
        assert p.read_bytes() == ref.read_bytes()


def test_wire_split_paths_agree(monkeypatch):
    """split_rows cuts runs of equal layout as fixed-size records or, when runs are short,
    row by row: both give the same bytes (random and monotone 500 Hz timelines)."""
    from dnapgen_mcap import _wire

    sec, nsec, qz, qw, el, phase = _wire_cases()
    t = np.arange(20_000, dtype=np.int64) * 2_000_000 + 123   # 500 Hz, 40 s of log time
    theta = np.where(np.arange(t.size) % 700 == 0, 0.0, np.linspace(0, 1, t.size))
    for s_, u_, z_, w_ in ((sec, nsec, qz, qw),
                           (t // 10**9, t % 10**9, np.sin(theta / 2), np.cos(theta / 2))):
        ts = _wire.encode_timestamps(s_, u_)
        m = s_.size
        d = np.resize(el[:4].ravel(), (4, m))
        enc = (_wire.encode_frame_transforms(ts, z_, w_),
               _wire.encode_joint_states(ts, *d, np.resize(phase, m)))
        got = {}
        for min_run in (0, 10**9):   # always runs / always row by row
            monkeypatch.setattr(_wire, "_MIN_RUN", min_run)
            got[min_run] = [_wire.split_rows(e) for e in enc]
        assert got[0] == got[10**9]
        assert [len(x) for x in got[0]] == [m, m]

"""MCAP exporter: official Foxglove classes, exact values, timeline, summary, metadata, abort."""

import json
import math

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
    assert all(p.name.startswith(".k.mcap.partial-") for p in tmp_path.iterdir())

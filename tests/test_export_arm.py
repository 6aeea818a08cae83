"""Exports of 2-D pointing and of the arm: CSV columns, BVH read by a third-party reader."""

import json

import bvh
import numpy as np
import pandas as pd
import pytest

from dnapgen.cli import main
from dnapgen.multidof import ArmPlan
from dnapgen.pointing import Plan2D, tasks_2d

ARGS = ["point", "--from", "100,100", "--to", "500,300", "--from", "500,300", "--to", "150,200",
        "--width", "30", "--trials", "2", "--seed", "4", "--quiet"]


def _plan():
    tasks = tasks_2d([(100, 100), (500, 300)], [(500, 300), (150, 200)], 30)
    return ArmPlan(Plan2D("default", tasks, 2, 4), "arm2")


def test_csv_has_2d_columns_and_the_1d_bytes_are_unchanged(tmp_path):
    assert main(ARGS + ["--out", str(tmp_path / "p/")]) == 0
    s = pd.read_csv(tmp_path / "p" / "samples.csv")
    t = pd.read_csv(tmp_path / "p" / "trials.csv")
    assert {"x", "y", "along", "perp"} <= set(s.columns) and {"end_x", "end_perp"} <= set(t.columns)
    c = Plan2D("default", tasks_2d([(100, 100), (500, 300)], [(500, 300), (150, 200)], 30), 2, 4).chunk(0, 4)
    np.testing.assert_array_equal(s["x"].to_numpy(), c.samples["x"])  # shortest round-trip text
    assert s["x"].iloc[0] == 100 and s["y"].iloc[0] == 100
    # a 1-D run writes exactly the columns it always did
    assert main(["generate", "--task", "0.5,0.1", "--trials", "2", "--quiet", "--out", str(tmp_path / "g/")]) == 0
    head = (tmp_path / "g" / "samples.csv").read_text().splitlines()[0]
    assert head == "trial,t,theta,omega,accel,torque,phase"


def test_arm_bvh_parsed_by_the_bvh_package(tmp_path):
    out = tmp_path / "arm.bvh"
    assert main(ARGS + ["--arm", "arm2", "--out", str(out)]) == 0
    doc = bvh.Bvh(out.read_text())
    assert [j.name for j in doc.get_joints()] == ["Shoulder", "Elbow", "Wrist"]
    assert doc.joint_channels("Shoulder") == ["Xposition", "Yposition", "Zposition",
                                              "Zrotation", "Xrotation", "Yrotation"]
    assert doc.joint_channels("Elbow") == ["Zrotation", "Xrotation", "Yrotation"]
    assert doc.frame_time == pytest.approx(1 / 500)
    side = json.loads((tmp_path / "arm.bvh.trials.json").read_text())
    tr = side["trials"]
    assert len(tr) == 4 and side["hold_frames"] == round(0.25 * 500)
    assert doc.nframes == tr[-1]["start_frame"] + tr[-1]["frames"]
    # metres by default: the upper arm offset is Winter's 0.186 H at H = 1.75 m
    assert doc.joint_offset("Elbow") == pytest.approx((0.186 * 1.75, 0, 0))
    # the angles are the arm's joint angles on the 500 Hz grid (horizontal plane, Y up:
    # Yrotation), frame by frame, and the hold frames move without jumps
    plan = _plan()
    c = plan.chunk(0, 4)
    s = c.samples
    q1 = np.degrees(s["q_shoulder"])
    q2 = np.degrees(s["q_elbow"])
    sh = np.array(doc.frames_joint_channels("Shoulder", ["Yrotation"]), float)[:, 0]
    el = np.array(doc.frames_joint_channels("Elbow", ["Yrotation"]), float)[:, 0]
    for k, info in enumerate(tr):
        m = s["trial"] == info["trial"]
        grid = np.isclose(s["t"][m] * 500, np.round(s["t"][m] * 500), atol=1e-6, rtol=0)
        a, n = info["start_frame"], info["frames"]
        np.testing.assert_allclose(sh[a:a + n], q1[m][grid][:n], atol=1e-9)
        np.testing.assert_allclose(el[a:a + n], q2[m][grid][:n], atol=1e-9)
        assert info["status"] == "ok" or info["status"] in ("stalled", "timeout", "miss")
    steps = np.abs(np.diff(sh))
    assert steps.max() < 2.0  # degrees per 2 ms frame: no jump between trials


def test_bvh_options_units_planes_and_takes(tmp_path):
    out = tmp_path / "cm.bvh"
    assert main(ARGS + ["--arm", "arm2", "--bvh-unit", "cm", "--bvh-up", "Z", "--bvh-plane",
                        "vertical", "--out", str(out)]) == 0
    doc = bvh.Bvh(out.read_text())
    assert doc.joint_offset("Elbow")[0] == pytest.approx(18.6 * 1.75)
    ym = np.array(doc.frames_joint_channels("Shoulder", ["Yrotation"]), float)[:, 0]
    zr = np.array(doc.frames_joint_channels("Shoulder", ["Zrotation"]), float)[:, 0]
    assert np.all(zr == 0) and np.all(ym < 0)  # Z up, vertical plane: about -Y
    d = tmp_path / "takes"
    assert main(ARGS + ["--arm", "arm2", "--bvh-takes", "trial", "--format", "bvh", "--out", str(d)]) == 0
    side = json.loads((d / "trials.json").read_text())
    assert len(side) == 4
    for info in side:
        doc = bvh.Bvh((d / info["file"]).read_text())
        assert doc.nframes == info["frames"]
    assert main(ARGS + ["--arm", "arm2", "--bvh-unit", "inch", "--out", str(tmp_path / "x.bvh")]) == 2


def test_arm_mcap_decoded_with_foxglove_schemas_matches_the_bvh(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out, bv = tmp_path / "arm.mcap", tmp_path / "arm.bvh"
    assert main(ARGS + ["--arm", "arm2", "--out", str(out)]) == 0
    assert main(ARGS + ["--arm", "arm2", "--out", str(bv), "--bvh-hold", "0"]) == 0
    doc = bvh.Bvh(bv.read_text())
    sh = np.array(doc.frames_joint_channels("Shoulder", ["Yrotation"]), float)[:, 0]
    el = np.array(doc.frames_joint_channels("Elbow", ["Yrotation"]), float)[:, 0]
    topics = {}
    with open(out, "rb") as f:
        for schema, channel, message, proto in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            topics.setdefault(channel.topic, []).append((schema.name, message.log_time, proto))
    assert {s for s, _, _ in topics["/tf"]} == {"foxglove.FrameTransforms"}
    assert {s for s, _, _ in topics["/scene"]} == {"foxglove.SceneUpdate"}
    assert {s for s, _, _ in topics["/cursor"]} == {"foxglove.Point2"}
    plan = _plan()
    c = plan.chunk(0, 4)
    s = c.samples
    assert len(topics["/tf"]) == s["t"].size == len(topics["/cursor"])
    q1 = np.array([2 * np.arctan2(p.transforms[0].rotation.z, p.transforms[0].rotation.w)
                   for _, _, p in topics["/tf"]])
    q2 = np.array([2 * np.arctan2(p.transforms[1].rotation.z, p.transforms[1].rotation.w)
                   for _, _, p in topics["/tf"]])
    np.testing.assert_allclose(q1, s["q_shoulder"], atol=1e-12)
    np.testing.assert_allclose(q2, s["q_elbow"], atol=1e-12)
    L1 = plan.plant.params()["L1"]
    assert all(p.transforms[1].translation.x == pytest.approx(L1) for _, _, p in topics["/tf"][:5])
    # the same angles as the BVH frames (grid samples, hold 0: frames back to back)
    grid = np.isclose(s["t"] * 500, np.round(s["t"] * 500), atol=1e-6, rtol=0)
    np.testing.assert_allclose(np.degrees(q1[grid]), sh, atol=1e-9)
    np.testing.assert_allclose(np.degrees(q2[grid]), el, atol=1e-9)
    # the hand from the transforms is the hand path of the scene and reaches the target disk's
    # plane position within the recorded endpoint scatter
    sc = topics["/scene"][0][2]
    ents = {e.id: e for e in sc.entities}
    assert set(ents) == {"upper_arm", "forearm", "hand_path", "target"}
    hx = L1 * np.cos(q1) + plan.plant.params()["L2"] * np.cos(q1 + q2)
    m0 = s["trial"] == 0
    path_pts = np.array([(p.x, p.y) for p in ents["hand_path"].lines[0].points])
    np.testing.assert_allclose(path_pts[:, 0], hx[m0], atol=1e-9)
    disk = ents["target"].cylinders[0]
    assert disk.size.x == pytest.approx(30 * 0.00025)
    assert np.hypot(path_pts[-1, 0] - disk.pose.position.x, path_pts[-1, 1] - disk.pose.position.y) < 2 * disk.size.x


def test_parquet_has_the_2d_and_arm_columns_bit_for_bit(tmp_path):
    from dnapgen_parquet import read

    assert main(ARGS + ["--out", str(tmp_path / "p.parquet")]) == 0
    t, s, m = read(tmp_path / "p.parquet", verify=True)
    c = Plan2D("default", tasks_2d([(100, 100), (500, 300)], [(500, 300), (150, 200)], 30),
               2, 4).chunk(0, 4)
    assert list(s.columns) == ["trial", "t", "theta", "omega", "accel", "torque", "phase",
                               "x", "y", "along", "perp"]
    for k in ("x", "y", "along", "perp", "theta"):
        np.testing.assert_array_equal(s[k].to_numpy(), c.samples[k])
    for k in ("start_x", "target_y", "width", "end_x", "end_perp"):
        np.testing.assert_array_equal(t[k].to_numpy(), c.trials[k])
    names = [f["name"] for f in m["dataset"]["schemas"]["samples"]]
    assert names[-4:] == ["x", "y", "along", "perp"]
    # with an arm: the joint columns too, equal to the arm plan's
    assert main(ARGS + ["--arm", "arm2", "--out", str(tmp_path / "a.parquet")]) == 0
    _, sa, ma = read(tmp_path / "a.parquet")
    ca = _plan().chunk(0, 4)
    assert set(ma["arm"]["columns"]) <= set(sa.columns)
    for k in ma["arm"]["columns"]:
        np.testing.assert_array_equal(sa[k].to_numpy(), ca.samples[k])


def test_an_exporter_without_2d_columns_is_refused(tmp_path, capsys):
    assert main(ARGS + ["--out", str(tmp_path / "p.bvh")]) == 2
    err = capsys.readouterr().err
    assert "does not write 2-D paths" in err and "csv" in err and "parquet" in err
    assert "Traceback" not in err
    assert not (tmp_path / "p.bvh").exists()


def test_2d_mcap_without_an_arm_has_cursor_path_and_target(tmp_path):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    out = tmp_path / "p.mcap"
    assert main(ARGS + ["--out", str(out)]) == 0
    topics = {}
    with open(out, "rb") as f:
        for schema, channel, message, proto in make_reader(
                f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            topics.setdefault(channel.topic, []).append(proto)
    assert set(topics) == {"/cursor", "/scene"}
    c = Plan2D("default", tasks_2d([(100, 100), (500, 300)], [(500, 300), (150, 200)], 30), 2, 4).chunk(0, 4)
    np.testing.assert_array_equal([p.x for p in topics["/cursor"]], c.samples["x"])
    np.testing.assert_array_equal([p.y for p in topics["/cursor"]], c.samples["y"])
    ents = {e.id: e for e in topics["/scene"][0].entities}
    assert set(ents) == {"cursor_path", "target"}
    disk = ents["target"].cylinders[0]
    assert (disk.pose.position.x, disk.pose.position.y, disk.size.x) == pytest.approx((500, 300, 30))

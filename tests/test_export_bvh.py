"""BVH exporter: parse it back with a small independent parser; frames and angles match."""


import numpy as np
import pytest

import dnapgen
from dnapgen.errors import DnapgenError
from dnapgen.export import write_chunks


def parse_bvh(text):
    """Minimal BVH parser: joints (name, offset, channels, parent) and the frame matrix."""
    tok = text.split()
    i = 0
    joints, stack = [], []
    assert tok[i] == "HIERARCHY"
    i += 1
    while tok[i] != "MOTION":
        w = tok[i]
        if w in ("ROOT", "JOINT"):
            joints.append({"name": tok[i + 1], "parent": stack[-1] if stack else None})
            i += 2
        elif w == "End":
            assert tok[i + 1] == "Site"
            joints.append({"name": "End Site", "parent": stack[-1], "channels": []})
            i += 2
        elif w == "{":
            stack.append(joints[-1]["name"])
            i += 1
        elif w == "}":
            stack.pop()
            i += 1
        elif w == "OFFSET":
            joints[-1]["offset"] = [float(x) for x in tok[i + 1:i + 4]]
            i += 4
        elif w == "CHANNELS":
            n = int(tok[i + 1])
            joints[-1]["channels"] = tok[i + 2:i + 2 + n]
            i += 2 + n
        else:
            raise AssertionError(f"unexpected token {w!r}")
    assert not stack
    assert tok[i + 1] == "Frames:" and tok[i + 3:i + 5] == ["Frame", "Time:"]
    n_frames = int(tok[i + 2])
    frame_time = float(tok[i + 5])
    values = np.array(tok[i + 6:], dtype=float)
    n_ch = sum(len(j["channels"]) for j in joints)
    assert values.size == n_frames * n_ch
    return joints, frame_time, values.reshape(n_frames, n_ch)


def expected_frames(pop):
    """Samples on the k/rate grid: every sample except the one at the exact switch time."""
    s = pop.samples
    ts = pop.trials.set_index("trial")["t_ballistic"]
    switch = s["t"].to_numpy() == ts.loc[s["trial"]].to_numpy()
    assert switch.sum() == len(pop.trials)
    return s[~switch]


@pytest.fixture(scope="module")
def pop():
    return dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.05)], trials=3, seed=1)


def test_parse_frames_and_angles(pop, tmp_path):
    path = tmp_path / "run.bvh"
    assert dnapgen.export(pop, path, chunk_size=2) == "bvh"
    joints, frame_time, frames = parse_bvh(path.read_text())
    assert [j["name"] for j in joints] == ["Shoulder", "UpperArm", "ForeArm", "Hand", "End Site"]
    assert [j["parent"] for j in joints] == [None, "Shoulder", "UpperArm", "ForeArm", "Hand"]
    assert joints[3]["offset"] == [30.0, 0.0, 0.0]  # forearm 30 cm
    assert frame_time == 1 / 500.0
    exp = expected_frames(pop)
    assert frames.shape == (len(exp), 15)
    # per trial: ceil(mt * rate) + 1 frames (up to the first grid time at or after the end),
    # contiguous grid k = 0..n-1
    k = np.rint(exp["t"].to_numpy() * 500)
    assert np.all(np.abs(exp["t"].to_numpy() * 500 - k) < 1e-9)
    n_per = exp.groupby("trial").size().to_numpy()
    assert n_per.tolist() == (np.ceil(pop.trials["mt"].to_numpy() * 500 - 1e-9) + 1).astype(int).tolist()
    names = [(j["name"], c) for j in joints for c in j["channels"]]
    elbow = names.index(("ForeArm", "Zrotation"))
    np.testing.assert_allclose(np.radians(frames[:, elbow]), exp["theta"].to_numpy(),
                               rtol=0, atol=1e-12)
    others = np.delete(frames, elbow, axis=1)
    assert np.all(others == 0.0)


def test_rate_60(tmp_path):
    p = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=2, seed=3, rate=60)
    path = tmp_path / "r60.bvh"
    dnapgen.export(p, path)
    _, frame_time, frames = parse_bvh(path.read_text())
    assert frame_time == pytest.approx(1 / 60, rel=1e-15)
    exp = expected_frames(p)
    assert len(frames) == len(exp)
    np.testing.assert_allclose(np.radians(frames[:, 9]), exp["theta"].to_numpy(), atol=1e-12)


def test_bad_manifest_and_interrupt(pop, tmp_path):
    with pytest.raises(DnapgenError, match="rate"):
        dnapgen.export(dnapgen.Population(pop.trials, pop.samples, {"seed": 1}), tmp_path / "x.bvh")
    with pytest.warns(UserWarning, match="not 'rad'"):
        dnapgen.export(dnapgen.Population(pop.trials, pop.samples,
                                          {**pop.manifest, "unit": "m"}), tmp_path / "m.bvh")
    (tmp_path / "m.bvh").unlink()

    def chunks():
        it = pop.chunks(2)
        yield next(it)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_chunks(chunks(), tmp_path / "int.bvh", pop.manifest)
    assert list(tmp_path.iterdir()) == []


def test_cli_suffix_and_format(tmp_path):
    from dnapgen.cli import main

    base = ["generate", "--task", "0.5,0.1", "--trials", "1", "--rate", "120", "--quiet"]
    assert main(base + ["--out", str(tmp_path / "a.bvh")]) == 0
    assert main(base + ["--out", str(tmp_path / "b.anim"), "--format", "bvh"]) == 0
    for name in ("a.bvh", "b.anim"):
        _, frame_time, frames = parse_bvh((tmp_path / name).read_text())
        assert frame_time == pytest.approx(1 / 120, rel=1e-15) and len(frames) > 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bvh", "b.anim"]


def test_terminated_cli_leaves_nothing(tmp_path):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    exe = Path(sys.executable).with_name("dnapgen")
    proc = subprocess.Popen([str(exe), "generate", "--task", "0.5,0.1", "--trials", "200000",
                             "--chunk-size", "100", "--out", "k.bvh", "--quiet"],
                            cwd=tmp_path, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:  # wait until frames are being written
        part = list(tmp_path.glob(".k.bvh.partial-*"))
        if part and part[0].stat().st_size > 100_000:
            break
        time.sleep(0.05)
    else:
        proc.kill()
        raise AssertionError("export never started")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 143
    assert list(tmp_path.iterdir()) == []

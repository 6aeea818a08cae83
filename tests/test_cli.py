"""CLI: determinism, chunk-size invariance, bad input -> exit 2, one line, no partial output."""

import filecmp
import json
import subprocess
import sys

import pytest

from dnapgen.cli import main


def _gen(tmp_path, name, *extra):
    out = tmp_path / name
    code = main(["generate", "--task", "0.5,0.1", "--task", "1.0,0.05", "--trials", "7",
                 "--seed", "42", "--out", str(out) + "/", "--quiet", *extra])
    assert code == 0
    return out


def test_same_seed_byte_identical_and_chunk_invariant(tmp_path):
    a = _gen(tmp_path, "a")
    b = _gen(tmp_path, "b")
    c = _gen(tmp_path, "c", "--chunk-size", "3")
    for f in ("samples.csv", "trials.csv"):
        assert filecmp.cmp(a / f, b / f, shallow=False)
        assert filecmp.cmp(a / f, c / f, shallow=False)
    man = json.loads((a / "manifest.json").read_text())
    assert man["seed"] == 42 and man["plant"]["name"] == "rotary" and man["dnapgen_version"]


def test_different_seed_differs(tmp_path):
    a = _gen(tmp_path, "a")
    out = tmp_path / "e"
    assert main(["generate", "--task", "0.5,0.1", "--task", "1.0,0.05", "--trials", "7",
                 "--seed", "43", "--out", str(out) + "/", "--quiet"]) == 0
    assert not filecmp.cmp(a / "samples.csv", out / "samples.csv", shallow=False)


def test_single_trial_regenerates_alone():
    from dnapgen.generate import Plan
    plan = Plan("default", [(0.5, 0.1), (1.0, 0.05)], 7, 42)
    whole = plan.chunk(0, plan.n_trials)
    one = plan.chunk(9, 10)
    i = list(whole.trials["trial"]).index(9)
    for k in ("alpha", "lam", "mt", "t_ballistic"):
        assert whole.trials[k][i] == one.trials[k][0]


BAD = [
    (["generate", "--task", "0.5,0", "--out", "X/"], "W must be > 0"),
    (["generate", "--task", "0.5,1.2", "--out", "X/"], "W must be < 2 D"),
    (["generate", "--task", "abc", "--out", "X/"], "must be D,W"),
    (["generate", "--profile", "nosuch", "--out", "X/"], "unknown profile"),
    (["generate", "--plant", "nosuch", "--out", "X/"], "unknown plant"),
    (["generate", "--format", "nosuch", "--out", "X/"], "unknown exporter"),
    (["generate", "--trials", "ten", "--out", "X/"], "not a whole number"),
    (["generate", "--rate", "fast", "--out", "X/"], "not a number"),
    (["generate", "--plant-param", "J=-1", "--out", "X/"], "plant 'rotary'"),
    (["generate", "--out", "/nonexistent-dir/x/"], "does not exist"),
    (["fit", "/nonexistent.sd3", "--out", "p.json"], "does not exist"),
]


@pytest.mark.parametrize("argv,msg", BAD)
def test_bad_input_one_line_exit_2(argv, msg, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len([ln for ln in err if ln.startswith("dnapgen: error")]) == 1
    assert msg in err[-1]
    assert list(tmp_path.iterdir()) == []  # nothing written, not even a temporary


def test_malformed_profile_and_recordings(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "dnapgen-profile", "version": 1, "name": "x"}')
    assert main(["generate", "--profile", str(bad), "--out", str(tmp_path / "o") + "/"]) == 2
    assert "missing field unit" in capsys.readouterr().err
    empty = tmp_path / "empty.sd3"
    empty.write_text("")
    assert main(["fit", str(empty), "--out", str(tmp_path / "p.json")]) == 2
    assert "not a GoFitts trace file" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists() and not (tmp_path / "o").exists()


def test_existing_output_refused_without_force(tmp_path, capsys):
    a = _gen(tmp_path, "a")
    before = (a / "samples.csv").read_bytes()
    assert main(["generate", "--task", "0.5,0.1", "--trials", "2", "--out", str(a) + "/",
                 "--quiet"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (a / "samples.csv").read_bytes() == before
    assert main(["generate", "--task", "0.5,0.1", "--trials", "2", "--out", str(a) + "/",
                 "--quiet", "--force"]) == 0


def test_no_traceback_in_subprocess(tmp_path):
    r = subprocess.run([sys.executable, "-m", "dnapgen.cli", "generate", "--task", "1,-1",
                        "--out", str(tmp_path / "x") + "/"], capture_output=True, text=True)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0


def test_profiles_and_plugins_commands(capsys):
    assert main(["profiles"]) == 0
    assert "default" in capsys.readouterr().out
    assert main(["plugins"]) == 0
    names = {d["name"] for d in json.loads(capsys.readouterr().out)}
    assert {"rotary", "csv", "minjerk", "recorded"} <= names

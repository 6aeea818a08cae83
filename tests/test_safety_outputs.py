"""Data safety of every writer: --force replaces only dnapgen's own outputs, a path that
appears during a run survives it, inputs are never outputs, one run per output name.

Every test works inside a tmp_path it created; every user file is compared byte for byte
(sha256 of the whole tree, links included) before and after.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dnapgen.cli import main
from dnapgen.errors import DnapgenError

DNAPGEN = Path(sys.executable).with_name("dnapgen")
EXPORTERS = {"csv": "run", "parquet": "run.parquet", "mcap": "run.mcap", "bvh": "run.bvh"}
GEN = ["generate", "--task", "0.5,0.1", "--quiet"]


def snapshot(root: Path) -> dict:
    """rel path -> ('dir'|'link <target>'|sha256) of everything under ``root``."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for n in dirs + files:
            p = Path(dirpath) / n
            rel = p.relative_to(root).as_posix()
            if p.is_symlink():
                out[rel] = "link " + os.readlink(p)
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def user_files(d: Path) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / "thesis.tex").write_text("precious\n")
    (d / "sub").mkdir(exist_ok=True)
    (d / "sub" / "data.bin").write_bytes(os.urandom(1000))


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dnapgen: error:"), err
    return err[0]


def read_back(fmt: str, path: Path) -> int:
    """Trials in a dnapgen output, read through its format's reader (raises if incomplete)."""
    if fmt == "csv":
        import dnapgen_csv
        trials, samples, manifest = dnapgen_csv.read(path)
        assert set(samples["trial"]) == set(trials["trial"])
        return len(trials)
    if fmt == "parquet":
        import dnapgen_parquet
        trials, samples, manifest = dnapgen_parquet.read(path, verify=True)
        assert set(samples["trial"]) == set(trials["trial"])
        return len(trials)
    if fmt == "mcap":
        from mcap.reader import make_reader
        with open(path, "rb") as f:
            r = make_reader(f)
            summary = r.get_summary()
            assert summary is not None  # written only by a complete file
            chans = {c.id: c.topic for c in summary.channels.values()}
            return sum(n for cid, n in summary.statistics.channel_message_counts.items()
                       if chans[cid] == "/trials")
    if fmt == "bvh":
        import dnapgen_bvh
        text = path.read_text()
        assert text.startswith(dnapgen_bvh.HIERARCHY)
        frames = int(text.split("Frames:", 1)[1].split()[0])
        lines = text.rstrip("\n").split("\n")
        first = lines.index(next(x for x in lines if x.startswith("Frame Time:")))
        assert len(lines) - first - 1 == frames  # complete: every frame the header promises
        return frames
    raise AssertionError(fmt)


def _cases(home: Path, work: Path, fmt: str):
    """(label, --out value, tree to watch) for the paths a user might point --force at."""
    name = EXPORTERS[fmt]
    f = work / ("data" + (Path(name).suffix or ".csv"))
    return [
        ("home", str(home), home),
        ("cwd", ".", work),
        ("parent", "..", home),
        ("subdir", "project", work / "project"),
        ("subdir/", "project/", work / "project"),
        ("symlink", "link", work),
        ("symlink/", "link/", work),
        ("user file", f.name, work),
        ("user file, wrong kind", "notes.txt", work),
    ]


@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_force_refuses_what_dnapgen_did_not_write(tmp_path, capsys, monkeypatch, fmt):
    home = tmp_path / "home"
    work = home / "work"
    user_files(home)
    user_files(work / "project")
    (work / "link").symlink_to(work / "project", target_is_directory=True)
    (work / ("data" + (Path(EXPORTERS[fmt]).suffix or ".csv"))).write_text("a,b\n1,2\n")
    (work / "notes.txt").write_text("notes\n")
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(work)
    before = snapshot(tmp_path)
    for label, out, _ in _cases(home, work, fmt):
        rc = main([*GEN, "--trials", "2", "--out", out, "--format", fmt, "--force"])
        line = one_error_line(capsys)
        assert rc == 2, (label, line)
        assert snapshot(tmp_path) == before, label  # nothing touched, nothing left


@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_force_replaces_dnapgens_own_output(tmp_path, monkeypatch, fmt):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / EXPORTERS[fmt]
    assert main([*GEN, "--trials", "2", "--out", out.name, "--format", fmt]) == 0
    old = read_back(fmt, out)
    assert main([*GEN, "--trials", "5", "--out", out.name, "--format", fmt, "--force"]) == 0
    new = read_back(fmt, out)
    assert new > old
    if fmt in ("csv", "parquet", "mcap"):
        assert (old, new) == (2, 5)
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no lock, no temporary


@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_user_file_inside_own_output_blocks_force(tmp_path, capsys, monkeypatch, fmt):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / EXPORTERS[fmt]
    assert main([*GEN, "--trials", "2", "--out", out.name, "--format", fmt]) == 0
    if out.is_dir():
        (out / "notes.md").write_text("mine\n")
    else:  # a user's file of the same suffix but not written by dnapgen
        out.write_bytes(b"not dnapgen's\n")
    before = snapshot(tmp_path)
    assert main([*GEN, "--trials", "3", "--out", out.name, "--format", fmt, "--force"]) == 2
    one_error_line(capsys)
    assert snapshot(tmp_path) == before


def _chunks_creating(plan, path: Path, as_dir: bool):
    """The plan's chunks; after the first, a user creates ``path`` (a directory holding a
    file, or a file)."""
    for i, c in enumerate(plan.iter_chunks(2)):
        yield c
        if i == 0:
            if as_dir:
                path.mkdir()
                (path / "precious.txt").write_text("precious\n")
            else:
                path.write_text("precious\n")


@pytest.mark.parametrize("force", [False, True])
@pytest.mark.parametrize("fmt", sorted(EXPORTERS))
def test_path_created_during_the_run_survives(tmp_path, fmt, force):
    from dnapgen.export import write_chunks
    from dnapgen.generate import Plan
    plan = Plan("default", [(0.5, 0.1)], 6, 0)
    out = tmp_path / EXPORTERS[fmt]
    with pytest.raises(DnapgenError, match="appeared while this run was writing"):
        write_chunks(_chunks_creating(plan, out, as_dir=True), out, plan.manifest(),
                     fmt=fmt, force=force)
    assert (out / "precious.txt").read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]
    assert sorted(p.name for p in out.iterdir()) == ["precious.txt"]


@pytest.mark.parametrize("fmt", ["mcap", "bvh"])
def test_file_created_during_the_run_survives(tmp_path, fmt):
    from dnapgen.export import write_chunks
    from dnapgen.generate import Plan
    plan = Plan("default", [(0.5, 0.1)], 6, 0)
    out = tmp_path / EXPORTERS[fmt]
    with pytest.raises(DnapgenError, match="appeared while this run was writing"):
        write_chunks(_chunks_creating(plan, out, as_dir=False), out, plan.manifest(), fmt=fmt)
    assert out.read_text() == "precious\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


def test_own_output_replaced_by_user_during_force_run_survives(tmp_path):
    """--force checked the old output at the start; a user swaps in their directory while
    the run writes: at the commit it is checked again and left alone."""
    from dnapgen.export import write_chunks
    from dnapgen.generate import Plan
    out = tmp_path / "run"
    assert main([*GEN, "--trials", "2", "--out", str(out)]) == 0
    plan = Plan("default", [(0.5, 0.1)], 6, 0)

    def chunks():
        for i, c in enumerate(plan.iter_chunks(2)):
            yield c
            if i == 0:
                for p in out.iterdir():
                    p.unlink()
                (out / "thesis.tex").write_text("precious\n")
    with pytest.raises(DnapgenError, match="refused"):
        write_chunks(chunks(), out, plan.manifest(), fmt="csv", force=True)
    assert sorted(p.name for p in out.iterdir()) == ["thesis.tex"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_inputs_are_never_outputs(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*GEN, "--trials", "2", "--out", "pop"]) == 0
    prof = tmp_path / "prof"
    prof.mkdir()
    import dnapgen
    (prof / "me.json").write_text(dnapgen.load_profile("default").to_json())
    cases = [
        ["report", "pop", "--out", "pop", "--force"],
        ["report", "pop", "--out", "pop/rep"],
        ["report", "pop/", "--out", ".", "--force"],
        [*GEN, "--profile", "prof/me.json", "--out", "prof/", "--force"],
        [*GEN, "--profile", "prof/me.json", "--out", "prof/me.json", "--format", "mcap", "--force"],
        ["subjects", "--from", "prof/me.json", "--n", "2", "--out", "prof", "--force"],
        ["pool-knots", "prof/me.json", "prof/me.json", "--out", "prof/me.json", "--force"],
        ["fit", "prof/me.json", "--out", "prof/me.json", "--force"],
    ]
    before = snapshot(tmp_path)
    for argv in cases:
        assert main(argv) == 2, argv
        one_error_line(capsys)
        assert snapshot(tmp_path) == before, argv


def test_other_writers_replace_only_their_own(tmp_path, capsys, monkeypatch):
    """subjects, pool-knots and report: --force replaces their own output, nothing else."""
    monkeypatch.chdir(tmp_path)
    assert main(["subjects", "--n", "2", "--out", "subs"]) == 0
    assert main(["subjects", "--n", "3", "--out", "subs", "--force"]) == 0
    assert len(list((tmp_path / "subs").iterdir())) == 3
    assert main(["pool-knots", "default", "default", "--out", "pooled.json"]) == 0
    assert main(["pool-knots", "default", "default", "--out", "pooled.json", "--force"]) == 0
    assert json.loads((tmp_path / "pooled.json").read_text())["format"] == "dnapgen-profile"
    user_files(tmp_path / "mine")
    (tmp_path / "notes.json").write_text('{"a": 1}\n')
    before = snapshot(tmp_path)
    capsys.readouterr()
    for argv in (["subjects", "--n", "2", "--out", "mine", "--force"],
                 ["pool-knots", "default", "default", "--out", "notes.json", "--force"],
                 ["report", "--recordings", "notes.json", "--out", "mine", "--force"]):
        assert main(argv) == 2, argv
        one_error_line(capsys)
        assert snapshot(tmp_path) == before, argv


def _wait_for(pred, proc, what, timeout=60.0):
    """Wait until ``pred()``, waking on the process's exit or every 20 ms."""
    deadline = time.monotonic() + timeout
    while not pred():
        try:
            proc.wait(timeout=0.02)
        except subprocess.TimeoutExpired:
            pass
        if proc.poll() is not None and not pred():
            raise AssertionError(f"{what}: the process ended first ({proc.returncode})")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"{what}: timed out")


HELD_RUN = """
import sys
from dnapgen.export import write_chunks
from dnapgen.generate import Plan
out, fmt, ready, go = sys.argv[1:5]
plan = Plan("default", [(0.5, 0.1)], 40, 1)
def chunks():
    for i, c in enumerate(plan.iter_chunks(10)):
        yield c
        if i == 0:  # the output is open and locked: tell the test, wait for its go
            open(ready, "w").close()
            open(go).read()
write_chunks(chunks(), out, plan.manifest(), fmt=fmt)
"""


@pytest.mark.parametrize("fmt,force", [("parquet", False), ("parquet", True), ("csv", True),
                                       ("mcap", False), ("bvh", True)])
def test_two_runs_to_one_name(tmp_path, fmt, force):
    """Exactly one succeeds; the other exits 2 at once (while the first is held open
    mid-run through two FIFOs) and the output is the complete output of the first."""
    out = tmp_path / EXPORTERS[fmt]
    ready, go = tmp_path / "ready.fifo", tmp_path / "go.fifo"
    os.mkfifo(ready)
    os.mkfifo(go)
    a = subprocess.Popen([sys.executable, "-c", HELD_RUN, str(out), fmt, str(ready), str(go)],
                         stderr=subprocess.PIPE, text=True)
    try:
        with open(ready) as f:  # returns when the first run holds the output
            f.read()
        t0 = time.monotonic()
        b = subprocess.run([str(DNAPGEN), *GEN, "--trials", "3", "--seed", "2", "--out",
                            str(out), "--format", fmt, *(["--force"] if force else [])],
                           capture_output=True, text=True, timeout=120)
        took = time.monotonic() - t0
        assert a.poll() is None
        assert b.returncode == 2, b.stderr
        lines = b.stderr.strip().splitlines()
        assert len(lines) == 1 and "another dnapgen run is writing" in lines[0], lines
        with open(go, "w"):
            pass
        assert a.wait(timeout=300) == 0, a.stderr.read()
    finally:
        if a.poll() is None:
            a.kill()
            a.wait()
    assert took < 30  # the refusal does not wait for the first run (which was held)
    n = read_back(fmt, out)
    assert n == 40 if fmt != "bvh" else n > 40
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, "ready.fifo", "go.fifo"])


@pytest.mark.slow
def test_sigkill_at_random_points(tmp_path):
    """10 SIGKILLs across exporters (benchmarks/kill_safety.py does 40): the final name holds
    nothing (only if there was no old output), the old or the new complete output, read
    back; the next run leaves no temporary; no user byte lost."""
    from benchmarks.kill_safety import run
    rows = run(10, 7, tmp_path)
    assert {r["exporter"] for r in rows} == set(EXPORTERS)
    for r in rows:
        assert r["ok"], r
        assert r["user bytes lost"] == 0
        assert r["stale after next run"] == 0

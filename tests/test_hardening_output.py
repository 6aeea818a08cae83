"""Hardening: output safety for every command that writes.

Unwritable directory, existing output (refused unless --force), disk full (a small tmpfs
when this process may mount one, else a file object that fails with ENOSPC), SIGINT and
SIGTERM midway: never a partial file under the final name, a clear one-line message, exit
status 2 for errors and 130 / 143 for signals.
"""

import contextlib
import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dnapgen.cli import main

GEN = ["generate", "--task", "0.5,0.1", "--trials", "40", "--quiet"]


@contextlib.contextmanager
def tmpfs(path: Path, size="192k", ro=False):
    """Mount a small tmpfs at ``path`` (root only); yields False when that is impossible."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        yield False
        return
    opts = f"size={size}" + (",ro" if ro else "")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                       capture_output=True)
    if r.returncode != 0:
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _err_line(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("dnapgen: error:")]
    assert len(lines) == 1, err
    return lines[0]


def _writers(d: Path):
    """(command line, output path) for every command that writes, outputs under ``d``."""
    return [
        (GEN + ["--out", str(d / "run") + "/"], d / "run"),
        (GEN + ["--out", str(d / "run.parquet")], d / "run.parquet"),
        (["subjects", "--n", "2", "--out", str(d / "subs")], d / "subs"),
        (["pool-knots", "default", "default", "--out", str(d / "pooled.json")], d / "pooled.json"),
        (["fit", "/nonexistent-but-checked-after-the-output.sd3", "--out", str(d / "p.json")],
         d / "p.json"),
        (["report", "default", "--trials", "3", "--out", str(d / "rep")], d / "rep"),
    ]


# ------------------------------------------------------------------ unwritable directory

def test_unwritable_directory_every_command(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    with tmpfs(ro, ro=True) as mounted:
        if not mounted:  # no mount: make os.access report the directory read-only
            real = os.access
            monkeypatch.setattr(os, "access", lambda p, m, *a, **k:
                                False if (m & os.W_OK and Path(p) == ro) else real(p, m, *a, **k))
        for argv, out in _writers(ro):
            if argv[0] == "fit":
                continue  # fit checks its recordings first; covered below with a real file
            assert main(argv) == 2, argv
            line = _err_line(capsys)
            assert "not writable" in line and str(ro) in line, line
            assert list(ro.iterdir()) == []


def test_fit_unwritable_directory(tmp_path, capsys, monkeypatch, sd3):
    ro = tmp_path / "ro"
    with tmpfs(ro, ro=True) as mounted:
        if not mounted:
            real = os.access
            monkeypatch.setattr(os, "access", lambda p, m, *a, **k:
                                False if (m & os.W_OK and Path(p) == ro) else real(p, m, *a, **k))
        t0 = time.monotonic()
        assert main(["fit", str(sd3), "--out", str(ro / "p.json")]) == 2
        assert "not writable" in _err_line(capsys)
        assert time.monotonic() - t0 < 10  # refused before fitting, not after
        assert list(ro.iterdir()) == []


def test_output_in_a_file_not_a_directory(tmp_path, capsys):
    f = tmp_path / "plain"
    f.write_text("x")
    assert main(GEN + ["--out", str(f / "run") + "/"]) == 2
    _err_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain"] and f.read_text() == "x"


# --------------------------------------------------------------------- existing output

@pytest.mark.parametrize("which", range(6))
def test_existing_output_refused_unless_force(tmp_path, capsys, which):
    argv, out = _writers(tmp_path)[which]
    if argv[0] == "fit":
        argv = ["fit", str(tmp_path / "rec.sd3")] + argv[2:]
        (tmp_path / "rec.sd3").write_text("")
    out.mkdir() if not out.suffix or out.suffix == ".parquet" else out.write_text("{}")
    marker = (out / "keep.txt") if out.is_dir() else out
    if out.is_dir():
        marker.write_text("precious")
    before = marker.read_text()
    assert main(argv) == 2
    line = _err_line(capsys)
    assert "already exists" in line and "--force" in line
    assert marker.read_text() == before
    leftovers = [p.name for p in tmp_path.iterdir() if ".partial" in p.name]
    assert leftovers == []


def test_force_replaces_atomically(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(GEN + ["--out", str(out) + "/"]) == 0
    first = (out / "trials.csv").read_text()
    assert main(GEN + ["--seed", "5", "--out", str(out) + "/", "--force"]) == 0
    assert (out / "trials.csv").read_text() != first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


# ------------------------------------------------------------------------- disk full

@pytest.mark.parametrize("estimate", [True, False])
@pytest.mark.parametrize("out_name", ["run/", "run.parquet", "run.mcap", "run.bvh"])
def test_disk_full_tmpfs(tmp_path, capsys, monkeypatch, out_name, estimate):
    """Refused before work by the disk estimate; without it (a filesystem that misreports
    its free space), the full disk mid-write: one line either way, nothing left."""
    import dnapgen.validate
    if not estimate:
        monkeypatch.setattr(dnapgen.validate, "_disk_free", lambda path: None)
    mnt = tmp_path / "small"
    with tmpfs(mnt, size="160k") as mounted:
        if not mounted:
            pytest.skip("cannot mount a tmpfs here; see test_disk_full_failing_file_object")
        code = main(GEN + ["--trials", "60", "--out", str(mnt / out_name)])
        assert code == 2
        line = _err_line(capsys)
        want = "of disk for the output" if estimate else "No space left on device"
        assert want in line, line
        assert list(mnt.iterdir()) == []  # neither the final name nor a temporary


def _fill(mnt: Path, leave: int):
    """Fill the tmpfs at ``mnt`` except ``leave`` bytes (approximately)."""
    st = os.statvfs(mnt)
    free = st.f_bavail * st.f_frsize
    with open(mnt / "filler", "wb") as f:
        with contextlib.suppress(OSError):
            f.write(b"\0" * max(0, free - leave))


@pytest.mark.parametrize("cmd", ["subjects", "pool-knots", "fit"])
def test_disk_full_profile_writers(tmp_path, capsys, monkeypatch, cmd):
    """Profile-writing commands on a full disk: one line, nothing under the final name
    (the disk estimate that refuses `subjects` beforehand is bypassed: the write path is
    what this checks)."""
    import dnapgen.validate
    monkeypatch.setattr(dnapgen.validate, "_disk_free", lambda path: None)
    mnt = tmp_path / "small"
    with tmpfs(mnt, size="64k") as mounted:
        if not mounted:
            pytest.skip("cannot mount a tmpfs here")
        _fill(mnt, leave=2048)
        if cmd == "subjects":
            argv, out = ["subjects", "--n", "3", "--out", str(mnt / "subs")], mnt / "subs"
        elif cmd == "pool-knots":
            argv, out = ["pool-knots", "default", "default", "--out", str(mnt / "p.json")], mnt / "p.json"
        else:
            # the write path of fit, isolated from the (slow) fitting: fit_profile returns
            # the shipped profile; the recording is still read and checked
            import dnapgen
            import dnapgen.fit
            monkeypatch.setattr(dnapgen.fit, "fit_profile",
                                lambda *a, **k: dnapgen.load_profile("default"))
            rec = tmp_path / "rec.sd3"
            rec.write_text("")
            argv, out = ["fit", str(rec), "--out", str(mnt / "p.json")], mnt / "p.json"
        assert main(argv) == 2
        line = _err_line(capsys)
        assert "No space left on device" in line, line
        assert sorted(p.name for p in mnt.iterdir()) == ["filler"]


class _FullDisk:
    """A file object that accepts ``budget`` bytes, then fails like a full disk."""

    def __init__(self, f, budget):
        self._f, self._budget = f, budget

    def write(self, data):
        self._budget -= len(data)
        if self._budget < 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), self._f.name)
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


def test_disk_full_failing_file_object(tmp_path, capsys, monkeypatch):
    """Without a tmpfs: the CSV exporter's files fail with ENOSPC after 20 kB."""
    import builtins
    import dnapgen_csv
    real_open = builtins.open
    monkeypatch.setattr(dnapgen_csv, "open", lambda *a, **k: _FullDisk(real_open(*a, **k), 20_000),
                        raising=False)
    assert main(GEN + ["--out", str(tmp_path / "run") + "/"]) == 2
    assert "No space left on device" in _err_line(capsys)
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------- signals midway

def _wait_written(d: Path, proc, min_bytes, timeout=60.0):
    """Until the temporary outputs in ``d`` hold at least ``min_bytes`` (polling the files),
    or the process ended."""
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        size = sum(f.stat().st_size for p in d.iterdir() if ".partial" in p.name
                   for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file())
        if size >= min_bytes:
            return True
        time.sleep(0.02)
    return False


def _wait_partial(d: Path, proc, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any(".partial" in p.name for p in d.iterdir()):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    return False


@pytest.mark.parametrize("sig,out_name", [(signal.SIGINT, "run/"), (signal.SIGTERM, "run/"),
                                          (signal.SIGTERM, "run.parquet")])
def test_signal_midway_generate(tmp_path, sig, out_name):
    proc = subprocess.Popen([sys.executable, "-m", "dnapgen.cli", "generate", "--task", "0.5,0.1",
                             "--trials", "200000", "--chunk-size", "200", "--quiet",
                             "--out", out_name], cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    try:
        # midway: the temporary output holds a few chunks
        assert _wait_written(tmp_path, proc, 200_000), "the export never got going"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + sig, err
    assert "interrupted" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_sigterm_midway_fit(tmp_path, sd3):
    proc = subprocess.Popen([sys.executable, "-m", "dnapgen.cli", "fit", str(sd3), "--scale",
                             "0.0025", "--out", "p.json"], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        # fit reports the trials it skipped once every trial is preprocessed, before the
        # models are fitted (the vendored recording has one such trial)
        for line in proc.stderr:
            if "dnapgen fit: skipped" in line:  # may follow a progress line ended by \r
                break
        else:
            raise AssertionError("fit never reported its skipped trials")
        assert proc.poll() is None, "fit finished before it could be interrupted"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv,out", [
    (["subjects", "--n", "3000", "--out", "subs"], "subs"),
    (["report", "default", "--trials", "3000", "--out", "rep"], "rep"),
])
def test_sigterm_midway_subjects_and_report(tmp_path, argv, out):
    proc = subprocess.Popen([sys.executable, "-m", "dnapgen.cli", *argv], cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        # the temporary output exists: the command is under way and writing
        assert _wait_partial(tmp_path, proc, timeout=300), "finished before it could be interrupted"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert "interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def _atomic_with_new_output(tmp_path):
    from dnapgen.export import AtomicPath
    out = tmp_path / "out"
    out.mkdir()
    (out / "data.txt").write_text("old")
    a = AtomicPath(out, is_dir=True, force=True,
                   owned=lambda p: sorted(x.name for x in p.iterdir()) == ["data.txt"])
    (a.tmp / "data.txt").write_text("new")
    return a, out


def test_signal_during_commit_never_loses_the_output(tmp_path, monkeypatch):
    """SIGINT while --force swaps the old output out: held back until the swap is done."""
    import dnapgen.outputs as outputs
    a, out = _atomic_with_new_output(tmp_path)
    real = outputs._rename2

    def rename_with_signal(src, dst, flags):
        os.kill(os.getpid(), signal.SIGINT)  # arrives in the middle of the swap
        return real(src, dst, flags)
    monkeypatch.setattr(outputs, "_rename2", rename_with_signal)
    with pytest.raises(KeyboardInterrupt):
        a.commit()
    monkeypatch.undo()
    assert (out / "data.txt").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_failed_swap_restores_the_old_output(tmp_path, monkeypatch):
    import dnapgen.outputs as outputs
    a, out = _atomic_with_new_output(tmp_path)

    def failing(src, dst, flags):
        raise OSError(errno.EIO, "I/O error", str(src))
    monkeypatch.setattr(outputs, "_rename2", failing)
    with pytest.raises(OSError):
        a.commit()
    a.abort()
    monkeypatch.undo()
    assert (out / "data.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]

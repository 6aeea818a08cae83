"""Hostile sizes, plugins that fake success, interrupts while starting, a damaged --resume
sidecar: exit status 2 (or 128 + signal) and one line, nothing written. All inside tmp_path."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import dnapgen.validate as validate
from dnapgen.generate import Plan
from dnapgen.cli import main
from dnapgen.errors import DnapgenError

DNAPGEN = Path(sys.executable).with_name("dnapgen")


def _line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dnapgen: error:"), err
    return err[0]


@pytest.fixture
def no_simulation(monkeypatch):
    """Refusals from the cheap bounds must not simulate a single trial."""
    def refuse(*a, **k):
        raise AssertionError("a trial was simulated before the size check refused")
    monkeypatch.setattr(Plan, "chunk", refuse)


@pytest.mark.parametrize("argv,needle", [
    (["generate", "--trials", str(10 ** 12), "--out", "o"], "of disk"),
    (["generate", "--trials", str(10 ** 12), "--out", "o.parquet"], "days"),
    (["generate", "--workers", "1000", "--trials", "10", "--out", "o.parquet"], "1001 processes"),
    (["report", "default", "--trials", str(10 ** 12), "--out", "r"], "of memory"),
    (["report", "default", "--fig-trials", str(10 ** 9), "--out", "r"], "--fig-trials"),
    (["subjects", "--n", str(10 ** 9), "--out", "s"], "of memory"),
    (["generate", "--subjects", str(10 ** 9), "--out", "o"], "of memory"),
])
def test_sizes_beyond_the_machine_refused_before_work(tmp_path, capsys, monkeypatch,
                                                      no_simulation, argv, needle):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    line = _line(capsys)
    assert needle in line and "needs" in line, line
    assert list(tmp_path.iterdir()) == []


def test_chunk_beyond_memory_refused_with_estimate(tmp_path, capsys, monkeypatch):
    """A size that only a pilot can judge: 10^5 trials at once need ~20 GB; with 2 GB
    available it is refused, naming --chunk-size, before anything is written."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(validate, "_mem_available", lambda: 2 << 30)
    assert main(["generate", "--trials", str(20_000), "--chunk-size", str(100_000),
                 "--out", "o.parquet"]) == 2
    line = _line(capsys)
    assert "samples each" in line and "--chunk-size" in line, line
    assert list(tmp_path.iterdir()) == []


def test_long_run_needs_the_option(monkeypatch):
    """Memory and disk ample, time beyond 24 h: refused, unless --accept-long-run."""
    monkeypatch.setattr(validate, "_disk_free", lambda path: 10 ** 18)
    monkeypatch.setattr(validate, "_mem_available", lambda: 10 ** 12)
    plan = Plan("default", [(0.5, 0.1)], 10 ** 10, 0)
    with pytest.raises(DnapgenError, match="accept-long-run"):
        validate.check_resources(plan, chunk_trials=2000, what="this run", out_dir=".",
                                 bytes_per_sample=30)
    validate.check_resources(plan, chunk_trials=2000, what="this run", out_dir=".",
                             bytes_per_sample=30, accept_long=True)


def test_estimate_matches_a_real_run(tmp_path):
    """The pilot's samples per trial are those of the full run within 10 % (it is what the
    disk and memory estimates scale)."""
    plan = Plan("default", None, 60, 3)
    spt, sec = validate.pilot(plan, per_task=16)
    real = sum(c.n_samples for c in plan.iter_chunks(200)) / plan.n_trials
    assert abs(spt - real) / real < 0.10, (spt, real)
    assert sec > 0


@pytest.mark.parametrize("task", ["0.5,1e-12", "0.5,1e-6", "1e30,1e-30"])
def test_task_beyond_any_aimed_movement(tmp_path, capsys, task):
    assert main(["generate", "--task", task, "--out", str(tmp_path / "o")]) == 2
    assert "bits" in _line(capsys) or "W" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("sidecar", ["[]", "null", '"text"', "{", '{"format": 3}'])
def test_resume_with_a_damaged_run_json(tmp_path, capsys, monkeypatch, sidecar):
    monkeypatch.chdir(tmp_path)
    part = tmp_path / ".o.parquet.partial"
    part.mkdir()
    (part / "run.json").write_text(sidecar)
    assert main(["generate", "--trials", "2", "--workers", "1", "--resume",
                 "--out", "o.parquet"]) == 2
    assert "not a dnapgen partial run" in _line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".o.parquet.partial"]
    assert (part / "run.json").read_text() == sidecar


def test_force_never_discards_a_partial_run_holding_user_files(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    part = tmp_path / ".o.parquet.partial"
    part.mkdir()
    (part / "mine.txt").write_text("precious\n")
    assert main(["generate", "--trials", "2", "--workers", "1", "--force",
                 "--out", "o.parquet"]) == 2
    _line(capsys)
    assert (part / "mine.txt").read_text() == "precious\n"


BAD_PLUGINS = {
    "exits_at_import": "import sys\nsys.exit(0)\n",
    "prints_at_import": "print('hello')\n",
    "exits_in_hook": ("import sys, dnapgen\n@dnapgen.hookimpl\n"
                      "def dnapgen_register_plants(register):\n    sys.exit(3)\n"),
    "csv": "x = 1\n",  # a file named like a built-in plugin
}


def test_plugins_that_fake_success_are_broken(tmp_path, capsys):
    d = tmp_path / "plugins"
    d.mkdir()
    for name, src in BAD_PLUGINS.items():
        (d / f"{name}.py").write_text(src)
    assert main(["--plugins-dir", str(d), "plugins"]) == 0
    listing = {p["name"]: p for p in json.loads(capsys.readouterr().out)}  # valid JSON
    for name in ("exits_at_import", "prints_at_import", "exits_in_hook", "csv.py"):
        assert listing[name]["status"] == "broken", listing[name]
    assert listing["csv"]["status"] == "ok"  # the built-in one
    out = tmp_path / "run"
    assert main(["--plugins-dir", str(d), "generate", "--trials", "1", "--quiet",
                 "--out", str(out)]) == 0
    assert (out / "manifest.json").is_file()


def test_exporter_calling_sys_exit_is_an_error(tmp_path, capsys):
    d = tmp_path / "plugins"
    d.mkdir()
    (d / "quitter.py").write_text(
        "import sys, dnapgen\n"
        "class W:\n"
        "    def write(self, c): sys.exit(0)\n"
        "    def close(self): pass\n"
        "    def abort(self): pass\n"
        "class E:\n"
        "    def open(self, path, manifest, force=False): return W()\n"
        "@dnapgen.hookimpl\n"
        "def dnapgen_register_exporters(register):\n"
        "    register.exporter('quit', E, suffixes=('.quit',))\n")
    assert main(["--plugins-dir", str(d), "generate", "--trials", "1", "--quiet",
                 "--out", str(tmp_path / "o.quit")]) == 2
    assert "sys.exit(0)" in _line(capsys)


# pandas is not among them: it loads lazily, for some runs only after the output is written,
# so a signal sent when it appears does not fall inside start-up
@pytest.mark.parametrize("sig,lib", [(signal.SIGINT, "numpy"), (signal.SIGTERM, "numpy"),
                                     (signal.SIGINT, "pyarrow")])
def test_interrupt_while_libraries_load(tmp_path, sig, lib):
    """The signal is sent once the process has mapped ``lib`` (its imports are running):
    one line, exit 128 + signal, no traceback, nothing written."""
    # --quiet: under load the run can pass the 2 s after which a progress line shows
    proc = subprocess.Popen([str(DNAPGEN), "generate", "--trials", "2", "--quiet", "--out", "o"],
                            cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    maps = Path(f"/proc/{proc.pid}/maps")
    deadline = time.monotonic() + 60
    while True:
        try:
            if lib in maps.read_text():
                break
        except OSError:
            pass
        try:
            proc.wait(timeout=0.002)
        except subprocess.TimeoutExpired:
            pass
        assert proc.poll() is None, "the command ended before the library loaded"
        assert time.monotonic() < deadline
    proc.send_signal(sig)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 128 + sig, (proc.returncode, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0] and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []

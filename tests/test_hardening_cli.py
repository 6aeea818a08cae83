"""Hardening: hostile options and damaged inputs for every command, in-process.

Each case must end with exit status 0 (and a complete output) or 2 with exactly one
'dnapgen: error:' line; no exception escapes main(), nothing partial is left.
"""

import json

import pytest

from dnapgen.cli import main
from dnapgen.profile import profiles_dir

SHIPPED = json.loads((profiles_dir() / "default.json").read_text())


def _run(argv, capsys):
    code = main(argv)  # any exception here is a crash: the test fails with its traceback
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("dnapgen: error:")]
    assert code in (0, 2), (code, err)
    assert len(lines) == (1 if code == 2 else 0), err
    return code, (lines[0] if lines else "")


def _no_partials(d):
    return [p.name for p in d.rglob("*") if ".partial" in p.name or ".old-" in p.name]


@pytest.mark.parametrize("opt,value,needle", [
    ("--cutoff", "400", "cutoff must be between 0 and 250 Hz"),
    ("--cutoff", "nan", "cutoff must be a finite number"),
    ("--cutoff", "0", "cutoff must be between"),
    ("--cutoff", "-inf", "expected one argument"),  # argparse: looks like an option
    ("--order", "0", "order must be a whole number from 1 to 20"),
    ("--order", "-3", "order must be"),
    ("--order", "200", "order must be"),
    ("--onset-frac", "nan", "onset-frac must be a finite number"),
    ("--onset-frac", "2", "onset-frac must be between 0 and 1"),
    ("--scale", "nan", "scale must be a positive number"),
    ("--scale", "-1", "scale must be a positive number"),
    ("--rules", "fuzzy", "invalid choice"),
    ("--plant-param", "beta=1e308", "too stiff"),  # named before the DNAP turns non-finite
])
def test_fit_hostile_options(tmp_path, capsys, sd3, opt, value, needle):
    """Hostile filter and plant options (--cutoff >= fs/2, 0 or NaN, --order <= 0, ...) are
    one-line errors naming the option, not failures inside scipy."""
    out = tmp_path / "p.json"
    code, line = _run(["fit", str(sd3), opt, value, "--out", str(out)], capsys)
    assert code == 2 and needle in line, line
    assert list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    assert main(["generate", "--task", "0.5,0.1", "--trials", "4", "--seed", "3", "--quiet",
                 "--out", str(d / "good") + "/"]) == 0
    return d / "good"


def _damaged(tmp_path, good_run, how):
    import shutil
    d = tmp_path / f"run_{how}"
    shutil.copytree(good_run, d)
    s, t = d / "samples.csv", d / "trials.csv"
    if how == "truncated":
        b = s.read_bytes()
        s.write_bytes(b[: len(b) // 2])
    elif how == "nan":
        lines = s.read_text().splitlines()
        f = lines[5].split(",")
        f[2] = "nan"
        lines[5] = ",".join(f)
        s.write_text("\n".join(lines) + "\n")
    elif how == "extra_row":
        t.write_text(t.read_text() + "1,2,3\n")
    elif how == "dropped_trial":
        lines = t.read_text().splitlines()
        t.write_text("\n".join(lines[:-1]) + "\n")
    elif how == "no_column":
        lines = t.read_text().splitlines()
        t.write_text("\n".join(",".join(ln.split(",")[:-1]) for ln in lines) + "\n")
    elif how == "bad_manifest":
        (d / "manifest.json").write_text("{")
    elif how == "no_samples":
        s.unlink()
    return d


@pytest.mark.parametrize("how", ["truncated", "nan", "extra_row", "dropped_trial", "no_column",
                                 "bad_manifest", "no_samples"])
def test_report_on_damaged_population(tmp_path, capsys, good_run, how):
    """A damaged population (an extra malformed row in trials.csv, NaN, a missing column or
    file, ...) is a one-line error from report, not a failure inside a metric."""
    run = _damaged(tmp_path, good_run, how)
    out = tmp_path / "rep"
    code, line = _run(["report", str(run), "--out", str(out)], capsys)
    assert code == 2 and str(run) in line, line
    assert not out.exists() and _no_partials(tmp_path) == []


def _profile_file(tmp_path, mutate):
    d = json.loads(json.dumps(SHIPPED))
    mutate(d)
    p = tmp_path / "prof.json"
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize("argv", [
    ["subjects", "--n", "2", "--spread", "nan"],
    ["subjects", "--n", "2", "--spread", "-1"],
    ["subjects", "--n", "2", "--spread", "1e308"],
    ["subjects", "--n", "0"],
    ["subjects", "--n", "2", "--source", "nosuch"],
    ["subjects", "--n", "2", "--from", "PROFILE_NO_KNOTS"],
    ["subjects", "--n", "2", "--from", "PROFILE_BAD_KNOTS"],
    ["pool-knots", "default"],
    ["pool-knots", "default", "PROFILE_NO_KNOTS"],
    ["pool-knots", "default", "PROFILE_BAD_KNOTS"],
    ["generate", "--subjects", "2", "--spread", "inf", "--task", "0.5,0.1", "--trials", "1"],
    ["generate", "--workers", "2", "--task", "0.5,0.1", "--trials", "1"],  # CSV: not partitioned
    ["generate", "--resume", "--task", "0.5,0.1", "--trials", "1"],
    ["generate", "--plant-param", "beta=1e308", "--allow-plant-mismatch", "--trials", "1"],
    ["generate", "--plant-param", "J=inf", "--trials", "1"],
    ["generate", "--rate", "nan", "--trials", "1"],
    ["generate", "--chunk-size", "0", "--trials", "1"],
    ["report", "--out-of-nothing"],
])
def test_hostile_arguments_one_line(tmp_path, capsys, argv):
    no_knots = _profile_file(tmp_path, lambda d: d.pop("knots", None))
    bad_knots = tmp_path / "badknots.json"
    d = json.loads(json.dumps(SHIPPED))
    d["knots"] = {"mean": "x"}
    bad_knots.write_text(json.dumps(d))
    argv = [str(no_knots) if a == "PROFILE_NO_KNOTS" else str(bad_knots)
            if a == "PROFILE_BAD_KNOTS" else a for a in argv]
    out = tmp_path / ("out.json" if argv[0] == "pool-knots" else "out")
    full = argv + (["--out", str(out) + ("/" if argv[0] == "generate" else "")]
                   if argv[0] != "report" else [])
    before = sorted(p.name for p in tmp_path.iterdir())
    code = main(full)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    assert len([ln for ln in err.splitlines() if ln.startswith("dnapgen: error:")]) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


@pytest.mark.parametrize("wrap", ["system", "plugin"])
def test_signal_inside_c_code_is_still_an_interrupt(monkeypatch, capsys, wrap):
    """SIGTERM arriving while numba loads its cache surfaced as a SystemError raised from the
    KeyboardInterrupt (seen in CI-like runs); the CLI still reports an interrupt, exit 143."""
    import signal

    from dnapgen import cli
    from dnapgen.cli import app
    from dnapgen.errors import PluginError

    def run(args, argv):
        try:
            try:
                raise KeyboardInterrupt(signal.SIGTERM)
            except KeyboardInterrupt as ki:
                raise SystemError("returned a result with an exception set") from ki
        except SystemError as se:
            if wrap == "plugin":
                raise PluginError("corrector 'minjerk': reference() raised SystemError") from se
            raise

    monkeypatch.setattr(app, "_run", run)  # the entry point's call of the command
    assert cli.main(["generate", "--trials", "1", "--out", "x/"]) == 128 + signal.SIGTERM
    err = capsys.readouterr().err
    assert "interrupted" in err and "Traceback" not in err and "error" not in err

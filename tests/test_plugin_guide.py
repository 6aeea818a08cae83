"""docs/plugins.md: every hook and Register method is documented with its signature, and
the guide's third-party plugin (plant, corrector, exporter with an option), taken from the
guide alone, passes the conformance kit and works through the CLI."""

import inspect
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dnapgen
from dnapgen import hookspecs
from dnapgen.cli import main
from dnapgen.plugins import Manager, Register

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"


def _blocks(marker):
    text = GUIDE.read_text()
    return re.findall(rf"<!-- test: {re.escape(marker)} -->\s*```python\n(.*?)```", text, re.S)


def _signature(fn):
    """``(a, b=1, *, c=False)`` without annotations and without ``self``."""
    out, star = [], False
    for p in inspect.signature(fn).parameters.values():
        if p.name == "self":
            continue
        if p.kind is p.KEYWORD_ONLY and not star:
            out.append("*")
            star = True
        out.append(p.name if p.default is p.empty else f"{p.name}={p.default!r}")
    return f"({', '.join(out)})"


def test_every_hookspec_is_documented_with_its_signature():
    text = GUIDE.read_text()
    names = Manager.hook_names()
    assert names  # the hookspecs module defines hooks
    for name in names:
        heading = f"### {name}{_signature(getattr(hookspecs, name))}"
        assert heading in text, f"{heading!r} missing from {GUIDE.name}"


def test_every_register_method_is_documented_with_its_signature():
    text = GUIDE.read_text()
    methods = [m for m in vars(Register) if not m.startswith("_")]
    assert set(methods) >= {"plant", "corrector", "source", "reader", "exporter"}
    for m in methods:
        sig = f"register.{m}{_signature(getattr(Register, m))}"
        assert sig in text, f"{sig!r} missing from {GUIDE.name}"


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory):
    (code,) = _blocks("plugin mykit.py")
    d = tmp_path_factory.mktemp("thirdparty")
    (d / "mykit.py").write_text(code)
    return d


def test_guide_example_passes_the_conformance_kit(plugin_dir):
    (code,) = _blocks("run with mykit")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], cwd=plugin_dir, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_guide_plugin_works_through_the_cli(plugin_dir, tmp_path, capsys):
    assert main(["--plugins-dir", str(plugin_dir), "plugins"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["mykit"]["status"] == "ok"
    assert rows["mykit"]["provides"] == {"plant": ["pendulum"], "corrector": ["settle"],
                                         "exporter": ["tsv"]}

    args = ["--plugins-dir", str(plugin_dir), "generate", "--plant", "pendulum",
            "--plant-param", "mgl=0.2", "--allow-plant-mismatch", "--corrector", "settle",
            "--task", "0.5,0.1", "--trials", "3", "--seed", "9", "--quiet"]
    out = tmp_path / "run.tsv"
    with pytest.warns(UserWarning, match="not the profile's"):
        assert main(args + ["--out", str(out), "--exporter-option", "digits=17"]) == 0
    manager = Manager(plugin_dir)
    exporter = manager.get("exporter", "tsv").obj
    trials, samples, manifest = exporter.read(out)
    with pytest.warns(UserWarning, match="not the profile's"):
        pop = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=3, seed=9, plant="pendulum",
                               plant_params={"mgl": 0.2}, corrector="settle",
                               allow_plant_mismatch=True, manager=manager)
    assert manifest["plant"] == {"name": "pendulum", "params": {"J": 0.32, "beta": 0.2, "mgl": 0.2}}
    assert manifest["corrector"]["name"] == "settle"
    for col in ("t", "theta", "omega", "accel", "torque"):
        assert np.array_equal(samples[col].to_numpy(), pop.samples[col].to_numpy()), col
    assert np.array_equal(trials["mt"].to_numpy(), pop.trials["mt"].to_numpy())
    # the corrective phase is the guide's cubic: it ends at rest on its aim point
    last = samples.groupby("trial").tail(1)
    assert np.all(np.abs(last["omega"].to_numpy()) == 0.0)

    # 6 digits: a valid option that changes the bytes (rounded floats)
    coarse = tmp_path / "coarse.tsv"
    with pytest.warns(UserWarning):
        assert main(args + ["--out", str(coarse), "--exporter-option", "digits=6"]) == 0
    _, s6, _ = exporter.read(coarse)
    assert np.allclose(s6["theta"], samples["theta"], rtol=1e-5, atol=0)
    assert not np.array_equal(s6["theta"].to_numpy(), samples["theta"].to_numpy())

    for bad, needle in (("digits=40", "option digits='40' is out of range"),
                        ("digits=many", "option digits='many' is not a int"),
                        ("colour=red", "has no option colour; valid options: digits")):
        capsys.readouterr()
        with pytest.warns(UserWarning):
            code = main(args + ["--out", str(tmp_path / "bad.tsv"), "--exporter-option", bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and needle in err[0], err
        assert not (tmp_path / "bad.tsv").exists()

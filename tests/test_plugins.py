"""Plugin framework and the custom-plant use case (installed package and plugins directory)."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import dnapgen
from dnapgen.errors import PluginError
from dnapgen.plugins import Manager

GRAVITY_PLANT = (Path(__file__).with_name("plants.py").read_text() + textwrap.dedent("""

    import dnapgen


    @dnapgen.hookimpl
    def dnapgen_register_plants(register):
        register.plant("gravity", lambda **params: Gravity(**{"mgl": 0.5, **params}))
"""))


def _install_fake_dist(tmp_path):
    """What `pip install` leaves behind: the package plus a dist-info with entry points."""
    site = tmp_path / "site"
    (site / "gravity_plant").mkdir(parents=True)
    (site / "gravity_plant" / "__init__.py").write_text(GRAVITY_PLANT)
    di = site / "gravity_plant-0.1.dist-info"
    di.mkdir()
    (di / "METADATA").write_text("Metadata-Version: 2.1\nName: gravity-plant\nVersion: 0.1\n")
    (di / "entry_points.txt").write_text("[dnapgen]\ngravity = gravity_plant\n")
    return site


def test_builtins_come_through_entry_points():
    m = Manager()
    desc = {d["name"]: d for d in m.describe()}
    assert desc["rotary"]["origin"].startswith("entry point")
    assert "rotary" in desc["rotary"]["provides"]["plant"]
    assert "dnapgen_register_plants" in desc["rotary"]["hooks"]
    assert desc["rotary"]["version"] == dnapgen.__version__


@pytest.fixture(scope="module")
def gravity_fit(tmp_path_factory, sd3_third):
    """(manager with the gravity plant from a plugins directory, the profile fitted through
    it): one fit for the tests below (a fit through a generic plant's numpy path takes
    about a minute)."""
    d = tmp_path_factory.mktemp("gravity") / "plugins"
    d.mkdir()
    (d / "gravity.py").write_text(GRAVITY_PLANT)
    m = Manager(d)
    prof = dnapgen.fit_profile([sd3_third], plant="gravity", scale=0.0025, unit="rad", name="grav",
                               manager=m, progress=False)
    return m, prof


def test_custom_plant_from_plugins_dir_fit_and_generate(gravity_fit):
    m, prof = gravity_fit
    assert "gravity" in m.components["plant"]
    assert prof.plant["name"] == "gravity" and prof.plant["linear"] is False
    pop = dnapgen.generate(prof, tasks=[(0.5, 0.1), (1.0, 0.05)], trials=20, seed=1, manager=m)
    s = pop.samples
    p = prof.plant["params"]
    resid = p["J"] * s.accel + p["beta"] * s.omega + p["mgl"] * np.sin(s.theta) - s.torque
    assert np.max(np.abs(resid)) <= 1e-6 * np.max(np.abs(s.torque))
    assert pop.trials.hit.mean() >= 0.8
    # the DNAP is plant-specific: generating the gravity profile with the rotary plant is refused
    with pytest.raises(dnapgen.DnapgenError, match="allow_plant_mismatch=True"):
        dnapgen.generate(prof, tasks=[(0.5, 0.1)], trials=2, seed=1, plant="rotary", manager=m)


def test_custom_plant_installed_package_via_cli(tmp_path, gravity_fit):
    """An installed package's plant is found through its entry point and generates through
    the CLI. The profile is the one fitted through the same plant from a plugins directory
    (``dnapgen fit --plant`` with a plugin's plant is covered in test_stories)."""
    site = _install_fake_dist(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(site)}
    env.pop("DNAPGEN_PLUGINS_DIR", None)
    out = subprocess.run([sys.executable, "-m", "dnapgen.cli", "plugins"], env=env,
                         capture_output=True, text=True, check=True)
    desc = {d["name"]: d for d in json.loads(out.stdout)}
    assert desc["gravity"]["provides"] == {"plant": ["gravity"]}
    assert desc["gravity"]["version"] == "0.1"
    prof = tmp_path / "grav.json"
    prof.write_text(json.dumps(gravity_fit[1].to_dict()))
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "dnapgen.cli", "generate", "--profile", str(prof),
                        "--task", "0.5,0.1", "--trials", "5", "--out", str(run) + "/", "--quiet"],
                       env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    man = json.loads((run / "manifest.json").read_text())
    assert man["plant"]["name"] == "gravity"


def _plugin_file(tmp_path, name, body):
    d = tmp_path / "pd"
    d.mkdir(exist_ok=True)
    (d / f"{name}.py").write_text(textwrap.dedent(body))
    return d


def test_misspelled_hook_is_a_load_time_error_naming_the_plugin(tmp_path):
    d = _plugin_file(tmp_path, "typo", """
        import dnapgen
        @dnapgen.hookimpl
        def dnapgen_register_plantz(register):
            pass
    """)
    with pytest.raises(PluginError, match="typo"):
        Manager(d)
    lenient = Manager(d, strict=False)
    desc = {x["name"]: x for x in lenient.describe()}
    assert desc["typo"]["status"] == "broken" and desc["rotary"]["status"] == "ok"


def test_duplicate_component_is_an_error_naming_both(tmp_path):
    d = _plugin_file(tmp_path, "dup", """
        import dnapgen
        @dnapgen.hookimpl
        def dnapgen_register_plants(register):
            register.plant("rotary", object)
    """)
    with pytest.raises(PluginError, match=r"dup.*rotary.*already registered by plugin 'rotary'"):
        Manager(d)


def test_broken_import_is_skipped_and_marked(tmp_path):
    d = _plugin_file(tmp_path, "broken", "raise ImportError('missing dependency foo')\n")
    with pytest.warns(UserWarning, match="broken"):
        m = Manager(d)
    desc = {x["name"]: x for x in m.describe()}
    assert desc["broken"]["status"] == "broken" and "foo" in desc["broken"]["error"]
    assert "rotary" in m.components["plant"]


def test_allow_list_restricts_loading(monkeypatch):
    monkeypatch.setenv("DNAPGEN_LOAD_PLUGINS", "rotary,csv")
    m = Manager()
    assert set(m.infos) == {"rotary", "csv"}
    with pytest.raises(PluginError, match="unknown corrector 'minjerk'"):
        m.get("corrector", "minjerk")


def test_env_plugins_dir(monkeypatch, tmp_path):
    d = tmp_path / "pd2"
    d.mkdir()
    (d / "gravity.py").write_text(GRAVITY_PLANT)
    monkeypatch.setenv("DNAPGEN_PLUGINS_DIR", str(d))
    m = Manager()
    assert "gravity" in m.components["plant"]


def test_every_hook_is_documented_and_used():
    from dnapgen import hookspecs
    for name in Manager.hook_names():
        doc = getattr(hookspecs, name).__doc__
        assert doc and ":param register:" in doc
    m = Manager()
    provided = {k for k, v in m.components.items() if v}
    assert provided == {"plant", "source", "reader", "corrector", "exporter"}

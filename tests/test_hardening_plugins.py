"""Hardening: broken plugins are named, the rest of dnapgen keeps working.

Each case is a plugin file in a --plugins-dir: import failure, a hook that raises, and
components that return the wrong type (a plant without forward/inverse, an exporter
without open, a writer that fails midway, a reader that returns garbage, ...). The CLI
answers with exit 2 and one line naming the plugin; `dnapgen plugins` lists the healthy
plugins and marks the broken one; no output (or temporary) is left behind.
"""

import json
import textwrap

import pytest

from dnapgen.cli import main

HEAD = "import numpy as np\nimport dnapgen\n"

PLUGINS = {
    "imp_fail": "import no_such_module_xyz\n",
    "syntax_err": "def broken(:\n",
    "hook_raises": """
        @dnapgen.hookimpl
        def dnapgen_register_plants(register):
            raise RuntimeError("plant table unavailable")
    """,
    "misspelled": """
        @dnapgen.hookimpl
        def dnapgen_register_plant(register):
            pass
    """,
    "no_forward": """
        class Half:
            name = "half"
            def params(self):
                return {}
        @dnapgen.hookimpl
        def dnapgen_register_plants(register):
            register.plant("half", Half)
    """,
    "bad_shape": """
        class Scalar:
            name = "scalar"
            linear = False
            def forward(self, th, om, tau):
                return 0.0
            def inverse(self, th, om, acc):
                return np.zeros_like(acc)
            def params(self):
                return {}
        @dnapgen.hookimpl
        def dnapgen_register_plants(register):
            register.plant("scalar", Scalar)
    """,
    "factory_raises": """
        def factory(**kw):
            raise RuntimeError("licence server unreachable")
        @dnapgen.hookimpl
        def dnapgen_register_plants(register):
            register.plant("licensed", factory)
    """,
    "no_open": """
        class NoOpen:
            name = "noopen"
        @dnapgen.hookimpl
        def dnapgen_register_exporters(register):
            register.exporter("noopen", NoOpen, suffixes=(".noopen",))
    """,
    "bad_writer": """
        class W:
            def write(self, chunk):
                pass
        class E:
            def open(self, path, manifest, force=False):
                return W()
        @dnapgen.hookimpl
        def dnapgen_register_exporters(register):
            register.exporter("halfwriter", E, suffixes=(".half",))
    """,
    "fails_midway": """
        from pathlib import Path
        from dnapgen.export import AtomicPath
        class W:
            def __init__(self, path, force):
                self.atomic = AtomicPath(path, is_dir=False, force=force)
                self.f = open(self.atomic.tmp, "w")
                self.n = 0
            def write(self, chunk):
                self.n += 1
                self.f.write("x" * 1000)
                if self.n == 2:
                    raise ValueError("encoder lost its state")
            def close(self):
                self.f.close()
                self.atomic.commit()
            def abort(self):
                self.f.close()
                self.atomic.abort()
        class E:
            def open(self, path, manifest, force=False):
                return W(path, force)
        @dnapgen.hookimpl
        def dnapgen_register_exporters(register):
            register.exporter("flaky", E, suffixes=(".flaky",))
    """,
    "bad_reader": """
        @dnapgen.hookimpl
        def dnapgen_register_readers(register):
            register.reader("garbage", lambda path: [{"t": [0, 1]}], suffixes=(".garbage",))
            register.reader("crashy", lambda path: 1 / 0, suffixes=(".crashy",))
    """,
    "bad_corrector": """
        class C:
            name = "lazy"
            def settings(self):
                return {}
        @dnapgen.hookimpl
        def dnapgen_register_correctors(register):
            register.corrector("lazy", C)
    """,
    "runtime_raises": """
        class Brittle:
            name = "brittle"
            linear = False
            def forward(self, th, om, tau):
                if np.max(th) > 0.7:
                    raise FloatingPointError("joint limit exceeded")
                return (tau - 0.2 * om) / 0.32
            def inverse(self, th, om, acc):
                return 0.32 * acc + 0.2 * om
            def params(self):
                return {}
        from dnapgen_minjerk import MinJerk
        class Grumpy(MinJerk):
            def reference(self, plan, trial, t):
                raise KeyError("no reference today")
        class Sulky(MinJerk):
            def rest(self, plan):
                raise ValueError("will not rest")
        @dnapgen.hookimpl
        def dnapgen_register_plants(register):
            register.plant("brittle", Brittle)
        @dnapgen.hookimpl
        def dnapgen_register_correctors(register):
            register.corrector("grumpy", Grumpy)
            register.corrector("sulky", Sulky)
    """,
    "dup_name": """
        class P:
            pass
        @dnapgen.hookimpl
        def dnapgen_register_plants(register):
            register.plant("rotary", P)
    """,
}


def _dir(tmp_path, *names):
    d = tmp_path / "plugins_here"
    d.mkdir(exist_ok=True)
    for n in names:
        # unique module names per test: the loader caches modules by file stem
        (d / f"{n}_{tmp_path.name[-12:].replace('-', '_')}.py").write_text(
            HEAD + textwrap.dedent(PLUGINS[n]))
    return d


def _err_line(capsys):
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("dnapgen: error:")]
    assert len(lines) == 1, err
    return lines[0]


def _gen(d, tmp_path, *extra, out="run/"):
    return main(["--plugins-dir", str(d), "generate", "--task", "0.5,0.1", "--trials", "2",
                 "--quiet", "--out", str(tmp_path / out), *extra])


def test_plugins_command_lists_healthy_and_marks_broken(tmp_path, capsys):
    d = _dir(tmp_path, "imp_fail", "syntax_err", "hook_raises", "misspelled", "no_forward")
    assert main(["--plugins-dir", str(d), "plugins"]) == 0
    cap = capsys.readouterr()
    def key(name):
        return next((n for n in PLUGINS if name.startswith(n + "_")), name)
    rows = {key(r["name"]): r for r in json.loads(cap.out)}
    for healthy in ("rotary", "csv", "minjerk", "recorded"):
        assert rows[healthy]["status"] == "ok"
    for broken, needle in (("imp_fail", "import failed: ModuleNotFoundError"),
                           ("syntax_err", "import failed: SyntaxError"),
                           ("hook_raises", "plant table unavailable"),
                           ("misspelled", "unknown hook 'dnapgen_register_plant'")):
        assert rows[broken]["status"] == "broken" and needle in rows[broken]["error"], rows[broken]
    assert rows["no_forward"]["status"] == "ok"  # its defect shows only when it is used
    assert "Traceback" not in cap.err


def test_generate_keeps_working_next_to_broken_plugins(tmp_path, capsys):
    d = _dir(tmp_path, "imp_fail", "hook_raises")
    with pytest.warns(UserWarning, match="is broken and was skipped") as rec:
        assert _gen(d, tmp_path) == 0
    msgs = [str(w.message) for w in rec if "is broken" in str(w.message)]
    assert any("'imp_fail_" in m and "import failed" in m for m in msgs)
    assert any("'hook_raises_" in m and "plant table unavailable" in m for m in msgs)
    assert "Traceback" not in capsys.readouterr().err
    assert (tmp_path / "run" / "samples.csv").exists()


def test_misspelled_hook_is_a_named_load_error(tmp_path, capsys):
    d = _dir(tmp_path, "misspelled")
    assert _gen(d, tmp_path) == 2
    assert "dnapgen_register_plant" in _err_line(capsys)
    assert not (tmp_path / "run").exists()


def test_duplicate_component_is_a_named_load_error(tmp_path, capsys):
    d = _dir(tmp_path, "dup_name")
    assert _gen(d, tmp_path) == 2
    line = _err_line(capsys)
    assert "dup_name" in line and "'rotary'" in line and "already registered" in line


@pytest.mark.parametrize("plugin,plant,needle", [
    ("no_forward", "half", "lacks forward, inverse"),
    ("bad_shape", "scalar", "forward() must return a finite array"),
    ("factory_raises", "licensed", "licence server unreachable"),
])
def test_bad_plants_are_named(tmp_path, capsys, plugin, plant, needle):
    d = _dir(tmp_path, plugin)
    assert _gen(d, tmp_path, "--plant", plant, "--allow-plant-mismatch") == 2
    line = _err_line(capsys)
    assert plugin in line and f"plant {plant!r}" in line and needle in line, line
    assert list(tmp_path.iterdir()) == [d]


def test_bad_corrector_is_named(tmp_path, capsys):
    d = _dir(tmp_path, "bad_corrector")
    assert _gen(d, tmp_path, "--corrector", "lazy") == 2
    line = _err_line(capsys)
    assert "bad_corrector" in line and "lacks plan, end_time, reference" in line


@pytest.mark.parametrize("plugin,fmt,needle", [
    ("no_open", "noopen", "has no open"),
    ("bad_writer", "halfwriter", "lacks close, abort"),
    ("fails_midway", "flaky", "encoder lost its state"),
])
def test_bad_exporters_are_named_and_leave_nothing(tmp_path, capsys, plugin, fmt, needle):
    d = _dir(tmp_path, plugin)
    code = _gen(d, tmp_path, "--format", fmt, "--chunk-size", "1", out="run.out")
    assert code == 2
    line = _err_line(capsys)
    assert plugin in line and f"exporter {fmt!r}" in line and needle in line, line
    assert list(tmp_path.iterdir()) == [d]  # no final output, no temporary


@pytest.mark.parametrize("suffix,needle", [
    (".garbage", "must return a list of dnapgen.recording.RecordedTrial"),
    (".crashy", "ZeroDivisionError"),
])
def test_bad_readers_are_named(tmp_path, capsys, suffix, needle):
    d = _dir(tmp_path, "bad_reader")
    rec = tmp_path / f"rec{suffix}"
    rec.write_text("anything")
    assert main(["--plugins-dir", str(d), "fit", str(rec), "--out", str(tmp_path / "p.json")]) == 2
    line = _err_line(capsys)
    assert "bad_reader" in line and str(rec) in line and needle in line, line
    assert not (tmp_path / "p.json").exists()


def test_missing_plugins_dir_is_one_line(tmp_path, capsys):
    assert main(["--plugins-dir", str(tmp_path / "nope"), "plugins"]) == 2
    assert "does not exist" in _err_line(capsys)


@pytest.mark.parametrize("extra,needle", [
    (["--plant", "brittle", "--allow-plant-mismatch"],
     "plant 'brittle' of plugin 'runtime_raises_"),
    (["--corrector", "grumpy"], "corrector 'grumpy' of plugin 'runtime_raises_"),
    (["--corrector", "sulky"], "corrector 'sulky' of plugin 'runtime_raises_"),
])
def test_component_raising_while_running_is_named(tmp_path, capsys, extra, needle):
    """A method that raises midway (inside the engine) is a PluginError naming it."""
    d = _dir(tmp_path, "runtime_raises")
    code = main(["--plugins-dir", str(d), "generate", "--task", "1.0,0.1", "--trials", "2",
                 "--quiet", "--out", str(tmp_path / "run") + "/", *extra])
    assert code == 2
    line = _err_line(capsys)
    assert needle in line and any(m in line for m in ("joint limit exceeded", "no reference today",
                                                        "rest() raised ValueError: will not rest")), line
    assert list(tmp_path.iterdir()) == [d]

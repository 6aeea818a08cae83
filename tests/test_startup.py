"""Start-up stays light: importing dnapgen or its CLI, and running ``--help``, ``profiles``
and ``plugins``, import none of scipy, pandas, numba and pyarrow (each costs 0.1-0.9 s).
Timing itself is measured by benchmarks/bench_startup.py, not here."""

import subprocess
import sys

import pytest

HEAVY = ("scipy", "pandas", "numba", "pyarrow")

PROBE = """
import sys, io, contextlib
{body}
print(",".join(m for m in {heavy!r} if m in sys.modules))
"""


def _heavy_after(body):
    code = PROBE.format(body=body, heavy=HEAVY)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""


@pytest.mark.parametrize("body", [
    "import dnapgen",
    "import dnapgen.cli",
    "import dnapgen, dnapgen.interfaces, dnapgen.components, dnapgen.plugins",
])
def test_imports_are_light(body):
    assert _heavy_after(body) == ""


@pytest.mark.parametrize("args", [["--help"], ["profiles"], ["plugins"], ["--version"]])
def test_light_commands_import_no_heavy_library(args):
    body = ("from dnapgen.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            f"    code = main({args!r})\n"
            "assert code == 0, code\n")
    assert _heavy_after(body) == ""


def test_the_probe_sees_a_heavy_import():
    # the check is not vacuous: using a lazily imported part does import the library
    assert "pandas" in _heavy_after("import dnapgen\ndnapgen.Population.from_chunks([], {})")

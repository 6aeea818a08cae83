"""The package layout: every short import name gives the module in its folder, each module is
described in docs/architecture.md, the RK4 step and the sample-buffer growth of the engine
exist once, and no module grows past about 600 lines without the architecture doc saying why."""

import importlib
import re
from pathlib import Path

import pytest

import dnapgen
from dnapgen._moved import MOVED

CORE = Path(dnapgen.__file__).parent
DOC = (CORE.parent / "docs" / "architecture.md").read_text()


@pytest.mark.parametrize("name", sorted(MOVED))
def test_short_name_is_the_module_in_its_folder(name):
    short = importlib.import_module(f"dnapgen.{name}")
    real = importlib.import_module(f"dnapgen.{MOVED[name]}")
    assert short is real
    assert real.__name__ == real.__spec__.name == f"dnapgen.{MOVED[name]}"
    assert not (CORE / f"{name}.py").exists()  # no second copy under the short name


def test_every_module_is_described_in_its_folder_section():
    sections = dict(re.findall(r"^## `(\w+)/`[^\n]*\n(.*?)(?=^## |\Z)", DOC, re.S | re.M))
    top = re.search(r"^## Top level[^\n]*\n(.*?)(?=^## )", DOC, re.S | re.M).group(1)
    missing = []
    for path in sorted(CORE.rglob("*.py")):
        rel = path.relative_to(CORE)
        if rel.parts[0] == "examples" or (path.name == "__init__.py" and len(rel.parts) == 2):
            continue  # a folder's __init__ is the folder, which has its section
        text = top if len(rel.parts) == 1 else sections.get(rel.parts[0])
        if text is None or f"`{path.name}`" not in text and f"{path.name}`" not in text:
            missing.append(str(rel))
    assert not missing, f"docs/architecture.md does not describe: {missing}"


def test_long_modules_have_their_reason_in_the_doc():
    reasons = re.search(r"^## Files over about 600 lines\n(.*?)(?=^## )", DOC, re.S | re.M).group(1)
    long = [p.relative_to(CORE).as_posix() for p in CORE.rglob("*.py")
            if len(p.read_text().splitlines()) > 600]
    unexplained = [rel for rel in long if f"`{rel}`" not in reasons]
    assert not unexplained, f"over 600 lines without a reason in docs/architecture.md: {unexplained}"


def test_rk4_step_and_buffer_growth_exist_once():
    """The classical RK4 combination ``k1 + 2 k2 + 2 k3 + k4`` of the time-domain step is
    written once (kernels.rk4_step; the zeta-grid kernel sums its own system's stages in
    another order), and the buffer growth once (kernels.push_sample)."""
    src = {p.name: p.read_text() for p in (CORE / "engine").glob("*.py")}
    combo = re.compile(r"k1(\w?)\s*\+\s*2(\.0)?\s*\*\s*k2\1\s*\+\s*2(\.0)?\s*\*\s*k3\1\s*\+\s*k4\1")
    hits = {name: len(combo.findall(s)) for name, s in src.items() if combo.search(s)}
    assert hits == {"kernels.py": 2}  # theta and omega of the one step
    step = src["kernels.py"]
    body = step[step.index("def rk4_step("):step.index("def accel_linear(")]
    assert len(combo.findall(body)) == 2
    growth = {name: s.count("cap // 2") for name, s in src.items() if "cap // 2" in s}
    assert growth == {"kernels.py": 1}
    # the paths take the shared step
    assert "rk4_step(" in src["timedomain.py"] and "rk4_step(" in src["feedback.py"]
    tlin = step[step.index("def k_tlin("):]
    assert tlin.count("rk4_step(accel_linear") == 2  # the step and the refined crossing step

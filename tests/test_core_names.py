"""The core (dnapgen/) never names a built-in plugin, one of its components or one of their
settings: built-ins are plugins like any other, reached through the registry and the
contracts. The names are collected from the installed plugins (entry points of the group
``dnapgen``), not written here, so a new built-in is covered without editing this test."""

import ast
import re
from importlib import metadata
from pathlib import Path

import pytest

import dnapgen
from dnapgen.interfaces import SOURCE_KEYWORDS
from dnapgen.plugins import Manager

CORE = Path(dnapgen.__file__).parent

# (file, string or identifier) pairs that coincide with a built-in's name but mean
# something else
COINCIDENCES = {
    **{(f, "recorded"): "the report's label of recorded trials, not the source"
       for f in ("report.py", "figures.py", "markdown.py", "traces.py")},
    ("pipeline.py", "stall_share"): "the fit's own expected share of stalled trials",
    ("motion.py", "recorded"): "the label of recorded trials beside generated ones",
    ("report2d.py", "recorded"): "the label of recorded trials beside generated ones",
    ("multidof.py", "arm"): "the manifest block that describes the articulated body",
    ("point.py", "arm"): "the manifest block that describes the articulated body",
    ("multidof.py", "bvh"): "the manifest block of the BVH take's options",
    **{(f, v): "a local variable (ratio, correlation, moment), not the link parameter"
       for f in ("pipeline.py", "recipes.py", "metrics.py", "figures.py", "markdown.py",
                 "traces.py", "knots.py", "lateral.py") for v in ("r1", "r2", "m1", "m2")},
}

# Namings the core still has, each with the seam that removes it. The test fails on any
# naming not listed here, and on a listed one that no longer occurs (then delete the entry).
KNOWN: dict = {}


def _builtin_names():
    eps = [ep for ep in metadata.entry_points(group="dnapgen")]
    modules = {ep.value.split(":")[0].split(".")[0] for ep in eps}
    m = Manager()
    components = {name for table in m.components.values() for name in table}
    components |= {ep.name for ep in eps}
    keys = set()
    for comp in m.components["plant"].values():
        keys |= set(comp.obj().params())
    for comp in m.components["corrector"].values():
        keys |= set(comp.obj().settings())
    for comp in m.components["exporter"].values():
        keys |= set(comp.options)
    for comp in m.components["source"].values():
        keys |= set(getattr(comp.obj, "options", {}))
    keys -= set(SOURCE_KEYWORDS)
    return modules, components, keys


MODULES, COMPONENTS, KEYS = _builtin_names()


def _docstrings(tree):
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                ids.add(id(body[0].value))
    return ids


def _findings(path: Path, root: Path = CORE.parent):
    tree = ast.parse(path.read_text(), str(path))
    docs = _docstrings(tree)
    # a module imported under a name that happens to be a setting (scipy's ``stats``)
    imported = {a.asname or a.name.split(".")[0] for n in ast.walk(tree)
                if isinstance(n, (ast.Import, ast.ImportFrom)) for a in n.names}
    module_re = re.compile(r"\b(" + "|".join(map(re.escape, sorted(MODULES))) + r")\b")
    out = []
    for node in ast.walk(tree):
        where = f"{path.relative_to(root)}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Import):
            out += [f"{where} imports {a.name}" for a in node.names
                    if a.name.split(".")[0] in MODULES]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.split(".")[0] in MODULES:
                out.append(f"{where} imports from {node.module}")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
            v = node.value
            if (path.name, v.strip()) in COINCIDENCES:
                continue
            if v.strip() in COMPONENTS or v.strip() in KEYS:
                out.append(f"{where} names {v.strip()!r}")
            elif module_re.search(v):
                out.append(f"{where} names module {module_re.search(v).group(1)!r} in {v!r}")
        elif isinstance(node, ast.Name) and node.id in KEYS and node.id not in imported \
                and (path.name, node.id) not in COINCIDENCES:
            out.append(f"{where} uses the setting name {node.id!r}")
        elif isinstance(node, ast.Attribute) and node.attr in KEYS:
            out.append(f"{where} uses the setting name {node.attr!r}")
        elif isinstance(node, ast.keyword) and node.arg in KEYS:
            out.append(f"{where} passes the setting {node.arg!r}")
        elif isinstance(node, ast.arg) and node.arg in KEYS \
                and (path.name, node.arg) not in COINCIDENCES:
            out.append(f"{where} has a parameter named after the setting {node.arg!r}")
    return out


def test_names_were_collected():
    # the collection itself works: the built-ins are installed and have settings
    assert len(MODULES) >= 5 and len(COMPONENTS) >= 5 and len(KEYS) >= 5


def test_core_never_names_a_builtin():
    found = [f for path in sorted(CORE.rglob("*.py")) for f in _findings(path)]
    keyed = {(f.split(":")[0], f.split(" ", 1)[1]) for f in found}
    new = [f for f in found if (f.split(":")[0], f.split(" ", 1)[1]) not in KNOWN]
    assert not new, "the core names built-in plugins:\n" + "\n".join(new)
    gone = sorted(k for k in KNOWN if k not in keyed)
    assert not gone, f"no longer named, delete from KNOWN: {gone}"


@pytest.mark.parametrize("snippet,needle", [
    ("import dnapgen_{m}\n", "imports"),
    ("from dnapgen_{m}.x import y\n", "imports from"),
    ("name = '{c}'\n", "names"),
    ("def f(x):\n    return x['{k}']\n", "names"),
    ("def f({k}=1):\n    return {k}\n", "setting"),
    ("def f(p):\n    return p.{k}\n", "setting name"),
    ("msg = 'install dnapgen_{m} first'\n", "module"),
])
def test_the_check_sees_each_kind_of_naming(tmp_path, snippet, needle):
    m = sorted(MODULES)[0].removeprefix("dnapgen_")
    c, k = sorted(COMPONENTS)[0], sorted(KEYS)[0]
    d = tmp_path / "dnapgen"
    d.mkdir()
    f = d / "probe.py"
    f.write_text('"""A module docstring may name ' + c + '."""\n' + snippet.format(m=m, c=c, k=k))
    found = _findings(f, tmp_path)
    assert found and needle in found[0], found
    f.write_text('"""Only the docstring names ' + c + '."""\nx = 1\n')
    assert _findings(f, tmp_path) == []

"""The contract module itself: option declarations and their checks, registry defaults, and
the one contract check the core applies to every component."""

import types

import pytest

import dnapgen
from dnapgen.errors import DnapgenError, PluginError
from dnapgen.interfaces import (Option, check_component, check_options_spec, optional,
                                resolve_options)
from dnapgen.plugins import Manager

SPEC = {
    "level": Option(int, 3, "compression level", low=1, high=9),
    "codec": Option(str, "zstd", "codec", choices=("zstd", "lz4")),
    "ratio": Option(float, 0.5, "a fraction", low=0.0, high=1.0),
    "fast": Option(bool, False, "a switch"),
    "label": Option(str, "Run A", "free text keeps its case"),
}


def test_options_convert_strings_and_values():
    got = resolve_options(SPEC, {"level": "7", "codec": " LZ4 ", "ratio": "0.25", "fast": "yes",
                                 "label": "Trial B"}, "exporter 'x'")
    assert got == {"level": 7, "codec": "lz4", "ratio": 0.25, "fast": True, "label": "Trial B"}
    assert resolve_options(SPEC, None, "x") == {"level": 3, "codec": "zstd", "ratio": 0.5,
                                                "fast": False, "label": "Run A"}
    assert resolve_options(SPEC, {"level": 9.0, "fast": 0}, "x")["level"] == 9


@pytest.mark.parametrize("given,needle", [
    ({"level": "10"}, "option level='10' is out of range; give level=int in 1..9"),
    ({"level": "2.5"}, "option level='2.5' is not a int"),
    ({"level": True}, "option level=True is not a int"),
    ({"codec": "gzip"}, "option codec='gzip' is not one of zstd, lz4"),
    ({"ratio": "nan"}, "option ratio='nan' is out of range"),
    ({"fast": "maybe"}, "option fast='maybe' is not a bool"),
    ({"speed": "1"}, "exporter 'x' has no option speed; valid options: level (int in 1..9), "
                     "codec (zstd|lz4)"),
])
def test_bad_options_are_one_line_errors(given, needle):
    with pytest.raises(DnapgenError) as e:
        resolve_options(SPEC, given, "exporter 'x'")
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_declarations_are_checked():
    assert check_options_spec({"n": (int, 2, "doc")}, "p")["n"] == Option(int, 2, "doc")
    with pytest.raises(PluginError, match="the default of option 'n' fails its own check"):
        check_options_spec({"n": Option(int, 0, "doc", low=1)}, "p")
    with pytest.raises(PluginError, match="not a Python identifier"):
        check_options_spec({"bad-name": Option(int, 1, "doc")}, "p")
    with pytest.raises(PluginError, match="must be a dnapgen.interfaces.Option"):
        check_options_spec({"n": 3}, "p")


def _plugin(**hooks):
    mod = types.ModuleType("inline")
    for name, fn in hooks.items():
        setattr(mod, name, dnapgen.hookimpl(fn))
    return mod


class _P:
    name = "p"
    def forward(self, th, om, tau): return tau
    def inverse(self, th, om, acc): return acc
    def params(self): return {}


def test_registry_defaults():
    m = Manager(entry_points=False, extra=[("a", _plugin(dnapgen_register_plants=lambda register: (
        register.plant("one", _P), register.plant("two", _P, default=True))))])
    assert m.default("plant").name == "two"
    single = Manager(entry_points=False, extra=[("a", _plugin(
        dnapgen_register_plants=lambda register: register.plant("only", _P)))])
    assert single.default("plant").name == "only"
    none = Manager(entry_points=False, extra=[("a", _plugin(dnapgen_register_plants=lambda register: (
        register.plant("one", _P), register.plant("two", _P))))])
    with pytest.raises(PluginError, match="no default plant.*available: one, two"):
        none.default("plant")
    with pytest.raises(PluginError, match="already marked plant 'one'"):
        Manager(entry_points=False, extra=[
            ("a", _plugin(dnapgen_register_plants=lambda register: register.plant("one", _P, default=True))),
            ("b", _plugin(dnapgen_register_plants=lambda register: register.plant("two", _P, default=True)))])
    builtins = Manager()
    assert {k: builtins.default(k).name for k in ("plant", "corrector", "source")} == \
        {"plant": "rotary", "corrector": "submove", "source": "spline8"}


def test_check_component_names_what_is_missing_and_guards_calls():
    class Half:
        name = "half"
        def params(self): return {}

    with pytest.raises(PluginError, match=r"plant 'half' of plugin 'x': its factory returned "
                                          r"'Half', which lacks forward, inverse \(a plant needs"):
        check_component("plant", Half(), "plant 'half' of plugin 'x'")

    class Loud(_P):
        def forward(self, th, om, tau):
            raise ZeroDivisionError("no")

    g = check_component("plant", Loud(), "plant 'loud' of plugin 'x'")
    with pytest.raises(PluginError, match=r"plant 'loud' of plugin 'x': forward\(\) raised "
                                          "ZeroDivisionError: no"):
        g.forward(1.0, 1.0, 1.0)
    assert g.linear is False and g.dof == 1  # the contract's defaults
    assert optional(g, "energy") is None and optional(g, "params") is not None
    with pytest.raises(PluginError, match="dof = 2"):
        check_component("plant", type("Two", (_P,), {"dof": 2})(), "plant 'two'")

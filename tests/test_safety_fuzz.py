"""Hostile input finds no traceback: argument strings and profile JSON (depth, number sizes,
encodings, duplicate keys, misspelled nested fields) are answered with exit status 0 or 2
and, for 2, one 'dnapgen: error:' line. Everything runs inside a temporary directory."""

from __future__ import annotations

import copy
import itertools
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dnapgen
from dnapgen.cli import main

HOSTILE = ["1e30", "1e12", "-1", "0", "nan", "inf", "-inf", "1e-12", "9" * 60, "", " ", "é",
           "0x10", "1_000", "2", "1", "0.5,1e-12", "0.5,0.1", "1e30,0.1", "0.5", ",", "a,b",
           "100000", "1000000000", "--force", "-", "..", ".", "~", "p.json", "deep.json"]
OPTIONS = {
    "generate": ["--trials", "--seed", "--rate", "--chunk-size", "--task", "--plant",
                 "--plant-param", "--corrector", "--format", "--subjects", "--spread",
                 "--profile", "--source", "--workers"],
    "subjects": ["--n", "--seed", "--first", "--spread", "--stats", "--source", "--from"],
    "report": ["--trials", "--fig-trials", "--seed", "--rate", "--task", "--scale",
               "--format", "--reader"],
    "pool-knots": [],
    "fit": ["--scale", "--cutoff", "--order", "--onset-frac", "--smooth", "--reader", "--unit"],
}
FLAGS = ["--force", "--quiet", "--resume", "--accept-long-run", "--allow-plant-mismatch"]
_count = itertools.count()


def _hostile_files(d):
    (d / "p.json").write_text(json.dumps({"format": "dnapgen-profile", "version": 1,
                                          "name": "x", "noise": {"sigma_alpah": 0.4}}))
    (d / "deep.json").write_text("[" * 5000 + "]" * 5000)


def _value(option: str):
    if option == "--workers":  # a small cluster would start Dask: only hostile sizes here
        return st.sampled_from(["100000", "0", "-1", "1e30", "9" * 60])
    if option == "--trials" or option == "--n" or option == "--fig-trials":
        return st.sampled_from(["1", "2", "1e30", "0", "-5", "9" * 60, "1000000000", "x"])
    return st.sampled_from(HOSTILE)


@st.composite
def argvs(draw):
    cmd = draw(st.sampled_from(sorted(OPTIONS)))
    opts = (draw(st.lists(st.sampled_from(OPTIONS[cmd]), max_size=4, unique=True))
            if OPTIONS[cmd] else [])
    argv = [cmd]
    if cmd == "report":
        argv.append(draw(st.sampled_from(["p.json", "deep.json", "missing", "1e30"])))
    if cmd in ("pool-knots", "fit"):
        argv += draw(st.lists(st.sampled_from(["p.json", "deep.json", "missing", "default"]),
                              min_size=1, max_size=3))
    for o in opts:
        argv += [o, draw(_value(o))]
    argv += draw(st.lists(st.sampled_from(FLAGS), max_size=2, unique=True))
    out = draw(st.sampled_from(["o", "o/", "o.parquet", "o.mcap", "o.bvh", "o.json", ".", ""]))
    return argv + ["--out", f"{out[:1]}{next(_count)}{out[1:]}" if out not in (".", "") else out]


def _check(rc, err):
    assert "Traceback" not in err, err
    assert rc in (0, 2), (rc, err)
    if rc == 2:
        last = err.strip().splitlines()[-1] if err.strip() else ""
        assert last.startswith("dnapgen: error:"), err


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(argv=argvs())
def test_argument_strings_find_no_traceback(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _hostile_files(tmp_path)
    rc = main(argv)
    _check(rc, capsys.readouterr().err)


_DEFAULT = dnapgen.load_profile("default").to_dict()
_PATHS = [("noise", "sigma_alpha"), ("dnap", "psi"), ("alpha_model", "a"), ("plant", "params"),
          ("tasks", "calibrated"), ("corrector", "settings"), ("max_duration",), ("version",),
          ("name",), ("knots", "mean"), ("noise",), ("dnap",)]
_VALUES = st.one_of(
    st.sampled_from(["0.4", "", None, True, [], {}, [[]], -1, 0, 1e308, -1e308, 2 ** 70]),
    st.integers(), st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=5), st.lists(st.floats(allow_nan=False), max_size=3),
    st.recursive(st.none(), lambda s: st.lists(s, max_size=2), max_leaves=4))


@st.composite
def profile_texts(draw):
    d = copy.deepcopy(_DEFAULT)
    for _ in range(draw(st.integers(0, 2))):
        path = draw(st.sampled_from(_PATHS))
        obj = d
        for k in path[:-1]:
            obj = obj.setdefault(k, {}) if isinstance(obj, dict) else {}
        if isinstance(obj, dict):
            if draw(st.booleans()):
                obj[path[-1]] = draw(_VALUES)
            else:  # a misspelled field next to (or instead of) the real one
                obj[path[-1] + draw(st.sampled_from(["_", "x", "s"]))] = draw(_VALUES)
    text = json.dumps(d)
    trick = draw(st.sampled_from(["none", "deep", "bigint", "bigfloat", "dup", "nan", "trunc"]))
    if trick == "deep":
        n = draw(st.sampled_from([70, 1000, 20000]))
        text = text[:-1] + ', "diagnostics": ' + "[" * n + "]" * n + "}"
    elif trick == "bigint":
        text = text.replace('"version": 1', '"version": ' + "7" * draw(st.sampled_from([31, 5000])))
    elif trick == "bigfloat":
        text = text.replace('"max_duration": ', '"max_duration": 1e999', 1).replace("1e999" + str(_DEFAULT["max_duration"]), "1e999")
    elif trick == "dup":
        text = text[:-1] + ', "unit": "rad"}'
    elif trick == "nan":
        text = text.replace('"max_duration": ' + json.dumps(_DEFAULT["max_duration"]), '"max_duration": NaN')
    elif trick == "trunc":
        text = text[: draw(st.integers(0, len(text) - 1))]
    enc = draw(st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "latin-1"]))
    return text.encode(enc, errors="replace")


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(blob=profile_texts())
def test_profile_json_finds_no_traceback(blob, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f.json").write_bytes(blob)
    rc = main(["generate", "--profile", "f.json", "--task", "0.5,0.1", "--trials", "1",
               "--quiet", "--out", f"o{next(_count)}"])
    _check(rc, capsys.readouterr().err)


@pytest.mark.parametrize("trick,needle", [
    ("noise.sigma_alpah", "noise.sigma_alpah"), ("psi strings", "dnap.psi[0]"),
    ("duplicate", "duplicate field 'name'"), ("deep", "nested deeper"),
    ("bigint", "digits")])
def test_profile_strictness_names_the_problem(tmp_path, capsys, trick, needle):
    d = copy.deepcopy(_DEFAULT)
    text = None
    if trick == "noise.sigma_alpah":
        d["noise"]["sigma_alpah"] = d["noise"].pop("sigma_alpha")
    elif trick == "psi strings":
        d["dnap"]["psi"] = [str(x) for x in d["dnap"]["psi"]]
    elif trick == "duplicate":
        text = json.dumps(d)[:-1] + ', "name": "other"}'
    elif trick == "deep":
        text = "[" * 10_000 + "]" * 10_000
    elif trick == "bigint":
        text = json.dumps(d).replace('"version": 1', '"version": ' + "1" * 5000)
    p = tmp_path / "p.json"
    p.write_text(text if text is not None else json.dumps(d))
    assert main(["generate", "--profile", str(p), "--out", str(tmp_path / "o")]) == 2
    line = capsys.readouterr().err.strip().splitlines()
    assert len(line) == 1 and needle in line[0], line
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.json"]

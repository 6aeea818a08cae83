"""Hardening: hostile profiles either load or raise a ProfileError naming the field.

Property-based: random mutations of the shipped default profile (types, values, deletions,
byte edits of the JSON text); a profile that loads must also generate without any exception
other than a DnapgenError. Explicit tests cover the validation gaps found while fuzzing.
"""

import copy
import json
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from dnapgen.cli import main
from dnapgen.errors import DnapgenError, ProfileError
from dnapgen.generate import Plan
from dnapgen.profile import MAX_DURATION_LIMIT, Profile, VERSION, profiles_dir

BASE = json.loads((profiles_dir() / "default.json").read_text())
FREE_FORM = ("provenance", "diagnostics", "knots", "subject")  # not generation inputs


def _paths(obj, prefix=()):
    if prefix:
        yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list) and len(obj) <= 12:  # psi/zeta: a few positions are enough
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))
    elif isinstance(obj, list):
        for i in (0, 1, len(obj) // 2, len(obj) - 1):
            yield from _paths(obj[i], prefix + (i,))


PATHS = [p for p in _paths(BASE) if p[0] not in FREE_FORM]
DELETE = object()
VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4),
    st.lists(st.floats(-10, 10), max_size=3), st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.just(DELETE), st.just(1e308), st.just(-1e-300), st.just(0),
)


def _set(d, path, value):
    obj = d
    for k in path[:-1]:
        obj = obj[k]
    if value is DELETE:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value


def _check_loads_or_names_field(d, fields):
    try:
        prof = Profile.from_dict(d)
    except ProfileError as exc:
        msg = str(exc)
        assert any(str(f) in msg for f in fields), f"message does not name {fields}: {msg}"
        return None
    return prof


def _generate_or_dnapgen_error(prof):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            plan = Plan(prof, None, 1, 3)
            c = plan.chunk(0, min(plan.n_trials, 4))
        except DnapgenError:
            return
    for k in ("t", "theta", "omega", "accel", "torque"):
        assert np.all(np.isfinite(c.samples[k])), k
    assert np.all(c.trials["mt"] <= prof.max_duration + 1e-3 + 1e-9)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(PATHS), VALUES), min_size=1, max_size=3))
def test_mutated_profile_loads_or_names_the_field(mutations):
    d = copy.deepcopy(BASE)
    touched = []
    for path, value in mutations:
        try:
            _set(d, path, copy.deepcopy(value))
        except (KeyError, IndexError, TypeError):
            continue  # the parent was replaced by an earlier mutation
        touched.append(path[0])
    if not touched:
        return
    prof = _check_loads_or_names_field(d, touched)
    if prof is not None:
        _generate_or_dnapgen_error(prof)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(PATHS),
       st.floats(min_value=-1e3, max_value=1e3, allow_nan=False))
def test_scaled_numbers_load_or_name_the_field(path, factor):
    """Numeric fields multiplied by a random factor (sign flips, zeros, huge values)."""
    d = copy.deepcopy(BASE)
    obj = d
    for k in path[:-1]:
        obj = obj[k]
    v = obj[path[-1]]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return
    obj[path[-1]] = v * factor
    prof = _check_loads_or_names_field(d, [path[0]])
    if prof is not None:
        _generate_or_dnapgen_error(prof)


TEXT = (profiles_dir() / "default.json").read_text()


@settings(max_examples=80, deadline=None)
@given(st.integers(0, len(TEXT) - 1), st.integers(1, 40),
       st.sampled_from(["", "x", "9", "-", "NaN", "Infinity", "}", "]", ",", '"', "1e999"]))
def test_edited_json_text_loads_or_profile_error(pos, length, insert):
    text = TEXT[:pos] + insert + TEXT[pos + length:]
    try:
        Profile.from_json(text, where="profile 'edited.json'")
    except ProfileError as exc:
        assert "edited.json" in str(exc)


def _mut(path, value):
    d = copy.deepcopy(BASE)
    _set(d, path, value)
    return d


@pytest.mark.parametrize("path,value,needle", [
    (("version",), VERSION + 1, "newer than this dnapgen supports"),
    (("version",), "1", "version"),
    (("format",), "other", "format"),
    (("max_duration",), MAX_DURATION_LIMIT * 10, "max_duration"),
    (("max_duration",), 1e308, "max_duration"),
    (("noise", "sigma_alpha"), 0.6, "sigma_alpha"),  # 0.6 * -2 <= -1: alpha could be <= 0
    (("noise", "sigma_lambda"), 1e308, "sigma_lambda"),
    (("noise", "alpha_bounds"), [-1e308, 2.0], "alpha_bounds"),
    (("noise", "lambda_bounds"), [0.5, 2.0], "lambda_bounds"),
    (("plant", "linear"), "false", "plant.linear"),
    (("plant", "params", "J"), "heavy", "plant.params.J"),
    (("description",), 7, "description"),
    (("corrector", "settings", "mt_a"), float("nan"), "corrector.settings.mt_a"),
    (("corrector", "settings", "mt_bounds"), [0.0, float("inf")], "corrector.settings.mt_bounds[1]"),
    (("alpha_model", "a"), -0.7, "alpha_model"),  # negative ballistic limit on calibrated tasks
    (("lam_model", "d"), 0.0, "lam_model"),  # lam_hat = f D < 0 on calibrated tasks
    (("dnap", "zeta"), list(reversed(BASE["dnap"]["zeta"])), "dnap.zeta"),  # grid not monotone
    (("dnap", "psi"), [-x for x in BASE["dnap"]["psi"]], "dnap.psi"),
    (("dnap", "psi"), [1.0] * len(BASE["dnap"]["psi"]), "zero"),  # never decelerates
    (("dnap", "psi"), [x * 2 for x in BASE["dnap"]["psi"]], "peak"),
    (("dnap", "interpolation"), "cubic", "interpolation"),
    (("tasks", "calibrated"), [[0.5, 1.5]], "tasks.calibrated"),
])
def test_validation_gaps(path, value, needle):
    with pytest.raises(ProfileError) as info:
        Profile.from_dict(_mut(path, value))
    assert needle in str(info.value)


def test_nan_diagnostics_are_written_as_null_and_reload():
    """A degenerate fit figure (e.g. r^2 of a single task: NaN) must not break to_json."""
    prof = Profile.from_dict(BASE)
    import attrs
    odd = attrs.evolve(prof, diagnostics={**prof.diagnostics, "r2": float("nan"),
                                          "nested": [1.0, float("inf")]})
    text = odd.to_json()
    back = Profile.from_json(text)
    assert back.diagnostics["r2"] is None and back.diagnostics["nested"] == [1.0, None]


@pytest.mark.parametrize("path,value,needle", [
    (("version",), VERSION + 1, "upgrade dnapgen"),
    (("noise", "sigma_alpha"), 0.9, "sigma_alpha"),
    (("corrector", "settings", "mt_bounds"), [1, 2], "mt_bounds"),  # plugin-level validation
])
def test_cli_refuses_bad_profile_with_one_line(tmp_path, capsys, path, value, needle):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_mut(path, value)))
    out = tmp_path / "out"
    code = main(["generate", "--profile", str(bad), "--trials", "1", "--out", str(out) + "/"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert [ln for ln in err if ln.startswith("dnapgen: error:")] == [err[-1]]
    assert needle in err[-1] and "Traceback" not in "\n".join(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]


def test_profiles_command_survives_unreadable_profile(tmp_path, capsys, monkeypatch):
    """`dnapgen profiles` lists an invalid shipped profile as INVALID instead of failing."""
    import dnapgen.profile as prof_mod
    d = tmp_path / "shipped"
    d.mkdir()
    (d / "default.json").write_text(TEXT)
    (d / "broken.json").write_text(TEXT[: len(TEXT) // 2])
    monkeypatch.setattr(prof_mod, "profiles_dir", lambda: d)
    assert main(["profiles"]) == 0
    out = capsys.readouterr().out
    assert "broken" in out and "INVALID" in out and "default" in out


def test_overflowing_profile_is_a_one_line_error():
    """Found by the fuzz test above: J = 1e308 with a huge lam_model.d overflows the torque
    of the corrective phase to -inf; the engine names it instead of returning it."""
    d = copy.deepcopy(BASE)
    d["plant"]["params"]["J"] = 1e308
    d["lam_model"]["d"] = 1e307
    d["lam_model"]["e"] = -0.5  # ID**e < 1 and exp(eps) < 4: lam stays finite, the torque
    # (J times the acceleration) is what overflows
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plan = Plan(_check_loads_or_names_field(d, ["plant", "lam_model"]), None, 1, 3)
        with pytest.raises(DnapgenError, match=r"non-finite torque \(trial \d+ of the batch"):
            plan.chunk(0, 4)

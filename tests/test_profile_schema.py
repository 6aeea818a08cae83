"""The JSON Schema of the profile (docs/profile.schema.json) agrees with what load_profile
accepts: shipped and generated profiles validate, and a profile missing a required field or
carrying an unknown one is rejected by both."""

import copy
import json
from pathlib import Path

import jsonschema
import pytest

import dnapgen
from dnapgen.errors import ProfileError
from dnapgen.profile import Profile, shipped_profiles

SCHEMA = json.loads((Path(__file__).resolve().parent.parent / "docs" / "profile.schema.json")
                    .read_text())
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)


def _default_dict():
    return json.loads(dnapgen.load_profile("default").to_json())


def test_schema_is_a_valid_draft_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)


@pytest.mark.parametrize("name", sorted(shipped_profiles()))
def test_shipped_profiles_validate(name):
    d = json.loads(shipped_profiles()[name].read_text())
    VALIDATOR.validate(d)


def test_synthetic_subject_profiles_validate():
    from dnapgen.subjects import make_subjects
    for p in make_subjects(dnapgen.load_profile("default"), 2, seed=5):
        VALIDATOR.validate(json.loads(p.to_json()))


def test_schema_names_every_field_a_profile_writes():
    d = _default_dict()
    assert set(d) <= set(SCHEMA["properties"])
    for key in ("plant", "dnap", "alpha_model", "lam_model", "noise", "corrector", "tasks"):
        assert set(d[key]) <= set(SCHEMA["properties"][key]["properties"]), key


@pytest.mark.parametrize("key", SCHEMA["required"])
def test_a_missing_required_field_is_rejected_by_both(key):
    d = _default_dict()
    del d[key]
    assert not VALIDATOR.is_valid(d)
    with pytest.raises(ProfileError, match=key if key not in ("format", "version") else "format|version"):
        Profile.from_dict(d)


def test_an_unknown_top_level_field_is_rejected_by_both():
    d = _default_dict()
    d["sigma_alpah"] = 0.1
    assert not VALIDATOR.is_valid(d)
    with pytest.raises(ProfileError, match="sigma_alpah"):
        Profile.from_dict(d)


@pytest.mark.parametrize("path", [("noise", "sigma_alpah"), ("plant", "lineer"),
                                  ("alpha_model", "aa"), ("tasks", "calibrate"),
                                  ("dnap", "psy")])
def test_an_unknown_nested_field_is_rejected_by_both(path):
    d = copy.deepcopy(_default_dict())
    d[path[0]][path[1]] = 0
    errors = list(VALIDATOR.iter_errors(d))
    assert errors and any(path[1] in e.message for e in errors)
    with pytest.raises(ProfileError, match=f"{path[0]}.{path[1]}"):
        Profile.from_dict(d)


def test_wrong_types_are_rejected_by_the_schema():
    d = _default_dict()
    d["dnap"]["psi"] = [str(v) for v in d["dnap"]["psi"]]
    assert not VALIDATOR.is_valid(d)
    d = _default_dict()
    d["plant"]["params"]["J"] = "0.32"
    assert not VALIDATOR.is_valid(d)

"""Profile format: validation naming the field, versioning, exact unit re-expression."""

import json

import numpy as np
import pytest

import dnapgen
from dnapgen.errors import ProfileError
from dnapgen.profile import Profile


@pytest.fixture
def d(default_profile):
    return json.loads(default_profile.to_json())


def test_round_trip(default_profile):
    again = Profile.from_json(default_profile.to_json())
    assert again == default_profile


@pytest.mark.parametrize("mutate,msg", [
    (lambda d: d.update(version=99), "newer than this dnapgen supports"),
    (lambda d: d.pop("plant"), "missing field plant"),
    (lambda d: d["noise"].update(sigma_alpha=-1), "noise.sigma_alpha must be >= 0"),
    (lambda d: d["noise"].update(lambda_bounds=[1, 2]), "noise.lambda_bounds"),
    (lambda d: d["alpha_model"].update(a="x"), "alpha_model.a must be a number"),
    (lambda d: d["dnap"].update(psi=[-0.1] + d["dnap"]["psi"][1:]), "psi(0)"),
    (lambda d: d["dnap"].update(zeta=d["dnap"]["zeta"][::-1]), "dnap.zeta must be the uniform grid"),
    (lambda d: d["dnap"].update(interpolation="cubic"), "not supported"),
    (lambda d: d["tasks"].update(calibrated=[[1.0, 3.0]]), "needs W < 2 D"),
    (lambda d: d.update(extra=1), "unknown field(s) extra"),
])
def test_validation_names_the_field(d, mutate, msg):
    mutate(d)
    with pytest.raises(ProfileError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        Profile.from_dict(d)


def test_not_json(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{nope")
    with pytest.raises(ProfileError, match="not valid JSON"):
        dnapgen.load_profile(p)


def test_unit_reexpression_is_exact(default_profile):
    """lam is unit-free for the rotary plant: theta' = k theta, same timing, torque x k."""
    k = 1 / 0.0025  # rad -> px
    px = default_profile.rescaled(k, "px")
    assert px.lam_model.d == default_profile.lam_model.d
    assert px.lam_model.e == default_profile.lam_model.e
    assert np.isclose(px.lam_model.f, default_profile.lam_model.f / k)
    assert np.isclose(px.alpha_model.a, default_profile.alpha_model.a * k ** (1 - default_profile.alpha_model.b))
    tasks = [(0.5, 0.1), (1.0, 0.05)]
    a = dnapgen.generate(default_profile, tasks=tasks, trials=5, seed=1)
    b = dnapgen.generate(px, tasks=[(D * k, W * k) for D, W in tasks], trials=5, seed=1)
    assert np.allclose(b.trials.lam, a.trials.lam, rtol=1e-10)
    assert np.allclose(b.trials.mt, a.trials.mt, rtol=1e-12)
    assert np.allclose(b.trials.t_ballistic, a.trials.t_ballistic, rtol=1e-9)
    assert len(a.samples) == len(b.samples)
    for c in ("theta", "omega", "accel", "torque"):
        scale = np.max(np.abs(a.samples[c]))
        assert np.max(np.abs(b.samples[c] / k - a.samples[c])) <= 1e-8 * scale


def test_out_of_range_task_warns():
    with pytest.warns(UserWarning, match="outside calibrated range"):
        dnapgen.generate("default", tasks=[(1.2, 0.1)], trials=1, seed=0)

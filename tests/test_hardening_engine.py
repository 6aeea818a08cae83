"""Hardening: the engine and task validation under random valid inputs.

Properties, for any valid profile, plant and task: every output is finite, the ballistic
phase is monotone (theta non-decreasing up to t_ballistic, ending on alpha unless stalled
or timed out), every trial ends within the duration guard with a status set. Trials that
never reach alpha or never settle end at the guard and are counted by `dnapgen generate`.
"""

import math
import types
import warnings

import attrs
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import dnapgen
from dnapgen.cli import main
from dnapgen.engine import STATUS
from dnapgen.errors import DnapgenError
from dnapgen.generate import RANGE_D_FACTOR, Plan, parse_tasks
from dnapgen.plugins import Manager
from dnapgen.profile import AlphaModel, LamModel, Noise
from plants import Gravity

BASE = dnapgen.load_profile("default")


def GravityPlant(**params):
    """A non-linear plant (the generic RK4 path of the engine)."""
    return Gravity(**{"mgl": 0.3, **params})


def _gravity_module():
    m = types.ModuleType("gravity_plugin")

    @dnapgen.hookimpl
    def dnapgen_register_plants(register):
        register.plant("gravity", GravityPlant)

    m.dnapgen_register_plants = dnapgen_register_plants
    return m


MANAGER = Manager(extra=[("gravity_test", _gravity_module())])
logu = lambda lo, hi: st.floats(math.log(lo), math.log(hi)).map(math.exp)  # noqa: E731


@st.composite
def cases(draw):
    gravity = draw(st.sampled_from([False, False, True]))
    J, beta = draw(logu(0.05, 2.0)), draw(st.floats(0.0, 2.0))
    plant = {"name": "gravity", "params": {"J": J, "beta": beta, "mgl": draw(st.floats(0, 1))},
             "linear": False} if gravity else {"name": "rotary", "params": {"J": J, "beta": beta},
                                                "linear": True}
    prof = attrs.evolve(
        BASE, plant=plant,
        alpha_model=AlphaModel(a=draw(st.floats(0.2, 1.2)), b=draw(st.floats(0.7, 1.4)), c=0.0),
        lam_model=LamModel(d=draw(logu(1e-3, 3e3)), e=draw(st.floats(-1.0, 0.5)), f=0.0),
        noise=Noise(sigma_alpha=draw(st.floats(0, 0.45)), sigma_lambda=draw(st.floats(0, 1.0))),
        max_duration=draw(st.floats(0.2, 1.0 if gravity else 12.0)),
    )
    D = draw(logu(BASE.tasks["D_range"][0] / RANGE_D_FACTOR, 3.0))  # the range generate accepts
    W = D * draw(st.floats(0.01, 1.9))
    rate = draw(st.sampled_from([60.0, 120.0, 250.0, 500.0, 1000.0]))
    return prof, (D, W), rate, draw(st.integers(0, 2**31))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_engine_finite_monotone_and_terminates(case):
    prof, task, rate, seed = case
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # extrapolation warnings
        plan = Plan(prof, [task], 4, seed, rate, manager=MANAGER)
        c = plan.chunk(0, plan.n_trials)
    tr, sa = c.trials, c.samples
    for k in ("t", "theta", "omega", "accel", "torque"):
        assert np.all(np.isfinite(sa[k])), k
    for k in ("t_ballistic", "mt", "theta_end", "alpha", "lam"):
        assert np.all(np.isfinite(tr[k])), k
    assert set(np.unique(tr["status"])) <= set(range(len(STATUS)))
    # termination within the guard (a step that would pass t_max ends on it)
    assert np.all(tr["mt"] <= prof.max_duration)
    assert np.all((tr["mt"] < prof.max_duration) | (tr["status"] == STATUS.index("timeout")))
    assert np.all(tr["t_ballistic"] <= tr["mt"] + 1e-12)
    for i, gid in enumerate(tr["trial"]):
        m = sa["trial"] == gid
        t, th, ph = sa["t"][m], sa["theta"][m], sa["phase"][m]
        # the last sample is the first grid time at or after the end of the movement
        assert np.all(np.diff(t) >= 0) and t[0] == 0.0 and t[-1] < tr["mt"][i] + 1 / rate + 1e-9
        b = ph == 0
        assert np.all(t[b] <= tr["t_ballistic"][i] + 1e-12)
        alpha = tr["alpha"][i]
        assert np.all(np.diff(th[b]) >= -1e-9 * alpha), "ballistic phase moves backwards"
        if STATUS[tr["status"][i]] in ("ok", "miss"):
            assert th[b][-1] == pytest.approx(alpha, rel=1e-9)


def test_guard_is_exact():
    """Found by the property above (the engine then overshot by up to two RK4 steps, fixed
    in 2c13a56): mt must never exceed max_duration."""
    plant = {"name": "gravity", "params": {"J": math.exp(-2.6875), "beta": 0.3125,
                                           "mgl": 0.01953125}, "linear": False}
    prof = attrs.evolve(BASE, plant=plant, alpha_model=AlphaModel(a=1.0, b=1.0, c=0.0),
                        lam_model=LamModel(d=math.exp(-2.748046875), e=0.21875, f=0.0),
                        noise=Noise(sigma_alpha=0.0, sigma_lambda=0.921875), max_duration=0.9375)
    c = Plan(prof, [(1.0, 1.728515625)], 4, 8653319, 60.0, manager=MANAGER).chunk(0, 4)
    assert np.all(c.trials["mt"] <= prof.max_duration)


def _profile_with(**kw):
    return attrs.evolve(BASE, **kw)


def test_never_reaching_alpha_ends_at_the_guard_with_status():
    """lam far below the stall value: the ballistic phase never gets to alpha."""
    prof = _profile_with(lam_model=LamModel(d=1e-3, e=0.0, f=0.0), max_duration=1.5,
                         noise=Noise(sigma_alpha=0.0, sigma_lambda=0.0))
    c = Plan(prof, [(0.5, 0.1)], 3, 0).chunk(0, 3)
    assert [STATUS[s] for s in c.trials["status"]] == ["timeout"] * 3
    assert np.all(c.trials["mt"] <= 1.5 + 1e-3)


def test_never_settling_ends_at_the_guard_with_status():
    """A selection time beyond max_duration: the corrective phase never ends in time."""
    settings_ = {**dnapgen.load_profile("p50-minjerk").corrector["settings"], "mt_a": 100.0}
    prof = _profile_with(corrector={"name": "minjerk", "settings": settings_}, max_duration=2.0)
    c = Plan(prof, [(0.5, 0.1)], 3, 0).chunk(0, 3)
    assert [STATUS[s] for s in c.trials["status"]] == ["timeout"] * 3
    assert np.allclose(c.trials["mt"], 2.0)


def test_generate_summary_counts_statuses(tmp_path, capsys):
    prof = _profile_with(lam_model=LamModel(d=1e-3, e=0.0, f=0.0), max_duration=1.0)
    p = tmp_path / "slow.json"
    p.write_text(prof.to_json())
    assert main(["generate", "--profile", str(p), "--task", "0.5,0.1", "--trials", "4",
                 "--out", str(tmp_path / "run") + "/"]) == 0
    err = capsys.readouterr().err
    assert "trials by status: ok 0, miss 0, stalled 0, timeout 4" in err
    import pandas as pd
    t = pd.read_csv(tmp_path / "run" / "trials.csv")
    assert list(t["status"]) == ["timeout"] * 4


def test_out_of_range_trial_factors_are_a_clear_error():
    """Models that overflow the integrator are a one-line error naming the range, not an
    exception inside the engine."""
    prof = _profile_with(lam_model=LamModel(d=1e200, e=0.0, f=0.0))
    with pytest.raises(DnapgenError, match="outside the range the integrator can represent"):
        Plan(prof, [(0.5, 0.1)], 2, 0).chunk(0, 2)


@pytest.mark.parametrize("params,rate", [({"J": 0.32, "beta": 1e308}, 500.0),
                                         ({"J": 1e-300, "beta": 0.2}, 500.0),
                                         ({"J": 1e-4, "beta": 2.0}, 60.0)])
def test_stiff_or_overflowing_plant_is_a_clear_error(params, rate):
    """Found by the profile fuzzer: beta = 1e308 made RK4 diverge (IndexError on NaN)."""
    prof = _profile_with(plant={"name": "rotary", "params": params, "linear": True})
    with pytest.raises(DnapgenError, match="too stiff|outside the range"):
        Plan(prof, [(0.5, 0.1)], 2, 0, rate).chunk(0, 2)


FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1e-320, 1e308, -1.0]))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(FLOATS, FLOATS), min_size=1, max_size=4))
def test_task_validation(tasks):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            out = parse_tasks(tasks, BASE)
        except DnapgenError as exc:
            assert "task" in str(exc)
            return
    for D, W in out:
        assert math.isfinite(D) and math.isfinite(W) and 0 < W < 2 * D


@settings(max_examples=60, deadline=None)
@given(st.text(alphabet="0123456789.,-eEnaif x", max_size=12))
def test_task_argument_text(text):
    """Any --task text: parsed into a pair, or a one-line usage error (exit 2)."""
    from dnapgen.cli import build_parser
    import contextlib
    import io
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            args = build_parser().parse_args(["generate", "--task", text, "--out", "x/"])
        except SystemExit as exc:
            assert exc.code == 2
            lines = err.getvalue().strip().splitlines()
            assert lines[-1].startswith("dnapgen: error:") and "Traceback" not in err.getvalue()
            return
    (D, W), = args.task
    assert isinstance(D, float) and isinstance(W, float)


@pytest.mark.parametrize("task", ["nan,0.1", "inf,0.1", "0.5,nan", "1e308,0.1", "0.5,1e-320",
                                  "-0.5,0.1"])
def test_hostile_tasks_cli_one_line(task, tmp_path, capsys):
    code = main(["generate", "--task", task, "--trials", "1", "--quiet",
                 "--out", str(tmp_path / "o") + "/"])
    err = capsys.readouterr().err.strip().splitlines()
    if code == 0:  # accepted (extrapolation): the output is complete and finite
        import pandas as pd
        s = pd.read_csv(tmp_path / "o" / "samples.csv")
        assert np.all(np.isfinite(s[["t", "theta", "omega", "accel", "torque"]].to_numpy()))
        return
    assert code == 2 and len([ln for ln in err if ln.startswith("dnapgen: error:")]) == 1
    assert not (tmp_path / "o").exists() and list(tmp_path.iterdir()) == []

"""Invariants the fast engine must keep: public API, batch independence, physics
on every sample, exact switch sample, generic (non-linear) plants, alpha-invariance."""

import inspect

import attrs
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import dnapgen
from dnapgen import engine
from dnapgen.dnap import lookup
from dnapgen.generate import Plan
from plants import Gravity as _Gravity, Rotary

BALLISTIC_KEYS = {"t_switch", "theta_s", "omega_s", "stalled", "timeout", "substeps", "h",
                  "theta_grid", "omega_grid"}
TRIAL_KEYS = {"t_ballistic", "theta_ballistic", "omega_ballistic", "latency", "mt", "theta_end", "hit",
              "status", "n_samples", "t_rest"}
SAMPLE_KEYS = {"trial_local", "t", "theta", "omega", "accel", "torque", "phase"}


class Gravity(_Gravity):
    name = "gravity-test"


@attrs.frozen
class Coulomb(Gravity):
    """Viscous + smoothed Coulomb friction, and it (wrongly) claims to be linear: the
    engine must notice and take the generic path."""
    fc: float = 0.3
    name = "coulomb-test"
    linear = True

    def forward(self, theta, omega, tau):
        return (tau - self.beta * omega - self.fc * np.tanh(omega / 0.05)) / self.J

    def inverse(self, theta, omega, accel):
        return self.J * accel + self.beta * omega + self.fc * np.tanh(omega / 0.05)


@attrs.frozen
class Spring(Rotary):
    """A linear plant with stiffness: J th'' + beta th' + k th = tau."""
    k: float = 3.0
    name = "spring-test"

    def forward(self, theta, omega, tau):
        return (tau - self.beta * omega - self.k * theta) / self.J

    def inverse(self, theta, omega, accel):
        return self.J * accel + self.beta * omega + self.k * theta


@pytest.fixture(scope="module")
def plan():
    # minjerk's profile: these tests compare minjerk's compiled kernels and subclass it
    # (submove's reference and rest are tested in test_submove.py)
    return Plan("p50-minjerk", trials=12, seed=7)


@pytest.fixture(scope="module")
def inputs(plan):
    """The engine inputs of plan.chunk (captured, so this test follows generate.py)."""
    from benchmarks.reference import capture_inputs
    return capture_inputs(plan, 0, plan.n_trials)[0]


def _with(inputs, **over):
    d = dict(inputs)
    d.update(over)
    return d


def _rows(inputs, rows):
    d = dict(inputs)
    for k in ("D", "W", "alpha", "lam", "uniforms"):
        d[k] = np.asarray(inputs[k])[rows]
    return d


def test_public_signatures_and_keys(inputs):
    sig = inspect.signature(engine.ballistic)
    assert list(sig.parameters) == ["plant", "psi", "alpha", "lam", "rate", "t_max", "record"]
    for p in ("rate", "t_max", "record"):
        assert sig.parameters[p].kind is inspect.Parameter.KEYWORD_ONLY
    assert set(inspect.signature(engine.simulate).parameters) == {
        "plant", "psi", "corrector", "D", "W", "alpha", "lam", "uniforms", "rate", "t_max"}
    b = engine.ballistic(inputs["plant"], inputs["psi"], inputs["alpha"], inputs["lam"],
                         rate=500.0, t_max=10.0, record=True)
    assert set(b) == BALLISTIC_KEYS
    assert set(engine.ballistic(inputs["plant"], inputs["psi"], inputs["alpha"], inputs["lam"],
                                record=False)) == BALLISTIC_KEYS - {"theta_grid", "omega_grid"}
    tr, sa = engine.simulate(**inputs)
    assert set(tr) == TRIAL_KEYS and set(sa) == SAMPLE_KEYS
    assert sa["phase"].dtype == np.int8
    # t_rest: the corrector's rest time; every sample at or after it is at rest, and it lies
    # within the trial (after the hand-over, at most at its end)
    rows = np.repeat(np.arange(tr["t_rest"].size), tr["n_samples"])
    after = sa["t"] >= tr["t_rest"][rows]
    assert after.any() and np.all(sa["omega"][after] == 0)
    assert np.all((tr["t_rest"] > tr["t_ballistic"]) & (tr["t_rest"] <= tr["mt"] - tr["latency"] + 1e-12))


@pytest.mark.parametrize("plant", [None, Gravity()], ids=["linear", "generic"])
def test_output_does_not_depend_on_batching(inputs, plant):
    inp = inputs if plant is None else _with(inputs, plant=plant)
    n = inp["alpha"].size
    tr, sa = engine.simulate(**inp)
    rng = np.random.default_rng(0)
    perm = rng.permutation(n)  # any subset, any order, any batch length
    for rows in (perm[:1], perm[1:8], perm[8:45], perm[45:]):
        t2, s2 = engine.simulate(**_rows(inp, rows))
        for k in TRIAL_KEYS:
            assert np.array_equal(t2[k], tr[k][rows]), k
        off = np.concatenate([[0], np.cumsum(tr["n_samples"])])
        sel = np.concatenate([np.arange(off[i], off[i + 1]) for i in rows])
        for k in SAMPLE_KEYS - {"trial_local"}:
            assert np.array_equal(s2[k], sa[k][sel]), k


def test_generate_chunks_are_bit_identical(plan):
    n = plan.n_trials
    whole = plan.chunk(0, n)
    parts = [plan.chunk(a, min(n, a + 13)) for a in range(0, n, 13)]
    for k in whole.samples:
        assert np.array_equal(whole.samples[k], np.concatenate([p.samples[k] for p in parts])), k
    for k in whole.trials:
        assert np.array_equal(whole.trials[k], np.concatenate([p.trials[k] for p in parts])), k


def _check_physics(inp, rate=500.0):
    plant, psi = inp["plant"], np.asarray(inp["psi"])
    tr, sa = engine.simulate(**inp)
    n = inp["alpha"].size
    assert np.all(np.isfinite(np.column_stack([sa[k] for k in ("t", "theta", "omega", "accel",
                                                                "torque")])))
    # the plant equation on every sample
    resid = plant.inverse(sa["theta"], sa["omega"], sa["accel"]) - sa["torque"]
    assert np.max(np.abs(resid)) <= 1e-6 * np.max(np.abs(sa["torque"]))
    off = np.concatenate([[0], np.cumsum(tr["n_samples"])])
    alpha, lam = np.asarray(inp["alpha"]), np.asarray(inp["lam"])
    status = tr["status"]
    for i in range(n):
        s = slice(off[i], off[i + 1])
        t, th, om, tq, ph = (sa[k][s] for k in ("t", "theta", "omega", "torque", "phase"))
        nb = int(np.count_nonzero(ph == engine.PHASE_BALLISTIC))
        assert np.all(ph[:nb] == engine.PHASE_BALLISTIC) and np.all(ph[nb:] == 1)
        # start from rest; the grid k / rate plus one sample at the exact switch time
        assert t[0] == 0 and th[0] == 0 and om[0] == 0
        k = np.arange(t.size) - (np.arange(t.size) >= nb)
        grid = np.ones(t.size, bool)
        grid[nb - 1] = False
        assert np.array_equal(t[grid], k[grid] / rate)
        assert t[nb - 1] == tr["t_ballistic"][i]
        assert t[nb - 2] < t[nb - 1] and (nb == t.size or t[nb] > t[nb - 1])
        # ballistic torque is the scaled DNAP, linear interpolation
        expect = lam[i] * alpha[i] * lookup(psi, th[:nb] / alpha[i])
        assert np.max(np.abs(expect - tq[:nb])) <= 1e-12 * np.max(np.abs(tq))
        if status[i] != 2 and status[i] != 3:
            assert th[nb - 1] == alpha[i]  # exactly on the crossing
        elif status[i] == 2:
            assert om[nb - 1] == 0 and th[nb - 1] < alpha[i]
        assert np.all(np.diff(th[:nb]) > 0)  # monotone ballistic phase
    return tr, sa


def test_step_refinement_stopping_at_a_fixed_point_changes_no_bit():
    """The generic path's Newton refinement of the crossing / stalling step stops once an
    iteration changes no length; the lengths are those of the iteration run its full count
    (written out here), for rows that reach a fixed point and rows that do not."""
    from dnapgen.engine.timedomain import refine, rk4

    rng = np.random.default_rng(7)
    n = 400

    def acc(th, om):  # a pendulum with damping and a drive: non-linear in theta
        return -9.0 * np.sin(th) - 0.7 * om + 3.0

    h = 1e-3
    th = rng.uniform(0.0, 1.0, n)
    om = np.where(np.arange(n) % 2 == 0, rng.uniform(0.2, 3.0, n), rng.uniform(1e-4, 5e-3, n))
    th1, om1 = rk4(acc, th, om, h)
    crossed = np.arange(n) % 2 == 0
    target = np.where(crossed, th + rng.uniform(0.1, 1.0, n) * (th1 - th), np.inf)
    got = refine(acc, target, th, om, th1, om1, crossed, h)

    s = np.clip(np.where(crossed, h * (target - th) / (th1 - th), h * om / (om - om1)), 0.0, h)
    for _ in range(6):
        ths, oms = rk4(acc, th, om, s)
        g = np.where(crossed, ths - target, oms)
        dg = np.where(crossed, oms, acc(ths, oms))
        s = np.clip(s - np.where(dg != 0, g / np.where(dg != 0, dg, 1.0), 0.0), 0.0, h)
    ths, oms = rk4(acc, th, om, s)
    assert np.array_equal(got[2], s)
    assert np.array_equal(got[0], np.where(crossed, target, ths))
    assert np.array_equal(got[1], np.where(crossed, oms, 0.0))


def test_physics_linear_path(inputs):
    tr, sa = _check_physics(inputs)
    plant = inputs["plant"]
    off = np.concatenate([[0], np.cumsum(tr["n_samples"])])
    J, beta = plant.J, plant.beta
    dn = dnapgen.dnap.DNAP(psi=inputs["psi"])
    for i in range(inputs["alpha"].size):
        s = slice(off[i], off[i + 1])
        ph = sa["phase"][s]
        t, th, om = (sa[k][s][ph == 0] for k in ("t", "theta", "omega"))
        a, lam = inputs["alpha"][i], inputs["lam"][i]
        e_in = lam * a**2 * dn.area(th / a)
        ke = 0.5 * J * om**2
        diss = beta * np.concatenate([[0], np.cumsum(0.5 * (om[1:] ** 2 + om[:-1] ** 2) * np.diff(t))])
        assert np.max(np.abs(e_in - ke - diss)) <= 1e-3 * e_in[-1]


@pytest.mark.parametrize("plant", [Gravity(), Coulomb(), Spring()], ids=["gravity", "coulomb", "spring"])
def test_physics_other_plants(inputs, plant):
    _check_physics(_with(inputs, plant=plant))


@pytest.mark.parametrize("rate", [60.0, 240.0, 1000.0, 333.0])
def test_other_rates(inputs, rate):
    _check_physics(_with(inputs, rate=rate), rate=rate)


def test_linear_probe():
    assert engine.linear_coefficients(Rotary()) == pytest.approx((0.0, -0.2 / 0.32, 1 / 0.32))
    assert engine.linear_coefficients(Spring()) == pytest.approx((-3 / 0.32, -0.2 / 0.32, 1 / 0.32))
    assert engine.linear_coefficients(Coulomb()) is None  # claims linear, is not
    assert engine.linear_coefficients(Gravity()) is None  # does not claim it


def _ivp(plant, psi, alpha, lam, t_eval_max):
    def rhs(t, y):
        return (y[1], plant.forward(y[0], y[1], lam * alpha * lookup(psi, y[0] / alpha)))

    def reach(t, y):
        return y[0] - alpha
    reach.terminal, reach.direction = True, 1
    sol = solve_ivp(rhs, (0, 10), [0.0, 0.0], method="DOP853", rtol=1e-11,
                    atol=1e-13 * alpha, events=reach, dense_output=True)
    return sol


@pytest.mark.parametrize("plant", [Rotary(), Gravity(), Spring()], ids=["linear", "gravity", "spring"])
def test_accuracy_against_solve_ivp(inputs, plant):
    psi = np.asarray(inputs["psi"])
    rows = [0, 50, 100]
    alpha, lam = inputs["alpha"][rows], inputs["lam"][rows]
    b = engine.ballistic(plant, psi, alpha, lam, rate=500.0, t_max=10.0, record=True)
    for j in range(len(rows)):
        if b["stalled"][j]:
            continue
        sol = _ivp(plant, psi, alpha[j], lam[j], b["t_switch"][j])
        ts = sol.t_events[0][0]
        assert abs(b["t_switch"][j] - ts) <= 1e-6
        nb = int(engine.count_before(b["t_switch"][j], 500.0))
        tk = np.arange(nb) / 500.0
        ref = sol.sol(tk)[0]
        assert np.max(np.abs(b["theta_grid"][:nb, j] - ref)) <= 1e-6 * alpha[j]


def test_alpha_invariance_is_exact_for_linear_plants(inputs):
    psi = np.asarray(inputs["psi"])
    lam = inputs["lam"][:20]
    a1 = np.full(20, 0.3)
    b1 = engine.ballistic(inputs["plant"], psi, a1, lam)
    b2 = engine.ballistic(inputs["plant"], psi, 2 * a1, lam)
    assert np.array_equal(b1["t_switch"], b2["t_switch"])
    assert np.array_equal(2 * b1["theta_grid"], b2["theta_grid"])
    assert np.array_equal(2 * b1["omega_grid"], b2["omega_grid"])


def test_grid_of_ballistic_matches_simulate(inputs):
    b = engine.ballistic(inputs["plant"], inputs["psi"], inputs["alpha"], inputs["lam"])
    tr, sa = engine.simulate(**inputs)
    assert np.array_equal(b["t_switch"], tr["t_ballistic"])
    off = np.concatenate([[0], np.cumsum(tr["n_samples"])])
    for i in range(0, inputs["alpha"].size, 17):
        nb = int(engine.count_before(b["t_switch"][i], 500.0))
        assert np.array_equal(sa["theta"][off[i]:off[i] + nb], b["theta_grid"][:nb, i])


def test_stall_and_timeout(inputs):
    psi = np.asarray(inputs["psi"])
    plant = inputs["plant"]
    lam = np.array([0.5, 1.0, 30.0])  # too weak to reach alpha: stalls; the last one reaches
    b = engine.ballistic(plant, psi, np.full(3, 0.5), lam)
    assert b["stalled"][:2].all() and not b["stalled"][2]
    assert np.all(b["omega_s"][:2] == 0) and np.all(b["theta_s"][:2] < 0.5)
    assert b["theta_s"][2] == 0.5
    b = engine.ballistic(plant, psi, np.full(2, 0.5), np.array([20.0, 20.0]), t_max=0.05)
    assert b["timeout"].all() and not b["stalled"].any()
    assert np.all(b["t_switch"] >= 0.05 - 1e-12) and np.all(b["theta_s"] < 0.5)
    tr, sa = engine.simulate(**_with(_rows(inputs, [0, 1]), t_max=0.05))
    assert np.all(tr["status"] == 3)


# ------------------------------------------------------------------ compiled kernels (numba)

@attrs.frozen
class WeakSpring(Spring):
    k: float = 0.3
    name = "weak-spring-test"


def _kernel_cases(inputs):
    """engine outputs on cases that reach every branch of the compiled kernels: both
    linear-path plants (c_theta = 0 and != 0), stalls in the first segment and on the
    zeta grid, slow trials, timeouts, another rate; flattened to {name: array}."""
    n = inputs["alpha"].size
    lam = np.asarray(inputs["lam"])
    weak = lam * np.linspace(0.05, 1.2, n)
    cases = {"default": {}, "stalls": dict(lam=weak), "spring": dict(plant=WeakSpring()),
             "stiff": dict(plant=Spring(), lam=lam * np.linspace(0.2, 2.0, n)),
             "very_stiff": dict(plant=Spring(k=400.0)),
             "timeout": dict(t_max=0.35), "timeout_early": dict(t_max=0.02),
             "rate333": dict(rate=333.0, lam=weak)}
    out = {}
    for name, over in cases.items():
        tr, sa = engine.simulate(**_with(inputs, **over))
        for k, v in {**tr, **sa}.items():
            out[f"{name}/{k}"] = np.asarray(v)
        b = engine.ballistic(_with(inputs, **over)["plant"], inputs["psi"], inputs["alpha"],
                             over.get("lam", lam), rate=over.get("rate", 500.0),
                             t_max=over.get("t_max", 10.0))
        for k in ("t_switch", "theta_grid", "omega_grid"):
            out[f"{name}/ballistic/{k}"] = b[k]
    return out


UNCOMPILED = """
import json, pickle, sys
import numpy as np
import numba
assert numba.config.DISABLE_JIT
sys.path.insert(0, sys.argv[3])
import test_engine_perf_invariants as t
from dnapgen import engine
from dnapgen_minjerk import MinJerk, _compiled
from plants import Rotary
assert engine._kernel(engine._k_zeta) is engine._k_zeta and _compiled() is not None
d = pickle.load(open(sys.argv[1], "rb"))
params, settings = json.loads(sys.argv[4])
d["plant"], d["corrector"] = Rotary(**params), MinJerk(**settings)
np.savez(sys.argv[2], **t._kernel_cases(d))
"""


def test_compiled_kernels_equal_the_same_code_uncompiled(inputs, tmp_path):
    """The numba kernels (engine and minjerk) give bit-identical results to the same
    functions run as plain Python (NUMBA_DISABLE_JIT=1): no fastmath, no fused
    multiply-add, the numpy expressions' operation order."""
    import json
    import os
    import pickle
    import subprocess
    import sys
    from dnapgen_minjerk import MinJerk
    sub = _rows(inputs, np.arange(0, inputs["alpha"].size, 3))  # 36 trials: quick uncompiled
    sub["plant"] = Rotary(**inputs["plant"].params())
    sub["corrector"] = MinJerk(**inputs["corrector"].settings())
    pin = tmp_path / "inputs.pkl"
    with open(pin, "wb") as f:
        pickle.dump({k: v for k, v in sub.items() if k not in ("plant", "corrector")}, f)
    dst = tmp_path / "uncompiled.npz"
    here = os.path.dirname(os.path.abspath(__file__))
    comp = json.dumps([sub["plant"].params(), sub["corrector"].settings()])
    subprocess.run([sys.executable, "-c", UNCOMPILED, str(pin), str(dst), here, comp],
                   env=dict(os.environ, NUMBA_DISABLE_JIT="1"), check=True, cwd=here)
    got = _kernel_cases(sub)
    ref = np.load(dst)
    assert set(ref.files) == set(got)
    status = got["stalls/status"]
    assert (status == 2).any() and (status != 2).any()  # the cases reach the branches
    assert (got["timeout/status"] == 3).any()
    for k in ref.files:
        assert ref[k].shape == got[k].shape, k
        assert np.array_equal(ref[k], got[k], equal_nan=True), k


def test_minjerk_compiled_reference_equals_numpy(inputs):
    from dnapgen_minjerk import MinJerk, _reference_numpy
    corr = MinJerk(**inputs["corrector"].settings())
    n = inputs["alpha"].size
    rng = np.random.default_rng(5)
    plan = corr.plan(t_switch=rng.uniform(0.2, 0.6, n), theta=np.asarray(inputs["alpha"]),
                     omega=rng.uniform(-1, 2, n), accel=rng.uniform(-20, 5, n),
                     D=np.asarray(inputs["D"]), W=np.asarray(inputs["W"]),
                     uniforms=np.asarray(inputs["uniforms"]), t_max=10.0)
    trial = rng.integers(0, n, 20000)
    t = plan["t0"][trial] + rng.uniform(-0.3, 1.5, trial.size)  # before, during, after
    edge = rng.integers(0, n, 200)
    trial = np.concatenate([trial, edge, edge])
    t = np.concatenate([t, plan["t0"][edge] + plan["T"][edge], plan["t0"][edge]])
    got = corr.reference(plan, trial, t)
    want = _reference_numpy(plan, trial, t)
    for g, w in zip(got, want):
        assert g.dtype == np.float64 and np.array_equal(g, w)
    neg = corr.reference(plan, trial[:50] - n, t[:50])  # numpy's negative indices
    assert all(np.array_equal(a, b[:50]) for a, b in zip(neg, got))
    with pytest.raises(IndexError):
        corr.reference(plan, np.array([n]), np.array([1.0]))


def test_rest_is_exactly_the_reference(inputs):
    """The corrector's rest(plan): from t_rest on reference() is (theta_rest, 0, 0) exactly,
    so filling those samples instead of evaluating them changes no bit of the output."""
    class NoRest:  # the same corrector without rest(): every sample from reference()
        def __init__(self, c):
            self._c = c

        def __getattr__(self, name):
            if name == "rest":
                raise AttributeError(name)
            return getattr(self._c, name)

    corr = inputs["corrector"]
    assert callable(getattr(corr, "rest", None))
    tr, sa = engine.simulate(**inputs)
    t2, s2 = engine.simulate(**_with(inputs, corrector=NoRest(corr)))
    for k in TRIAL_KEYS - {"t_rest"}:  # without rest() the rest time is not known: inf
        assert np.array_equal(tr[k], t2[k]), k
    assert np.all(np.isinf(t2["t_rest"])) and np.all(np.isfinite(tr["t_rest"]))
    for k in SAMPLE_KEYS:
        assert np.array_equal(sa[k], s2[k]), k
    # and the rest actually covers samples (the dwell), right after the submovement
    plan = corr.plan(t_switch=tr["t_ballistic"], theta=tr["theta_ballistic"],
                     omega=tr["omega_ballistic"],
                     accel=inputs["plant"].forward(tr["theta_ballistic"], tr["omega_ballistic"],
                                                   inputs["lam"] * inputs["alpha"] * lookup(
                                                       inputs["psi"], tr["theta_ballistic"]
                                                       / inputs["alpha"])),
                     D=inputs["D"], W=inputs["W"], uniforms=inputs["uniforms"],
                     plant=inputs["plant"], t_max=10.0)
    t_rest, th_rest = corr.rest(plan)
    rows = sa["trial_local"]
    at_rest = (sa["phase"] == 1) & (sa["t"] >= t_rest[rows])
    assert at_rest.sum() > 0.1 * sa["t"].size
    assert np.array_equal(sa["theta"][at_rest], th_rest[rows[at_rest]])
    assert np.all(sa["omega"][at_rest] == 0) and np.all(sa["accel"][at_rest] == 0)
    th, om, ac = corr.reference(plan, rows[at_rest], sa["t"][at_rest])
    assert np.array_equal(th, sa["theta"][at_rest]) and not om.any() and not ac.any()
    # the float just before t_rest may still move: the rule is conservative, not loose
    assert np.all(t_rest > plan["t0"] + plan["T"]) or np.all(
        t_rest - plan["t0"] >= plan["T"])


def test_rest_is_not_inherited_by_a_corrector_with_its_own_reference(inputs):
    from dnapgen_minjerk import MinJerk

    class Drift(MinJerk):  # dwells somewhere else: the inherited rest() must not apply
        def reference(self, plan, trial, t):
            th, om, ac = super().reference(plan, trial, t)
            return th + 1e-3 * (t - plan["t0"][trial] >= plan["T"][trial]), om, ac

    corr = Drift(**inputs["corrector"].settings())
    tr, sa = engine.simulate(**_with(inputs, corrector=corr))
    t0, s0 = engine.simulate(**inputs)
    d = sa["theta"] - s0["theta"]  # the dwell samples come from Drift.reference: moved
    assert np.all((d == 0) | (np.abs(d - 1e-3) <= 1e-12))
    assert np.count_nonzero(d) > 0.1 * d.size


def test_bad_rest_or_reference_shapes_are_errors(inputs):
    from dnapgen_minjerk import MinJerk

    class BadRest(MinJerk):
        def rest(self, plan):
            return plan["t0"][:3], plan["aim"][:3]

    class Short(MinJerk):
        def reference(self, plan, trial, t):
            return tuple(x[:-1] for x in super().reference(plan, trial, t))

    settings = inputs["corrector"].settings()
    with pytest.raises(dnapgen.DnapgenError, match="rest"):
        engine.simulate(**_with(inputs, corrector=BadRest(**settings)))
    with pytest.raises(dnapgen.DnapgenError, match="one value per sample"):
        engine.simulate(**_with(inputs, corrector=Short(**settings)))


def test_time_domain_kernel_sample_buffers_grow(inputs):
    """The time-domain kernel's sample buffers start at the caller's estimate and grow: the
    samples do not depend on it."""
    from dnapgen.engine import _k_tlin, _kernel
    coef = engine.linear_coefficients(inputs["plant"])
    psi = np.asarray(inputs["psi"])
    g = coef[2] * np.asarray(inputs["lam"])
    n = g.size
    z = np.zeros(n)
    res = []
    for cap in (1, 10**6):
        outs = [np.empty(n), np.empty(n), np.empty(n), np.empty(n, bool), np.empty(n, bool)]
        smp = _kernel(_k_tlin)(g, coef[0], coef[1], psi, np.diff(psi), z, z, z,
                               np.zeros(n, np.int64), True, 1.0 / (psi.size - 1), 500.0, 2,
                               10.0, *outs, cap)
        res.append((outs, smp))
    assert res[0][1][0].size > 1000
    for a, b in zip(res[0][0] + list(res[0][1]), res[1][0] + list(res[1][1])):
        assert np.array_equal(a, b)


def test_an_unwritten_ballistic_sample_shows_as_nan(inputs, monkeypatch):
    """A sample no source wrote is NaN, not stale memory, and the engine's final check turns it
    into an error instead of returning it."""
    monkeypatch.setattr(engine._NodeSamples, "write", lambda self, *a, **k: None)
    seen = {}
    real = engine._check_finite
    monkeypatch.setattr(engine.batch, "_check_finite", lambda s: (seen.update(s), real(s)))
    with pytest.raises(engine.DnapgenError, match="non-finite theta"):
        engine.simulate(**inputs)
    ball = seen["phase"] == engine.PHASE_BALLISTIC
    # most ballistic samples lie in the zeta-node intervals (the share depends on the
    # profile's draws: 0.49 on p50-minjerk, the rest in the first table segment)
    assert np.isnan(seen["theta"][ball]).sum() > 0.3 * ball.sum()
    assert not np.isnan(seen["theta"][~ball]).any()


class _Poisoned:
    """A plant or corrector that returns NaN for one value of one of its methods, in calls
    whose output has more than ``min_size`` values (blocks of samples, not the per-trial
    calls or the engine's probe of the plant); the rest is the real component."""

    def __init__(self, real, method, index=0, which=None, min_size=0):
        self._real, self._method, self._index, self._which = real, method, index, which
        self._min_size = min_size

    def __getattr__(self, name):
        attr = getattr(self._real, name)
        if name != self._method:
            return attr

        def poisoned(*a, **k):
            out = attr(*a, **k)
            parts = list(out) if isinstance(out, tuple) else [out]
            j = 0 if self._which is None else self._which
            arr = np.array(parts[j], float, copy=True)
            if arr.size > self._min_size:
                arr.reshape(-1)[min(self._index, arr.size - 1)] = np.nan
            parts[j] = arr
            return tuple(parts) if isinstance(out, tuple) else parts[0]
        return poisoned


@pytest.mark.parametrize("part,method,which,column", [
    ("plant", "forward", None, "accel"),      # a ballistic sample's acceleration
    ("corrector", "reference", 1, "omega"),   # a moving corrective sample
    ("plant", "inverse", None, "torque"),     # a moving corrective sample's torque
    ("corrector", "rest", 1, "theta"),        # the samples at rest of one trial
])
def test_every_kind_of_sample_is_checked_for_non_finite_values(inputs, part, method, which,
                                                                column):
    """The engine's finiteness check reads the blocks it writes, not the finished columns: a
    NaN from any source of samples (ballistic acceleration, the corrector's reference, the
    plant's inverse, the rest values) is the one-line error naming its column."""
    tr, _ = engine.simulate(**inputs)
    n = tr["mt"].size
    if method == "rest":  # a trial with samples at rest, so that its rest value is written
        i = int(np.flatnonzero(tr["t_rest"] < tr["mt"] - tr["latency"] - 0.01)[0])
        poisoned = _Poisoned(inputs[part], method, index=i, which=which)
    else:  # one sample of the first block
        poisoned = _Poisoned(inputs[part], method, index=5, which=which, min_size=n)
    with pytest.raises(engine.DnapgenError, match=f"non-finite {column}"):
        engine.simulate(**_with(inputs, **{part: poisoned}))

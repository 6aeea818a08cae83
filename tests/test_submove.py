"""The submove corrector: superposed submovements, exact rest, continuity, the stop rule,
Meyer's amplitude-proportional noise, latency in MT, determinism, and the calibration seam."""

import math
import textwrap

import numpy as np
import pytest

import dnapgen
from dnapgen import engine
from dnapgen.generate import Plan
from dnapgen.plugins import Manager
from dnapgen_submove import K_MAX, SubMove, _reference_numpy
from dnapgen_submove.model import chain, zone

PROFILE = "default"


def _plan_of(corr, n=400, seed=3, D=0.5, W=0.05):
    rng = np.random.default_rng(seed)
    u = rng.uniform(size=(n, corr.n_uniforms))
    ts = np.full(n, 0.4)
    th = rng.uniform(0.2, 0.45, n)
    om = rng.uniform(0.0, 0.8, n)
    ac = rng.uniform(-3.0, 1.0, n)
    return corr.plan(t_switch=ts, theta=th, omega=om, accel=ac, D=np.full(n, D),
                     W=np.full(n, W), uniforms=u), (th, om, ac)


@pytest.fixture(scope="module")
def corr():
    return SubMove(**dnapgen.load_profile(PROFILE).corrector["settings"])


def test_compiled_reference_equals_numpy_and_rests_exactly(corr):
    plan, _ = _plan_of(corr)
    n = plan["t0"].size
    rows = np.repeat(np.arange(n), 300)
    t = np.tile(np.linspace(0.35, 4.0, 300), n)
    a = corr.reference(plan, rows, t)
    b = _reference_numpy(plan, rows, t)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    t_rest, th_rest = corr.rest(plan)
    tr = np.repeat(t_rest, 5) + np.tile([0.0, 1e-9, 0.01, 0.3, 5.0], n)
    th, om, ac = corr.reference(plan, np.repeat(np.arange(n), 5), tr)
    assert np.array_equal(th, np.repeat(th_rest, 5))
    assert not om.any() and not ac.any()


def test_reference_starts_at_the_switch_state_and_is_c2(corr):
    plan, (th0, om0, ac0) = _plan_of(corr)
    n = th0.size
    x, v, a = corr.reference(plan, np.arange(n), plan["t0"])
    np.testing.assert_allclose(x, th0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, om0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a, ac0, rtol=0, atol=1e-9)
    # velocity and acceleration are the derivatives of position (central differences), and
    # nothing jumps at the submovement boundaries (onsets and ends)
    h = 1e-5
    S, T, active = plan["S"], plan["T"], plan["n_sub"]
    checked = 0
    for k in range(1, K_MAX):
        on = np.flatnonzero(k < active)
        if not on.size:  # no trial makes this many submovements
            continue
        for tk in (S[k, on], S[k, on] + T[k, on], plan["t0"][on] + T[0, on]):
            def jump(e):
                return np.abs(corr.reference(plan, on, tk + e)[2] - corr.reference(plan, on, tk - e)[2])
            # continuous: the change across the boundary shrinks with the gap (a jump would not)
            assert np.all(jump(h / 10) <= jump(h) / 10 * 1.5 + 1e-9)
            xm, vm, am = corr.reference(plan, on, tk - h)
            xp, vp, ap = corr.reference(plan, on, tk + h)
            x0, v0, a0 = corr.reference(plan, on, tk)
            np.testing.assert_allclose((xp - xm) / (2 * h), v0, atol=1e-6 * (1 + np.abs(v0).max()))
            # a central difference of velocity is off by at most h x the largest jerk
            A_, T_, c = plan["A"][1:, on], T[1:, on], plan["coef"][:, on]
            T0 = T[0, on]
            jerk = (60 * np.abs(A_) / T_**3).sum(axis=0) + (
                6 * np.abs(c[3]) + 24 * np.abs(c[4]) * T0 + 60 * np.abs(c[5]) * T0**2)
            assert np.all(np.abs((vp - vm) / (2 * h) - a0) <= h * jerk + 1e-9)
            checked += on.size
    assert checked > 100


def test_corrections_stop_inside_the_acceptance_zone_or_at_k_max(corr):
    import attrs
    corr = attrs.evolve(corr, see_sd=0.0)  # the endpoint seen as it is
    plan, _ = _plan_of(corr, n=3000)
    n_sub = plan["n_sub"]
    err = np.abs(plan["final"] - 0.5)
    half = zone(0.05, attrs.asdict(corr))
    assert np.all(err[n_sub < corr.k_max] <= half + 1e-15)
    # the zone corrects what it should: some endpoints end inside it, others were corrected
    assert np.any(err[n_sub < corr.k_max] <= half / 2)
    assert n_sub.min() >= 1 and (n_sub > 1).any()
    # onsets: each after the previous one's peak speed (T/2) plus a positive delay
    S, T = plan["S"], plan["T"]
    for k in range(1, K_MAX):
        on = k < n_sub
        assert np.all(S[k, on] > S[k - 1, on] + T[k - 1, on] / 2)


def test_endpoint_noise_is_proportional_to_the_speed_of_the_movement_completed():
    """Meyer et al. (1988): endpoint SD = speed_sd x distance / time of the movement the
    submovement completes; the first completes the primary (from onset at 0, the switch at
    t0 and E0, to its own end)."""
    s = dict(gain=1.0, speed_sd=0.1, aim_sd=0.0, see_sd=0.0, accept=1.0, dur_a=0.3, dur_b=0.0,
             dur_sd=0.0, dur_min=0.05, delay_median=0.1, delay_sd=0.0)
    n = 20000
    z = np.random.default_rng(1).standard_normal((n, K_MAX, 5))
    W = np.full(n, 0.05)
    for D, t0 in ((1.0, 0.4), (0.25, 0.4), (1.0, 0.9)):
        E0 = np.full(n, 0.7 * D)
        _, T, A, _ = chain(E0, np.full(n, t0), np.full(n, D), W, s, z, 1)
        want = 0.1 * D / (t0 + 0.3)  # the plan reaches D exactly, in 0.3 s
        assert np.all(T[0] == 0.3)
        sd = np.std(E0 + A[0] - D)
        assert sd == pytest.approx(want, rel=4 / np.sqrt(2 * n))  # SE of an SD: sd / sqrt(2n)
    # a later submovement: its own amplitude over its own duration
    _, T, A, act = chain(np.full(n, 0.0), np.zeros(n), np.full(n, 1.0), W,
                         {**s, "speed_sd": 0.0, "gain": 0.5}, z, 2)
    assert np.all(act[1])  # half way: always outside the target
    _, _, A2, _ = chain(np.full(n, 0.0), np.zeros(n), np.full(n, 1.0), W,
                        {**s, "gain": 0.5}, z[:, :, :], 2)
    # second plan 0.5 x (1 - E1); E1 = 0.5 + noise1, so the second's own speed varies slightly
    plan2 = 0.5 * (1.0 - A2[0])
    resid = A2[1] - plan2
    np.testing.assert_allclose(np.std(resid / (np.abs(plan2) / 0.3)), 0.1, rtol=4 / np.sqrt(2 * n))


def test_seen_endpoint_decides_and_misses_follow_from_it():
    """With no error of seeing every endpoint that stops before k_max is inside the acceptance
    zone; with one, some stop outside (misses) and some inside are corrected again."""
    base = dict(gain=0.8, speed_sd=0.15, aim_sd=0.2, accept=1.0, dur_a=0.2, dur_b=0.1,
                dur_sd=0.2, dur_min=0.05, delay_median=0.1, delay_sd=0.3)
    n = 40000
    z = np.random.default_rng(2).standard_normal((n, K_MAX, 5))
    D, W = np.full(n, 0.5), np.full(n, 0.05)
    E0 = np.full(n, 0.35)
    out = {}
    for see in (0.0, 0.015):  # 0.3 of the target's width, in the unit of D
        _, _, A, act = chain(E0, np.full(n, 0.4), D, W, {**base, "see_sd": see}, z, K_MAX)
        final = E0 + A.sum(axis=0)
        stopped = act.sum(axis=0) < K_MAX
        out[see] = np.mean(np.abs(final[stopped] - 0.5) > 0.025)
    assert out[0.0] == 0.0
    assert out[0.015] > 10 / n  # misses happen, and the count is far from zero


def test_dwell_mean_grows_with_the_task_difficulty():
    import attrs
    corr = SubMove(**{**dnapgen.load_profile(PROFILE).corrector["settings"], "dwell_a": -3.0,
                      "dwell_b": 0.4, "dwell_sd": 0.5, "early_a": 0.0, "early_b": 0.0})
    n = 20000
    for D, W in ((0.5, 0.2), (0.5, 0.025)):
        plan, _ = _plan_of(corr, n=n, D=D, W=W)
        dwell = plan["end"] - plan["t_rest"]
        ID = np.log2(2 * D / W)
        want = np.exp(-3.0 + 0.4 * ID)
        se = want * np.sqrt(np.exp(0.5 ** 2) - 1) / np.sqrt(n)  # SD of the lognormal / sqrt(n)
        assert abs(dwell.mean() - want) < 4 * se
    assert attrs.has(SubMove)


def test_early_selections_come_after_the_last_peak_near_the_endpoint():
    """With a share p of early selections, that share of trials ends before its last
    submovement has come to rest: after the last submovement's peak speed and once the
    minimum-jerk share of its amplitude still to go is at most EARLY_SHORT W, uniformly in
    the rest of it. The others rest for the dwell, exactly as without early selections."""
    from dnapgen_submove import EARLY_SHORT, _last, early_share, early_window

    st = {k: v for k, v in dnapgen.load_profile(PROFILE).corrector["settings"].items()
          if k != "diagnostics"}
    D, W, n = 0.5, 0.1, 20000
    ID = math.log2(2 * D / W)
    a, b = 1.0, -0.5  # the share at ID 3.32: 1 / (1 + exp(0.66)) = 0.34
    p = 1.0 / (1.0 + math.exp(-(a + b * ID)))
    assert early_share(a, b, ID) == pytest.approx(p, rel=1e-12)
    assert early_share(0.0, 0.0, ID) == 0.0
    plan, _ = _plan_of(SubMove(**{**st, "early_a": a, "early_b": b}), n=n, D=D, W=W)
    none, _ = _plan_of(SubMove(**{**st, "early_a": 0.0, "early_b": 0.0}), n=n, D=D, W=W)
    early = plan["end"] < plan["t_rest"]
    assert abs(early.mean() - p) < 4 * math.sqrt(p * (1 - p) / n)
    # the late ones: the same rest and a dwell drawn from the uniform's part above p
    assert np.array_equal(plan["t_rest"], none["t_rest"])
    assert np.all(plan["end"][~early] >= plan["t_rest"][~early])
    S, T, A = plan["S"], plan["T"], plan["A"]
    act = np.arange(A.shape[0])[:, None] < plan["n_sub"]  # the first n_sub are made
    u_e, T_last = early_window(T, A, act, np.full(n, W))
    S_last = _last(S, act)
    u = (plan["end"][early] - S_last[early]) / T_last[early]
    assert np.all(u >= u_e[early] - 1e-12) and np.all(u < 1.0)
    v = (u - u_e[early]) / (1.0 - u_e[early])
    assert abs(v.mean() - 0.5) < 4 * math.sqrt(1 / 12 / v.size)
    # the window's start: past the peak, and where the minimum-jerk share left is EARLY_SHORT W
    A_last = np.abs(_last(A, act))
    left = 1.0 - u_e ** 3 * (10.0 - 15.0 * u_e + 6.0 * u_e ** 2)
    far = EARLY_SHORT * W / A_last < 0.5  # a share to go below what is left at the peak
    assert np.all(u_e >= 0.5)
    assert np.allclose(left[far] * A_last[far], EARLY_SHORT * W, rtol=1e-6)
    assert np.all(u_e[~far] <= 0.5 + 1e-8)


def test_early_share_law_is_recovered():
    from dnapgen_submove.calibrate import _early_fit

    rng = np.random.default_rng(8)
    n = 6000
    ID = rng.uniform(1.0, 6.0, n)
    p = 1.0 / (1.0 + np.exp(-(2.0 - 1.0 * ID)))
    rest = np.where(rng.uniform(size=n) < p, 0.0, 0.2)
    a, b = _early_fit(rest, ID)
    # maximum likelihood: SEs about 0.09 and 0.03 at this n
    assert a == pytest.approx(2.0, abs=0.35) and b == pytest.approx(-1.0, abs=0.12)
    assert _early_fit(np.full(10, 0.1), np.linspace(1, 5, 10)) == (0.0, 0.0)


def test_calibration_fits_recover_known_laws():
    from dnapgen_submove.calibrate import _dwell_fit, _noise_fit
    rng = np.random.default_rng(4)
    n = 4000
    ID = rng.uniform(1, 6, n)
    sd = 0.6
    rest = np.exp(-3.5 + 0.5 * ID) * np.exp(sd * rng.standard_normal(n) - sd * sd / 2)
    a, b, s_ = _dwell_fit(rest, ID)
    assert a == pytest.approx(-3.5, abs=0.1) and b == pytest.approx(0.5, abs=0.03)
    assert s_ == pytest.approx(sd, rel=0.15)
    W = rng.choice([0.02, 0.05, 0.2], n)
    v = rng.uniform(0.05, 2.0, n)
    r = np.sqrt((0.25 * W) ** 2 + (0.12 * v) ** 2) * rng.standard_normal(n)
    aim, spd = _noise_fit(r, v, W)
    # maximum likelihood: SE about sd / sqrt(2 n) for each, a few times that
    assert aim == pytest.approx(0.25, rel=0.1) and spd == pytest.approx(0.12, rel=0.05)


def test_mt_is_latency_plus_movement_plus_dwell_and_chunks_do_not_matter():
    prof = dnapgen.load_profile(PROFILE)
    st = dict(prof.corrector["settings"], latency_median=0.2, latency_sd=0.3)
    import attrs
    prof = attrs.evolve(prof, corrector={"name": "submove", "settings": st})
    tasks = [(0.5, 0.1), (1.0, 0.05)]
    a = dnapgen.generate(prof, tasks=tasks, trials=30, seed=5, chunk_size=7)
    b = dnapgen.generate(prof, tasks=tasks, trials=30, seed=5, chunk_size=1000)
    assert a.trials.equals(b.trials) and a.samples.equals(b.samples)
    tr, sa = a.trials, a.samples
    last_t = sa.groupby("trial")["t"].max().to_numpy()
    assert np.all(tr.latency > 0)
    # samples on the 500 Hz grid up to the first at or after the end of the movement (dwell
    # included)
    gap = last_t - (tr.mt - tr.latency).to_numpy()
    assert np.all(gap >= -1e-12) and np.all(gap < 1 / 500)
    # the latency is lognormal with median 0.2 s: the sample median within a few SEs
    med = np.median(tr.latency)
    assert abs(np.log(med / 0.2)) < 4 * 0.3 * 1.25 / np.sqrt(tr.shape[0])
    # the plant equation holds on every sample (rotary: J accel + beta omega = torque)
    J, beta = prof.plant["params"]["J"], prof.plant["params"]["beta"]
    resid = J * sa.accel + beta * sa.omega - sa.torque
    assert np.max(np.abs(resid)) <= 1e-9 * np.max(np.abs(sa.torque))


def test_default_settings_build_and_bad_settings_are_named():
    SubMove()
    with pytest.raises(ValueError, match="k_max"):
        SubMove(k_max=99)
    with pytest.raises(ValueError, match="dur_min"):
        SubMove(dur_min=0)


def test_fit_calibrates_any_corrector_through_its_calibrate(tmp_path, sd3):
    d = tmp_path / "pd"
    d.mkdir()
    (d / "probe.py").write_text(textwrap.dedent("""
        import attrs, numpy as np
        import dnapgen
        from dnapgen_minjerk import MinJerk

        SEEN = []

        @attrs.frozen(kw_only=True)
        class Probe(MinJerk):
            name = "probe"

            @staticmethod
            def calibrate(data):
                SEEN.append(data)
                mt = np.asarray(data.durations)[:, 2]
                return {"mt_a": float(mt.mean()), "mt_b": 0.0, "diagnostics": {"n": len(data.trials)}}

        @dnapgen.hookimpl
        def dnapgen_register_correctors(register):
            register.corrector("probe", Probe)
    """))
    m = Manager(d)
    prof = dnapgen.fit_profile([sd3], scale=0.0025, unit="rad", corrector="probe", manager=m)
    mod = m.components["corrector"]["probe"].obj
    import sys
    data = sys.modules[mod.__module__].SEEN[0]
    assert prof.corrector["name"] == "probe"
    assert prof.corrector["settings"]["mt_a"] == pytest.approx(np.mean(data.durations[:, 2]))
    assert prof.diagnostics["corrector"] == {"n": len(data.trials)}
    assert data.fs == 500.0 and data.unit == "rad" and data.lam.size == len(data.trials)
    assert set(data.even) | set(data.odd) == set(range(len(data.trials)))


def test_calibrate_that_returns_bad_settings_is_a_one_line_error(tmp_path, sd3):
    d = tmp_path / "pd"
    d.mkdir()
    (d / "badcal.py").write_text(textwrap.dedent("""
        import dnapgen
        from dnapgen_minjerk import MinJerk

        class Bad(MinJerk):
            @staticmethod
            def calibrate(data):
                return {"no_such_setting": 1.0}

        @dnapgen.hookimpl
        def dnapgen_register_correctors(register):
            register.corrector("badcal", Bad)
    """))
    with pytest.raises(dnapgen.DnapgenError, match="badcal.*no_such_setting"):
        dnapgen.fit_profile([sd3], scale=0.0025, unit="rad", corrector="badcal", manager=Manager(d))


def test_acceptance_zone_is_a_power_law_of_the_width():
    s = {"accept": 0.8, "accept_exp": 0.5, "accept_w_ref": 0.1}
    W = np.array([0.025, 0.1, 0.4])
    # half-width: 0.8 W / 2 (W / 0.1)^0.5 -> shares 0.4, 0.8, 1.6 of the target; the
    # law stops at the whole target (a wider target than the law's share 1 is not over-accepted)
    assert np.allclose(zone(W, s) / (W / 2), [0.4, 0.8, 1.0], rtol=1e-12, atol=0)
    W2 = np.array([0.1 * 1.5625 * 0.999, 0.1 * 1.5625 * 1.001])  # share 1 at W = 0.15625
    assert np.allclose(zone(W2, s) / (W2 / 2), [0.8 * np.sqrt(1.5625 * 0.999), 1.0],
                       rtol=1e-12, atol=0)
    # an explicit share above the whole target at the reference width is kept there
    s2 = {"accept": 1.2, "accept_exp": 0.5, "accept_w_ref": 0.1}
    assert np.allclose(zone(W, s2) / (W / 2), [0.6, 1.2, 1.2], rtol=1e-12, atol=0)
    # exponent 0: one share at every width, the same floats as accept W / 2
    s0 = {"accept": 0.8, "accept_exp": 0.0, "accept_w_ref": 0.1}
    assert np.array_equal(zone(W, s0), 0.8 * W / 2)


@pytest.mark.parametrize("accept, exp", [(0.7, 0.4), (0.9, 0.0)])
def test_zone_law_is_recovered_from_simulated_corrections_and_endpoints(accept, exp):
    """A population of 200 trials per task (3 D x 3 W) made by the chain with a known zone
    law, then the law fitted from its correction counts and final endpoints alone. Over seeds
    the fit scatters by about 0.01 in the share and 0.02 in the exponent (its fine grid is
    0.025 in log share, 0.018 in exponent), so the bounds are about four of those."""
    from dnapgen_submove.calibrate import _zone_law

    st = dnapgen.load_profile(PROFILE).corrector["settings"]
    n = 200
    rng = np.random.default_rng(11)
    D, W = (g.ravel() for g in np.meshgrid([0.25, 0.5, 1.0], [0.05, 0.1, 0.2]))
    D, W, task = np.repeat(D, n), np.repeat(W, n), np.repeat(np.arange(9), n)
    x0 = D - np.abs(rng.normal(0.0, 2.0, D.size)) * W  # primaries that stop short
    t0 = np.full(D.size, 0.5)
    truth = {**st, "accept": accept, "accept_exp": exp, "accept_w_ref": 0.1, "see_sd": 0.005}
    z = rng.standard_normal((D.size, K_MAX, 5)).clip(-4, 4)
    _, _, A, active = chain(x0, t0, D, W, truth, z, K_MAX)
    n_rec = active[1:].sum(axis=0).astype(float)
    e = (x0 + A.sum(axis=0) - D) / W
    hit = np.abs(e) <= 0.5
    reps = 10  # the fit's own draws, independent of the population's
    zz = np.random.default_rng(12).standard_normal((reps * D.size, K_MAX, 5)).clip(-4, 4)
    a, q, w_ref = _zone_law(*(np.tile(v, reps) for v in (x0, t0, D, W)), dict(truth), zz,
                            np.tile(task, reps), n_rec, task, e[hit], task[hit])
    assert w_ref == pytest.approx(0.1, rel=1e-12)  # geometric mean of 0.05, 0.1, 0.2
    assert abs(a - accept) < 0.04
    assert abs(q - exp) < 0.08


def test_detected_corrections_are_the_ones_the_segmentation_can_see():
    """Simulated trials drawn on the grid and segmented as a recorded trial: a primary of
    0.3 in 0.5 s (peak speed 1.125) ends at rest 0.2 short of the target; each submovement
    then travels half the remaining error in 0.3 s (peak speed 1.875 A / 0.3 s), so the
    corrections after the first have peak speeds 0.31, 0.16, 0.08, 0.04, 0.02. With 0.3 s
    delays they are separate, and exactly the two above 10 % of the trial's peak speed
    (0.11) make peaks of their own; with no delay each starts at the previous one's peak
    speed, their speeds add up to one falling profile and none is seen."""
    from dnapgen_submove.calibrate import _detected

    fs = 500.0
    t = np.arange(int(0.5 * fs) + 1) / fs
    y = t / 0.5
    pre = 0.3 * y ** 3 * (10 + y * (-15 + 6 * y))
    rec = [{"pre": pre[:-1], "base": 0.0, "x0": pre[-1], "t0": 0.5, "D": 0.5, "W": 0.01,
            "om": 0.0, "ac": 0.0}] * 3
    s = dict(gain=0.5, speed_sd=0.0, aim_sd=0.0, see_sd=0.0, accept=0.01, dur_a=0.3,
             dur_b=0.0, dur_sd=0.0, dur_min=0.05, delay_median=0.3, delay_sd=0.0, k_max=K_MAX)
    z = np.zeros((3, K_MAX, 5))
    _, _, A, active = chain(np.full(3, pre[-1]), np.full(3, 0.5), np.full(3, 0.5),
                            np.full(3, 0.01), s, z, K_MAX)
    assert np.all(active[1:].sum(axis=0) == K_MAX - 1)  # planned: every pass
    assert np.allclose(A[:, 0], 0.2 * 0.5 ** np.arange(1, K_MAX + 1), rtol=1e-12)
    assert np.all(_detected(rec, fs, s, z) == 2)
    assert np.all(_detected(rec, fs, {**s, "delay_median": 0.0}, z) == 0)


def test_calibration_warnings_name_the_scaled_and_the_raw_values():
    from dnapgen_submove.calibrate import TIMING_FACTOR_LOW, calibration_warnings

    assert calibration_warnings(TIMING_FACTOR_LOW, (0.5, 0.6), 0.40, 0.41) == []
    (w,) = calibration_warnings(0.0, (0.532, 0.634), 0.410, 0.371)
    assert "dur_sd 0.000, raw 0.532" in w and "delay_sd 0.000, raw 0.634" in w
    assert "0.410 s within tasks against the recorded 0.371 s even with none" in w
    (w,) = calibration_warnings(0.2, (0.5, 0.25), 0.3, 0.3)
    assert "scaled to 0.20" in w and "dur_sd 0.100" in w and "even with none" not in w
    # a recorded miss rate out of reach of the error of seeing, by more than one SE
    assert calibration_warnings(0.5, (0.5, 0.5), 0.3, 0.3, 0.05, 0.041, 2.0, miss_tol=0.02) == []
    (w,) = calibration_warnings(0.5, (0.5, 0.5), 0.3, 0.3, 0.05, 0.039, 2.0, miss_tol=0.02)
    assert "miss rate 0.039 against the recorded 0.050" in w and "at its bound (2 in the profile's unit, a quarter" in w
    assert calibration_warnings(0.5, (0.5, 0.5), 0.3, 0.3, 0.0, 0.0, 0.0, miss_tol=0.02) == []
    # endpoint noise scaled so that the corrections converge; misses above the tolerance
    (w,) = calibration_warnings(0.5, (0.5, 0.5), 0.3, 0.3, 0.02, 0.02, 0.0, 0.5, (0.6, 0.4), 0.03)
    assert "endpoint noise scaled to 0.50" in w and "aim_sd 0.300, raw 0.600" in w
    assert "speed_sd 0.200, raw 0.400" in w and "recorded 0.020 of trials" in w
    (w,) = calibration_warnings(0.5, (0.5, 0.5), 0.3, 0.3, 0.02, 0.051, 0.0, 1.0, (0.6, 0.4), 0.03)
    assert "miss rate 0.051 against the recorded 0.020: the profile misses more often" in w
    assert calibration_warnings(0.5, (0.5, 0.5), 0.3, 0.3, 0.02, 0.049, 0.0, 1.0, (0.6, 0.4), 0.03) == []


def test_miss_tolerance_is_two_binomial_standard_errors():
    from dnapgen_submove.calibrate import _miss_tolerance

    assert math.isclose(_miss_tolerance(0.1, 100), 2 * math.sqrt(0.1 * 0.9 / 100), rel_tol=1e-12)
    # no recorded miss: the rate of one miss in n
    assert math.isclose(_miss_tolerance(0.0, 50), 2 * math.sqrt(0.02 * 0.98 / 50), rel_tol=1e-12)


def test_endpoint_noise_the_corrections_cannot_converge_with_is_scaled_down(monkeypatch, sd3):
    """Segments that overstate the endpoint noise (here the measured aim and speed noise
    times 3) make corrections that do not land in the target within ``k_max``
    submovements: unscaled, the fitted subject misses about 15 % of P50's tasks against the
    recorded 1.3 %. The calibration scales both noises by one factor until the model misses
    as often as the recording, says so with the measured values beside the scaled ones, and
    the generated population hits within 3 points of the recording."""
    import dnapgen_submove.calibrate as cal

    measured = cal._segment_settings
    raw = {}

    def noisy(seg, fs):
        st = measured(seg, fs)
        st["aim_sd"] *= 3.0
        st["speed_sd"] *= 3.0
        raw.update(st)  # copies of the values the calibration starts from
        return st

    monkeypatch.setattr(cal, "_segment_settings", noisy)
    fit = dnapgen.fit_profile([sd3], scale=0.0025, unit="rad", progress=False)
    st = fit.corrector["settings"]
    diag = fit.diagnostics["corrector"]
    f = diag["endpoint_noise_factor"]
    assert 0.0 < f < 0.9
    assert math.isclose(st["aim_sd"], f * raw["aim_sd"], rel_tol=1e-9)
    assert math.isclose(st["speed_sd"], f * raw["speed_sd"], rel_tol=1e-9)
    assert any(f"endpoint noise scaled to {f:.2f}" in w and f"raw {raw['aim_sd']:.3f}" in w
               for w in fit.diagnostics["warnings"])
    rec = diag["recorded_miss_rate"]
    assert diag["simulated_miss_rate"] <= rec + cal._miss_tolerance(rec, 75) + 1e-12
    tasks = [(D, W) for D in (0.25, 0.5, 1.0) for W in (0.05, 0.1, 0.2)]
    hit = dnapgen.generate(fit, tasks=tasks, trials=300, seed=4).trials.hit.mean()
    assert hit >= 1.0 - rec - 0.03, hit


def test_the_error_of_seeing_does_not_grow_with_the_target():
    """Endpoints that scatter in proportion to the target (aim spread in widths, no motor
    noise) and one error of seeing in the unit of D: the edge of a wide target is seen as
    well as a narrow one's, so the wide target is missed less often. An error of seeing in
    target widths would miss both alike."""
    base = dict(gain=1.0, speed_sd=0.0, aim_sd=0.4, accept=1.0, dur_a=0.2, dur_b=0.1,
                dur_sd=0.0, dur_min=0.05, delay_median=0.1, delay_sd=0.0, see_sd=0.006)
    n = 200000
    z = np.random.default_rng(3).standard_normal((n, K_MAX, 5))
    miss = {}
    for W in (0.05, 0.2):
        E0 = np.full(n, 0.5 - 2 * W)
        _, _, A, _ = chain(E0, np.full(n, 0.4), np.full(n, 0.5), np.full(n, W), base, z, K_MAX)
        miss[W] = float(np.mean(np.abs(E0 + A.sum(axis=0) - 0.5) > W / 2))
    assert miss[0.05] > 100 / n
    assert miss[0.2] < 0.5 * miss[0.05]

"""2-D pointing: the perpendicular channel, cursor paths, and the 2-D checks on P50."""

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from dnapgen import lateral, load_profile
from dnapgen.errors import DnapgenError, ProfileError
from dnapgen.examples import P50
from dnapgen.pointing import Plan2D, generate_2d, path, paths, ring, tasks_2d
from dnapgen.profile import Profile
from dnapgen_recorded.readers import read_sd3


def _p50(scale=1.0):
    from dnapgen import report2d
    return report2d.recorded_traces([t for t in read_sd3(P50) if not isinstance(t, Exception)],
                                    scale)


def _raw_traces(path, scale):
    """Each trial's x, y from the .sd3 lines, in the frame of the line from its first sample
    to its target centre (independent of the readers)."""
    lines = [ln for ln in open(path).read().splitlines() if ln.strip()][2:]
    out = []
    for i in range(0, len(lines), 3):
        rows = [ln.split(",") for ln in lines[i:i + 3]]
        x, y = (np.array([float(v) for v in r[17:] if v.strip()]) * scale for r in rows[1:])
        tx, ty = float(rows[0][14]) * scale, float(rows[0][15]) * scale
        along, perp, D = lateral.frame(x, y, (x[0], y[0]), (tx, ty))
        out.append({"along": along, "perp": perp, "D": D, "W": float(rows[0][10]) * scale})
    return out


def test_power_coefficients_match_legendre_basis():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(5, lateral.K_SHAPE))
    z = np.linspace(0, 1, 37)
    want = lateral.basis(z) @ s.T
    P = lateral.power_coefficients(s)
    got = np.array([np.polynomial.polynomial.polyval(z, p) for p in P]).T
    np.testing.assert_allclose(got, want, atol=1e-12)
    # the basis is z (1 - z) P_k(2z - 1) with numpy's Legendre polynomials
    np.testing.assert_allclose(lateral.basis(z)[:, 3], z * (1 - z) * npleg.legval(2 * z - 1, [0, 0, 0, 1]),
                               atol=1e-14)


def _synthetic_block():
    lat = dict(load_profile("default").lateral)
    lat["component_sd_model"] = [[-2.0, -0.8, -0.1], [-2.5, -0.3, 0.0]] + \
        [[-4.0, 0.0, 0.0]] * (len(lat["components"]) - 2)
    lat["endpoint_sd_model"] = [-1.5, 0.0, 1.0]
    lat["endpoint_mean_per_W"] = 0.05
    lat["final_sd_model"] = [-2.0, 0.0, 1.0]
    lat["final_offset_correlation"] = 0.5
    return lat


def test_fit_lateral_recovers_a_known_channel():
    """Curves drawn from a known block, sampled like a recording (along-axis progress with a
    hold at the start and an overshoot), are fitted back: mean shape, endpoint offset and the
    sd models' D and W dependence within their sampling error."""
    lat = _synthetic_block()
    rng = np.random.default_rng(4)
    n = 6000
    D = rng.choice([0.25, 0.5, 1.0], n)
    W = rng.choice([0.05, 0.1, 0.2], n)
    u = rng.uniform(size=(n, lateral.n_uniforms(lat)))
    e, s, f = lateral.draw(lat, D, W, u)
    t = np.linspace(0, 1, 200)
    prog = np.concatenate([np.zeros(20), 1.08 * np.sin(np.linspace(0, np.pi / 2, 150)),
                           np.linspace(1.08, 1.0, 30)])
    curves = []
    P = lateral.power_coefficients(s)
    for i in range(n):
        theta = prog * D[i] * 0.97
        z = theta / theta.max()  # the model: z relative to the furthest point
        perp = e[i] * z + D[i] * np.polynomial.polynomial.polyval(z, P[i])
        # a corrective phase moves the final offset from e to f after the furthest point
        perp = perp + np.where(np.arange(perp.size) >= 170, f[i] - perp[-1], 0.0)
        curves.append({"along": theta, "perp": perp, "D": D[i], "W": W[i]})
    fit = lateral.fit_lateral(curves)
    np.testing.assert_allclose(fit["shape_mean"], lat["shape_mean"], atol=0.004)
    assert fit["endpoint_mean_per_W"] == pytest.approx(0.05, abs=0.01)
    a, b, c = fit["endpoint_sd_model"]
    assert b == pytest.approx(0.0, abs=0.1) and c == pytest.approx(1.0, abs=0.1)
    assert fit["final_offset_correlation"] == pytest.approx(lat["final_offset_correlation"], abs=0.05)
    assert fit["final_sd_model"][2] == pytest.approx(lat["final_sd_model"][2], abs=0.1)
    # the leading component: direction and sd model
    v0 = np.asarray(fit["components"][0])
    assert abs(v0 @ np.asarray(lat["components"][0])) > 0.99
    a0, b0, c0 = fit["component_sd_model"][0]
    # truncation at 3 sd lowers the sd by 1.3 %: ln 0.987 = -0.013
    assert a0 == pytest.approx(-2.0 - 0.013, abs=0.1)
    assert b0 == pytest.approx(-0.8, abs=0.1) and c0 == pytest.approx(-0.1, abs=0.1)


def test_path_geometry_start_end_and_frame():
    p = paths([(100, 200), (500, 500)], [(500, 200), (300, 100)], [40, 20], seed=3)
    for i, (s, t) in enumerate([((100, 200), (500, 200)), ((500, 500), (300, 100))]):
        q = p[i]
        assert q["x"][0] == pytest.approx(s[0], abs=1e-9) and q["y"][0] == pytest.approx(s[1], abs=1e-9)
        assert q["x"][-1] == pytest.approx(p.trials["end_x"][i], abs=1e-9)
        assert q["y"][-1] == pytest.approx(p.trials["end_y"][i], abs=1e-9)
        d = np.subtract(t, s) / np.hypot(*np.subtract(t, s))
        dx, dy = q["x"] - s[0], q["y"] - s[1]
        np.testing.assert_allclose(dx * d[0] + dy * d[1], q["along"], atol=1e-9)
        np.testing.assert_allclose(-dx * d[1] + dy * d[0], q["perp"], atol=1e-9)
        # along-axis motion is the 1-D engine's theta in output units (scale 0.0025 rad/px)
        np.testing.assert_allclose(q["along"], q["theta"] / 0.0025, rtol=1e-12)
        assert p.trials["target_x"][i] == pytest.approx(t[0]) and p.trials["target_y"][i] == pytest.approx(t[1])


def test_same_seed_same_paths_whatever_the_chunks():
    tasks = ring(9, 400, 40, centre=(960, 540))
    plan = Plan2D("default", tasks, trials=3, seed=11)
    whole = plan.chunk(0, plan.n_trials)
    parts = [plan.chunk(a, min(a + 5, plan.n_trials)) for a in range(0, plan.n_trials, 5)]
    for k in ("x", "y", "perp"):
        joined = np.concatenate([c.samples[k] for c in parts])
        assert joined.tobytes() == whole.samples[k].tobytes()
    again = Plan2D("default", tasks, trials=3, seed=11).chunk(0, plan.n_trials)
    assert again.samples["x"].tobytes() == whole.samples["x"].tobytes()
    other = Plan2D("default", tasks, trials=3, seed=12).chunk(0, plan.n_trials)
    assert other.samples["x"].size != whole.samples["x"].size or \
        not np.array_equal(other.samples["x"], whole.samples["x"])


def test_ring_is_iso_sequence():
    tasks = ring(9, 400, 40, centre=(0, 0))
    assert len(tasks) == 9
    starts = np.array([t.start for t in tasks])
    assert np.allclose(np.hypot(starts[:, 0], starts[:, 1]), 200)
    # every target is the next start and every chord spans 4 of 9 steps (160 degrees)
    for a, b in zip(tasks[:-1], tasks[1:]):
        assert a.target == b.start
    chord = 400 * np.sin(np.pi * 4 / 9)
    assert all(t.distance == pytest.approx(chord) for t in tasks)
    with pytest.raises(DnapgenError, match="odd"):
        ring(8, 400, 40)


@pytest.mark.parametrize("args,msg", [
    (([(0, 0)], [(0, 0)], [10]), "coincide"),
    (([(0, 0)], [(10, 0)], [25]), "twice"),
    (([(0, 0)], [(10, 0), (5, 5)], [2]), "as many"),
    ((["a,b"], [(10, 0)], [2]), "X,Y"),
])
def test_bad_tasks_are_one_line_errors(args, msg):
    with pytest.raises(DnapgenError, match=msg):
        tasks_2d(*args)


def test_profile_without_lateral_is_a_clear_error():
    d = load_profile("default").to_dict()
    d.pop("lateral")
    prof = Profile.from_dict(d)
    with pytest.raises(ProfileError, match="lateral"):
        path((0, 0), (400, 0), 40, profile=prof)
    d["lateral"] = {"K": 2}
    with pytest.raises(ProfileError, match="lateral"):
        Profile.from_dict(d)


def test_rescaled_profile_gives_the_same_paths():
    """The block's units: a profile re-expressed k times smaller with the scale k times
    smaller draws the same paths (up to rounding)."""
    prof = load_profile("default")
    k = 0.25
    small = prof.rescaled(k, "quarter-rad")
    a = path((0, 0), (300, 120), 30, profile=prof, seed=2)
    b = path((0, 0), (300, 120), 30, profile=small, seed=2, scale=0.0025 * k)
    assert a["x"].size == b["x"].size
    np.testing.assert_allclose(b["x"], a["x"], atol=1e-6)
    np.testing.assert_allclose(b["y"], a["y"], atol=1e-6)


def test_p50_2d_checks_hold():
    """The issue's 2-D checks on the shipped recording: generated (20 per recorded trial's
    geometry) vs recorded max |perp| / D median and IQR, endpoint SD across the axis and the
    along/across ratio within x0.67-1.5, effective throughput within 15 %."""
    from dnapgen import report2d
    res = report2d.against_recording(_p50(), trials_per_trial=20, seed=0)
    c = res["comparison"]
    for k in ("max_dev_median", "max_dev_iqr", "endpoint_sd_across", "along_across_ratio"):
        assert 0.67 <= c[k]["ratio"] <= 1.5, (k, c[k])
    assert abs(c["effective_throughput"]["rel_error"]) <= 0.15
    assert c["perp_profile_rms_diff_over_D"] < 0.02


def test_generate_2d_tables():
    pop = generate_2d("default", ring(5, 300, 30), trials=2, seed=0)
    assert {"x", "y", "along", "perp"} <= set(pop.samples.columns)
    assert {"start_x", "end_perp", "width"} <= set(pop.trials.columns)
    assert len(pop.trials) == 10


def test_fit_reads_the_channel_from_readers_perp_fields():
    """The readers' trials (theta and perp across the from->to axis from the first sample,
    target_perp the target's offset) give the same block as the raw x, y traces in the
    start -> target frame, and dnapgen fit stores it."""
    scale = 0.0025
    a = lateral.from_recorded([t for t in read_sd3(P50) if not isinstance(t, Exception)], scale)
    b = lateral.fit_lateral(_raw_traces(P50, scale))
    for k in ("shape_mean", "components", "component_sd_model", "endpoint_sd_model",
              "final_sd_model"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-7, atol=1e-9)
    assert a == load_profile("default").lateral
    from types import SimpleNamespace
    assert lateral.from_recorded([SimpleNamespace(theta=np.zeros(3), perp=None)]) is None


def test_1d_columns_are_the_engines_bit_for_bit():
    from dnapgen.generate import Plan
    tasks = tasks_2d([(0, 0), (300, 0)], [(400, 0), (0, 200)], 40)
    c2 = Plan2D("default", tasks, trials=3, seed=9).chunk(0, 6)
    c1 = Plan("default", [(t.distance * 0.0025, t.width * 0.0025) for t in tasks], 3, 9).chunk(0, 6)
    for k in ("t", "theta", "omega", "accel", "torque", "phase"):
        assert c2.samples[k].tobytes() == c1.samples[k].tobytes()
    for k in ("mt", "theta_end", "status"):
        assert c2.trials[k].tobytes() == c1.trials[k].tobytes()


def test_subject_alone_has_exactly_its_paths_in_the_population():
    tasks = ring(5, 400, 40, centre=(960, 540))
    pop = Plan2D("default", tasks, trials=2, seed=3, subjects=3)
    whole = pop.chunk(0, pop.n_trials)
    per = pop.plan.trials_per_subject
    for k in (0, 2):
        alone = Plan2D("default", tasks, trials=2, seed=3, subject=k)
        c = alone.chunk(0, alone.n_trials)
        m = whole.samples["trial"] // per == k
        assert np.array_equal(c.samples["trial"], whole.samples["trial"][m])
        for col in ("t", "x", "y", "along", "perp"):
            assert c.samples[col].tobytes() == whole.samples[col][m].tobytes()
        mt = whole.trials["subject"] == k
        assert c.trials["end_perp"].tobytes() == whole.trials["end_perp"][mt].tobytes()
    # and chunked differently, the population is the same bit for bit
    parts = [pop.chunk(a, min(a + 7, pop.n_trials)) for a in range(0, pop.n_trials, 7)]
    assert np.concatenate([p.samples["x"] for p in parts]).tobytes() == whole.samples["x"].tobytes()


def test_subjects_scatter_across_the_axis_by_their_own_factors():
    """Each subject's final offsets across the axis scatter by its recorded endpoint factor:
    the SD of end_perp per task, pooled over the tasks, divided by the parent's (same tasks,
    one subject = the parent itself), matches that factor within 4 standard errors. A large
    between-subject spread (aim_sd_sd = 1) makes the factors differ clearly."""
    tasks = ring(9, 400, 40, centre=(960, 540))
    n = 150
    parent = Plan2D("default", tasks, trials=n, seed=7)
    subj = Plan2D("default", tasks, trials=n, seed=7, subjects=3,
                  source_options={"aim_sd_sd": 1.0})

    def pooled_sd(tr, sel):
        resid = []
        for k in range(len(tasks)):
            v = tr["end_perp"][sel & (tr["task"] == k)]
            resid.append(v - v.mean())
        r = np.concatenate(resid)
        return np.sqrt(np.sum(r ** 2) / (r.size - len(tasks)))

    tp = parent.chunk(0, parent.n_trials).trials
    sd0 = pooled_sd(tp, np.ones(tp["trial"].size, bool))
    ts = subj.chunk(0, subj.n_trials).trials
    factors = [p.subject["lateral_endpoint_factor"] for p in subj.plan.subject_profiles]
    assert max(factors) / min(factors) > 1.5  # the check below can tell them apart
    dof = n * len(tasks) - len(tasks)
    se = np.sqrt(2 / dof)  # relative SE of a ratio of two SDs (normal approximation)
    for k, fac in enumerate(factors):
        ratio = pooled_sd(ts, ts["subject"] == k) / sd0
        assert abs(ratio / fac - 1) < 4 * se, (k, ratio, fac)
    # the shape spread is the subject's own too, and the 1-D channel still varies by subject
    lat = subj.laterals
    assert lat[0]["component_sd_model"] != lat[1]["component_sd_model"]
    assert lat[0]["shape_mean"] == load_profile("default").lateral["shape_mean"]


def test_point_subjects_on_the_command_line(tmp_path):
    import pandas as pd

    from dnapgen.cli import main
    base = ["point", "--ring", "5", "--width", "40", "--trials", "2", "--seed", "2", "--quiet"]
    assert main(base + ["--subjects", "3", "--out", str(tmp_path / "all/")]) == 0
    assert main(base + ["--subject", "1", "--out", str(tmp_path / "one/")]) == 0
    a = pd.read_csv(tmp_path / "all" / "samples.csv")
    b = pd.read_csv(tmp_path / "one" / "samples.csv")
    a = a[a["trial"].isin(b["trial"].unique())].reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)
    assert set(pd.read_csv(tmp_path / "all" / "trials.csv")["subject"]) == {0, 1, 2}

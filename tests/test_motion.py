"""Motion metrics (dnapgen.motion) on synthetic movements with known answers."""

import numpy as np
import pandas as pd
import pytest
from scipy import optimize

from dnapgen import motion

FS = motion.FS


def minjerk(t, t0, T, A):
    s = np.clip((t - t0) / T, 0, 1)
    return A * (10 * s**3 - 15 * s**4 + 6 * s**5)


def one(th, D, W, target=None):
    X = th[None, :]
    nv = np.array([th.size])
    return motion.measure(X, nv, D=np.array([D]), W=np.array([W]),
                          target=None if target is None else np.array([target]))


def test_single_minjerk_known_onset_end_peak():
    L, T, R, A = 0.3, 0.8, 0.4, 0.5
    t = np.arange(0, L + T + R + 1e-9, 1 / FS)
    m = one(minjerk(t, L, T, A), D=A, W=0.1)
    # speed of minjerk = 30 A/T s^2 (1-s)^2; 5 % of its peak (1.875 A / T) at s1, 1 - s1
    s1 = optimize.brentq(lambda s: 30 * s**2 * (1 - s)**2 - 0.05 * 1.875, 1e-6, 0.5)
    assert m["latency"][0] == pytest.approx(L + s1 * T, abs=3 / FS)
    assert m["motion_time"][0] == pytest.approx((1 - 2 * s1) * T, abs=4 / FS)
    assert m["rest_after"][0] == pytest.approx((R + s1 * T) / (L + T + R), abs=3 / FS)
    assert m["peak_speed"][0] == pytest.approx(1.875 * A / T, rel=5e-3)
    assert m["peaks"][0] == 1 and m["peaks18"][0] == 1 and m["single_peaked"][0] == 1
    assert m["overshoot"][0] == 0 and m["hit"][0] == 1
    assert m["mt"][0] == pytest.approx(L + T + R, abs=1e-9)


def test_two_submovements_counted_apart_or_merged_by_their_dip():
    t = np.arange(0, 3.0, 1 / FS)
    # second submovement starts after the first ends: the dip is zero -> two peaks
    apart = minjerk(t, 0.2, 0.6, 0.4) + minjerk(t, 1.0, 0.4, 0.1)
    m = one(apart, D=0.5, W=0.05)
    assert m["peaks"][0] == 2 and m["peaks18"][0] == 2 and m["single_peaked"][0] == 0
    # strongly overlapping equal submovements: speed dips by less than 30 % -> one peak
    close = minjerk(t, 0.2, 0.6, 0.3) + minjerk(t, 0.35, 0.6, 0.3)
    S = motion.speed(motion.lowpass(close[None, :], 10.0))[0]
    i1, i2 = int(0.5 * FS), int(0.65 * FS)
    assert S[i1:i2].min() > 0.7 * S.max() * 0.9  # the construction: a shallow dip
    assert one(close, D=0.6, W=0.05)["peaks"][0] == 1
    # a bump below 10 % of the peak speed does not count
    tiny = minjerk(t, 0.2, 0.6, 0.5) + minjerk(t, 1.2, 0.4, 0.01)
    assert one(tiny, D=0.5, W=0.05)["peaks"][0] == 1


def test_overshoot_and_hit():
    t = np.arange(0, 2.0, 1 / FS)
    th = minjerk(t, 0.1, 0.6, 0.56) + minjerk(t, 0.9, 0.5, -0.06)  # passes D + W/2, returns
    m = one(th, D=0.5, W=0.08)
    assert m["overshoot"][0] == 1 and m["hit"][0] == 1 and m["peaks"][0] == 2
    m = one(minjerk(t, 0.1, 0.6, 0.45), D=0.5, W=0.08)  # undershoots, misses
    assert m["overshoot"][0] == 0 and m["hit"][0] == 0


def test_rows_of_different_length_equal_each_alone():
    t1 = np.arange(0, 1.2, 1 / FS)
    t2 = np.arange(0, 2.5, 1 / FS)
    a = minjerk(t1, 0.1, 0.7, 0.3)
    b = minjerk(t2, 0.4, 0.9, 0.6) + minjerk(t2, 1.4, 0.5, 0.05)
    row = np.r_[np.zeros(t1.size, int), np.ones(t2.size, int)]
    X, nv = motion.grid_matrix(row, np.r_[t1, t2], np.r_[a, b], np.zeros(2),
                               np.array([t1[-1], t2[-1]]))
    assert list(nv) == [t1.size, t2.size]
    both = motion.measure(X, nv, D=np.array([0.3, 0.6]), W=np.array([0.05, 0.05]))
    for i, th in enumerate((a, b)):
        alone = one(th, D=[0.3, 0.6][i], W=0.05)
        for k in ("latency", "motion_time", "rest_after", "peaks", "peak_speed", "mt"):
            assert both[k][i] == pytest.approx(alone[k][0], abs=1e-9), k


def test_grid_matrix_interpolates_irregular_samples():
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 1, 200))
    t[0], t[-1] = 0.0, 1.0
    th = np.sin(3 * t)
    X, nv = motion.grid_matrix(np.zeros(t.size, int), t, th, np.array([0.0]), np.array([1.0]))
    g = np.arange(nv[0]) / FS
    assert np.max(np.abs(X[0, :nv[0]] - np.interp(g, t, th))) < 1e-12


def test_population_latency_is_rest_before_onset():
    t = np.arange(0, 1.5 + 1e-9, 1 / FS)
    th = minjerk(t, 0.0, 1.0, 0.4)
    trials = pd.DataFrame(dict(trial=[0, 1], D=[0.4, 0.4], W=[0.05, 0.05],
                               latency=[0.0, 0.25]))
    samples = pd.DataFrame(dict(trial=np.r_[np.zeros(t.size, int), np.ones(t.size, int)],
                                t=np.r_[t, t], theta=np.r_[th, th]))
    X, nv, D, W, tg = motion.from_population(trials, samples)
    m = motion.measure(X, nv, D=D, W=W, target=tg)
    assert m["latency"][1] - m["latency"][0] == pytest.approx(0.25, abs=1.5 / FS)
    assert m["motion_time"][1] == pytest.approx(m["motion_time"][0], abs=1.5 / FS)
    assert m["mt"][1] - m["mt"][0] == pytest.approx(0.25, abs=1.5 / FS)
    # the population's summary: one task of both trials, its latency their mean
    s = motion.population_summary(trials, samples)["tasks"][(0.4, 0.05)]
    assert s["n"] == 2
    assert s["latency"] == pytest.approx(m["latency"][0] + 0.125, abs=1.5 / FS)


def test_summary_correlation_and_cv():
    rng = np.random.default_rng(0)
    n = 400
    motion_t = rng.uniform(0.5, 1.5, n)
    mt = motion_t + 0.1
    per = {k: np.zeros(n) for k in motion.METRICS}
    per["mt"], per["motion_time"] = mt, motion_t
    D = np.r_[np.full(200, 0.5), np.full(200, 1.0)]
    s = motion.summary(per, D, np.full(n, 0.1))
    assert s["overall"]["corr_mt_motion"] == pytest.approx(1.0, abs=1e-12)
    sel = D == 0.5
    assert s["tasks"][(0.5, 0.1)]["mt_cv"] == pytest.approx(np.std(mt[sel], ddof=1) / mt[sel].mean(), rel=1e-12)


def test_recorded_p50_reproduces_the_issue_column():
    from dnapgen.examples import P50
    from dnapgen_recorded.readers import read_sd3
    from dnapgen.recording import RecordedTrial
    trs = [t for t in read_sd3(P50) if isinstance(t, RecordedTrial)]
    o = motion.recorded_summary(trs, 0.0025)["overall"]
    # independent figures of the recording (issue table, same method)
    assert o["motion_time"] == pytest.approx(1.26, abs=0.015)
    assert o["rest_after"] == pytest.approx(0.15, abs=0.01)
    assert o["peaks"] == pytest.approx(2.2, abs=0.06)
    assert o["corr_mt_motion"] == pytest.approx(0.89, abs=0.01)
    assert o["mt_cv"] == pytest.approx(0.24, abs=0.01)
    assert o["overshoot"] == pytest.approx(0.20, abs=0.01)


def test_endpoint_spread_in_target_widths_per_task():
    # minimum-jerk movements that stop at known errors e (target widths) from the target
    # centre: end_err is e and end_sd_w its SD within each task, whatever W is
    rng = np.random.default_rng(3)
    t = np.arange(0, 1.2 + 1e-9, 1 / FS)
    rows, D, W, e = [], [], [], []
    for d, w in ((0.4, 0.05), (0.4, 0.2)):
        for err in rng.normal(0.0, 0.2 if w == 0.05 else 0.3, 12):
            rows.append(minjerk(t, 0.1, 0.8, d + err * w))
            D.append(d), W.append(w), e.append(err)
    X, D, W, e = np.array(rows), np.array(D), np.array(W), np.array(e)
    m = motion.measure(X, np.full(len(rows), t.size), D=D, W=W)
    assert np.allclose(m["end_err"], e, rtol=0, atol=1e-9)
    s = motion.summary(m, D, W)["tasks"]
    for w in (0.05, 0.2):
        sel = W == w
        assert s[(0.4, w)]["end_sd_w"] == pytest.approx(np.std(e[sel], ddof=1), abs=1e-9)

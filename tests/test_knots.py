"""Eight-knot landmarks, the shape-preserving spline and knot statistics."""

import json

import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline, PchipInterpolator

import dnapgen
from dnapgen import knots
from dnapgen.dnap import problems
from dnapgen.errors import DnapgenError, ProfileError


@pytest.fixture(scope="module")
def prof():
    return dnapgen.load_profile("default")


@pytest.fixture(scope="module")
def stats(prof):
    k = prof.knots
    return np.array(k["mean"]), np.array(k["cov"]), np.array(k["between"]["cov"])


def test_landmarks_of_the_default_dnap(prof):
    psi = prof.dnap.psi
    X, ok = knots.extract(psi)
    assert ok
    z, p = X[:8], X[8:]
    assert np.all(np.diff(z) > 0) and z[0] == 0 and z[7] == 1
    assert p[0] == psi[0] and p[7] == psi[-1]
    assert p[2] == 1.0 and z[2] == prof.dnap.zeta[np.argmax(psi)]
    assert p[4] == 0.0 and abs(prof.dnap(z[4])) < 1e-12          # zero crossing on the DNAP
    assert p[6] == psi.min()
    for k in (1, 3, 5):                                          # inner knots lie on the DNAP
        assert abs(prof.dnap(z[k]) - p[k]) < 1e-12
    assert p[1] == pytest.approx((1 + psi[0]) / 2) and p[3] == 0.5
    # the brake knot two thirds of the way from the zero crossing to the minimum
    assert z[5] == pytest.approx(z[4] + (z[6] - z[4]) * 2 / 3, abs=1e-12)
    assert psi.min() < p[5] < 0
    # the stored statistics are the DNAP's own knots
    assert np.allclose(prof.knots["mean"], X, atol=1e-12)


def test_spline_is_pchip_with_capped_end_slope_and_passes_through_knots(prof, stats):
    """Scipy's PCHIP slopes, the one at zeta = 1 capped at 1.5 x the last secant."""
    mean, _, B = stats
    X, _ = knots.draw(mean, B, 50, np.random.default_rng(3))
    zq = np.linspace(0, 1, 1001)
    S = knots.spline(X, zq)
    for x, s in zip(X, S):
        z, y = x[:8], x[8:]
        d = PchipInterpolator(z, y).derivative()(z)
        sec = (y[-1] - y[-2]) / (z[-1] - z[-2])
        d[-1] = np.sign(sec) * min(abs(d[-1]), knots.END_SLOPE_LIMIT * abs(sec))
        ref = CubicHermiteSpline(z, y, d)(zq)
        assert np.max(np.abs(s - ref)) < 1e-12
        assert np.allclose(knots.spline(x, x[:8]), x[8:], atol=1e-12)


def test_spline_has_no_wiggles(stats):
    """Shape preservation: monotone between consecutive knots, never above the peak."""
    mean, _, B = stats
    X, _ = knots.draw(mean, B, 200, np.random.default_rng(4))
    for x in X:
        zq = np.linspace(x[0], x[7], 4001)
        s = knots.spline(x, zq)
        assert s.max() <= 1 + 1e-12
        k = np.searchsorted(x[:8], zq, side="right") - 1
        for i in range(7):
            seg = s[(k == i) & (zq <= x[i + 1])]
            d = np.diff(seg) * np.sign(x[9 + i] - x[8 + i])
            assert np.all(d >= -1e-12)


def test_spline_error_on_the_default_dnap(prof):
    """The spline through the shipped DNAP's own knots stays within 0.05 of it."""
    err = knots.spline_error(prof.dnap.psi)
    assert err == pytest.approx(prof.knots["spline_max_abs_error"], abs=1e-12)
    assert err <= 0.05


def test_default_dnap_is_the_knot_spline_of_the_smoothed_mean(prof):
    """The fit's default recipe: the eight-knot spline of the smoothed mean, which predicts
    held-out trials as well as the mean itself (split-half diagnostic). Which recipe wins
    one split is close to a coin flip on this recording, so the claim is on the average
    over 40 random splits: the spline's excess is under half the SD of the per-split
    difference, and the even/odd split lies within 2 SD of it."""
    d = prof.diagnostics
    assert d["dnap_recipe"] == "knots"
    h = d["dnap_heldout_rms"]
    rs = h["random_splits"]
    assert rs["n"] == 40
    assert rs["knots"] - rs["mean"] < 0.5 * rs["knots_minus_mean_sd"]
    assert h["knots"] - h["mean"] < 2 * rs["knots_minus_mean_sd"]
    # the spline is far from the noisy mean's wiggles, yet closer to the other half's trials
    assert d["dnap_mean_spline_max_abs_error"] > knots.spline_error(prof.dnap.psi)


def test_spline_error_on_a_smooth_dnap():
    """On a smooth two-lobe DNAP the eight knots reproduce it within 0.05."""
    z = np.linspace(0, 1, 101)
    rise = 0.1 + 0.9 * np.sin(0.5 * np.pi * z / 0.08)
    fall = np.cos(0.5 * np.pi * (z - 0.08) / 0.52)
    neg = -0.8 * np.sin(np.pi * (z - 0.6) / 0.45)
    psi = np.where(z < 0.08, rise, np.where(z < 0.6, fall, neg))
    psi = psi / psi.max()
    assert not problems(psi)
    assert knots.spline_error(psi) < 0.05


def test_extraction_is_vectorised_and_robust_on_bootstrap_dnaps(prof):
    k = prof.knots
    assert k["n_boot_valid"] == k["n_boot"] == 400
    assert k["source"].startswith("bootstrap over trials")
    assert prof.provenance["knots_source"] == k["source"]
    psi = np.tile(prof.dnap.psi, (5, 1))
    X, ok = knots.extract(psi)
    assert X.shape == (5, 16) and ok.all()
    with pytest.raises(DnapgenError, match="landmarks"):
        knots.extract(np.linspace(1.0, 0.2, 101))  # no zero crossing


def test_10000_draws_match_the_statistics(stats):
    """Sample mean and covariance of 10,000 accepted knot vectors, against the statistics
    (acceptance ~99.7 %, so truncation moves them by less than the sampling error) and,
    with the spread four times as wide (acceptance ~82 %), against the truncated target
    estimated from an independent 60,000 draws."""
    mean, _, B = stats
    n = 10_000
    X, acc = knots.draw(mean, B, n, np.random.default_rng(11))
    assert X.shape == (n, 16)
    assert acc > 0.99
    ok, g = knots.valid_knots(X)
    assert ok.all()
    F = knots.FREE
    sd = np.sqrt(np.diag(B))[F]
    assert np.all(np.abs(X.mean(0)[F] - mean[F]) <= 4 * sd / np.sqrt(n))
    C = np.cov(X[:, F], rowvar=False)
    Bf = B[np.ix_(F, F)]
    se = np.sqrt((np.outer(np.diag(Bf), np.diag(Bf)) + Bf**2) / n)
    assert np.all(np.abs(C - Bf) <= 5 * se)
    # fixed and dependent coordinates exactly as defined
    assert np.all(X[:, 0] == 0) and np.all(X[:, 7] == 1) and np.all(X[:, 10] == 1)
    assert np.allclose(X[:, 9], 0.5 + 0.5 * X[:, 8])
    assert np.allclose(X[:, 5], X[:, 4] + (X[:, 6] - X[:, 4]) * 2 / 3)

    X2, acc2 = knots.draw(mean, B, n, np.random.default_rng(12), factor=4.0)
    assert 0.5 < acc2 < 0.99
    T, _ = knots.draw(mean, B, 60_000, np.random.default_rng(13), factor=4.0)
    sdT = T[:, F].std(0)
    assert np.all(np.abs(X2[:, F].mean(0) - T[:, F].mean(0)) <= 4 * sdT * np.sqrt(1 / n + 1 / 6e4))
    CT = np.cov(T[:, F], rowvar=False)
    seT = np.sqrt((np.outer(np.diag(CT), np.diag(CT)) + CT**2) * (1 / n + 1 / 6e4))
    assert np.all(np.abs(np.cov(X2[:, F], rowvar=False) - CT) <= 5 * seT)


def test_every_synthetic_dnap_is_valid(stats):
    mean, _, B = stats
    X, _ = knots.draw(mean, B, 2000, np.random.default_rng(5), factor=2.5)
    G = knots.grid_dnap(X)
    for g in G:
        assert problems(g) == []
        assert g.max() == 1.0


def test_vectorised_validity_agrees_with_problems(stats):
    mean, _, B = stats
    rng = np.random.default_rng(6)
    Z = rng.standard_normal((3000, knots.FREE.size))
    Xc = knots.transform(Z, mean, 4 * np.linalg.cholesky(B[np.ix_(knots.FREE, knots.FREE)]))
    ok, g = knots.valid_knots(Xc)
    assert 0.05 < ok.mean() < 0.95  # both outcomes exercised
    G = knots.grid_dnap(Xc[ok])
    assert all(problems(x) == [] for x in G)
    mask = knots.grid_problems_mask(G)
    assert not mask.any()
    # on arbitrary grid curves the vectorised mask equals dnap.problems
    curves = np.cumsum(rng.normal(0, 0.3, (500, 41)), 1) + 0.5
    curves = curves / curves.max(1, keepdims=True)
    m = knots.grid_problems_mask(curves)
    assert np.array_equal(m, np.array([bool(problems(c)) for c in curves]))


def test_rare_valid_draws_are_a_clear_error(stats):
    mean, _, B = stats
    with pytest.raises(DnapgenError, match="too rarely"):
        knots.draw(mean, B, 100, np.random.default_rng(0), factor=60.0)


@pytest.mark.parametrize("mutate, field", [
    (lambda m, c: (m[:15], c), "knots.mean"),
    (lambda m, c: (np.r_[m[:3], np.nan, m[4:]], c), "knots.mean"),
    (lambda m, c: (m, c[:15, :15]), "knots.cov"),
    (lambda m, c: (m, np.where(np.eye(16, dtype=bool), np.nan, c)), "knots.cov"),
    (lambda m, c: (m, c - 2 * np.abs(np.linalg.eigvalsh(c[np.ix_(knots.FREE, knots.FREE)])).max()
                   * knots.full_cov(np.eye(9))), "knots.cov"),
    (lambda m, c: (m, c + np.diag(np.r_[1e-4, np.zeros(15)])), "knots.cov"),
    (lambda m, c: (np.r_[0.01, m[1:]], c), "knots.mean"),
])
def test_bad_statistics_are_rejected_naming_the_field(prof, stats, mutate, field):
    mean, cov, _ = stats
    m, c = mutate(mean.copy(), cov.copy())
    d = dict(prof.knots, mean=m.tolist(), cov=c.tolist())
    d.pop("between")
    with pytest.raises(ProfileError, match=field.replace(".", r"\.")):
        knots.check_knots_field(d)
    with pytest.raises(ProfileError, match="knots"):
        dnapgen.Profile.from_dict(dict(prof.to_dict(), knots=d))


def test_not_positive_definite_message(stats):
    mean, cov, _ = stats
    c = cov.copy()
    c[1, 1] = -1e-6
    c = knots.full_cov(np.diag(np.r_[-1e-6, np.ones(8)]))
    with pytest.raises(ProfileError, match="not positive definite"):
        knots.check_stats(mean, c)


def test_pool_two_subjects(prof, stats):
    mean, cov, _ = stats
    other = dict(prof.knots)
    m2 = mean.copy()
    m2[2] += 0.01   # peak 0.01 later
    m2[14] -= 0.1   # deeper minimum
    other["mean"] = m2.tolist()
    P = knots.pool([prof.knots, other], ["a", "b"])
    pm, pc = knots.check_stats(P["mean"], P["cov"])
    assert np.allclose(pm, (mean + m2) / 2)
    # between (sample cov of the two means) + within (both bootstrap covs are equal)
    assert pc[2, 2] == pytest.approx(cov[2, 2] + 0.01**2 / 2)
    assert pc[14, 14] == pytest.approx(cov[14, 14] + 0.1**2 / 2)
    assert P["n"] == 2 and "pooled across 2" in P["source"]
    with pytest.raises(DnapgenError, match="at least 2"):
        knots.pool([prof.knots])


def test_between_calibration_meets_the_reference(prof):
    b = prof.knots["between"]
    ref, got = b["reference"], b["achieved"]
    assert got["curve_rms_between"] == pytest.approx(ref["curve_rms_between"], rel=1e-3)
    for key in ("peak_zeta_sd", "zero_zeta_sd", "min_psi_sd"):
        assert got[key] == pytest.approx(ref[key], rel=0.1), key
    assert got["neg_area_sd"] == pytest.approx(ref["neg_area_sd"], rel=0.3)
    assert b["acceptance_rate"] > 0.99
    # and the figures hold for an independent population
    mean, B = np.array(prof.knots["mean"]), np.array(b["cov"])
    X, _ = knots.draw(mean, B, 4000, np.random.default_rng(21))
    fig = knots.population_figures(knots.grid_dnap(X))
    assert fig["curve_rms_between"] == pytest.approx(ref["curve_rms_between"], rel=0.05)
    assert fig["zero_zeta_sd"] == pytest.approx(ref["zero_zeta_sd"], rel=0.1)


def test_profile_round_trip_keeps_knots(prof, tmp_path):
    p = tmp_path / "p.json"
    p.write_text(prof.to_json())
    q = dnapgen.load_profile(p)
    assert q.knots == json.loads(prof.to_json())["knots"]


def test_trial_to_trial_spread_is_far_larger_than_the_bootstrap(prof):
    """Bootstrap over trials gives the (small) uncertainty of the subject's mean
    DNAP, per-trial profiles the (large) trial-to-trial spread; both are in the profile,
    the latter next to the Balabit trial-to-trial reference. The zero crossing is the
    exception to "far": the braking lobe of this subject starts with a shallow stretch
    just below zero, and about 40 % of the resampled means rise back above zero there and
    open their braking lobe later, so its bootstrap SD is that of a two-valued landmark,
    not the trial SD / sqrt(n) of a smooth statistic."""
    k = prof.knots
    t = k["trial_to_trial"]
    assert t["share_with_landmarks"] > 0.6
    cov = np.array(k["cov"])
    for i, key in ((2, "peak_zeta_sd"), (14, "min_psi_sd")):
        assert t[key] > 3 * np.sqrt(cov[i, i]), key
    assert t["zero_zeta_sd"] > np.sqrt(cov[4, 4])
    assert t["reference"] == {"zero_zeta_sd": 0.09, "min_psi_sd": 0.34}


def test_knots_of_a_synthetic_dnap_are_its_drawn_knots(stats):
    """Round trip: the landmarks of the grid DNAP built from a knot vector are that vector,
    up to the grid (peak and min sit on grid points: within 1/L in zeta; the spline's
    minimum between grid points: within 0.05 in psi)."""
    mean, _, B = stats
    X, _ = knots.draw(mean, B, 2000, np.random.default_rng(8))
    Y, ok = knots.extract(knots.grid_dnap(X), strict=False)
    assert ok.all()
    assert np.max(np.abs(Y[:, :8] - X[:, :8])) <= 1 / 100
    assert np.max(np.abs(Y[:, 8:] - X[:, 8:])) <= 0.05


def _two_lobe(zp, z0, zm, A, p, e, psi0=0.15, L=100):
    """Analytic DNAP with known landmarks: rise to the peak 1 at ``zp``, a cosine fall
    crossing zero at ``z0``, the braking lobe ``-A u^p`` (``u`` from 0 at ``z0`` to 1 at
    the minimum ``zm``), then a cosine return to ``e`` at zeta = 1. Returns the grid DNAP,
    the analytic function and its second derivative on the lobe (for the interpolation
    bound)."""
    def f(z):
        z = np.asarray(z, float)
        rise = psi0 + (1 - psi0) * np.sin(0.5 * np.pi * z / zp)
        fall = np.cos(0.5 * np.pi * (z - zp) / (z0 - zp))
        u = np.clip((z - z0) / (zm - z0), 0, 1)
        lobe = -A * u ** p
        back = -A + (e + A) * (1 - np.cos(0.5 * np.pi * (z - zm) / (1 - zm)))
        return np.where(z < zp, rise, np.where(z < z0, fall, np.where(z <= zm, lobe, back)))

    def f2(z):  # second derivative on the lobe
        u = (np.asarray(z, float) - z0) / (zm - z0)
        return -A * p * (p - 1) * np.abs(u) ** (p - 2) / (zm - z0) ** 2

    return f(np.linspace(0, 1, L + 1)), f, f2


@pytest.mark.parametrize("shape", [
    dict(zp=0.10, z0=0.45, zm=0.60, A=0.3, p=1.5, e=0.05),   # shallow, early minimum
    dict(zp=0.14, z0=0.67, zm=0.96, A=1.8, p=6.0, e=0.07),   # deep, late, steep descent
    dict(zp=0.20, z0=0.55, zm=0.80, A=1.0, p=2.0, e=-0.2),   # negative psi(1)
    dict(zp=0.30, z0=0.72, zm=0.90, A=0.6, p=3.0, e=0.0),    # late peak, end at rest
])
def test_landmarks_of_analytic_dnaps_are_known_and_well_separated(shape):
    """On analytic DNAPs whose landmarks are known, the extracted knots are those landmarks
    (zero crossing within the linear interpolation of one cell, minimum on its grid point,
    brake 2/3 of the way between them, its psi within the linear-interpolation bound
    h^2/8 max|psi''|), the brake knot is at least 1/3 of the lobe width from both
    neighbours whatever the lobe's depth or steepness (a level point at 0.9 psi_min
    lies (1 - 0.9^(1/p)) of the width before the minimum: 0.5 grid cells for the deep
    shape), and the spline through them is a valid DNAP, within 0.05 RMS of the curve for
    lobes up to cubic. A lobe as steep as u^6 is beyond three lobe knots (RMS 0.10, max 0.5
    between brake and minimum): only validity is claimed there."""
    L = 100
    g, f, f2 = _two_lobe(**shape, L=L)
    assert not problems(g)
    X, ok = knots.extract(g)
    assert ok
    z, p = X[:8], X[8:]
    z0, zm = shape["z0"], shape["zm"]
    assert abs(z[4] - z0) < 1 / L and z[6] == pytest.approx(zm, abs=1e-12)
    assert p[6] == pytest.approx(-shape["A"], abs=1e-12)
    w = z[6] - z[4]
    assert z[5] == pytest.approx(z[4] + 2 / 3 * w, abs=1e-12)
    assert z[5] - z[4] >= w / 3 - 1e-12 and z[6] - z[5] >= w / 3 - 1e-12
    zz = np.linspace(z[5] - 1 / L, z[5] + 1 / L, 201)
    bound = (1 / L) ** 2 / 8 * np.max(np.abs(f2(zz)))
    assert abs(p[5] - f(z[5])) <= bound + 1e-12
    assert p[6] < p[5] < 0 < p[3] and p[6] == p.min()
    G = knots.grid_dnap(X, L)
    assert problems(G) == []
    if shape["p"] <= 3:
        assert np.sqrt(np.mean((G - g) ** 2)) < 0.05


def test_zero_crossing_is_the_one_opening_the_braking_lobe():
    """A per-trial profile with a brief dip below zero before a second push (piecewise
    linear with breakpoints on the grid, so its crossings are exact): the zero knot is the
    crossing into the minimum's lobe and the brake knot lies inside that lobe."""
    L = 100
    zk = np.array([0.0, 0.1, 0.38, 0.42, 0.46, 0.5, 0.6, 0.85, 1.0])
    pk = np.array([0.2, 1.0, 0.1, -0.05, -0.05, 0.2, 0.0, -0.9, 0.0])
    g = np.interp(np.linspace(0, 1, L + 1), zk, pk)
    X, ok = knots.extract(g)
    assert ok
    assert X[4] == pytest.approx(0.6, abs=1e-9) and X[6] == pytest.approx(0.85, abs=1e-12)
    assert X[5] == pytest.approx(0.6 + 2 / 3 * 0.25, abs=1e-9)
    assert X[13] == pytest.approx(-0.9 * 2 / 3, abs=1e-9)   # on the linear lobe

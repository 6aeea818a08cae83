"""eps_alpha and eps_lambda correlated through a Gaussian copula: marginals unchanged,
rank correlation as the copula gives it, recovered by the fit, carried by the profile."""

import math

import attrs
import numpy as np
import pytest

import dnapgen
from dnapgen.errors import DnapgenError
from dnapgen.fit import _normal_score_corr
from dnapgen.rng import correlated_uniform


def _spearman(x, y):
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    return float(np.corrcoef(rx, ry)[0, 1])


def test_correlated_uniform_keeps_the_marginal_and_gives_the_copula_correlation():
    rng = np.random.default_rng(0)
    n = 200000
    u0, u1 = rng.uniform(size=(2, n))
    assert correlated_uniform(u0, u1, 0.0) is u1  # independent draws keep their bits
    for rho in (-0.8, 0.5):
        v = correlated_uniform(u0, u1, rho)
        # uniform marginal: mean 1/2 and variance 1/12 within a few standard errors
        assert abs(v.mean() - 0.5) < 4 * math.sqrt(1 / 12 / n)
        assert abs(v.var() - 1 / 12) < 4 * math.sqrt(1 / 180 / n)
        # Spearman's rho of a Gaussian copula: (6 / pi) asin(rho / 2); SE about 1 / sqrt(n)
        assert _spearman(u0, v) == pytest.approx(6 / math.pi * math.asin(rho / 2), abs=4 / math.sqrt(n))


def test_generated_eps_have_the_profile_rank_correlation():
    prof = dnapgen.load_profile("default")
    prof = attrs.evolve(prof, noise=attrs.evolve(prof.noise, rho_alpha_lambda=-0.7))
    pop = dnapgen.generate(prof, tasks=[(0.5, 0.1)], trials=3000, seed=3)
    t = pop.trials
    # the inverse-CDF truncated normals are monotone in their uniforms: ranks are the copula's
    want = 6 / math.pi * math.asin(-0.7 / 2)
    assert _spearman(t.eps_alpha.to_numpy(), t.eps_lambda.to_numpy()) == pytest.approx(
        want, abs=4 / math.sqrt(t.shape[0]))


def test_fit_recovers_the_normal_score_correlation():
    rng = np.random.default_rng(5)
    n = 3000
    z = rng.standard_normal((2, n))
    rho = -0.6
    a = np.expm1(0.4 * z[0])  # heavy-tailed relative residuals: a monotone transform
    b = 0.5 * (rho * z[0] + math.sqrt(1 - rho * rho) * z[1])
    # the SE of Spearman-based estimates is about (1 - rho^2) / sqrt(n)
    assert _normal_score_corr(a, b) == pytest.approx(rho, abs=4 * (1 - rho * rho) / math.sqrt(n))
    assert _normal_score_corr(a[:3], b[:3]) == 0.0


def test_profile_carries_rho_and_rejects_a_bad_one():
    prof = dnapgen.load_profile("default")
    q = dnapgen.Profile.from_json(prof.to_json())
    assert q.noise.rho_alpha_lambda == prof.noise.rho_alpha_lambda
    d = prof.to_dict()
    d["noise"]["rho_alpha_lambda"] = 1.5
    with pytest.raises(DnapgenError, match="rho_alpha_lambda"):
        dnapgen.Profile.from_dict(d)
    d["noise"].pop("rho_alpha_lambda")
    assert dnapgen.Profile.from_dict(d).noise.rho_alpha_lambda == 0.0

"""How eps_lambda scales lam_hat (``noise.lambda_law``): the generated lam follows the law
exactly, its log spread is the truncated normal's, the stall share the fit expects under the
law is the one a Monte Carlo of the law gives, and the profile carries and checks the law."""

import json
import math

import attrs
import numpy as np
import pytest

import dnapgen
from dnapgen.errors import DnapgenError
from dnapgen.fit import stall_share_for_sigma
from dnapgen.profile import Noise
from dnapgen.rng import sigma_for_stall_share, truncnorm_moments


@pytest.mark.parametrize("law", ["relative", "log"])
def test_generated_lam_follows_the_law(law):
    prof = dnapgen.load_profile("default")
    prof = attrs.evolve(prof, noise=attrs.evolve(prof.noise, lambda_law=law,
                                                 rho_alpha_lambda=0.0))
    pop = dnapgen.generate(prof, tasks=[(0.5, 0.1)], trials=4000, seed=5)
    t = pop.trials
    lam_hat = float(prof.lam_hat(np.array([0.5]), np.array([0.1]))[0])
    eps = t.eps_lambda.to_numpy(float)
    want = lam_hat * (np.exp(eps) if law == "log" else 1 + eps)
    np.testing.assert_allclose(t.lam.to_numpy(float), want, rtol=1e-15, atol=0)
    # eps itself is the truncated normal of the profile, whatever the law
    nz = prof.noise
    m, sd = truncnorm_moments(nz.sigma_lambda, *nz.lambda_bounds)
    n = eps.size
    assert abs(eps.mean() - m) < 4 * sd / math.sqrt(n)
    assert abs(eps.std() / sd - 1) < 4 / math.sqrt(2 * n)
    # the log law: log(lam / lam_hat) is that normal; the relative law: lam / lam_hat - 1 is
    r = np.log(t.lam / lam_hat) if law == "log" else t.lam / lam_hat - 1
    assert abs(float(np.median(r)) - float(np.median(eps))) < 1e-12


@pytest.mark.parametrize("law", ["relative", "log"])
def test_stall_share_is_the_laws_probability_of_a_lam_below_the_threshold(law):
    """Against a Monte Carlo of the law: draws of eps (truncated normal), lam / lam_hat from
    the law, the share below lam_stall / lam_hat = 1 / ratio."""
    rng = np.random.default_rng(4)
    lo, hi, sigma, ratio = -1.5, 2.5, 0.5, 1.8
    z = rng.standard_normal(4_000_000)
    z = z[(z >= lo) & (z <= hi)]
    eps = sigma * z
    factor = np.exp(eps) if law == "log" else 1 + eps
    mc = float(np.mean(factor < 1 / ratio))
    got = stall_share_for_sigma(ratio, lo, hi, sigma, law)
    assert abs(got - mc) < 4 * math.sqrt(mc * (1 - mc) / z.size)
    # the largest sigma for a share is the inverse of the share for a sigma
    s = sigma_for_stall_share(ratio, lo, hi, got, law)
    assert s == pytest.approx(sigma, rel=1e-6)
    # the log law keeps more of its draws above the threshold at the same sigma
    if law == "log":
        assert got < stall_share_for_sigma(ratio, lo, hi, sigma, "relative")


def test_noise_law_helpers_are_inverse():
    for law in ("relative", "log"):
        nz = Noise(lambda_law=law)
        for ratio in (1.2, 2.0, 5.0):
            # lam_hat * factor(stall_eps) is the stall threshold lam_hat / ratio
            assert float(nz.lam_factor(nz.stall_eps(ratio))) == pytest.approx(1 / ratio, rel=1e-14)


def test_profile_carries_the_law_and_rejects_an_unknown_one(tmp_path):
    prof = dnapgen.load_profile("default")
    assert prof.noise.lambda_law == "log"  # what the fit writes
    d = prof.to_dict()
    assert d["noise"]["lambda_law"] == "log"
    rel = attrs.evolve(prof, noise=attrs.evolve(prof.noise, lambda_law="relative")).to_dict()
    assert "lambda_law" not in rel["noise"]  # the default stays out of the file
    d["noise"]["lambda_law"] = "square"
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(DnapgenError, match="noise.lambda_law must be one of relative, log"):
        dnapgen.load_profile(p)

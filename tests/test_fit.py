"""Fitting profiles from recordings: readers, detection rules, held-out validation."""

import numpy as np
import pandas as pd
import pytest

import dnapgen
from dnapgen.errors import RecordingError


def test_shipped_default_is_reproduced_by_its_command(sd3, default_profile):
    prov = default_profile.provenance
    assert prov["inputs"][0]["file"] == sd3.name
    from dnapgen.export import sha256_file as _sha256
    assert prov["inputs"][0]["sha256"] == _sha256(sd3)
    assert "dnapgen fit" in prov["command"]
    again = dnapgen.fit_profile([sd3], scale=prov["scale"], unit="rad", name="default")
    assert np.array_equal(again.dnap.psi, default_profile.dnap.psi)
    assert again.alpha_model == default_profile.alpha_model
    assert again.lam_model == default_profile.lam_model
    assert again.noise == default_profile.noise
    assert again.corrector == default_profile.corrector


def test_default_dnap_is_valid_and_fit_reports_both_rules(default_profile):
    psi = default_profile.dnap.psi
    assert psi[0] > 0 and psi.max() == 1.0
    det = default_profile.diagnostics["detection"]
    # the literal k_f fires on deceleration jitter: a short 'ballistic phase' covering a small
    # part of D; the robust rule ends at the main deceleration
    assert det["literal"]["median_t_ballistic_s"] < 0.15
    assert det["literal"]["median_alpha_over_D"] < 0.2
    assert 0.3 <= det["robust"]["median_t_ballistic_s"] <= 0.6
    # onset at rest: alpha covers the whole primary movement
    assert 0.55 <= det["robust"]["median_alpha_over_D"] <= 0.9
    d = default_profile.diagnostics
    for k in ("r2_even", "r2_odd"):
        assert np.isfinite(d["alpha_model"][k])
    assert d["lam_model"]["heldout"]["median_abs_rel_error_t_ballistic"] < 0.5


def _synthetic_csv(tmp_path, with_derivs=False):
    """Recordings made by the engine itself, written in the long CSV format."""
    pop = dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.1), (0.5, 0.05), (1.0, 0.05)],
                           trials=8, seed=4)
    s = pop.samples.merge(pop.trials[["trial", "D", "W"]], on="trial")
    df = pd.DataFrame({"trial": s.trial, "t": s.t, "displacement": s.theta, "D": s.D, "W": s.W})
    if with_derivs:
        df["velocity"] = s.omega
        df["acceleration"] = s.accel
    p = tmp_path / "rec.csv"
    df.to_csv(p, index=False)
    return p, pop


def test_csv_reader_and_fit_recover_the_generating_subject(tmp_path):
    p, pop = _synthetic_csv(tmp_path)
    prof = dnapgen.fit_profile([p], name="synthetic", unit="rad")
    assert prof.diagnostics["trials_used"] >= 28
    # fitting the engine's own movements recovers its DNAP and its ballistic limits
    # (the default's braking lobe ends in a steep rise from its minimum, -1.8 at zeta 0.96,
    # to psi(1) in 0.04 of zeta, so the error of the whole curve is dominated by how well
    # the last few grid points are recovered: the body is held tighter than the whole)
    true = dnapgen.load_profile("default")
    err = prof.dnap.psi - true.dnap.psi
    body = true.dnap.zeta <= 0.85
    assert np.sqrt(np.mean(err[body] ** 2)) < 0.1
    assert np.sqrt(np.mean(err ** 2)) < 0.2
    med_true = np.median(pop.trials.alpha / pop.trials.D)
    med_fit = prof.diagnostics["detection"]["robust"]["median_alpha_over_D"]
    assert abs(med_fit / med_true - 1) < 0.1


def test_csv_with_velocity_and_acceleration(tmp_path):
    p, _ = _synthetic_csv(tmp_path, with_derivs=True)
    prof = dnapgen.fit_profile([p], name="synthetic2")
    assert prof.dnap.psi[0] > 0
    # without a scale or a unit, the profile is in the recording's own unit, named as the
    # CLI names it (the name that generates back in the recording's unit)
    assert prof.unit == "recording"


@pytest.mark.parametrize("text,msg", [
    ("", "not a GoFitts trace file"),
    ("TRACE DATA\nnope\n", "unexpected header"),
])
def test_sd3_malformed(tmp_path, text, msg):
    p = tmp_path / "x.sd3"
    p.write_text(text)
    with pytest.raises(RecordingError, match=msg):
        dnapgen.fit_profile([p])


def test_sd3_truncated_and_non_numeric(tmp_path, sd3):
    lines = sd3.read_text().splitlines()
    p = tmp_path / "t.sd3"
    p.write_text("\n".join(lines[:6]) + "\n")  # header + 1 trial + 1 line of the next
    with pytest.raises(RecordingError, match="not a multiple of 3"):
        dnapgen.fit_profile([p])
    bad = lines[:5]
    bad[3] = bad[3].replace(",1919,", ",19x9,", 1)
    p.write_text("\n".join(bad) + "\n")
    with pytest.raises(RecordingError, match=r"no readable trial .*trial 0 .*non-numeric value '19x9'"):
        dnapgen.fit_profile([p])


def test_one_corrupt_trial_is_skipped_not_the_file(tmp_path, sd3, default_profile):
    """A corrupt trial in a readable file is skipped like an unusable one (reported in the
    diagnostics); --strict turns it into the error."""
    lines = sd3.read_text().splitlines()
    i = next(k for k, ln in enumerate(lines[2:], 2)
             if ln.split(",")[8] == "0" and ln.split(",")[11] == "5" and ",x=," in ln)
    lines[i] = lines[i].replace(",x=,", ",x=,nan,", 1)
    p = tmp_path / "one_bad.sd3"
    p.write_text("\n".join(lines) + "\n")
    prof = dnapgen.fit_profile([p], scale=0.0025, unit="rad", progress=False)
    d, d0 = prof.diagnostics, default_profile.diagnostics
    assert d["trials_used"] == d0["trials_used"] - 1
    assert d["trials_skipped"] == d0["trials_skipped"] + 1
    assert any("trial 5" in m and "NaN or infinite" in m for m in d["skipped"])
    with pytest.raises(RecordingError, match=r"trial 5 .*NaN or infinite"):
        dnapgen.fit_profile([p], scale=0.0025, strict=True)


def test_csv_missing_columns(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("trial,t,x\n0,0,0\n")
    with pytest.raises(RecordingError, match="missing column.*displacement"):
        dnapgen.fit_profile([p])


def test_strict_turns_skips_into_errors(sd3):
    # the shipped recording has trials already moving at their first sample
    with pytest.raises(RecordingError, match="already moving"):
        dnapgen.fit_profile([sd3], scale=0.0025, strict=True)


def test_dnap_recipes(sd3, default_profile):
    """``dnap="mean"`` ships the smoothed mean; the default ``knots`` ships the eight-knot
    spline of that same mean; an unknown recipe is a one-line error."""
    from dnapgen import knots
    from dnapgen.fit import knot_dnap
    scale = default_profile.provenance["scale"]
    # the braking balance is computed on each recipe's own DNAP; without it the two recipes
    # share the smoothed mean
    mean = dnapgen.fit_profile([sd3], scale=scale, unit="rad", name="m", dnap="mean",
                               balance=False, progress=False)
    spline = dnapgen.fit_profile([sd3], scale=scale, unit="rad", name="k", balance=False,
                                 progress=False)
    assert mean.diagnostics["dnap_recipe"] == "mean"
    assert np.array_equal(knot_dnap(mean.dnap.psi), spline.dnap.psi)
    assert knots.spline_error(mean.dnap.psi) == pytest.approx(
        default_profile.diagnostics["dnap_mean_spline_max_abs_error"], abs=1e-12)
    with pytest.raises(dnapgen.DnapgenError, match="dnap must be one of knots, mean"):
        dnapgen.fit_profile([sd3], scale=scale, dnap="spline")
    with pytest.raises(dnapgen.DnapgenError, match="smooth must be a whole number"):
        dnapgen.fit_profile([sd3], scale=scale, smooth=-1)

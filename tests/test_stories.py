"""The user stories without friction: the API, subjects, units, plugins, reports, signals
and animation defaults as a new user meets them from the README and ``--help``."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import dnapgen
from dnapgen.cli import main


# -- API ---------------------------------------------------------------------------------


def shipped_with(corrector):
    """The name of a shipped profile whose corrector is ``corrector`` (``default`` first):
    the tests below are about the corrector, whichever profile ships it."""
    import json
    from dnapgen.profile import shipped_profiles
    names = sorted(shipped_profiles(), key=lambda n: (n != "default", n))
    for n in names:
        if json.loads(shipped_profiles()[n].read_text())["corrector"]["name"] == corrector:
            return n
    pytest.skip(f"no shipped profile uses the {corrector} corrector")


def test_streaming_path_is_top_level_and_equals_generate(tmp_path):
    plan = dnapgen.Plan("default", tasks=[(0.5, 0.1)], trials=7, seed=3)
    name = dnapgen.write_chunks(plan.iter_chunks(3), tmp_path / "run.parquet", plan.manifest())
    assert name == "parquet"
    back = pd.read_parquet(tmp_path / "run.parquet" / "samples")
    pop = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=7, seed=3)
    np.testing.assert_array_equal(back["theta"].to_numpy(), pop.samples["theta"].to_numpy())
    assert "write_chunks" in dnapgen.Plan.iter_chunks.__doc__


def test_plan_and_generate_honour_subjects():
    plan = dnapgen.Plan("default", tasks=[(0.5, 0.1)], trials=2, seed=1, subjects=3)
    assert plan.n_subjects == 3 and plan.n_trials == 6
    pop = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=2, seed=1, subjects=3)
    assert sorted(pop.trials["subject"].unique()) == [0, 1, 2]
    # three different subjects: different DNAPs, hence different trials for the same uniforms
    th = [pop.trials.loc[pop.trials.subject == s, "t_ballistic"].to_numpy() for s in range(3)]
    assert not np.array_equal(th[0], th[1]) and not np.array_equal(th[1], th[2])


def test_subject_alone_equals_its_trials_in_the_population():
    kw = dict(tasks=[(0.5, 0.1), (1.0, 0.05)], trials=3, seed=5)
    pop = dnapgen.generate("default", subjects=4, **kw)
    one = dnapgen.generate("default", subject=2, **kw)
    mine = pop.trials[pop.trials.subject == 2].reset_index(drop=True)
    pd.testing.assert_frame_equal(mine, one.trials)
    sa = pop.samples[pop.samples.trial.isin(mine.trial)].reset_index(drop=True)
    pd.testing.assert_frame_equal(sa, one.samples)


def test_subject_file_with_population_seed_gives_population_trials(tmp_path):
    assert main(["subjects", "--n", "4", "--seed", "2", "--out", str(tmp_path / "subs")]) == 0
    assert main(["generate", "--subjects", "4", "--seed", "2", "--trials", "2", "--quiet",
                 "--out", str(tmp_path / "pop") + "/"]) == 0
    assert main(["generate", "--profile", str(tmp_path / "subs" / "subject-003.json"), "--seed",
                 "2", "--trials", "2", "--quiet", "--out", str(tmp_path / "s3") + "/"]) == 0
    assert main(["generate", "--subject", "3", "--seed", "2", "--trials", "2", "--quiet",
                 "--out", str(tmp_path / "k3") + "/"]) == 0
    pop = pd.read_csv(tmp_path / "pop" / "trials.csv")
    pop = pop[pop.subject == 3].reset_index(drop=True)
    for d in ("s3", "k3"):
        pd.testing.assert_frame_equal(pop, pd.read_csv(tmp_path / d / "trials.csv"))


def test_subject_outside_population_is_an_error(capsys):
    assert main(["generate", "--subjects", "3", "--subject", "3", "--out", "x/"]) == 2
    assert "not among 3 subjects" in capsys.readouterr().err


def test_existing_output_message_speaks_the_callers_language(tmp_path, capsys):
    pop = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=1, seed=0)
    dnapgen.export(pop, tmp_path / "a.parquet")
    with pytest.raises(dnapgen.DnapgenError, match=r"force=True") as e:
        dnapgen.export(pop, tmp_path / "a.parquet")
    assert "--force" not in str(e.value)
    assert main(["generate", "--task", "0.5,0.1", "--trials", "1", "--out",
                 str(tmp_path / "a.parquet")]) == 2
    err = capsys.readouterr().err
    assert "--force" in err and "force=True" not in err


# -- plugins UX --------------------------------------------------------------------------

BROKEN = {
    "misspelt": "import dnapgen\n@dnapgen.hookimpl\ndef dnapgen_register_plant(register):\n    pass\n",
    "wrongarg": "import dnapgen\n@dnapgen.hookimpl\ndef dnapgen_register_plants(reg):\n    pass\n",
    "twice": ("import dnapgen\nclass P:\n    pass\n@dnapgen.hookimpl\n"
              "def dnapgen_register_plants(register):\n    register.plant('rotary', P)\n"),
}


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_plugins_reports_problems_on_stderr_and_check_fails(tmp_path, capsys, name):
    d = tmp_path / "plugs"
    d.mkdir()
    (d / f"{name}.py").write_text(BROKEN[name])
    assert main(["--plugins-dir", str(d), "plugins"]) == 0
    err = capsys.readouterr().err
    assert f"plugin {name!r}" in err and "is broken" in err
    assert main(["--plugins-dir", str(d), "plugins", "--check"]) == 1
    assert main(["plugins", "--check"]) == 0  # the built-ins alone are healthy


def test_misspelled_allow_list_name_is_reported(monkeypatch, capsys):
    monkeypatch.setenv("DNAPGEN_LOAD_PLUGINS", "rotary,minjerk,csvv")
    with pytest.warns(UserWarning, match=r"DNAPGEN_LOAD_PLUGINS names 'csvv'.*known plugins: .*csv"):
        assert main(["plugins", "--check"]) == 1
    assert "'csvv'" in capsys.readouterr().err


def test_allow_list_missing_a_needed_component_says_which_were_left_out(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("DNAPGEN_LOAD_PLUGINS", "rotary,csv")
    assert main(["generate", "--trials", "1", "--out", str(tmp_path / "r") + "/"]) == 2
    err = capsys.readouterr().err
    assert "unknown corrector 'submove'" in err and "left out the plugins" in err and "submove" \
        in err.split("left out the plugins")[1]
    monkeypatch.setenv("DNAPGEN_LOAD_PLUGINS", "rotary,csv,submove")
    assert main(["generate", "--trials", "1", "--quiet", "--out", str(tmp_path / "r") + "/"]) == 0


def test_unknown_plant_parameter_lists_valid_names(capsys, tmp_path):
    assert main(["generate", "--plant-param", "K=2", "--out", str(tmp_path / "r") + "/"]) == 2
    assert "valid names for --plant-param: J, beta" in capsys.readouterr().err
    with pytest.raises(dnapgen.DnapgenError, match="valid names for plant_params: J, beta"):
        dnapgen.generate(plant_params={"K": 2.0})


def test_profile_plant_from_an_unloaded_plugin_hints_plugins_dir(tmp_path, capsys):
    prof = dnapgen.load_profile("default").to_dict()
    prof["plant"]["name"] = "gravity"
    (tmp_path / "g.json").write_text(__import__("json").dumps(prof))
    assert main(["generate", "--profile", str(tmp_path / "g.json"), "--out",
                 str(tmp_path / "r") + "/"]) == 2
    err = capsys.readouterr().err
    assert "unknown plant 'gravity'" in err and "--plugins-dir" in err



def test_following_the_plugins_dir_hint_after_the_command_works(tmp_path, capsys):
    """The hint says "pass --plugins-dir DIR": added at the end of the same command line
    (after the subcommand) it loads the plugin, as it does before the subcommand."""
    prof = dnapgen.load_profile("default").to_dict()
    prof["plant"] = {"name": "spring", "params": {"J": 0.32, "beta": 0.2, "k": 2.0, "rest": -0.3},
                     "linear": False}
    (tmp_path / "s.json").write_text(__import__("json").dumps(prof))
    (tmp_path / "pl").mkdir()
    (tmp_path / "pl" / "spring.py").write_text(SPRING_FILE)
    cmd = ["generate", "--profile", str(tmp_path / "s.json"), "--task", "0.5,0.1",
           "--trials", "2", "--quiet", "--out"]
    assert main(cmd + [str(tmp_path / "a") + "/"]) == 2
    assert "--plugins-dir" in capsys.readouterr().err
    with pytest.warns(UserWarning):  # the spring plant breaks the contract: warned about
        assert main(cmd + [str(tmp_path / "b") + "/", "--plugins-dir", str(tmp_path / "pl")]) == 0
        assert main(["--plugins-dir", str(tmp_path / "pl")] + cmd + [str(tmp_path / "c") + "/"]) == 0
    assert (tmp_path / "b" / "samples.csv").read_bytes() == (tmp_path / "c" / "samples.csv").read_bytes()

# -- units -------------------------------------------------------------------------------

def test_generate_in_another_unit_is_an_exact_conversion():
    rad = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=20, seed=4)
    px = dnapgen.generate("default", tasks=[(200.0, 40.0)], trials=20, seed=4, unit="recording")
    deg = dnapgen.generate("default", tasks=[(0.5 * 180 / np.pi, 0.1 * 180 / np.pi)], trials=20,
                           seed=4, unit="deg")
    for pop, k in ((px, 400.0), (deg, 180 / np.pi)):  # default: 1 px = 0.0025 rad
        for col in ("alpha", "theta_end"):
            np.testing.assert_allclose(pop.trials[col], k * rad.trials[col], rtol=1e-12)
        np.testing.assert_allclose(pop.trials["mt"], rad.trials["mt"], rtol=1e-12)
        np.testing.assert_allclose(pop.samples["theta"], k * rad.samples["theta"], rtol=1e-9,
                                   atol=1e-12 * k)
        # the plant's J and beta are per profile unit, so the actuation scales with theta
        np.testing.assert_allclose(pop.samples["torque"], k * rad.samples["torque"], rtol=1e-9,
                                   atol=1e-9 * k)
    assert px.manifest["unit"] == "recording" and deg.manifest["unit"] == "deg"


def test_cli_unit_option_and_unit_shaped_error_hint(tmp_path, capsys):
    assert main(["generate", "--task", "200,40", "--trials", "2", "--out", str(tmp_path / "a/")]) == 2
    err = capsys.readouterr().err
    assert "unit is 'rad'" in err and "--unit recording" in err and err.count("\n") == 1
    assert main(["generate", "--task", "200,40", "--unit", "recording", "--trials", "2",
                 "--quiet", "--out", str(tmp_path / "a") + "/"]) == 0
    tr = pd.read_csv(tmp_path / "a" / "trials.csv")
    assert (tr.D == 200).all() and tr.alpha.between(50, 400).all()
    assert main(["generate", "--unit", "furlong", "--out", str(tmp_path / "b/")]) == 2
    assert "unknown unit 'furlong'" in capsys.readouterr().err


@pytest.mark.parametrize("D,W", [(1.5, 0.1), (3.0, 0.1), (0.1, 0.05)])
def test_tasks_beyond_the_calibrated_range_warn_and_generate(D, W):
    prof = dnapgen.load_profile("default")
    with pytest.warns(UserWarning, match="outside calibrated range.*extrapolating"):
        pop = dnapgen.generate(prof, tasks=[(D, W)], trials=200, seed=2)
    tr = pop.trials
    assert np.isfinite(tr.mt).all() and (tr.status != "timeout").all()
    # the difficulty factor is the model's value at the nearest edge of the calibrated box
    lo, hi = prof.tasks["D_range"]
    id_lo, id_hi = prof.tasks["ID_range"]
    De = min(max(D, lo), hi)
    IDe = min(max(np.log2(2 * D / W), id_lo), id_hi)
    np.testing.assert_allclose(tr.lam / prof.noise.lam_factor(tr.eps_lambda), prof.lam_model(De, IDe), rtol=1e-12)
    # so the ballistic timing (a linear plant's depends on lam alone) and the stalls are
    # those of the edge task, trial for trial: no extra stalls from the extrapolation
    edge = dnapgen.generate(prof, tasks=[(De, 2 * De / 2**IDe)], trials=200, seed=2).trials
    np.testing.assert_allclose(tr.t_ballistic, edge.t_ballistic, rtol=1e-9)
    assert ((tr.status == "stalled") == (edge.status == "stalled")).all()


def test_tasks_far_outside_the_range_are_an_error_naming_the_range():
    with pytest.raises(dnapgen.DnapgenError, match=r"outside the range this profile generates, "
                                                   r"0.0625..4 rad"):
        dnapgen.generate(tasks=[(4.5, 0.5)], trials=1)
    with pytest.raises(dnapgen.DnapgenError, match=r"outside the range this profile generates"):
        dnapgen.generate(tasks=[(0.05, 0.01)], trials=1)


def test_fit_without_scale_says_its_unit(tmp_path, sd3, capsys):
    with pytest.warns(UserWarning, match="no --scale: fitted in the recordings' own"):
        assert main(["fit", str(sd3), "--out", str(tmp_path / "p.json")]) == 0
    prof = dnapgen.load_profile(tmp_path / "p.json")
    assert prof.unit == "recording"
    assert "displacements in 'recording'" in capsys.readouterr().out
    assert 100 <= prof.tasks["D_range"][0] and prof.tasks["D_range"][1] <= 400  # pixels


# -- reports -----------------------------------------------------------------------------

class _Ticks:
    """A progress sink recording every update."""

    def __init__(self):
        self.calls = []

    def update(self, done, total, note=None):
        self.calls.append((done, total, note))


def _check_ticks(calls):
    assert len(calls) >= 3
    done = [c[0] for c in calls]
    assert done == sorted(done) and calls[-1][0] == calls[-1][1] == calls[0][1]


@pytest.fixture(scope="module")
def report_with_humans(tmp_path_factory, sd3):
    pytest.importorskip("matplotlib")
    d = tmp_path_factory.mktemp("rephum")
    assert main(["generate", "--trials", "25", "--seed", "3", "--quiet", "--out",
                 str(d / "run.parquet")]) == 0
    return d


def test_report_verdict_separates_population_and_humans(report_with_humans, capsys):
    d = report_with_humans
    from dnapgen.examples import P50
    # the population written after --recordings is taken as RUN
    assert main(["report", "--out", str(d / "rep"), "--fig-trials", "50", "--quiet",
                 "--recordings", str(P50), str(d / "run.parquet")]) == 0
    err = capsys.readouterr().err
    m = __import__("json").loads((d / "rep" / "metrics.json").read_text())
    assert m["run"].startswith("population") and m["recordings"]["files"] == [str(P50)]
    rec_failed = [k for k, v in m["recorded"].items() if v.get("pass") is False]
    pop_failed = [k for k, v in m["population"].items() if v.get("pass") is False]
    assert m["summary"]["recorded_failed"] == rec_failed and m["summary"]["failed"] == pop_failed
    md = (d / "rep" / "report.md").read_text()
    if rec_failed:  # the humans fail something: it is said, apart from the population's verdict
        assert f"Recorded humans: fail {', '.join(rec_failed)}" in md
        assert f"Recorded humans: fail {', '.join(rec_failed)}" in err
    assert ("every characteristic passes (the simulated population)" in md) == (not pop_failed)
    # the sampling sentence is the recording's own, recomputed here from the raw samples
    from dnapgen.fit import read_recordings
    from dnapgen.plugins import get_manager
    files = read_recordings([P50], get_manager())
    dt = np.concatenate([np.diff(t.t)[np.diff(t.t) > 0] for t in files[0][2]]) * 1e3
    smp = m["recordings"]["sampling"]
    assert smp["median_interval_ms"] == pytest.approx(np.median(dt), rel=1e-12)
    assert f"every {np.median(dt):.1f} ms" in md


def test_sampling_note_only_when_the_sampling_warrants_it():
    from dnapgen.report import sampling_note
    info = {"unit": "rad", "cutoff_hz": 18.0,
            "sampling": {"median_interval_ms": 2.0, "interval_p10_ms": 2.0,
                         "interval_p90_ms": 2.0, "smallest_step": 1e-6}}
    assert sampling_note(info) is None  # a regular 500 Hz recording: nothing to excuse
    info["sampling"].update(median_interval_ms=8.0, interval_p10_ms=7.0, interval_p90_ms=23.0)
    assert "irregularly every 8.0 ms" in sampling_note(info)


def test_report_missing_run_says_it_does_not_exist(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nonexistent.parquet"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "unknown profile" not in err
    assert not (tmp_path / "r").exists()


def test_report_figures_have_no_empty_panels_without_recordings(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from dnapgen import report as R
    from dnapgen.validation import figures
    seen = {}
    real = figures._save

    def capture(fig, path):
        seen[path.name] = ([a for a in fig.axes], fig._suptitle.get_text() if fig._suptitle else "")
        for a in fig.axes:  # every panel shows data
            assert a.lines or a.collections or a.patches, (path.name, a.get_title())
        real(fig, path)
    monkeypatch.setattr(figures, "_save", capture)  # every figure is saved through it
    ticks = _Ticks()
    R.make_report(tmp_path / "r", "default", trials=15, seed=1, fig_trials=40, progress=ticks)
    assert len(seen["velocity.png"][0]) == 1
    assert "recorded" not in seen["trajectories.png"][1]
    _check_ticks(ticks.calls)


# -- animation defaults ------------------------------------------------------------------

def test_csv_exporter_refuses_a_file_name_instead_of_making_a_folder(tmp_path, capsys):
    assert main(["generate", "--trials", "1", "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "writes a directory" in err and "--out " + str(tmp_path / "x") + "/" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("corrector", ["minjerk", "submove"])
@pytest.mark.parametrize("rate", [120.0, 500.0, 2000.0])
def test_every_trial_ends_at_rest_on_its_last_sample(corrector, rate):
    """docs/formats.md: the last sample of a trial is the first grid time at or after the
    end of the movement, where the link rests: velocity and acceleration exactly zero, the
    torque the plant's holding torque there, and theta_end that sample's angle. (An early
    selection of submove ends the trial before its last submovement has come to rest; they
    are switched off here: test_submove tests where they fall.)"""
    import attrs

    prof = dnapgen.load_profile(shipped_with(corrector))
    st = prof.corrector["settings"]
    if "early_a" in st:
        st = {**st, "early_a": 0.0, "early_b": 0.0}
        prof = attrs.evolve(prof, corrector={**prof.corrector, "settings": st})
    pop = dnapgen.generate(prof, trials=40, seed=2, rate=rate)
    tr = pop.trials.set_index("trial")
    assert (tr.status != "timeout").all()  # the guard's cut is not this property
    last = pop.samples.groupby("trial").tail(1).set_index("trial").loc[tr.index]
    assert np.all(last.omega == 0) and np.all(last.accel == 0)
    end = (tr.mt - tr.latency).to_numpy()  # samples start at onset
    t = last.t.to_numpy()
    k = np.rint(t * rate)
    assert np.all(k / rate == t)  # on the grid (the engine writes t = k / rate)
    assert np.all(t >= end - 1e-12) and np.all(t - end < 1 / rate + 1e-12)
    np.testing.assert_array_equal(last.theta.to_numpy(), tr.theta_end.to_numpy())


# -- signals -----------------------------------------------------------------------------

def test_signal_after_the_output_is_complete_says_so(tmp_path, monkeypatch, capsys):
    """A SIGTERM delivered once the output stands under its final name (here: while the
    summary is printed) is no "no partial output" interruption: the message says the output
    is complete, the exit status still says a signal ended the run."""
    import signal
    from dnapgen.cli import generate as generate_command

    def late_signal(*a, **k):
        raise KeyboardInterrupt(signal.SIGTERM)
    monkeypatch.setattr(generate_command, "_print_written", late_signal)
    out = tmp_path / "run.parquet"
    assert main(["generate", "--task", "0.5,0.1", "--trials", "3", "--out", str(out)]) == 143
    err = capsys.readouterr().err
    assert f"output complete at {out}" in err and "no partial output" not in err
    back = pd.read_parquet(out / "samples")  # and it is whole
    ref = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=3, seed=0)
    np.testing.assert_array_equal(back["theta"].to_numpy(), ref.samples["theta"].to_numpy())


def test_signal_held_during_the_rename_is_reported_as_after_completion(tmp_path, monkeypatch,
                                                                       capsys):
    import signal
    from dnapgen.export import AtomicPath
    real = AtomicPath.commit

    def commit_then_signal(self):  # a signal held back during the swap fires right after
        real(self)
        raise KeyboardInterrupt(signal.SIGTERM)
    monkeypatch.setattr(AtomicPath, "commit", commit_then_signal)
    out = tmp_path / "run"
    assert main(["generate", "--task", "0.5,0.1", "--trials", "2", "--quiet",
                 "--out", str(out) + "/"]) == 143
    assert "output complete at" in capsys.readouterr().err
    assert (out / "samples.csv").exists() and (out / "manifest.json").exists()


def test_signal_before_completion_still_says_nothing_was_left(tmp_path, monkeypatch, capsys):
    import signal
    from dnapgen.export import AtomicPath

    def no_commit(self):
        raise KeyboardInterrupt(signal.SIGTERM)
    monkeypatch.setattr(AtomicPath, "commit", no_commit)
    assert main(["generate", "--trials", "1", "--quiet", "--out", str(tmp_path / "r") + "/"]) == 143
    assert "no partial output was left" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


# -- subjects: amplitude and caps --------------------------------------------------------

def test_subjects_vary_the_amplitude_model_and_no_parameter_piles_up_at_a_cap():
    from dnapgen.subjects import make_subjects
    parent = dnapgen.load_profile(shipped_with("minjerk"))
    subs = make_subjects(parent, 40, 3)
    ratio_a = np.array([s.alpha_model.a / parent.alpha_model.a for s in subs])
    ratio_c = np.array([s.alpha_model.c / parent.alpha_model.c for s in subs])
    np.testing.assert_allclose(ratio_a, ratio_c, rtol=1e-12)  # the whole law scales
    assert all(s.alpha_model.b == parent.alpha_model.b for s in subs)
    lr = np.log(ratio_a)
    sd = subs[0].subject["distributions"]["amplitude_sd"]
    assert abs(lr.mean()) < 3 * sd / np.sqrt(lr.size)
    assert sd * (1 - 3 / np.sqrt(2 * lr.size)) < lr.std(ddof=1) < sd * (1 + 3 / np.sqrt(2 * lr.size))
    caps = {"sigma_alpha": 0.4, "aim_sd": 0.255, "mt_sigma": 0.3}
    vals = {"sigma_alpha": [s.noise.sigma_alpha for s in subs],
            "sigma_lambda": [s.noise.sigma_lambda for s in subs],
            "aim_sd": [s.corrector["settings"]["aim_sd"] for s in subs],
            "mt_sigma": [s.corrector["settings"]["mt_sigma"] for s in subs],
            "stall_ratio": [s.subject["stall_ratio"] for s in subs]}
    for k, v in vals.items():
        assert len(set(v)) == len(v), f"{k}: subjects share a value (a pile-up)"
        if k in caps:
            assert max(v) < caps[k]
    # the ballistic phase keeps its margin above the stall threshold without a floor value
    assert min(vals["stall_ratio"]) > subs[0].subject["distributions"]["stall_margin"]


def test_lognormal_within_is_the_truncated_lognormal():
    """The core's bounded law against scipy's truncated normal of log(x / value): a KS test
    on 20,000 draws for a cap above, at and below the parent value, a floor, and both."""
    from scipy import stats
    from dnapgen.rng import lognormal_within
    u = np.random.default_rng(0).random(20000)
    sd = 0.2
    for value, lo, hi in ((0.3, 0.0, 0.4), (0.4, 0.0, 0.4), (0.5, 0.0, 0.4), (2.0, 0.0, 0.4),
                          (1.2, 1.05, np.inf), (0.3, 0.25, 0.35)):
        x = lognormal_within(value, sd, u, lo, hi)
        assert x.max() < hi and x.min() > lo and np.unique(x).size == x.size
        a = np.log(lo / value) / sd if lo > 0 else -np.inf
        b = np.log(hi / value) / sd
        law = stats.truncnorm(a, b, scale=sd)
        assert stats.kstest(np.log(x / value), law.cdf).pvalue > 1e-3, (value, lo, hi)


def test_subject_spreads_keep_their_parents_scale_far_from_a_bound():
    """Where a bound is far (1e3 x the parent value), the law is the plain lognormal:
    the log-ratios of 40 subjects have mean 0 and SD sd within 3 standard errors."""
    from dnapgen.rng import LognormalSpread
    u = (np.arange(400) + 0.5) / 400
    laws = [LognormalSpread(0.2, q) for q in np.random.default_rng(1).permutation(u)[:40]]
    lr = np.log([law(0.3, hi=300.0) / 0.3 for law in laws])
    assert abs(lr.mean()) < 3 * 0.2 / np.sqrt(40)
    assert 0.2 * (1 - 3 / np.sqrt(80)) < lr.std(ddof=1) < 0.2 * (1 + 3 / np.sqrt(80))


def test_submove_subjects_vary_and_no_setting_piles_up_at_a_bound():
    """The same for a population of the submove corrector: every varied setting differs
    between subjects, the aim spread stays strictly below its cap, and tempo scales every
    duration of the corrector together."""
    from dnapgen.subjects import make_subjects
    parent = dnapgen.load_profile(shipped_with("submove"))
    subs = make_subjects(parent, 30, 5)
    ps = parent.corrector["settings"]
    for key in ("dwell_sd", "dur_sd", "delay_sd", "aim_sd", "dwell_a", "dur_a"):
        v = [s.corrector["settings"][key] for s in subs]
        assert len(set(v)) == len(v), f"{key}: subjects share a value (a pile-up)"
    cap = subs[0].subject["distributions"]["aim_spread_max"]
    assert max(s.corrector["settings"]["aim_sd"] for s in subs) < cap
    for s in subs:
        k = s.subject["tempo"]
        st = s.corrector["settings"]
        for key in ("dur_a", "dur_b", "dur_min", "delay_median"):
            assert st[key] == pytest.approx(ps[key] * k, rel=1e-12)
        # the dwell's mean exp(dwell_a + dwell_b ID) times tempo
        assert st["dwell_a"] == pytest.approx(ps["dwell_a"] + np.log(k), rel=1e-12, abs=1e-12)
        f = st["dwell_sd"] / ps["dwell_sd"]  # one timing factor for all log-SDs
        for key in ("dur_sd", "delay_sd"):
            assert st[key] / ps[key] == pytest.approx(f, rel=1e-9)


def test_subject_k_alone_is_subject_k_of_the_population():
    from dnapgen.subjects import make_subjects
    parent = dnapgen.load_profile("default")
    pop = make_subjects(parent, 6, 11)
    alone = make_subjects(parent, 1, 11, first=4)[0]
    assert alone.to_json() == pop[4].to_json()


# -- plants that stall -------------------------------------------------------------------

# A rotary link with a spring toward the rest angle ``rest`` (rad): at theta = 0 with zero
# torque it accelerates toward ``rest``, against the plant contract.
SPRING_FILE = """
import dnapgen

class Spring:
    name = "spring"
    linear = False

    def __init__(self, J=0.32, beta=0.2, k=2.0, rest=-0.3):
        self.J, self.beta, self.k, self.rest = float(J), float(beta), float(k), float(rest)

    def forward(self, theta, omega, tau):
        return (tau - self.beta * omega - self.k * (theta - self.rest)) / self.J

    def inverse(self, theta, omega, accel):
        return self.J * accel + self.beta * omega + self.k * (theta - self.rest)

    def params(self):
        return {"J": self.J, "beta": self.beta, "k": self.k, "rest": self.rest}

@dnapgen.hookimpl
def dnapgen_register_plants(register):
    register.plant("spring", Spring)
"""


def _spring_manager():
    """A manager with the spring plant of SPRING_FILE (below) registered in-process."""
    import types
    from dnapgen.plugins import Manager
    m = types.ModuleType("spring_plugin")
    exec(SPRING_FILE, m.__dict__)
    return Manager(extra=[("spring_test", m)])


def test_a_plant_not_at_rest_at_zero_and_a_stalling_profile_are_warned_about():
    man = _spring_manager()
    with pytest.warns(UserWarning) as rec:
        pop = dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.05)], trials=100, seed=1,
                               plant="spring", allow_plant_mismatch=True, manager=man)
    msgs = [str(w.message) for w in rec]
    stalled = (pop.trials.status == "stalled").mean()
    assert any("not at rest at theta = 0 with zero torque" in m for m in msgs)
    assert stalled > 0.05  # the spring pulls back: many ballistic phases stop short
    assert any(f"({stalled:.0%}) stalled" in m and "plant-contract" in m for m in msgs)
    # the contract's own plant stays silent
    import warnings as w
    with w.catch_warnings():
        w.simplefilter("error")
        ok = dnapgen.generate("default", tasks=[(0.5, 0.1)], trials=100, seed=1)
    assert (ok.trials.status == "stalled").mean() <= 0.05


def test_a_profile_stalling_with_its_own_plant_names_its_slow_trials():
    """Through the plant it was fitted with, a profile whose lam model sits near the stall
    threshold stalls often: the warning names the slow trials first, not a foreign plant."""
    import attrs

    from dnapgen.profile import LamModel
    p = dnapgen.load_profile("default")
    slow = attrs.evolve(p, name="slow", lam_model=LamModel(d=0.55 * p.lam_model.d,
                                                           e=p.lam_model.e,
                                                           f=0.55 * p.lam_model.f))
    with pytest.warns(UserWarning) as rec:
        pop = dnapgen.generate(slow, trials=60, seed=1)
    stalled = (pop.trials.status == "stalled").mean()
    assert stalled > 0.05
    msgs = [str(w.message) for w in rec if f"({stalled:.0%}) stalled" in str(w.message)]
    assert len(msgs) == 1 and "with its own plant 'rotary'" in msgs[0], msgs
    assert "slowest trials brake to rest" in msgs[0]




@pytest.mark.slow
def test_fit_through_a_stalling_plant_warns(tmp_path, sd3_third):
    (tmp_path / "plugs").mkdir()
    (tmp_path / "plugs" / "spring.py").write_text(SPRING_FILE)
    with pytest.warns(UserWarning) as rec:
        assert main(["--plugins-dir", str(tmp_path / "plugs"), "fit", str(sd3_third), "--plant",
                     "spring", "--scale", "0.0025", "--unit", "rad", "--quiet",
                     "--out", str(tmp_path / "s.json")]) == 0
    msgs = [str(w.message) for w in rec]
    # the fitted profile's own plant: both causes named, the plant contract among them
    stall = [m for m in msgs if "stalled: profile" in m and "own plant 'spring'" in m
             and "plant-contract" in m]
    assert stall, msgs
    n_st, n = (int(x) for x in stall[0].split(" trials")[0].split(" of "))
    assert n_st / n > 0.05

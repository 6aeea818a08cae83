"""The user stories without friction: the API, subjects, units, plugins, reports, signals
and animation defaults as a new user meets them from the README and ``--help``."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import dnapgen
from dnapgen.cli import main


# -- API ---------------------------------------------------------------------------------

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
    assert "unknown corrector 'minjerk'" in err and "left out the plugins" in err and "minjerk" \
        in err.split("left out the plugins")[1]
    monkeypatch.setenv("DNAPGEN_LOAD_PLUGINS", "rotary,csv,minjerk")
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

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

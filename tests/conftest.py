from pathlib import Path

import pytest

from dnapgen.examples import P50 as SD3

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def sd3():
    """The example recording shipped inside the package (never skipped: it is package data)."""
    assert SD3.exists(), f"package example data missing: {SD3}"
    return SD3


@pytest.fixture(scope="session")
def sd3_third(tmp_path_factory):
    """Every third trial of the example recording (27 trials, 3 per task), as a GoFitts file:
    enough for tests of plumbing (a custom plant fitted and generated) at a third of a
    fit's cost through a generic plant's numpy path."""
    from tests.variants import p50_trials, write_sd3
    path = tmp_path_factory.mktemp("sd3") / "p50-third.sd3"
    return write_sd3(p50_trials(SD3)[::3], path)


@pytest.fixture(scope="session")
def default_profile():
    import dnapgen
    return dnapgen.load_profile("default")


@pytest.fixture(scope="session")
def design_pop():
    """A 3x3 design inside the calibrated range but not on the calibrated grid."""
    import dnapgen
    tasks = [(D, W) for D in (0.3, 0.6, 0.9) for W in (0.06, 0.11, 0.18)]
    return dnapgen.generate("default", tasks=tasks, trials=150, seed=11)

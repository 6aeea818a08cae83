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
def default_profile():
    import dnapgen
    return dnapgen.load_profile("default")


@pytest.fixture(scope="session")
def design_pop():
    """A 3x3 design inside the calibrated range but not on the calibrated grid."""
    import dnapgen
    tasks = [(D, W) for D in (0.3, 0.6, 0.9) for W in (0.06, 0.11, 0.18)]
    return dnapgen.generate("default", tasks=tasks, trials=150, seed=11)

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
SD3 = SHARED / "data" / "gofitts-p50" / "FittsTask-P50-C00-S00-G00-2D-MB-B02.sd3"


@pytest.fixture(scope="session")
def sd3():
    if not SD3.exists():
        pytest.skip("shared recording not available")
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

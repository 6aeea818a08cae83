"""CSV exporter: exact round trip, streamed in chunks, nothing left on failure."""

import numpy as np
import pytest

import dnapgen
from dnapgen.export import write_chunks
from dnapgen.generate import Plan


def test_csv_round_trips_exactly(tmp_path):
    pop = dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.05)], trials=6, seed=2)
    dnapgen.export(pop, tmp_path / "run", chunk_size=5)
    from dnapgen_csv import read
    trials, samples, manifest = read(tmp_path / "run")
    for c in ("trial", "t", "theta", "omega", "accel", "torque"):
        assert np.array_equal(samples[c].to_numpy(), pop.samples[c].to_numpy()), c
    assert (samples.phase == pop.samples.phase.astype(str)).all()
    for c in ("trial", "task", "D", "W", "ID", "alpha", "lam", "eps_alpha", "eps_lambda",
              "t_ballistic", "mt", "theta_end", "hit"):
        assert np.array_equal(trials[c].to_numpy(), pop.trials[c].to_numpy()), c
    assert manifest["seed"] == 2


def test_failed_stream_leaves_nothing(tmp_path):
    plan = Plan("default", [(0.5, 0.1)], 10, 1)

    def chunks():
        yield from plan.iter_chunks(3)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_chunks(chunks(), tmp_path / "run", plan.manifest())
    assert list(tmp_path.iterdir()) == []

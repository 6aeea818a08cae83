"""Populations: a trials table and a long samples table (population axis first)."""

from __future__ import annotations

import attrs
import numpy as np

from .layout import PHASES, SAMPLE_COLUMNS, STATUS, TRIAL_COLUMNS  # noqa: F401


@attrs.define
class Chunk:
    """A batch of consecutive trials: column arrays. ``samples['phase']`` is int8 (index into
    ``PHASES``), ``trials['status']`` int8 (index into ``engine.STATUS``)."""

    trials: dict
    samples: dict

    @property
    def n_trials(self) -> int:
        return len(self.trials["trial"])

    @property
    def n_samples(self) -> int:
        return len(self.samples["t"])

    def trials_frame(self) -> pd.DataFrame:
        import pandas as pd

        df = pd.DataFrame({k: self.trials[k] for k in TRIAL_COLUMNS})
        df["status"] = pd.Categorical.from_codes(self.trials["status"], categories=list(STATUS))
        return df

    def samples_frame(self) -> pd.DataFrame:
        import pandas as pd

        df = pd.DataFrame({k: self.samples[k] for k in SAMPLE_COLUMNS})
        df["phase"] = pd.Categorical.from_codes(self.samples["phase"], categories=list(PHASES))
        return df


@attrs.define
class Population:
    """The result of :func:`dnapgen.generate`."""

    trials: pd.DataFrame
    """One row per trial: trial, subject, task, D, W, ID, alpha, lam, eps_alpha, eps_lambda,
    t_ballistic (s), latency (s: rest before movement onset, which is the samples' t = 0),
    mt (s: latency + movement + selection dwell), theta_end, hit, status."""
    samples: pd.DataFrame
    """One row per sample: trial, t (s), theta, omega, accel, torque, phase."""
    manifest: dict
    """Profile, plant, corrector, seed, dnapgen version, tasks, rate."""

    @classmethod
    def from_chunks(cls, chunks, manifest) -> "Population":
        chunks = list(chunks)
        if not chunks:
            empty = Chunk({k: np.array([]) for k in TRIAL_COLUMNS},
                          {k: np.array([]) for k in SAMPLE_COLUMNS})
            chunks = [empty]
        import pandas as pd

        trials = pd.concat([c.trials_frame() for c in chunks], ignore_index=True)
        samples = pd.concat([c.samples_frame() for c in chunks], ignore_index=True)
        return cls(trials=trials, samples=samples, manifest=manifest)

    def trial(self, i: int) -> pd.DataFrame:
        """Samples of trial ``i``."""
        return self.samples[self.samples["trial"] == i]

    def chunks(self, size: int = 10_000):
        """Re-split into :class:`Chunk` objects (for exporters)."""
        tr = self.trials
        sa = self.samples
        ids = tr["trial"].to_numpy()
        starts = np.searchsorted(sa["trial"].to_numpy(), ids)
        ends = np.append(starts[1:], len(sa))
        for a in range(0, len(tr), size):
            b = min(a + size, len(tr))
            s0, s1 = (starts[a], ends[b - 1]) if b > a else (0, 0)
            t = {k: tr[k].to_numpy()[a:b] for k in TRIAL_COLUMNS if k != "status"}
            t["status"] = tr["status"].cat.codes.to_numpy()[a:b].astype(np.int8)
            s = {k: sa[k].to_numpy()[s0:s1] for k in SAMPLE_COLUMNS if k != "phase"}
            s["phase"] = sa["phase"].cat.codes.to_numpy()[s0:s1].astype(np.int8)
            yield Chunk(t, s)

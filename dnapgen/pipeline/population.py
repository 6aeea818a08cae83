"""Populations: a trials table and a long samples table (population axis first)."""

from __future__ import annotations

import attrs
import numpy as np

from ..layout import PHASES, SAMPLE_COLUMNS, STATUS, TRIAL_COLUMNS  # noqa: F401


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
        """The trials as a DataFrame over the chunk's own arrays (no copy)."""
        return _frame(self.trials, TRIAL_COLUMNS, "status", STATUS)

    def samples_frame(self) -> pd.DataFrame:
        """The samples as a DataFrame over the chunk's own arrays (no copy)."""
        return _frame(self.samples, SAMPLE_COLUMNS, "phase", PHASES)


def _frame(cols: dict, names, label: str, labels) -> pd.DataFrame:
    """A DataFrame whose columns are the given arrays themselves: building it copies
    nothing (one block per column, not consolidated), so it costs microseconds however
    many samples there are; ``label`` holds int8 codes into ``labels`` (a Categorical)."""
    import pandas as pd

    data = {k: (pd.Categorical.from_codes(cols[k], categories=list(labels)) if k == label
                else cols[k]) for k in names}
    return pd.DataFrame(data, copy=False)


def _concat(chunks, part: str, names) -> dict:
    """Column arrays of all ``chunks`` end to end (one copy; none for a single chunk)."""
    if len(chunks) == 1:
        return {k: getattr(chunks[0], part)[k] for k in names}
    return {k: np.concatenate([getattr(c, part)[k] for c in chunks]) for k in names}


@attrs.define
class Population:
    """The result of :func:`dnapgen.generate`."""

    trials: pd.DataFrame
    """One row per trial: trial, subject, task, D, W, ID, alpha, lam, eps_alpha, eps_lambda,
    t_ballistic (s), latency (s: rest before movement onset, which is the samples' t = 0),
    mt (s: latency + movement + selection dwell, or latency + movement up to a selection
    made before it came to rest), theta_end, hit, status."""
    samples: pd.DataFrame
    """One row per sample: trial, t (s), theta, omega, accel, torque, phase."""
    manifest: dict
    """Profile, plant, corrector, seed, dnapgen version, tasks, rate."""

    @classmethod
    def from_chunks(cls, chunks, manifest) -> "Population":
        chunks = list(chunks)
        if not chunks:
            empty = Chunk({k: np.array([], np.int8 if k == "status" else float) for k in TRIAL_COLUMNS},
                          {k: np.array([], np.int8 if k == "phase" else float) for k in SAMPLE_COLUMNS})
            chunks = [empty]
        whole = Chunk(_concat(chunks, "trials", TRIAL_COLUMNS),
                      _concat(chunks, "samples", SAMPLE_COLUMNS))
        return cls(trials=whole.trials_frame(), samples=whole.samples_frame(), manifest=manifest)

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

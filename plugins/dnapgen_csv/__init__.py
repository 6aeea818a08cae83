"""Built-in exporter ``csv``: a directory with ``samples.csv``, ``trials.csv``, ``manifest.json``.

``samples.csv``: ``trial, t, theta, omega, accel, torque, phase`` (SI units: s, rad, rad/s,
rad/s^2, N m for the rotary default; phase ``ballistic`` or ``corrective``).
``trials.csv``: ``trial, subject, task, D, W, ID, alpha, lam, eps_alpha, eps_lambda,
t_ballistic, mt, theta_end, hit, status``. Floats are written with the shortest repr that
round-trips exactly. The directory is written under a temporary name and renamed when
complete.
"""

from __future__ import annotations

import json

import dnapgen
from dnapgen.export import AtomicPath

__version__ = dnapgen.__version__


class CSVWriter:
    def __init__(self, path, manifest, force=False):
        self.atomic = AtomicPath(path, is_dir=True, force=force)
        self.manifest = manifest
        self._s = open(self.atomic.tmp / "samples.csv", "w", newline="")
        self._t = open(self.atomic.tmp / "trials.csv", "w", newline="")
        self._header = True

    def write(self, chunk):
        s = chunk.samples_frame()
        t = chunk.trials_frame()
        s.to_csv(self._s, index=False, header=self._header, lineterminator="\n")
        t.to_csv(self._t, index=False, header=self._header, lineterminator="\n")
        self._header = False

    def close(self):
        if self._header:  # no chunk: still write headers
            from dnapgen.population import SAMPLE_COLUMNS, TRIAL_COLUMNS
            self._s.write(",".join(SAMPLE_COLUMNS) + "\n")
            self._t.write(",".join(TRIAL_COLUMNS) + "\n")
        self._s.close()
        self._t.close()
        with open(self.atomic.tmp / "manifest.json", "w") as f:
            json.dump(self.manifest, f, indent=1, allow_nan=False)
            f.write("\n")
        self.atomic.commit()

    def abort(self):
        for f in (self._s, self._t):
            try:
                f.close()
            except Exception:
                pass
        self.atomic.abort()


class CSVExporter:
    name = "csv"

    @staticmethod
    def read(path):
        """(trials, samples, manifest) of a CSV population directory."""
        return read(path)

    def open(self, path, manifest, force=False):
        return CSVWriter(path, manifest, force)


def read(path):
    """Read a CSV population directory back: (trials, samples, manifest)."""
    import pandas as pd
    from pathlib import Path
    p = Path(path)
    return (pd.read_csv(p / "trials.csv"), pd.read_csv(p / "samples.csv"),
            json.loads((p / "manifest.json").read_text()))


@dnapgen.hookimpl
def dnapgen_register_exporters(register):
    register.exporter("csv", CSVExporter, suffixes=("/", ".csv"))

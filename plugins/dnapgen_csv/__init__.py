"""Built-in exporter ``csv``: a directory with ``samples.csv``, ``trials.csv``, ``manifest.json``.

``samples.csv``: ``trial, t, theta, omega, accel, torque, phase`` (SI units: s, rad, rad/s,
rad/s^2, N m for the rotary default; phase ``ballistic`` or ``corrective``).
``trials.csv``: ``trial, subject, task, D, W, ID, alpha, lam, eps_alpha, eps_lambda,
t_ballistic, latency, mt, theta_end, hit, status`` (``hit`` is ``true``/``false``). Floats are written
with the shortest text that round-trips exactly (pyarrow's CSV writer, streamed chunk by
chunk). ``manifest.json`` is the population manifest plus ``"dataset": {"format":
"dnapgen-csv", "format_version": 1}``, which is how ``--force`` recognises a directory this
exporter wrote (:func:`owns`). The directory is written under a temporary name and renamed
when complete (:mod:`dnapgen.outputs`); :func:`read` reads all three files of one output even
while a ``--force`` run replaces it.
"""

from __future__ import annotations

import json

import numpy as np

import dnapgen
from dnapgen.errors import option
from dnapgen.export import AtomicPath, label_codes
from dnapgen.layout import PHASES, SAMPLE_COLUMNS, STATUS, TRIAL_COLUMNS
from dnapgen.outputs import only_files, read_consistent, read_json_marker

__version__ = dnapgen.__version__

FORMAT = "dnapgen-csv"
FORMAT_VERSION = 1
FILES = ("manifest.json", "samples.csv", "trials.csv")


def owns(path) -> bool:
    """Whether directory ``path`` is a CSV output of this exporter holding nothing else."""
    from pathlib import Path
    m = read_json_marker(Path(path) / "manifest.json")
    return (m is not None and isinstance(m.get("dataset"), dict)
            and m["dataset"].get("format") == FORMAT and only_files(path, FILES))


def _table(columns: dict, names, labels: dict):
    """A pyarrow table of the chunk's columns; int8 codes become dictionary columns over
    their string labels (written as the labels; no per-sample string objects)."""
    import pyarrow as pa

    arrays = []
    for n in names:
        v = np.asarray(columns[n])
        if n in labels:
            codes = pa.array(label_codes(v, labels[n], n), pa.int8())
            arrays.append(pa.DictionaryArray.from_arrays(codes,
                                                         pa.array(list(labels[n]), pa.string())))
        else:
            arrays.append(pa.array(v))
    return pa.table(arrays, names=list(names))


class CSVWriter:
    """Streams chunks through pyarrow's CSV writer (shortest round-trip float text)."""

    def __init__(self, path, manifest, force=False):
        self.atomic = AtomicPath(path, is_dir=True, force=force, owned=owns)
        self.manifest = dict(manifest)
        self.manifest["dataset"] = {"format": FORMAT, "format_version": FORMAT_VERSION}
        self._s = self._t = None
        self._files = []

    def _open(self, name, schema):
        import pyarrow.csv as pacsv

        f = open(self.atomic.tmp / name, "wb")
        self._files.append(f)
        f.write((",".join(schema.names) + "\n").encode())
        opts = pacsv.WriteOptions(include_header=False, quoting_style="none")
        return pacsv.CSVWriter(f, schema, write_options=opts)

    def write(self, chunk):
        # 2-D and joint columns (x, y, along, perp, q_<joint>, ...) when the manifest lists them
        s = _table(chunk.samples, SAMPLE_COLUMNS + tuple(self.manifest.get("extra_sample_columns", ())),
                   {"phase": PHASES})
        t = _table(chunk.trials, TRIAL_COLUMNS + tuple(self.manifest.get("extra_trial_columns", ())),
                   {"status": STATUS})
        if self._s is None:
            self._s = self._open("samples.csv", s.schema)
            self._t = self._open("trials.csv", t.schema)
        self._s.write_table(s)
        self._t.write_table(t)

    def close(self):
        if self._s is None:  # no chunk: still write the headers
            for name, cols in (("samples.csv", SAMPLE_COLUMNS), ("trials.csv", TRIAL_COLUMNS)):
                (self.atomic.tmp / name).write_text(",".join(cols) + "\n")
        else:
            self._s.close()
            self._t.close()
        for f in self._files:
            f.close()
        with open(self.atomic.tmp / "manifest.json", "w") as f:
            json.dump(self.manifest, f, indent=1, allow_nan=False)
            f.write("\n")
        self.atomic.commit()

    def abort(self):
        for f in self._files:
            try:
                f.close()
            except Exception:
                pass
        self.atomic.abort()


class CSVExporter:
    name = "csv"
    extra_columns = True  # writes the manifest's extra_sample_columns / extra_trial_columns
    bytes_per_sample = 100  # on disk, for the run's disk estimate (~87 measured)

    @staticmethod
    def read(path):
        """(trials, samples, manifest) of a CSV population directory."""
        return read(path)

    owns = staticmethod(owns)

    def open(self, path, manifest, force=False):
        from pathlib import Path
        p = Path(path)
        if p.suffix.lower() == ".csv":  # a user naming one file would get a folder x.csv/
            raise dnapgen.DnapgenError(
                f"the csv exporter writes a directory (samples.csv, trials.csv, manifest.json), "
                f"not one file {str(path)!r}; give a directory, e.g. "
                f"{option('--out ', 'path ')}{str(p.with_suffix(''))}/")
        return CSVWriter(path, manifest, force)


def read(path):
    """Read a CSV population directory back: (trials, samples, manifest), all three from
    the same output (one directory handle)."""
    import pandas as pd

    def read_all(open_member):
        with open_member("trials.csv") as ft, open_member("samples.csv") as fs, \
                open_member("manifest.json") as fm:
            return pd.read_csv(ft), pd.read_csv(fs), json.loads(fm.read())
    return read_consistent(path, read_all)


@dnapgen.hookimpl
def dnapgen_register_exporters(register):
    register.exporter("csv", CSVExporter, suffixes=("/", ".csv"))

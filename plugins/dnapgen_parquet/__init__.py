"""Built-in exporter ``parquet``: a partitioned Parquet dataset directory (``--out run.parquet``).

Layout (partitions of consecutive trials, in trial order)::

    run.parquet/
        samples/part-00000.parquet   samples of the trials of partition 0
        samples/part-00001.parquet
        trials/part-00000.parquet    trials of partition 0
        trials/part-00001.parquet
        manifest.json                written last: the population manifest + "dataset"

A partition is one generation chunk, or several consecutive small chunks gathered until it
holds at least :data:`PART_ROWS` (1,048,576) samples, so that tiny ``--chunk-size`` values
do not produce thousands of tiny files. Beyond 99,999 partitions the index simply gets more
digits; :func:`read` follows the manifest's order, not file-name order.

All columns are non-null (Parquet ``required``). ``samples`` schema: ``trial`` int64, ``t`` float64 (s), ``theta`` float64 (profile unit, rad
for the rotary default), ``omega`` float64 (unit/s), ``accel`` float64 (unit/s^2),
``torque`` float64 (N m for a rotary plant), ``phase`` dictionary<int8, string> with the
fixed dictionary ``["ballistic", "corrective"]``.

``trials`` schema: ``trial``, ``subject``, ``task`` int64; ``D``, ``W``, ``ID``, ``alpha``,
``lam``, ``eps_alpha``, ``eps_lambda``, ``t_ballistic`` (s), ``mt`` (s), ``theta_end``
float64; ``hit`` bool; ``status`` dictionary<int8, string> with the fixed dictionary
``dnapgen.layout.STATUS`` (``ok``, ``miss``, ``stalled``, ``timeout``).

Each ``samples`` or ``trials`` directory is a plain Parquet dataset: ``pandas.read_parquet``,
``polars.scan_parquet("run.parquet/samples/*.parquet")``, ``pyarrow.dataset`` and Spark's
``spark.read.parquet("run.parquet/samples")`` read it directly (files whose names start with
``.`` or ``_`` are ignored by all of them; part files are written as ``.part-*.tmp`` and
renamed). Row groups hold at most :data:`ROW_GROUP_ROWS` rows (about 50 MB of samples
uncompressed); compression is Snappy by default (option ``compression`` =
``snappy``, ``zstd``, ``gzip``, ``lz4``, ``brotli`` or ``none``, e.g. ``--exporter-option
compression=zstd``). Float values are stored as IEEE doubles, so the dataset round-trips
exactly. Part files are handed to the disk while they are written (on Linux every
:data:`WRITEBACK_BYTES`), so the closing fsync that makes the dataset durable waits for
little.

Extra columns: a manifest that lists ``extra_sample_columns`` / ``extra_trial_columns`` (2-D
pointing: ``x``, ``y``, ``along``, ``perp`` in the output unit and the task geometry per trial;
with an arm its joint columns) gets them appended to the two schemas, float64 and
non-null, in the manifest's order; a 1-D run's schemas are exactly the ones above.

``manifest.json`` holds the population manifest (as the CSV exporter writes it) plus a key
``"dataset"``: format name and version, the two schemas, total rows and a list of partitions
``{"index", "files", "rows", "sha256"}``. A dataset without ``manifest.json`` is incomplete.

Checksums (option ``checksum``): ``none`` (default of the serial writer, as
pyarrow's own default), ``pages`` (every data page carries its CRC32, Parquet page checksums
computed by pyarrow while writing: about 15-20 % of the write time of these well-compressed
tables) or ``sha256`` (pages, plus the sha256 of each part file in the manifest: a second
pass over the bytes, about 35 % more). ``read(path, verify=True)`` checks whatever was
written (``page_checksum_verification``; the sha256 where the manifest has one, else its
``"sha256": {}``). The serial writer's dataset directory appears only complete (renamed
after the manifest), so the checksums guard against later corruption only.
:meth:`ParquetExporter.write_partition` (the partition API used by the Dask backend, whose
resume compares reused files against their sha256) writes ``sha256`` by default.

Partition API (stable; used for parallel writers such as the Dask backend):
:meth:`ParquetExporter.write_partition` writes one chunk's two part files atomically and
returns its partition record; :meth:`ParquetExporter.finalize` writes ``manifest.json``
last. The serial writer is these two calls inside an :class:`~dnapgen.outputs.Output`;
:func:`owns` is how ``--force`` recognises a dataset this exporter wrote.
"""

from __future__ import annotations

import functools
import io
import json
import os
import sys
from pathlib import Path

import numpy as np

import dnapgen
from dnapgen.errors import DnapgenError
from dnapgen.export import (AtomicPath, label_codes, sha256_file, write_file_atomic,
                            write_json_atomic)
from dnapgen.interfaces import Option
from dnapgen.layout import PHASES, SAMPLE_COLUMNS, STATUS, TRIAL_COLUMNS
from dnapgen.outputs import only_files, read_consistent, read_json_marker

__version__ = dnapgen.__version__

FORMAT = "dnapgen-parquet"
FORMAT_VERSION = 1
ROW_GROUP_ROWS = 1 << 20
"""Largest row group (rows): 1,048,576 sample rows is about 50 MB uncompressed."""
PART_ROWS = ROW_GROUP_ROWS
"""The serial writer gathers consecutive chunks until a partition holds this many samples."""
CHECKSUMS = ("none", "pages", "sha256")
COMPRESSIONS = ("snappy", "zstd", "gzip", "lz4", "brotli", "none")
OPTIONS = {
    "compression": Option(str, "snappy", "Parquet compression codec of every column",
                          choices=COMPRESSIONS),
    "checksum": Option(str, "none", "none; pages (a CRC32 per data page); sha256 (pages, and "
                                    "each part file's sha256 in the manifest)",
                       choices=CHECKSUMS),
}

_ARROW = {}


def _arrow() -> dict:
    """pyarrow, pyarrow.parquet and the fixed schemas, imported and built on first use (so
    that loading the plugin, e.g. for ``dnapgen --help``, does not import pyarrow)."""
    if not _ARROW:
        import pyarrow as pa
        import pyarrow.parquet as pq

        def f(name, typ):
            return pa.field(name, typ, nullable=False)

        dict_type = pa.dictionary(pa.int8(), pa.string())
        samples = pa.schema(
            [f("trial", pa.int64()), f("t", pa.float64()), f("theta", pa.float64()),
             f("omega", pa.float64()), f("accel", pa.float64()), f("torque", pa.float64()),
             f("phase", dict_type)])
        trials = pa.schema(
            [f("trial", pa.int64()), f("subject", pa.int64()), f("task", pa.int64())]
            + [f(k, pa.float64()) for k in ("D", "W", "ID", "alpha", "lam", "eps_alpha",
                                            "eps_lambda", "t_ballistic", "latency", "mt",
                                            "theta_end")]
            + [f("hit", pa.bool_()), f("status", dict_type)])
        assert tuple(samples.names) == SAMPLE_COLUMNS and tuple(trials.names) == TRIAL_COLUMNS
        _ARROW.update(pa=pa, pq=pq, SAMPLES_SCHEMA=samples, TRIALS_SCHEMA=trials,
                      PHASE_DICT=pa.array(list(PHASES), pa.string()),
                      STATUS_DICT=pa.array(list(STATUS), pa.string()))
    return _ARROW


def __getattr__(name):
    if name in ("SAMPLES_SCHEMA", "TRIALS_SCHEMA"):
        return _arrow()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _extra(manifest, key) -> tuple:
    cols = tuple((manifest or {}).get(key, ()))
    base = SAMPLE_COLUMNS if key == "extra_sample_columns" else TRIAL_COLUMNS
    clash = [c for c in cols if not isinstance(c, str) or c in base]
    if clash or len(set(cols)) != len(cols):
        raise DnapgenError(f"manifest {key} {list(cols)} must be distinct names other than the "
                           "fixed columns; fix the manifest's column list")
    return cols


def schemas(extra_samples=(), extra_trials=()):
    """(samples, trials) schemas: the fixed ones with float64 extra columns appended."""
    a = _arrow()
    pa = a["pa"]
    out = []
    for schema, extra in ((a["SAMPLES_SCHEMA"], extra_samples), (a["TRIALS_SCHEMA"], extra_trials)):
        for name in extra:
            schema = schema.append(pa.field(name, pa.float64(), nullable=False))
        out.append(schema)
    return tuple(out)


def _column(values, typ, name):
    pa = _arrow()["pa"]
    try:
        return pa.array(np.asarray(values), typ)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as exc:
        raise DnapgenError(f"chunk column {name!r} cannot be stored as {typ}: {exc}; "
                           "chunks must come from dnapgen.generate or Population.chunks") from None


def _chunk_table(columns, schema, coded, labels, dictionary):
    """A table of ``schema`` from chunk columns; the int8 column ``coded`` becomes a
    dictionary column over ``labels``."""
    pa = _arrow()["pa"]
    cols = [_column(columns[f.name], f.type, f.name) for f in schema if f.name != coded]
    # the dictionary column keeps its place in the schema (last of the fixed columns);
    # label_codes has checked every code against labels (the dictionary), so pyarrow's
    # second pass over the indices (safe=True) is skipped
    assert len(dictionary) == len(labels)
    cols.insert(schema.get_field_index(coded), pa.DictionaryArray.from_arrays(
        pa.array(label_codes(columns[coded], labels, coded), pa.int8()), dictionary,
        safe=False))
    return pa.Table.from_arrays(cols, schema=schema)


def _missing(columns, schema, what):
    miss = [f.name for f in schema if f.name not in columns]
    if miss:
        raise DnapgenError(f"chunk {what} lack the columns {', '.join(miss)} that the manifest "
                           "lists; write the chunks of the plan that made the manifest")


def samples_table(chunk, extra=()):
    """The ``samples`` table (pyarrow) of a :class:`~dnapgen.population.Chunk` (zero-copy
    for floats), with the float64 ``extra`` columns after the fixed ones."""
    a = _arrow()
    schema = schemas(extra)[0] if extra else a["SAMPLES_SCHEMA"]
    _missing(chunk.samples, schema, "samples")
    return _chunk_table(chunk.samples, schema, "phase", PHASES, a["PHASE_DICT"])


def trials_table(chunk, extra=()):
    """The ``trials`` table (pyarrow) of a :class:`~dnapgen.population.Chunk`, with the
    float64 ``extra`` columns after the fixed ones."""
    a = _arrow()
    schema = schemas((), extra)[1] if extra else a["TRIALS_SCHEMA"]
    _missing(chunk.trials, schema, "trials")
    return _chunk_table(chunk.trials, schema, "status", STATUS, a["STATUS_DICT"])


def _write_atomic(table, final: Path, compression: str, page_checksum: bool):
    pq = _arrow()["pq"]

    def write(tmp):
        with _WritebackFile(tmp) as f:
            pq.write_table(table, f, row_group_size=ROW_GROUP_ROWS, compression=compression,
                           use_dictionary=["phase", "status"], write_statistics=True,
                           write_page_checksum=page_checksum)
    write_file_atomic(final, write)


WRITEBACK_BYTES = 8 << 20
"""The part file is handed to the disk every this many bytes while it is written."""


SYNC_FILE_RANGE_WRITE = 2  # <linux/fs.h>: start writeback, do not wait for it


@functools.lru_cache(maxsize=None)
def _sync_file_range():
    """libc's ``sync_file_range`` (Linux), or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes
        fn = ctypes.CDLL(None, use_errno=True).sync_file_range
    except (OSError, AttributeError):
        return None
    fn.argtypes = (ctypes.c_int, ctypes.c_int64, ctypes.c_int64, ctypes.c_uint)
    fn.restype = ctypes.c_int
    return fn


class _WritebackFile(io.FileIO):
    """A file that starts the disk writing what it holds every :data:`WRITEBACK_BYTES`
    (``sync_file_range``, asynchronous: it does not wait for the disk), so that the disk
    works while the rest of the file is encoded and the output's closing fsync, which makes
    the dataset durable, finds most of it written. Elsewhere than on Linux, a plain file."""

    def __init__(self, path):
        super().__init__(path, "wb")
        self._start = _sync_file_range()
        self._done = 0  # bytes handed to the disk
        self._size = 0

    def write(self, b):
        n = super().write(b)
        self._size += n
        if self._start is not None and self._size - self._done >= WRITEBACK_BYTES:
            self._writeback()
        return n

    def _writeback(self):
        self._start(self.fileno(), self._done, self._size - self._done, SYNC_FILE_RANGE_WRITE)
        self._done = self._size

    def close(self):
        if not self.closed and self._start is not None and self._size > self._done:
            self._writeback()
        super().close()


def owns(path) -> bool:
    """Whether directory ``path`` is a dataset of this exporter holding nothing but its
    manifest and the part files the manifest lists (how ``--force`` recognises it)."""
    m = read_json_marker(Path(path) / "manifest.json")
    ds = m.get("dataset") if m is not None else None
    if not (isinstance(ds, dict) and ds.get("format") == FORMAT
            and isinstance(ds.get("partitions"), list)):
        return False
    files = {"manifest.json"}
    for p in ds["partitions"]:
        f = p.get("files") if isinstance(p, dict) else None
        if not isinstance(f, dict) or not all(isinstance(v, str) for v in f.values()):
            return False
        files.update(f.values())
    return only_files(path, files)


def _schema_doc(schema) -> list:
    return [{"name": f.name, "type": str(f.type)} for f in schema]


class ParquetWriter:
    """Serial writer: consecutive chunks are gathered into partitions of at least
    :data:`PART_ROWS` samples (a default 2000-trial chunk, ~1.6e6 samples, already is), manifest
    last, directory renamed on close. Memory: at most one partition's worth of chunks."""

    def __init__(self, path, manifest, force=False, options=None):
        opts = {name: o.default for name, o in OPTIONS.items()} | dict(options or {})
        self.compression = opts["compression"]
        self.checksum = opts["checksum"]
        self.atomic = AtomicPath(path, is_dir=True, force=force, owned=owns)
        self.manifest = manifest
        self.extra = (_extra(manifest, "extra_sample_columns"),
                      _extra(manifest, "extra_trial_columns"))
        self.partitions = []
        self._buf = []
        self._rows = 0

    def write(self, chunk):
        self._buf.append(chunk)
        self._rows += chunk.n_samples
        if self._rows >= PART_ROWS:
            self._flush()

    def _flush(self):
        if not self._buf:
            return
        if len(self._buf) == 1:
            chunk = self._buf[0]
        else:
            from dnapgen.population import Chunk
            b = self._buf
            chunk = Chunk({k: np.concatenate([c.trials[k] for c in b])
                           for k in TRIAL_COLUMNS + self.extra[1]},
                          {k: np.concatenate([c.samples[k] for c in b])
                           for k in SAMPLE_COLUMNS + self.extra[0]})
        self._buf, self._rows = [], 0
        self.partitions.append(ParquetExporter.write_partition(
            self.atomic.tmp, len(self.partitions), chunk, compression=self.compression,
            checksum=self.checksum, extra_samples=self.extra[0], extra_trials=self.extra[1]))

    def close(self):
        self._flush()
        if not self.partitions:  # an empty population still has both tables and schemas
            from dnapgen.population import Chunk
            empty = Chunk({k: np.zeros(0, np.int8 if k == "status" else float)
                           for k in TRIAL_COLUMNS + self.extra[1]},
                          {k: np.zeros(0, np.int8 if k == "phase" else float)
                           for k in SAMPLE_COLUMNS + self.extra[0]})
            self._buf = [empty]
            self._flush()
        ParquetExporter.finalize(self.atomic.tmp, self.manifest, self.partitions)
        self.atomic.commit()

    def abort(self):
        self.atomic.abort()


class ParquetExporter:
    name = "parquet"
    extra_columns = True  # writes the manifest's extra_sample_columns / extra_trial_columns
    bytes_per_sample = 32  # on disk, for the run's disk estimate (~28 measured, snappy)
    owns = staticmethod(owns)

    def open(self, path, manifest, force=False, options=None):
        return ParquetWriter(path, manifest, force, options)

    @staticmethod
    def write_partition(directory, index, chunk, *, compression="snappy", checksum="sha256",
                        extra_samples=(), extra_trials=()) -> dict:
        """Write ``chunk`` as partition ``index`` of the dataset in ``directory``.

        Creates ``samples/part-{index:05d}.parquet`` and ``trials/part-{index:05d}.parquet``,
        each written under a hidden temporary name and renamed when complete (safe to call
        from parallel workers on distinct indices). Returns the partition record
        ``{"index", "files", "rows", "sha256"}`` that :meth:`finalize` expects; ``files`` are
        relative to ``directory``, ``rows`` and ``sha256`` are keyed by table name
        (``sha256`` empty unless ``checksum="sha256"``; ``"pages"`` or ``"sha256"`` also
        write Parquet page CRC32s). ``extra_samples`` / ``extra_trials``: float64 columns
        after the fixed ones (the manifest's ``extra_sample_columns`` / ``extra_trial_columns``).
        """
        if checksum not in CHECKSUMS:
            raise DnapgenError(f"checksum must be one of {', '.join(CHECKSUMS)}, got {checksum!r}")
        if compression not in COMPRESSIONS:
            raise DnapgenError(f"compression must be one of {', '.join(COMPRESSIONS)}, "
                               f"got {compression!r}")
        try:
            index = int(index)
        except (TypeError, ValueError):
            raise DnapgenError(f"partition index must be a whole number, got {index!r}") from None
        if index < 0:
            raise DnapgenError(f"partition index must be >= 0, got {index}")
        d = Path(directory)
        if not d.is_dir():
            raise DnapgenError(f"dataset directory {str(d)!r} does not exist; create it first")
        tables = {"samples": samples_table(chunk, tuple(extra_samples)),
                  "trials": trials_table(chunk, tuple(extra_trials))}
        rec = {"index": index, "files": {}, "rows": {}, "sha256": {}}
        for name, table in tables.items():
            sub = d / name
            sub.mkdir(exist_ok=True)
            rel = f"{name}/part-{index:05d}.parquet"
            _write_atomic(table, d / rel, compression, checksum != "none")
            rec["files"][name] = rel
            rec["rows"][name] = table.num_rows
            if checksum == "sha256":
                rec["sha256"][name] = sha256_file(d / rel)
        return rec

    @staticmethod
    def finalize(directory, manifest, partitions) -> dict:
        """Write ``manifest.json`` (last, atomically) for the partitions written into
        ``directory``; returns the manifest written. ``partitions`` are the records returned
        by :meth:`write_partition`, in any order; their indices must be 0..n-1 and their files
        must exist. Does not rename ``directory`` (the caller's AtomicPath does)."""
        d = Path(directory)
        parts = sorted(partitions, key=lambda p: p["index"])
        idx = [p["index"] for p in parts]
        if idx != list(range(len(parts))):
            raise DnapgenError(f"partition indices {idx} are not 0..{len(parts) - 1}; "
                               "write every chunk with write_partition before finalize")
        for p in parts:
            for rel in p["files"].values():
                if not (d / rel).is_file():
                    raise DnapgenError(f"partition file {rel!r} is missing from {str(d)!r}; "
                                       "rewrite that partition before finalize")
        out = dict(manifest)
        sch = schemas(_extra(manifest, "extra_sample_columns"),
                      _extra(manifest, "extra_trial_columns"))
        out["dataset"] = {
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "layout": "samples/part-NNNNN.parquet and trials/part-NNNNN.parquet, one pair per partition of consecutive trials",
            "row_group_rows": ROW_GROUP_ROWS,
            "schemas": {"samples": _schema_doc(sch[0]), "trials": _schema_doc(sch[1])},
            "rows": {k: int(sum(p["rows"][k] for p in parts)) for k in ("samples", "trials")},
            "partitions": parts,
        }
        write_json_atomic(d / "manifest.json", out)
        return out

    @staticmethod
    def read(path, *, verify=False):
        """(trials, samples, manifest) of a Parquet population directory, as pandas frames
        equal to :class:`~dnapgen.population.Population`'s (``phase``/``status``
        categorical). ``verify`` checks every page's CRC32 and each part's sha256 (where the
        manifest has one)."""
        return read(path, verify=verify)


def read(path, *, verify=False):
    """Read a Parquet population directory back: (trials, samples, manifest), every file
    from the same dataset (one directory handle) even while a ``--force`` run replaces it."""
    d = Path(path)
    if not (d / "manifest.json").is_file():
        raise DnapgenError(f"{str(d)!r} has no manifest.json: not a complete dnapgen Parquet "
                           "dataset (interrupted export?); regenerate it")
    return read_consistent(d, lambda open_member: _read(d, open_member, verify))


def _read(d, open_member, verify):
    import hashlib

    import pandas as pd

    a = _arrow()
    pa, pq = a["pa"], a["pq"]
    mpath = d / "manifest.json"
    with open_member("manifest.json") as f:
        manifest = json.loads(f.read())
    ds = manifest.get("dataset", {}) if isinstance(manifest, dict) else {}
    if not isinstance(ds, dict) or ds.get("format") != FORMAT:
        raise DnapgenError(f"{str(mpath)!r} is not a {FORMAT} manifest; point at a directory "
                           "written by the parquet exporter")
    frames = {}
    try:
        s_schema, t_schema = schemas(_extra(manifest, "extra_sample_columns"),
                                     _extra(manifest, "extra_trial_columns"))
    except DnapgenError as exc:
        raise DnapgenError(f"{str(mpath)!r}: {exc}") from None
    for name, schema, cat_col, cats in (("trials", t_schema, "status", STATUS),
                                        ("samples", s_schema, "phase", PHASES)):
        tables = []
        for p in ds["partitions"]:
            rel = p["files"][name]
            f = d / rel
            want = (p.get("sha256") or {}).get(name)
            with open_member(rel) as fh:
                if verify and want is not None:
                    h = hashlib.sha256()
                    for block in iter(lambda: fh.read(1 << 20), b""):
                        h.update(block)
                    if h.hexdigest() != want:
                        raise DnapgenError(f"{str(f)!r} does not match its sha256 in the "
                                           "manifest; the dataset is corrupt, regenerate it")
                    fh.seek(0)
                try:
                    tables.append(pq.read_table(fh, schema=schema,
                                                page_checksum_verification=verify))
                except OSError as exc:
                    if not verify:
                        raise
                    raise DnapgenError(f"{str(f)!r} failed its page checksums ({exc}); the "
                                       "dataset is corrupt, regenerate it") from None
        table = pa.concat_tables(tables) if tables else schema.empty_table()
        df = table.to_pandas()
        if not isinstance(df[cat_col].dtype, pd.CategoricalDtype):
            df[cat_col] = df[cat_col].astype("category")
        if list(df[cat_col].cat.categories) != list(cats):
            df[cat_col] = df[cat_col].cat.set_categories(list(cats))
        frames[name] = df
    return frames["trials"], frames["samples"], manifest


@dnapgen.hookimpl
def dnapgen_register_exporters(register):
    register.exporter("parquet", ParquetExporter, suffixes=(".parquet",), options=OPTIONS)

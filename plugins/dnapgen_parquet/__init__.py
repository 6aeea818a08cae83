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
``dnapgen.engine.STATUS`` (``ok``, ``miss``, ``stalled``, ``timeout``).

Each ``samples`` or ``trials`` directory is a plain Parquet dataset: ``pandas.read_parquet``,
``polars.scan_parquet("run.parquet/samples/*.parquet")``, ``pyarrow.dataset`` and Spark's
``spark.read.parquet("run.parquet/samples")`` read it directly (files whose names start with
``.`` or ``_`` are ignored by all of them; part files are written as ``.part-*.tmp`` and
renamed). Row groups hold at most :data:`ROW_GROUP_ROWS` rows (about 50 MB of samples
uncompressed); compression is Snappy by default (``DNAPGEN_PARQUET_COMPRESSION`` =
``snappy``, ``zstd``, ``gzip``, ``lz4``, ``brotli`` or ``none``). Float values are stored as
IEEE doubles, so the dataset round-trips exactly.

``manifest.json`` holds the population manifest (as the CSV exporter writes it) plus a key
``"dataset"``: format name and version, the two schemas, total rows and a list of partitions
``{"index", "files", "rows", "sha256"}``. A dataset without ``manifest.json`` is incomplete.

Checksums (``DNAPGEN_PARQUET_CHECKSUM``): ``none`` (default of the serial writer, as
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

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

import dnapgen
from dnapgen.engine import STATUS
from dnapgen.errors import DnapgenError
from dnapgen.export import (AtomicPath, env_choice, label_codes, sha256_file, write_file_atomic,
                            write_json_atomic)
from dnapgen.outputs import only_files, read_consistent, read_json_marker
from dnapgen.population import PHASES, SAMPLE_COLUMNS, TRIAL_COLUMNS

__version__ = dnapgen.__version__

FORMAT = "dnapgen-parquet"
FORMAT_VERSION = 1
ROW_GROUP_ROWS = 1 << 20
"""Largest row group (rows): 1,048,576 sample rows is about 50 MB uncompressed."""
PART_ROWS = ROW_GROUP_ROWS
"""The serial writer gathers consecutive chunks until a partition holds this many samples."""
ENV_COMPRESSION = "DNAPGEN_PARQUET_COMPRESSION"
ENV_CHECKSUM = "DNAPGEN_PARQUET_CHECKSUM"
CHECKSUMS = ("none", "pages", "sha256")
COMPRESSIONS = ("snappy", "zstd", "gzip", "lz4", "brotli", "none")

_DICT_TYPE = pa.dictionary(pa.int8(), pa.string())
_PHASE_DICT = pa.array(list(PHASES), pa.string())
_STATUS_DICT = pa.array(list(STATUS), pa.string())

def _f(name, typ):
    return pa.field(name, typ, nullable=False)


SAMPLES_SCHEMA = pa.schema(
    [_f("trial", pa.int64()), _f("t", pa.float64()), _f("theta", pa.float64()),
     _f("omega", pa.float64()), _f("accel", pa.float64()), _f("torque", pa.float64()),
     _f("phase", _DICT_TYPE)])
TRIALS_SCHEMA = pa.schema(
    [_f("trial", pa.int64()), _f("subject", pa.int64()), _f("task", pa.int64())]
    + [_f(k, pa.float64()) for k in ("D", "W", "ID", "alpha", "lam", "eps_alpha", "eps_lambda",
                                     "t_ballistic", "mt", "theta_end")]
    + [_f("hit", pa.bool_()), _f("status", _DICT_TYPE)])
assert tuple(SAMPLES_SCHEMA.names) == SAMPLE_COLUMNS and tuple(TRIALS_SCHEMA.names) == TRIAL_COLUMNS


def _compression() -> str:
    return env_choice(ENV_COMPRESSION, COMPRESSIONS, "snappy", "Parquet compression")


def _checksum_setting() -> str:
    return env_choice(ENV_CHECKSUM, CHECKSUMS, "none", "checksum mode")


def _column(values, typ, name):
    try:
        return pa.array(np.asarray(values), typ)
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as exc:
        raise DnapgenError(f"chunk column {name!r} cannot be stored as {typ}: {exc}; "
                           "chunks must come from dnapgen.generate or Population.chunks") from None


def _chunk_table(columns, schema, coded, labels, dictionary) -> pa.Table:
    """A table of ``schema`` from chunk columns; the int8 column ``coded`` becomes a
    dictionary column over ``labels``."""
    cols = [_column(columns[f.name], f.type, f.name) for f in schema if f.name != coded]
    cols.append(pa.DictionaryArray.from_arrays(
        pa.array(label_codes(columns[coded], labels, coded), pa.int8()), dictionary))
    return pa.Table.from_arrays(cols, schema=schema)


def samples_table(chunk) -> pa.Table:
    """The ``samples`` table of a :class:`~dnapgen.population.Chunk` (zero-copy for floats)."""
    return _chunk_table(chunk.samples, SAMPLES_SCHEMA, "phase", PHASES, _PHASE_DICT)


def trials_table(chunk) -> pa.Table:
    """The ``trials`` table of a :class:`~dnapgen.population.Chunk`."""
    return _chunk_table(chunk.trials, TRIALS_SCHEMA, "status", STATUS, _STATUS_DICT)


def _write_atomic(table: pa.Table, final: Path, compression: str, page_checksum: bool):
    write_file_atomic(final, lambda tmp: pq.write_table(
        table, tmp, row_group_size=ROW_GROUP_ROWS, compression=compression,
        use_dictionary=["phase", "status"], write_statistics=True,
        write_page_checksum=page_checksum))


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


def _schema_doc(schema: pa.Schema) -> list:
    return [{"name": f.name, "type": str(f.type)} for f in schema]


class ParquetWriter:
    """Serial writer: consecutive chunks are gathered into partitions of at least
    :data:`PART_ROWS` samples (a default 2000-trial chunk, ~1.6e6 samples, already is), manifest
    last, directory renamed on close. Memory: at most one partition's worth of chunks."""

    def __init__(self, path, manifest, force=False):
        self.compression = _compression()
        self.checksum = _checksum_setting()
        self.atomic = AtomicPath(path, is_dir=True, force=force, owned=owns)
        self.manifest = manifest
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
            chunk = Chunk({k: np.concatenate([c.trials[k] for c in b]) for k in TRIAL_COLUMNS},
                          {k: np.concatenate([c.samples[k] for c in b]) for k in SAMPLE_COLUMNS})
        self._buf, self._rows = [], 0
        self.partitions.append(ParquetExporter.write_partition(
            self.atomic.tmp, len(self.partitions), chunk, compression=self.compression,
            checksum=self.checksum))

    def close(self):
        self._flush()
        if not self.partitions:  # an empty population still has both tables and schemas
            from dnapgen.population import Chunk
            empty = Chunk({k: np.zeros(0, np.int8 if k == "status" else float)
                           for k in TRIAL_COLUMNS},
                          {k: np.zeros(0, np.int8 if k == "phase" else float)
                           for k in SAMPLE_COLUMNS})
            self._buf = [empty]
            self._flush()
        ParquetExporter.finalize(self.atomic.tmp, self.manifest, self.partitions)
        self.atomic.commit()

    def abort(self):
        self.atomic.abort()


class ParquetExporter:
    name = "parquet"
    samples_schema = SAMPLES_SCHEMA
    trials_schema = TRIALS_SCHEMA
    owns = staticmethod(owns)

    def open(self, path, manifest, force=False):
        return ParquetWriter(path, manifest, force)

    @staticmethod
    def write_partition(directory, index, chunk, *, compression=None, checksum="sha256") -> dict:
        """Write ``chunk`` as partition ``index`` of the dataset in ``directory``.

        Creates ``samples/part-{index:05d}.parquet`` and ``trials/part-{index:05d}.parquet``,
        each written under a hidden temporary name and renamed when complete (safe to call
        from parallel workers on distinct indices). Returns the partition record
        ``{"index", "files", "rows", "sha256"}`` that :meth:`finalize` expects; ``files`` are
        relative to ``directory``, ``rows`` and ``sha256`` are keyed by table name
        (``sha256`` empty unless ``checksum="sha256"``; ``"pages"`` or ``"sha256"`` also
        write Parquet page CRC32s).
        """
        if checksum not in CHECKSUMS:
            raise DnapgenError(f"checksum must be one of {', '.join(CHECKSUMS)}, got {checksum!r}")
        try:
            index = int(index)
        except (TypeError, ValueError):
            raise DnapgenError(f"partition index must be a whole number, got {index!r}") from None
        if index < 0:
            raise DnapgenError(f"partition index must be >= 0, got {index}")
        compression = compression or _compression()
        d = Path(directory)
        if not d.is_dir():
            raise DnapgenError(f"dataset directory {str(d)!r} does not exist; create it first")
        tables = {"samples": samples_table(chunk), "trials": trials_table(chunk)}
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
        out["dataset"] = {
            "format": FORMAT, "format_version": FORMAT_VERSION,
            "layout": "samples/part-NNNNN.parquet and trials/part-NNNNN.parquet, one pair per partition of consecutive trials",
            "row_group_rows": ROW_GROUP_ROWS,
            "schemas": {"samples": _schema_doc(SAMPLES_SCHEMA), "trials": _schema_doc(TRIALS_SCHEMA)},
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

    mpath = d / "manifest.json"
    with open_member("manifest.json") as f:
        manifest = json.loads(f.read())
    ds = manifest.get("dataset", {}) if isinstance(manifest, dict) else {}
    if not isinstance(ds, dict) or ds.get("format") != FORMAT:
        raise DnapgenError(f"{str(mpath)!r} is not a {FORMAT} manifest; point at a directory "
                           "written by the parquet exporter")
    frames = {}
    for name, schema, cat_col, cats in (("trials", TRIALS_SCHEMA, "status", STATUS),
                                        ("samples", SAMPLES_SCHEMA, "phase", PHASES)):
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
    register.exporter("parquet", ParquetExporter, suffixes=(".parquet",))

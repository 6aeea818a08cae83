"""Parquet exporter: exact round trip, pandas/polars/pyarrow readers, partition API, abort."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import dnapgen
from dnapgen.errors import DnapgenError
from dnapgen.export import write_chunks
from dnapgen_parquet import ROW_GROUP_ROWS, SAMPLES_SCHEMA, TRIALS_SCHEMA, ParquetExporter

DNAPGEN = Path(sys.executable).with_name("dnapgen")


@pytest.fixture(scope="module")
def pop():
    return dnapgen.generate("default", tasks=[(0.5, 0.1), (1.0, 0.05)], trials=3, seed=1)


@pytest.fixture(scope="module")
def ds(pop, tmp_path_factory):
    path = tmp_path_factory.mktemp("pq") / "run.parquet"
    assert dnapgen.export(pop, path, chunk_size=4) == "parquet"
    return path


def test_round_trip_exact(pop, ds):
    trials, samples, manifest = ParquetExporter.read(ds, verify=True)
    pd.testing.assert_frame_equal(trials, pop.trials, check_exact=True)
    pd.testing.assert_frame_equal(samples, pop.samples, check_exact=True)
    m = dict(manifest)
    dset = m.pop("dataset")
    assert m == json.loads(json.dumps(pop.manifest))
    assert dset["rows"] == {"samples": len(pop.samples), "trials": len(pop.trials)}
    assert [p["index"] for p in dset["partitions"]] == [0]  # small chunks gathered
    assert sorted(os.listdir(ds)) == ["manifest.json", "samples", "trials"]
    assert sorted(os.listdir(ds / "samples")) == ["part-00000.parquet"]


def test_small_chunks_gathered_into_partitions(pop, tmp_path, monkeypatch):
    import dnapgen_parquet

    monkeypatch.setattr(dnapgen_parquet, "PART_ROWS", 2500)
    path = tmp_path / "g.parquet"
    dnapgen.export(pop, path, chunk_size=1)
    trials, samples, m = ParquetExporter.read(path, verify=True)
    pd.testing.assert_frame_equal(samples, pop.samples, check_exact=True)
    pd.testing.assert_frame_equal(trials, pop.trials, check_exact=True)
    parts = m["dataset"]["partitions"]
    rows = [p["rows"]["samples"] for p in parts]
    assert len(parts) >= 2 and all(r >= 2500 for r in rows[:-1]) and sum(rows) == len(samples)
    per_trial = pop.samples.groupby("trial").size().to_numpy()
    assert all(r - 2500 < per_trial.max() for r in rows[:-1])  # flushed as soon as reached
    assert sorted(os.listdir(path / "trials")) == [f"part-{i:05d}.parquet" for i in range(len(parts))]


def test_schema_and_row_groups(ds):
    for name, schema in (("samples", SAMPLES_SCHEMA), ("trials", TRIALS_SCHEMA)):
        for f in sorted((ds / name).iterdir()):
            pf = pq.ParquetFile(f)
            assert pf.schema_arrow == schema
            assert all(pf.metadata.row_group(i).num_rows <= ROW_GROUP_ROWS
                       for i in range(pf.metadata.num_row_groups))
    ds_doc = json.loads((ds / "manifest.json").read_text())["dataset"]["schemas"]
    assert [c["name"] for c in ds_doc["samples"]] == SAMPLES_SCHEMA.names


def test_pandas_polars_pyarrow_read_directly(pop, ds):
    import polars as pl
    import pyarrow.dataset as pads

    s = pd.read_parquet(ds / "samples")
    pd.testing.assert_frame_equal(s, pop.samples, check_exact=True, check_categorical=False)
    t = pd.read_parquet(ds / "trials")
    assert t["status"].astype(str).tolist() == pop.trials["status"].astype(str).tolist()
    pls = pl.read_parquet(str(ds / "samples" / "*.parquet"))
    assert pls.height == len(pop.samples)
    np.testing.assert_array_equal(pls["theta"].to_numpy(), pop.samples["theta"].to_numpy())
    assert pls["phase"].cast(pl.String).to_list() == pop.samples["phase"].astype(str).tolist()
    plt = pl.scan_parquet(str(ds / "trials" / "*.parquet")).collect()
    np.testing.assert_array_equal(plt["mt"].to_numpy(), pop.trials["mt"].to_numpy())
    assert pads.dataset(ds / "samples", format="parquet").count_rows() == len(pop.samples)


def test_partition_api_out_of_order(pop, tmp_path):
    d = tmp_path / "par"
    d.mkdir()
    chunks = list(pop.chunks(2))
    recs = [ParquetExporter.write_partition(d, i, c) for i, c in reversed(list(enumerate(chunks)))]
    assert set(recs[0]) == {"index", "files", "rows", "sha256"}
    assert recs[0]["files"] == {"samples": "samples/part-00002.parquet",
                                "trials": "trials/part-00002.parquet"}
    assert not (d / "manifest.json").exists()
    with pytest.raises(DnapgenError, match="not a complete"):
        ParquetExporter.read(d)
    with pytest.raises(DnapgenError, match="not 0..1"):
        ParquetExporter.finalize(d, pop.manifest, recs[:2])
    ParquetExporter.finalize(d, pop.manifest, recs)
    trials, samples, _ = ParquetExporter.read(d, verify=True)
    pd.testing.assert_frame_equal(samples, pop.samples, check_exact=True)
    pd.testing.assert_frame_equal(trials, pop.trials, check_exact=True)
    assert not [p for p in d.rglob(".*")]  # no temporary left
    (d / "samples" / "part-00001.parquet").write_bytes(b"corrupt")
    with pytest.raises(DnapgenError, match="sha256"):
        ParquetExporter.read(d, verify=True)


def test_empty_and_bad_options(pop, tmp_path):
    w = ParquetExporter().open(tmp_path / "empty.parquet", pop.manifest)
    w.close()
    trials, samples, m = ParquetExporter.read(tmp_path / "empty.parquet")
    assert len(trials) == 0 and len(samples) == 0 and list(samples.columns) == SAMPLES_SCHEMA.names
    with pytest.raises(DnapgenError, match="option compression='zip' is not one of snappy"):
        dnapgen.export(pop, tmp_path / "bad.parquet", options={"compression": "zip"})
    with pytest.raises(DnapgenError, match="has no option level; valid options: compression"):
        dnapgen.export(pop, tmp_path / "bad.parquet", options={"level": "9"})
    assert not (tmp_path / "bad.parquet").exists()


def test_interrupt_leaves_nothing(pop, tmp_path):
    def chunks():
        it = pop.chunks(2)
        yield next(it)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_chunks(chunks(), tmp_path / "int.parquet", pop.manifest)
    assert list(tmp_path.iterdir()) == []


def _start(tmp_path, name):
    cmd = [str(DNAPGEN), "generate", "--task", "0.5,0.1", "--trials", "200000",
           "--chunk-size", "1400", "--out", name, "--quiet"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 20
    part = None
    while time.monotonic() < deadline:  # wait until partitions are being written
        hits = list(tmp_path.glob(f".{name}.partial-*/samples/part-*.parquet"))
        if hits:
            part = hits[0]
            break
        time.sleep(0.05)
    assert part is not None, "export never started"
    return proc


def test_killed_cli_leaves_no_final_output(tmp_path):
    # SIGTERM/SIGINT cleanup is covered by the BVH test; SIGKILL cannot be handled at all
    proc = _start(tmp_path, "k.parquet")
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=20)
    assert not (tmp_path / "k.parquet").exists()
    left = list(tmp_path.iterdir())  # the hidden partial has no manifest: nothing looks complete
    assert all(p.name.startswith(".k.parquet.partial-") or p.name == ".k.parquet.lock" for p in left)
    assert not any((p / "manifest.json").exists() for p in left)
    # the next run to that name removes what the killed one left
    r = subprocess.run([str(DNAPGEN), "generate", "--task", "0.5,0.1",
                        "--trials", "2", "--out", "k.parquet", "--quiet"], cwd=tmp_path)
    assert r.returncode == 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".k.parquet")]


def test_serial_writer_checksums(pop, tmp_path):
    """Option checksum: none (default) / pages (CRC32 per page, checked by
    read(verify=True)) / sha256 (pages + sha256 per part in the manifest)."""
    def write(mode, name):
        out = tmp_path / name
        dnapgen.export(pop, out, format="parquet",
                       options=None if mode is None else {"checksum": mode})
        return out, json.loads((out / "manifest.json").read_text())["dataset"]["partitions"]

    def flip_theta_byte(ds, part):
        # one byte inside the first data page of the theta column
        f = ds / part["files"]["samples"]
        col = pq.ParquetFile(f).metadata.row_group(0).column(2)
        assert col.path_in_schema == "theta"
        raw = bytearray(f.read_bytes())
        raw[col.data_page_offset + col.total_compressed_size // 2] ^= 0xFF
        f.write_bytes(bytes(raw))

    plain, parts = write(None, "plain.parquet")
    assert all(p["sha256"] == {} for p in parts)
    flip_theta_byte(plain, parts[0])
    _, samples, _ = ParquetExporter.read(plain, verify=True)  # nothing to check it against
    assert not np.array_equal(samples["theta"].to_numpy(), pop.samples["theta"].to_numpy())

    paged, parts = write("pages", "paged.parquet")
    assert all(p["sha256"] == {} for p in parts)
    ParquetExporter.read(paged, verify=True)
    flip_theta_byte(paged, parts[0])
    ParquetExporter.read(paged)  # a plain read does not look
    with pytest.raises(DnapgenError, match="failed its page checksums"):
        ParquetExporter.read(paged, verify=True)

    hashed, parts = write("sha256", "hashed.parquet")
    from dnapgen.export import sha256_file
    for p in parts:
        for name, rel in p["files"].items():
            assert p["sha256"][name] == sha256_file(hashed / rel)
    ParquetExporter.read(hashed, verify=True)

    with pytest.raises(DnapgenError, match="option checksum='maybe' is not one of none"):
        dnapgen.export(pop, tmp_path / "x.parquet", format="parquet",
                       options={"checksum": "maybe"})
    assert not (tmp_path / "x.parquet").exists()


@pytest.mark.parametrize("code", [-1, 2, 127])
def test_label_codes_outside_the_dictionary_refused(pop, tmp_path, code):
    """The dictionary columns are built without pyarrow's own index check: the exporter's
    range check is what keeps a bad code out of the file."""
    from dnapgen.population import Chunk

    chunk = next(pop.chunks(len(pop.trials)))
    phase = np.array(chunk.samples["phase"], np.int8)
    phase[len(phase) // 2] = code
    bad = Chunk(dict(chunk.trials), {**chunk.samples, "phase": phase})
    with pytest.raises(DnapgenError, match=r"phase code out of range 0\.\.1"):
        ParquetExporter.write_partition(tmp_path, 0, bad)
    assert not list(tmp_path.rglob("*.parquet"))

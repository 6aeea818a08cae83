"""Distributed generation on Dask: identical output, worker death, resume, errors.

One local cluster of 2 worker processes (1 thread each) on 127.0.0.1 serves every test.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pandas.testing as pdt
import pytest

distributed = pytest.importorskip("distributed")

from dnapgen import distributed as dd  # noqa: E402
from dnapgen.cli import main  # noqa: E402
from dnapgen.errors import DnapgenError  # noqa: E402
from dnapgen.export import write_chunks  # noqa: E402
from dnapgen.generate import Plan  # noqa: E402
from dnapgen.plugins import get_manager  # noqa: E402

SEED = 11
TRIALS = 40  # per task of the default profile's calibrated tasks (9 at the time of writing)


@pytest.fixture(scope="module")
def client():
    cluster = dd.local_cluster(distributed, 2)  # 2 worker processes on 127.0.0.1
    c = distributed.Client(cluster, set_as_default=False)
    c.wait_for_workers(2, timeout=60)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def exporter():
    return get_manager().components["exporter"]["parquet"].obj


@pytest.fixture(scope="module")
def plan():
    return Plan("default", None, TRIALS, SEED)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, plan, exporter):
    """Single-process Parquet output (the path `dnapgen generate --out x.parquet` takes)."""
    out = tmp_path_factory.mktemp("ref") / "ref.parquet"
    write_chunks(plan.iter_chunks(40), out, plan.manifest(), fmt="parquet")
    return out, exporter.read(out)


def assert_same_data(a, b):
    tr_a, sa_a, _ = a
    tr_b, sa_b, _ = b
    assert len(tr_a) == len(tr_b) > 0 and len(sa_a) > 100 * len(tr_a)
    pdt.assert_frame_equal(tr_a, tr_b, check_exact=True)
    pdt.assert_frame_equal(sa_a, sa_b, check_exact=True)


def sidecars(out: Path) -> list[Path]:
    return sorted((dd.partial_dir(out) / "done").glob("part-*.json"))


def test_two_workers_identical_to_single_process(client, plan, exporter, reference, tmp_path):
    ref_path, ref = reference
    for cs in (13, 1000):
        out = tmp_path / f"cs{cs}.parquet"
        rep = dd.generate_distributed(plan, out, client=client, chunk_size=cs, quiet=True)
        n_parts = -(-plan.n_trials // cs)
        assert rep.partitions == n_parts and rep.computed == list(range(n_parts))
        assert not rep.reused
        got = exporter.read(out, verify=True)
        assert_same_data(got, ref)
        assert rep.status == got[0]["status"].value_counts(sort=False).to_dict()
        # the manifest is written last and is the single-process one plus the partitions
        m, mref = got[2], ref[2]
        assert {k: v for k, v in m.items() if k not in ("command", "dataset")} == \
               {k: v for k, v in mref.items() if k not in ("command", "dataset")}
        assert len(m["dataset"]["partitions"]) == n_parts
        # both workers took part when there is more than one partition per worker
        if n_parts >= 10:
            assert len({v.split()[1] for v in rep.ran_on.values()}) == 2
        # nothing left behind: no partial directory, no temporaries in the dataset
        assert not dd.partial_dir(out).exists()
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))  == []
        assert not [p for p in out.rglob(".*")]


def test_cli_workers_starts_a_local_cluster(exporter, reference, capsys, tmp_path):
    """`dnapgen generate --workers 2` (its own cluster on loopback): same dataset, summary
    line with partitions and trial statuses on stderr."""
    out = tmp_path / "cli.parquet"
    rc = main(["generate", "--trials", str(TRIALS), "--seed", str(SEED), "--chunk-size", "50",
               "--workers", "2", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "2 Dask workers at tcp://127.0.0.1:" in err
    n_parts = -(-len(reference[1][0]) // 50)
    assert f"{n_parts} partitions: {n_parts} computed, 0 reused" in err
    assert "trials by status: ok " in err
    got = exporter.read(out, verify=True)
    assert_same_data(got, reference[1])
    assert got[2]["command"].startswith("dnapgen generate") and "--workers 2" in got[2]["command"]


def test_exporter_options_reach_the_partitions(client, plan, exporter, reference, tmp_path):
    """An exporter option (zstd compression) is checked on the client and applied by the
    workers' write_partition; the data are unchanged; an unknown option is one line."""
    import pyarrow.parquet as pq
    out = tmp_path / "zstd.parquet"
    dd.generate_distributed(plan, out, client=client, chunk_size=500, quiet=True,
                            options={"compression": "zstd"})
    parts = sorted((out / "samples").glob("part-*.parquet"))
    assert parts and all(pq.ParquetFile(f).metadata.row_group(0).column(1).compression == "ZSTD"
                         for f in parts)
    assert_same_data(exporter.read(out, verify=True), reference[1])
    with pytest.raises(DnapgenError, match="has no option level; valid options: compression"):
        dd.generate_distributed(plan, tmp_path / "bad.parquet", client=client, quiet=True,
                                options={"level": "3"})
    assert not (tmp_path / "bad.parquet").exists()


def test_several_subjects(client, exporter, tmp_path):
    """Subject profiles travel with the plan: a 2-subject population is identical too."""
    from dnapgen.profile import load_profile
    subs = [load_profile("default"), load_profile("default")]
    plan2 = Plan("default", [(0.5, 0.1), (0.3, 0.02)], 15, 3, subject_profiles=subs)
    ref = tmp_path / "ref.parquet"
    write_chunks(plan2.iter_chunks(2000), ref, plan2.manifest(), fmt="parquet")
    out = tmp_path / "two.parquet"
    rep = dd.generate_distributed(plan2, out, client=client, chunk_size=8, quiet=True)
    assert rep.partitions == 8  # 2 subjects x 2 tasks x 15 trials in chunks of 8
    got, want = exporter.read(out), exporter.read(ref)
    assert sorted(set(got[0]["subject"])) == [0, 1]
    pdt.assert_frame_equal(got[0], want[0], check_exact=True)
    pdt.assert_frame_equal(got[1], want[1], check_exact=True)


def test_resume_reuses_written_partitions(client, plan, exporter, reference, tmp_path):
    """Interrupt a CLI run (SIGINT) after some partitions, then resume: written partitions
    (same seed and parameters, matching checksums) are reused, not recomputed."""
    addr = client.scheduler_info()["address"]
    out = tmp_path / "run.parquet"
    cmd = [sys.executable, "-m", "dnapgen.cli", "generate", "--trials", str(TRIALS), "--seed",
           str(SEED), "--chunk-size", "6", "--scheduler", addr, "--out", str(out)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while len(sidecars(out)) < 3 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "rerun with --resume" in err
    assert not out.exists()
    # tasks already running finish on the workers; wait until the partial directory is quiet
    last, stable_since = -1, time.monotonic()
    while time.monotonic() - stable_since < 1.0:
        n = len(sidecars(out))
        if n != last:
            last, stable_since = n, time.monotonic()
        time.sleep(0.05)
    n_parts = -(-plan.n_trials // 6)
    written = sorted(int(p.stem.split("-")[1]) for p in sidecars(out))
    assert 3 <= len(written) < n_parts, "the run was not interrupted mid-way"

    # without --resume the partial run is not silently discarded
    with pytest.raises(DnapgenError, match="--resume"):
        dd.generate_distributed(plan, out, client=client, chunk_size=6, quiet=True)
    # other parameters cannot resume it
    with pytest.raises(DnapgenError, match="seed"):
        dd.generate_distributed(Plan("default", None, TRIALS, SEED + 1), out, client=client,
                                chunk_size=6, resume=True, quiet=True)
    with pytest.raises(DnapgenError, match="chunk_size"):
        dd.generate_distributed(plan, out, client=client, chunk_size=7, resume=True, quiet=True)

    data = dd.partial_dir(out) / "data"
    recs = {i: json.loads((dd.partial_dir(out) / "done" / dd.sidecar_name(i)).read_text())
            for i in written}
    stats = {f: (data / f).stat() for r in recs.values() for f in r["sha256"]}
    # corrupt one written partition: its checksum no longer matches, so it is recomputed
    bad = written[0]
    bad_file = data / sorted(recs[bad]["sha256"])[0]
    raw = bytearray(bad_file.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    bad_file.write_bytes(bytes(raw))

    # a partition written by other code (here: another engine/batch.py) is recomputed too
    stale = written[1]
    side = dd.partial_dir(out) / "done" / dd.sidecar_name(stale)
    rec = json.loads(side.read_text())
    assert "dnapgen/engine/batch.py" in rec["code"] and "dnapgen/cli/app.py" not in rec["code"]
    rec["code"]["dnapgen/engine/batch.py"] = "0" * 64
    side.write_text(json.dumps(rec))

    # what a worker killed mid-write leaves: a temporary part file no partition lists
    stray = data / "samples" / ".part-00001.99999.tmp"
    stray.write_bytes(b"half a parquet file")

    err = io.StringIO()
    rep = dd.generate_distributed(plan, out, client=client, chunk_size=6, resume=True,
                                  stream=err)
    kept = written[2:]
    assert rep.reused == kept
    assert rep.computed == sorted(set(range(n_parts)) - set(kept))
    assert f"{len(kept)} already written" in err.getvalue()
    for i in kept:  # reused part files were not rewritten
        for f in recs[i]["sha256"]:
            st = (out / f).stat()
            assert (st.st_ino, st.st_mtime_ns) == (stats[f].st_ino, stats[f].st_mtime_ns)
    got = exporter.read(out, verify=True)
    assert_same_data(got, reference[1])
    assert not dd.partial_dir(out).exists()
    assert not (out / "samples" / stray.name).exists() and not list(out.rglob(".*"))


def test_worker_on_other_code_is_refused(client, plan, monkeypatch, tmp_path):
    """A worker whose loaded code (here: numpy version) differs from the client's computes
    nothing: the error names what differs."""
    from dnapgen.pipeline import run_identity
    real = run_identity._libraries()
    monkeypatch.setattr(run_identity, "_libraries", lambda: {**real, "lib/numpy": "0.0.0"})
    out = tmp_path / "other.parquet"
    with pytest.raises(DnapgenError, match="lib/numpy differ"):
        dd.generate_distributed(plan, out, client=client, chunk_size=100, retries=0,
                                quiet=True)
    assert not out.exists() and not sidecars(out)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_is_one_line_error(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(dd, "DEFAULT_TIMEOUT", 1.0)
    addr = f"tcp://127.0.0.1:{_free_port()}"
    out = tmp_path / "x.parquet"
    t0 = time.monotonic()
    rc = main(["generate", "--trials", "2", "--scheduler", addr, "--out", str(out), "--quiet"])
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("dnapgen: error: cannot reach a Dask scheduler")
    assert addr in err and "Traceback" not in err
    assert elapsed < 8
    assert not out.exists() and not dd.partial_dir(out).exists()


def test_distributed_needs_a_partitioned_exporter(client, plan, capsys, tmp_path):
    with pytest.raises(DnapgenError, match="cannot write partitions"):
        dd.generate_distributed(plan, tmp_path / "run", client=client, quiet=True)
    assert list(tmp_path.iterdir()) == []
    rc = main(["generate", "--trials", "2", "--resume", "--out", str(tmp_path / "r.parquet")])
    err = capsys.readouterr().err
    assert rc == 2 and "--resume continues a distributed run" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_missing_dask_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(DnapgenError, match=r"pip install 'dnapgen\[dask\]'"):
        dd._import_distributed()


def test_core_does_not_import_dask():
    code = ("import sys, dnapgen.cli, dnapgen.distributed; from dnapgen.generate import Plan; "
            "Plan('default', None, 1, 0).chunk(0, 3); "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_worker_killed_mid_run(client, plan, exporter, reference, tmp_path):
    """SIGKILL a worker process that has partitions in flight: they are recomputed on the
    other worker (and the nanny's restarted one), the result is complete and identical."""
    pids = client.run(os.getpid)  # worker address -> pid
    out = tmp_path / "kill.parquet"
    killed = {}

    def killer():
        deadline = time.monotonic() + 30
        while not sidecars(out) and time.monotonic() < deadline:
            time.sleep(0.002)
        for addr, keys in client.processing().items():
            mine = [k for k in keys if "part-" in str(k)]
            if mine and addr in pids:
                os.kill(pids[addr], signal.SIGKILL)
                killed.update(addr=addr, pid=pids[addr], in_flight=mine,
                              written=[p.name for p in sidecars(out)])
                return

    t = threading.Thread(target=killer)
    t.start()
    rep = dd.generate_distributed(plan, out, client=client, chunk_size=10, quiet=True)
    t.join()
    n_parts = -(-plan.n_trials // 10)
    assert killed, "no worker had a partition in flight"
    assert len(killed["written"]) < n_parts
    assert rep.computed == list(range(n_parts))
    in_flight = [int(str(k).rsplit("-", 1)[1]) for k in killed["in_flight"]]
    unfinished = [i for i in in_flight if dd.sidecar_name(i) not in killed["written"]]
    assert unfinished
    for i in unfinished:  # recomputed by another process than the killed one
        assert rep.ran_on[i].split()[1] != str(killed["pid"])
    assert_same_data(exporter.read(out, verify=True), reference[1])
    # no temporaries of the killed worker's half-written part files are left in the dataset
    assert not [p for p in out.rglob(".*")] and not dd.partial_dir(out).exists()
    # the nanny restarts the killed worker; the cluster is whole again
    client.wait_for_workers(2, timeout=30)
    assert killed["pid"] not in client.run(os.getpid).values()


def test_force_replaces_own_dataset_and_a_path_appearing_survives(tmp_path, client, plan,
                                                                  reference, exporter):
    """--force on the Dask path exchanges dnapgen's old dataset for the new one; a directory
    that appears under the final name during a run (no old output) survives it."""
    out = tmp_path / "o.parquet"
    small = Plan("default", [(0.5, 0.1)], 3, SEED)
    write_chunks(small.iter_chunks(3), out, small.manifest(), fmt="parquet")
    dd.generate_distributed(plan, out, client=client, chunk_size=90, force=True, quiet=True)
    assert_same_data(exporter.read(out), reference[1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.parquet"]

    late = tmp_path / "late.parquet"
    finalize = exporter.finalize

    def finalize_then_user(directory, manifest, partitions):
        res = finalize(directory, manifest, partitions)
        late.mkdir()
        (late / "precious.txt").write_text("precious\n")
        return res
    exporter.finalize = staticmethod(finalize_then_user)
    try:
        with pytest.raises(DnapgenError, match="appeared while this run was writing"):
            dd.generate_distributed(small, late, client=client, chunk_size=2, quiet=True)
    finally:
        exporter.finalize = staticmethod(finalize)
    assert sorted(p.name for p in late.iterdir()) == ["precious.txt"]
    assert dd.partial_dir(late).is_dir()  # the computed partitions stay for --resume

"""Distributed generation on Dask (``dnapgen generate --workers N | --scheduler ADDRESS``).

The population is split into chunks of ``chunk_size`` consecutive trials; partition ``i``
holds trials ``i*chunk_size .. min(n, (i+1)*chunk_size) - 1``. Each chunk is one Dask task:
the worker rebuilds the :class:`~dnapgen.generate.Plan` from its parameters, computes
``plan.chunk(a, b)`` (which depends on the seed alone, so the result does not depend on the
number of workers, the chunk size or which worker ran it) and writes it as one partition
through the exporter's ``write_partition(directory, index, chunk)``. When every partition
exists the client calls ``finalize(directory, manifest, partitions)``, which writes the
manifest last, and renames the dataset to its final name.

On-disk scheme, for ``--out OUT`` (``OUT.parent/.OUT.name.partial/``, a fixed name so that
``--resume`` finds it)::

    .OUT.partial/run.json                 run key (hash of seed, parameters, chunk size,
                                          exporter) and a readable copy of them
    .OUT.partial/done/part-000042.json    sidecar per written partition: trial range,
                                          the exporter's partition record, sha256 and size
                                          per file, trials by status, sha256 of the source
                                          files that computed it, worker and timings
    .OUT.partial/data/                    the exporter's dataset directory; renamed to OUT
                                          when complete, then .OUT.partial is removed

A failed or interrupted run leaves ``.OUT.partial``; ``--resume`` reuses every partition
whose sidecar matches the run key, whose files still have the recorded checksums and whose
code is the code on disk now, and computes the rest. Without ``--resume`` an existing partial directory is an error (``--force``
discards it). Workers write straight to ``data/``, so with workers on several machines
``--out`` must be on a filesystem all of them (and the client) see at the same path.

Same code everywhere: a worker compares the sha256 of the source files of the dnapgen and
plugin modules it has loaded, and its numpy and scipy versions, with the client's, and
refuses to compute on a difference (same parameters on other code could give other numbers).

Faults: a task whose worker dies is rescheduled by the Dask scheduler (up to Dask's
``distributed.scheduler.allowed-failures`` deaths per task); a task that raises is
retried ``retries`` times. Partition files are written atomically by the exporter and the
sidecar after them, so a half-written partition is never reused.

Dask is optional (``pip install 'dnapgen[dask]'``); this module imports it only when used.
This module is the client; the task a worker runs is in :mod:`.dask_worker`, and what
identifies a run (its key, the code table) in :mod:`.run_identity`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DnapgenError
from ..export import sha256_file
from ..outputs import Output
from ..validate import whole
from .dask_worker import (_exporter_version, _worker_probe, _write_json_atomic,  # noqa: F401
                          compute_partition, sidecar_name)
from .run_identity import (_libraries, code_differences, code_table, loaded_code,  # noqa: F401
                           plan_spec, run_key)

DEFAULT_TIMEOUT = 5.0  # s, to connect to a scheduler
DEFAULT_RETRIES = 3
WAIT_FOR_WORKERS = 60.0  # s, for an existing scheduler that has no worker yet
RUN_FORMAT = "dnapgen-dask-run"


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise DnapgenError("--workers/--scheduler need Dask: pip install 'dnapgen[dask]' "
                           "(or pip install 'dask[distributed]')") from None
    return distributed


# -- on the client ----------------------------------------------------------------------------

@dataclass
class RunReport:
    out: Path
    exporter: str
    n_trials: int
    partitions: int
    computed: list[int] = field(default_factory=list)
    reused: list[int] = field(default_factory=list)
    ran_on: dict[int, str] = field(default_factory=dict)
    """partition index -> "host pid" of the worker process that wrote it (this run)"""
    status: dict[str, int] = field(default_factory=dict)
    """trials per status (ok, miss, stalled, timeout) over all partitions"""
    worker_seconds: dict[str, float] = field(default_factory=dict)
    """summed over the partitions computed in this run: wall-clock setup, compute, write,
    total, and cpu (process CPU time of the task)"""
    workers: int = 0
    seconds: float = 0.0


def partial_dir(out) -> Path:
    out = Path(out)
    return out.parent / f".{out.name}.partial"


def _valid_sidecar(path: Path, key, index, start, stop, data_dir: Path, code: dict):
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if (rec.get("run_key") != key or rec.get("index") != index or rec.get("start") != start
            or rec.get("stop") != stop or not rec.get("sha256")
            or not isinstance(rec.get("code"), dict) or code_differences(rec["code"], code)):
        return None
    sizes = rec.get("bytes", {})
    for f in rec["sha256"]:  # cheap checks first
        p = data_dir / f
        if not p.is_file() or (f in sizes and p.stat().st_size != sizes[f]):
            return None
    for f, digest in rec["sha256"].items():
        if sha256_file(data_dir / f) != digest:
            return None
    return rec


def _check_discardable(part: Path):
    """``--force`` discards a partial run only if it is one: a real directory holding
    nothing but dnapgen's run.json, data/ and done/."""
    if part.is_symlink() or not part.is_dir():
        raise DnapgenError(f"{str(part)!r} is not a dnapgen partial run directory; move it away")
    try:
        names = {p.name for p in part.iterdir()}
        info = json.loads((part / "run.json").read_text()) if "run.json" in names else {}
    except (OSError, ValueError):
        info = None
    if (not names <= {"run.json", "data", "done"} or not isinstance(info, dict)
            or ("run.json" in names and info.get("format") != RUN_FORMAT)
            or any((part / n).is_symlink() for n in names)):
        raise DnapgenError(f"{str(part)!r} holds files that are not a dnapgen partial run; "
                           "move them away or remove it yourself")


def _remove(p: Path):
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif p.exists() or p.is_symlink():
        p.unlink()


def _prune(data_dir: Path, keep: set[str]):
    """Remove files that no partition lists (temporaries of a worker killed mid-write)."""
    for root, dirs, files in os.walk(data_dir, topdown=False):
        for name in files:
            rel = (Path(root) / name).relative_to(data_dir).as_posix()
            if rel not in keep:
                (Path(root) / name).unlink()
        if Path(root) != data_dir and not os.listdir(root):
            os.rmdir(root)


def _probe_scheduler(address: str, timeout: float) -> None:
    """Raise DnapgenError unless a Dask scheduler answers at ``address`` within ``timeout``.

    Done on a private event loop in a thread, before any Client exists, so that a failed
    connection leaves no half-built Client behind (whose finalizer would hang for 10 s)."""
    import asyncio
    import concurrent.futures

    from distributed.comm import connect

    async def probe():
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    def run():
        return asyncio.run(asyncio.wait_for(probe(), timeout + 1.0))

    hint = ("check the address (tcp://HOST:8786) and that `dask scheduler` is running there, "
            "or use --workers N for a local cluster")
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        try:
            ident = pool.submit(run).result()
        except (OSError, TimeoutError, asyncio.TimeoutError, ValueError) as exc:
            first = (str(exc).strip().splitlines() or [""])[0] or type(exc).__name__
            raise DnapgenError(f"cannot reach a Dask scheduler at {address!r} within "
                               f"{timeout:g} s ({first[:200]}); {hint}") from None
        except (Exception, MemoryError) as exc:  # something answered, garbage came back
            raise DnapgenError(f"{address!r} answered but does not speak the Dask protocol "
                               f"({type(exc).__name__}); {hint}") from None
    if not (isinstance(ident, dict) and ident.get("type") == "Scheduler"):
        raise DnapgenError(f"{address!r} answered but is not a Dask scheduler; {hint}")


NANNY_ENV = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
"""Dask's nannies set MALLOC_TRIM_THRESHOLD_=65536 in their workers, which switches off
glibc's dynamic mmap threshold: every chunk's large arrays are then mmapped and page-faulted
afresh (about 15 % more CPU per trial measured here). dnapgen's local clusters leave it unset;
for ``dask worker`` set it in a Dask config file (see docs/dask.md)."""


def local_cluster(distributed, workers: int):
    """A LocalCluster of ``workers`` 1-thread processes on 127.0.0.1, for dnapgen."""
    import dask
    with dask.config.set(NANNY_ENV):
        return distributed.LocalCluster(
            n_workers=int(workers), threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL)


def _connect(distributed, workers, scheduler, timeout):
    """(client, cluster or None)."""
    if scheduler:
        _probe_scheduler(scheduler, timeout)
        try:
            client = distributed.Client(scheduler, timeout=timeout, set_as_default=False)
        except Exception as exc:
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise DnapgenError(f"cannot connect to the Dask scheduler at {scheduler!r} "
                               f"({first[:200]})") from None
        return client, None
    with _signals_deferred() as caught:
        cluster = local_cluster(distributed, workers)
        try:
            client = distributed.Client(cluster, set_as_default=False)
        except BaseException:
            cluster.close()
            raise
    if caught:  # interrupted while the cluster started: stop it cleanly, then interrupt
        client.close()
        cluster.close()
        raise KeyboardInterrupt(caught[0])
    return client, cluster


@contextlib.contextmanager
def _signals_deferred():
    """Hold SIGINT/SIGTERM while a LocalCluster starts (interrupting its start-up leaves
    workers that Dask's exit handler then fails to close, with a traceback); a second
    signal interrupts at once."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    sigs = (signal.SIGINT, signal.SIGTERM)
    old = {s: signal.getsignal(s) for s in sigs}

    def hold(signum, frame):
        caught.append(signum)
        if len(caught) > 1:
            raise KeyboardInterrupt(signum)

    for s in sigs:
        signal.signal(s, hold)
    try:
        yield caught
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def generate_distributed(plan, out, *, workers=None, scheduler=None, client=None,
                         chunk_size=2000, fmt=None, force=False, resume=False,
                         retries=DEFAULT_RETRIES, plugins_dir=None, command=None,
                         quiet=False, timeout=None, manager=None,
                         stream=None, options=None) -> RunReport:
    """Generate ``plan`` on Dask into the partitioned dataset ``out``.

    Exactly one of ``workers`` (start a local cluster of that many 1-thread worker
    processes), ``scheduler`` (address of a running scheduler) or ``client`` (a connected
    ``distributed.Client``) is used. The dataset is identical, row for row, to a
    single-process run of the same plan, whatever the workers and ``chunk_size``.
    ``options`` are exporter options (checked against its declaration), passed to its
    ``write_partition``; options not given take the partition writer's own defaults.
    """
    from ..export import choose_exporter
    from ..generate import Progress
    from ..plugins import get_manager

    t0 = time.monotonic()
    stream = stream or sys.stderr
    timeout = DEFAULT_TIMEOUT if timeout is None else float(timeout)
    manager = manager or plan.manager or get_manager(plugins_dir)
    chunk_size = whole(chunk_size, "chunk size")
    if sum(x is not None for x in (workers, scheduler, client)) != 1:
        raise DnapgenError("give exactly one of --workers N or --scheduler ADDRESS")
    if workers is not None and int(workers) < 1:
        raise DnapgenError(f"--workers must be >= 1, got {workers}")
    out = Path(str(out).rstrip("/") or str(out))
    comp = choose_exporter(out, fmt, manager)
    cls = comp.obj
    if not (callable(getattr(cls, "write_partition", None))
            and callable(getattr(cls, "finalize", None))):
        parts = [f"{c.name} ({' '.join(c.suffixes)})" for c in manager.components["exporter"].values()
                 if callable(getattr(c.obj, "write_partition", None))]
        raise DnapgenError(
            f"exporter {comp.name!r} cannot write partitions, which distributed runs need; "
            f"use a partitioned format: {', '.join(parts) or 'none is installed'}")
    # checks, ownership of an existing output and the lock on the name, for the whole run
    from ..export import declare_exporter_outputs
    declare_exporter_outputs(manager)
    output = Output(out, is_dir=True, force=force, owned=getattr(cls, "owns", None),
                    make_tmp=False)
    try:
        return _generate(plan, out, output, comp, cls, manager, workers, scheduler, client,
                         chunk_size, force, resume, retries, plugins_dir, command, quiet,
                         timeout, stream, t0, options)
    except BaseException:
        output.abort()
        raise


def _generate(plan, out, output, comp, cls, manager, workers, scheduler, client, chunk_size,
              force, resume, retries, plugins_dir, command, quiet, timeout, stream, t0,
              options=None):
    from ..generate import Progress

    manifest = plan.manifest(command)
    n = plan.n_trials
    code = code_table(manager, manifest, comp.name)
    from ..components import exporter_options
    resolved = exporter_options(comp, options) or {}  # unknown or invalid: a one-line error
    options = {k: resolved[k] for k in (options or {})}
    key = run_key(manifest, n, chunk_size, comp.name, _exporter_version(manager, comp), options)
    ranges = [(i, a, min(n, a + chunk_size)) for i, a in enumerate(range(0, n, chunk_size))]
    part = partial_dir(os.path.abspath(out))  # absolute: workers may run in another cwd
    data_dir, done_dir, run_file = part / "data", part / "done", part / "run.json"
    run_info = {"format": RUN_FORMAT, "run_key": key, "out": out.name, "exporter": comp.name,
                "chunk_size": chunk_size, "n_trials": n, "partitions": len(ranges),
                "seed": manifest.get("seed"), "parameters": {k: v for k, v in manifest.items()
                                                             if k != "command"}}
    discard = False
    if part.exists():
        if resume:
            try:
                old = json.loads(run_file.read_text())
            except (OSError, ValueError):
                old = None
            if not isinstance(old, dict) or old.get("format") != RUN_FORMAT:
                raise DnapgenError(f"{str(part)!r} is not a dnapgen partial run; remove it")
            if old.get("run_key") != key:
                diff = [k for k in ("seed", "chunk_size", "n_trials", "exporter")
                        if old.get(k) != run_info[k]] or ["parameters"]
                raise DnapgenError(
                    f"the partial run in {str(part)!r} was started with a different "
                    f"{', '.join(diff)}; rerun with the same options to resume it, or pass "
                    "--force (without --resume) to discard it")
        elif force:
            _check_discardable(part)
            discard = True
        else:
            raise DnapgenError(
                f"an interrupted distributed run of {str(out)!r} left {str(part)!r}; pass "
                "--resume to continue it or --force to discard it")

    records: dict[int, dict] = {}
    if resume and part.exists():
        from concurrent.futures import ThreadPoolExecutor
        present = [r for r in ranges if (done_dir / sidecar_name(r[0])).exists()]
        if present and not quiet:
            stream.write(f"dnapgen: verifying the checksums of {len(present)} written "
                         f"partition{'s' * (len(present) != 1)} in {str(part)!r}\n")
            stream.flush()
        with ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1)) as pool:
            # hashlib releases the GIL on large buffers: the threads hash in parallel
            checked = list(pool.map(
                lambda r: _valid_sidecar(done_dir / sidecar_name(r[0]), key, *r, data_dir, code),
                present))
        for (i, _, _), rec in zip(present, checked):
            if rec is not None:
                records[i] = rec
    report = RunReport(out=out, exporter=comp.name, n_trials=n, partitions=len(ranges),
                       reused=sorted(records))
    todo = [r for r in ranges if r[0] not in records]

    if todo:
        distributed = _import_distributed()
        cluster = None
        own_client = client is None
        if own_client:  # connect before touching the disk: an unreachable scheduler leaves nothing
            client, cluster = _connect(distributed, workers, scheduler, timeout)
        try:
            if discard:
                _remove(part)
            elif resume and not part.exists() and not quiet:
                stream.write(f"dnapgen: no partial run of {str(out)!r} to resume; "
                             "starting from the beginning\n")
            try:  # run.json first: a partial directory always says which run it belongs to
                part.mkdir(exist_ok=True)
                if not run_file.exists():
                    _write_json_atomic(run_file, run_info)
                data_dir.mkdir(exist_ok=True)
                done_dir.mkdir(exist_ok=True)
            except OSError as exc:
                raise DnapgenError(f"cannot create {str(part)!r}: {exc.strerror}") from None
            _run_tasks(distributed, client, plan, plugins_dir, key, code, chunk_size, comp.name,
                       todo, data_dir, done_dir, records, report, part, n, retries, quiet,
                       stream, Progress, scheduler, options)
        finally:
            if own_client:
                client.close()
                if cluster is not None:
                    cluster.close()
    elif not quiet:
        stream.write(f"dnapgen: all {len(ranges)} partitions already written; finalizing\n")

    partitions = [records[i]["partition"] for i, _, _ in ranges]
    for i, _, _ in ranges:
        for k, v in records[i].get("status", {}).items():
            report.status[k] = report.status.get(k, 0) + int(v)
    keep = set()
    for i, _, _ in ranges:
        for f in records[i]["sha256"]:
            if not (data_dir / f).is_file():
                raise DnapgenError(f"partition {i} file {f!r} vanished from {str(data_dir)!r}; "
                                   "rerun with --resume to recompute it")
            keep.add(f)
    _prune(data_dir, keep)
    cls().finalize(data_dir, manifest, partitions)
    output.commit(data_dir)
    _remove(part)
    report.seconds = time.monotonic() - t0
    return report


def _run_tasks(distributed, client, plan, plugins_dir, key, code, chunk_size, exporter, todo,
               data_dir, done_dir, records, report, part, n, retries, quiet, stream,
               Progress, scheduler, options=None):
    if scheduler:
        if not client.scheduler_info().get("workers") and not quiet:
            stream.write(f"dnapgen: waiting up to {WAIT_FOR_WORKERS:g} s for a worker to join "
                         f"{scheduler} (start one with `dask worker {scheduler}`)\n")
            stream.flush()
        try:
            client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS)
        except (TimeoutError, OSError):
            raise DnapgenError(f"the Dask scheduler at {scheduler!r} has no worker after "
                               f"{WAIT_FOR_WORKERS:g} s; start some with `dask worker "
                               f"{scheduler}`") from None
    try:
        probes = client.run(_worker_probe, str(done_dir))
    except Exception as exc:  # e.g. ModuleNotFoundError on a worker without dnapgen
        raise DnapgenError(f"Dask workers cannot run dnapgen ({type(exc).__name__}: {exc}); "
                           "install the same dnapgen and plugins on every worker") from None
    from .. import __version__
    bad = [f"{w} (dnapgen {p['version']})" for w, p in probes.items() if p["version"] != __version__]
    if bad:
        raise DnapgenError(f"workers run another dnapgen version than this client "
                           f"({__version__}): {', '.join(bad)}")
    blind = [f"{w} ({p['host']})" for w, p in probes.items() if not p["sees_output"]]
    if blind:
        raise DnapgenError(f"workers {', '.join(blind)} cannot see {str(part)!r}; with workers "
                           "on other machines --out must be on a filesystem they all share "
                           "at the same path")
    report.workers = len(probes)
    spec = plan_spec(plan)
    if not quiet:
        reused = f", {len(records)} already written" if records else ""
        nw, npart = len(probes), len(todo) + len(records)
        stream.write(f"dnapgen: {nw} Dask worker{'s' * (nw != 1)} at "
                     f"{client.scheduler_info()['address']}; {npart} partition"
                     f"{'s' * (npart != 1)} of <= {chunk_size} trials{reused}\n")
        stream.flush()
    progress = Progress(label="generating (dask)", after=0.0, stream=stream, enabled=not quiet)
    done_trials = sum(r["stop"] - r["start"] for r in records.values())
    futures = [client.submit(compute_partition, spec, plugins_dir, key, chunk_size, exporter,
                             code, i, a, b, str(data_dir), str(done_dir), options,
                             retries=retries,
                             pure=False, key=f"dnapgen-{key[:12]}-part-{i:06d}")
               for i, a, b in todo]
    progress.update(done_trials, n)
    try:
        for fut in distributed.as_completed(futures, loop=client.loop):
            try:
                rec = fut.result()
            except distributed.KilledWorker as exc:
                raise DnapgenError(
                    f"a partition killed too many workers ({exc}); a worker probably ran out "
                    f"of memory: lower --chunk-size; completed partitions are kept in "
                    f"{str(part)!r} for --resume") from None
            records[rec["index"]] = rec
            report.computed.append(rec["index"])
            report.ran_on[rec["index"]] = f"{rec['host']} {rec['pid']}"
            for k, v in rec["seconds"].items():
                report.worker_seconds[k] = report.worker_seconds.get(k, 0.0) + v
            done_trials += rec["stop"] - rec["start"]
            progress.update(done_trials, n)
    except BaseException:
        if progress.shown:
            stream.write("\n")
        client.cancel(futures)
        raise
    report.computed.sort()

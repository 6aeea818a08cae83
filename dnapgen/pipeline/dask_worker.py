"""The worker side of distributed generation: the Dask task that computes one partition
and writes it with its sidecar, the plan rebuilt once per worker process, and the partition
files' names and checksums (shared with the client's resume)."""

from __future__ import annotations

import json
import os
import socket
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from ..errors import DnapgenError
from ..export import sha256_file, write_json_atomic
from .run_identity import code_differences, loaded_code, run_key


def _exporter_version(manager, comp) -> str:
    info = manager.infos.get(comp.plugin)
    return info.version if info is not None else ""


def _write_json_atomic(path: Path, obj) -> None:
    # no fsync: after a crash a bad sidecar or part only costs a recompute
    write_json_atomic(path, obj, sort_keys=True, default=str)


def _rel_files(data_dir: Path, files) -> list[str]:
    if isinstance(files, dict):  # e.g. {"samples": "samples/part-00003.parquet", ...}
        files = list(files.values())
    elif isinstance(files, (str, os.PathLike)):
        files = [files]
    out = []
    for f in files:
        p = Path(f)
        if p.is_absolute():
            try:
                p = p.relative_to(data_dir)
            except ValueError:
                raise DnapgenError(f"exporter wrote partition file {str(f)!r} outside the "
                                   f"dataset directory {str(data_dir)!r}") from None
        out.append(p.as_posix())
    return out


def _file_hashes(data_dir: Path, info: dict) -> dict[str, str]:
    """sha256 per partition file: the exporter's when it gives one per file under the same
    keys as ``files`` (as the parquet exporter does), else computed here."""
    files, sums = info.get("files"), info.get("sha256")
    if (isinstance(files, dict) and isinstance(sums, dict) and set(files) == set(sums)
            and all(isinstance(v, str) and len(v) == 64 for v in sums.values())):
        return dict(zip(_rel_files(data_dir, list(files.values())),
                        (sums[k] for k in files)))
    return {f: sha256_file(data_dir / f) for f in _rel_files(data_dir, files)}


def sidecar_name(index: int) -> str:
    return f"part-{index:06d}.json"


_PLANS: dict = {}  # run key -> (Plan, code), per worker process
_PLANS_LOCK = threading.Lock()  # workers started with --nthreads > 1 run tasks in threads


def _check_code(where, code, client_code):
    diff = code_differences(code, client_code)
    if diff:
        raise DnapgenError(
            f"{where} runs other code than the client ({', '.join(diff[:5])} differ); install "
            "the same dnapgen build, plugins, numpy and scipy on every worker (with an "
            "editable install, restart the workers after editing the code)")


def _worker_plan(spec, plugins_dir, key, chunk_size, exporter, client_code, options=None):
    """(plan, code) for this run, rebuilt once per worker process."""
    from .. import __version__
    where = f"worker {socket.gethostname()} (pid {os.getpid()}, dnapgen {__version__})"
    with _PLANS_LOCK:
        cached = _PLANS.get(key)
        if cached is None:
            cached = _build_worker_plan(where, spec, plugins_dir, key, chunk_size, exporter,
                                        options)
            _PLANS.clear()
            _PLANS[key] = cached
    _check_code(where, cached[1], client_code)
    return cached


def _build_worker_plan(where, spec, plugins_dir, key, chunk_size, exporter, options=None):
    from ..generate import Plan
    from ..plugins import get_manager
    manager = get_manager(plugins_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # already shown once by the client
        plan = Plan(**spec, manager=manager)
    comp = manager.get("exporter", exporter)
    manifest = plan.manifest()
    mine = run_key(manifest, plan.n_trials, chunk_size, exporter, _exporter_version(manager, comp),
                   options)
    if mine != key:
        raise DnapgenError(f"{where} rebuilds a different plan from the same parameters; "
                           "install the same dnapgen and plugins on every worker")
    plan.chunk(0, 1)  # load every module that computing a chunk needs
    return plan, loaded_code(manager, manifest, exporter)


def compute_partition(spec, plugins_dir, key, chunk_size, exporter, client_code, index,
                      start, stop, data_dir, done_dir, options=None) -> dict:
    """Dask task: compute trials ``start..stop-1``, write partition ``index`` and its sidecar
    (``options``: the exporter options the user gave, passed to ``write_partition``)."""
    from ..plugins import get_manager
    t0, c0 = time.perf_counter(), time.process_time()
    plan, code = _worker_plan(spec, plugins_dir, key, chunk_size, exporter, client_code, options)
    data_dir, done_dir = Path(data_dir), Path(done_dir)
    t1 = time.perf_counter()
    chunk = plan.chunk(start, stop)
    t2 = time.perf_counter()
    writer = get_manager(plugins_dir).get("exporter", exporter).obj()
    info = writer.write_partition(data_dir, index, chunk, **(options or {}))
    t3 = time.perf_counter()
    from ..engine import STATUS
    tally = np.bincount(np.asarray(chunk.trials["status"], np.int64), minlength=len(STATUS))
    record = {"run_key": key, "index": index, "start": start, "stop": stop,
              "status": dict(zip(STATUS, (int(x) for x in tally[:len(STATUS)]))),
              "partition": json.loads(json.dumps(info, default=str)),
              "sha256": _file_hashes(data_dir, info), "code": code,
              "host": socket.gethostname(), "pid": os.getpid()}
    record["bytes"] = {f: (data_dir / f).stat().st_size for f in record["sha256"]}
    record["seconds"] = {"setup": t1 - t0, "compute": t2 - t1, "write": t3 - t2,
                         "total": time.perf_counter() - t0, "cpu": time.process_time() - c0}
    _write_json_atomic(done_dir / sidecar_name(index), record)
    return record


def _worker_probe(path):
    from .. import __version__
    return {"version": __version__, "sees_output": Path(path).exists(),
            "host": socket.gethostname()}

"""Scaling of distributed generation, run by hand:

    python benchmarks/bench_dask.py [--trials 1000] [--chunk-size 500]
                                                   [--workers 1,2] [--repeat 3]

For the default profile (9 tasks, so 9 * --trials trials) it times

* ``serial``: the single-process Parquet path of ``dnapgen generate --out x.parquet``
  (``Plan.iter_chunks`` -> ``write_chunks``), in this process;
* ``dask N``: :func:`dnapgen.distributed.generate_distributed` on a local cluster of N
  worker processes (1 thread each, loopback), the cluster started once per N and timed
  separately (``startup``) and warmed up by a tiny run (imports on the workers), so that
  ``run`` is the generation + writing + finalize time;

the configurations are run interleaved, ``--repeat`` rounds of (serial, dask 1, dask 2),
and every output is checked row for row against the serial one. Prints one line
per configuration (median and min of ``--repeat`` runs) and the speed-up of the medians
against ``dask 1`` and against ``serial``. Wall-clock numbers depend on what else the
machine is doing: run it on a quiet machine. It prints the load average and the "spare
parallelism" (2 spinning processes against 1) before and after, to read the speed-ups by.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _spin(n):
    x = 0
    for i in range(n):
        x += i * i
    return x


def spare_parallelism(n=10_000_000) -> float:
    """Throughput of 2 processes spinning in pure Python over 1 process, now: 2.0 on two
    idle cores, less when other processes hold the CPUs."""
    import multiprocessing as mp
    t0 = time.perf_counter()
    _spin(n)
    one = time.perf_counter() - t0
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # start-up not timed
        t0 = time.perf_counter()
        pool.map(_spin, [n, n])
        two = time.perf_counter() - t0
    return 2 * one / two


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1000, help="trials per task (9 tasks)")
    ap.add_argument("--chunk-size", type=int, default=500, help="trials per partition")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args(argv)

    import distributed
    import pandas.testing as pdt

    from dnapgen.distributed import generate_distributed, local_cluster
    from dnapgen.export import write_chunks
    from dnapgen.generate import Plan
    from dnapgen.plugins import get_manager

    reader = get_manager().components["exporter"]["parquet"].obj.read
    plan = Plan("default", None, args.trials, args.seed)
    n = plan.n_trials
    print(f"# {n} trials (default profile, {len(plan.tasks)} tasks x {args.trials}), "
          f"chunk size {args.chunk_size}, cpu_count {os.cpu_count()}, "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    print(f"# spare parallelism before: 2 spinning processes do {spare_parallelism():.2f}x the "
          "work of 1 (2.00 on two idle cores)", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_dask_"))
    workers = [int(x) for x in args.workers.split(",")]
    clusters = {}
    try:
        for w in workers:  # all clusters up front (idle workers cost ~nothing)
            t0 = time.perf_counter()
            cluster = local_cluster(distributed, w)  # what --workers N starts
            client = distributed.Client(cluster, set_as_default=False)
            client.wait_for_workers(w)
            clusters[w] = (cluster, client, time.perf_counter() - t0)
            # a worker's first task imports dnapgen, numpy, pyarrow and the plugins: not timed
            generate_distributed(Plan("default", None, 2 * w, args.seed + 1),
                                 tmp / f"warmup-{w}.parquet", client=client, chunk_size=1,
                                 quiet=True)
        results = {"serial": []}
        cpus, busy, ref = [], {w: [] for w in workers}, None
        # interleaved (serial, dask 1, dask 2, serial, ...) so that load from other
        # processes drifting during the benchmark hits every configuration alike
        for r in range(args.repeat):
            out = tmp / f"serial-{r}.parquet"
            t0, c0 = time.perf_counter(), time.process_time()
            write_chunks(plan.iter_chunks(args.chunk_size), out, plan.manifest(), fmt="parquet")
            results["serial"].append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            if ref is None:
                ref = reader(out)
            for w in workers:
                out = tmp / f"dask{w}-{r}.parquet"
                t0 = time.perf_counter()
                rep = generate_distributed(plan, out, client=clusters[w][1],
                                           chunk_size=args.chunk_size, quiet=True)
                results.setdefault(f"dask {w}", []).append(time.perf_counter() - t0)
                busy[w].append(rep.worker_seconds)
                got = reader(out)
                pdt.assert_frame_equal(got[0], ref[0], check_exact=True)
                pdt.assert_frame_equal(got[1], ref[1], check_exact=True)
    finally:
        for cluster, client, _ in clusters.values():
            client.close()
            cluster.close()

    times = results["serial"]
    print(f"serial          run median {statistics.median(times):7.2f} s  min {min(times):7.2f} s"
          f"  ({n / statistics.median(times):7.0f} trials/s, {len(ref[1])} samples)  "
          f"CPU min {min(cpus):.2f} s", flush=True)
    for w in workers:
        times = results[f"dask {w}"]
        print(f"dask {w} workers  run median {statistics.median(times):7.2f} s  min "
              f"{min(times):7.2f} s  ({n / statistics.median(times):7.0f} trials/s)  "
              f"startup {clusters[w][2]:5.2f} s  identical to serial: yes", flush=True)
        b = min(busy[w], key=lambda x: x["total"])
        print(f"    worker time summed over partitions (fastest run): compute "
              f"{b['compute']:.2f} s, write {b['write']:.2f} s, setup {b['setup']:.2f} s; "
              f"busy {b['total']:.2f} s of {w} x {min(times):.2f} s wall "
              f"({b['total'] / (w * min(times)):.0%}); CPU {b['cpu']:.2f} s", flush=True)
    print(f"# load average at the end {' '.join(f'{x:.2f}' for x in os.getloadavg())}; spare "
          f"parallelism after: {spare_parallelism():.2f}x")

    print("# every run, in order of the rounds: " + "; ".join(
        f"{k} " + " ".join(f"{t:.2f}" for t in v) for k, v in results.items()))
    mins = {k: min(v) for k, v in results.items()}
    if "dask 1" in mins:
        print("# fastest runs: " + ", ".join(f"{k} {mins['dask 1'] / v:.2f}x vs dask 1"
                                             for k, v in mins.items() if k != "dask 1"))
    med = {k: statistics.median(v) for k, v in results.items()}
    base = med.get("dask 1")
    for k, v in med.items():
        if k.startswith("dask"):
            vs1 = f"{base / v:5.2f}x vs dask 1" if base else ""
            print(f"speed-up {k}: {med['serial'] / v:5.2f}x vs serial  {vs1}")
    import shutil
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

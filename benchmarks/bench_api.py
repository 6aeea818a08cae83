"""Python API benchmark (run by hand, never a timed test).

Compares the in-memory ``dnapgen.generate()`` (plan, engine, pandas DataFrames) with the
engine path it is built on, ``Plan.chunk`` over the same trials in the same chunks (column
arrays only), on the shipped ``default`` profile's calibrated 3 x 3 tasks at 500 Hz, one
thread. Rates are output samples per CPU second of this process (``time.process_time``),
best of ``--repeat`` runs, the two paths alternating so that load on the machine hits both
alike. The ratio ``generate / Plan.chunk`` is the share of the engine's rate the API
delivers (target >= 90 %).

Usage::

    python benchmarks/bench_api.py                 # 5,000 trials, 5 repeats, generate()'s batching
    python benchmarks/bench_api.py --chunk-size 2000   # both paths in chunks of 2000
    python benchmarks/bench_api.py --trials 9000 --repeat 3
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import dnapgen  # noqa: E402
from dnapgen.generate import IN_MEMORY_BATCH  # noqa: E402


def _cpu(fn):
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5000, help="total trials (default 5000)")
    ap.add_argument("--repeat", type=int, default=5, help="runs of each path (default 5)")
    ap.add_argument("--chunk-size", type=int, default=None,
                    help="trials per chunk for both paths (default: generate()'s own batching, "
                         "which Plan.chunk then uses too)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", help="also write the results to this file")
    a = ap.parse_args(argv)

    prof = dnapgen.load_profile("default")
    per_task = max(1, a.trials // len(prof.calibrated_tasks))
    plan = dnapgen.Plan("default", trials=per_task, seed=a.seed)
    n = plan.n_trials
    size = a.chunk_size or min(n, IN_MEMORY_BATCH)

    def engine_path():
        return sum(plan.chunk(s, min(n, s + size)).n_samples for s in range(0, n, size))

    def api_path():
        return len(dnapgen.generate("default", trials=per_task, seed=a.seed,
                                    chunk_size=a.chunk_size).samples)

    engine_path(), api_path()  # compile / load numba kernels, warm caches
    eng, api = [], []
    for _ in range(a.repeat):
        t, ns = _cpu(engine_path)
        eng.append(ns / t)
        t, ns_api = _cpu(api_path)
        api.append(ns_api / t)
        assert ns_api == ns, (ns_api, ns)
    res = {"trials": n, "samples": ns, "chunk_size": size, "repeat": a.repeat,
           "plan_chunk_samples_per_cpu_s": max(eng), "generate_samples_per_cpu_s": max(api),
           "ratio": max(api) / max(eng), "all_plan_chunk": eng, "all_generate": api,
           "loadavg_at_end": os.getloadavg()[0]}
    print(f"{n} trials, {ns:,} samples, chunks of {size}, best of {a.repeat} (CPU time)")
    print(f"  Plan.chunk           {max(eng) / 1e6:6.2f} M samples/s")
    print(f"  dnapgen.generate()   {max(api) / 1e6:6.2f} M samples/s")
    print(f"  generate / engine    {res['ratio']:6.1%}   (target >= 90 %)")
    print(f"  load average at end  {res['loadavg_at_end']:.2f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

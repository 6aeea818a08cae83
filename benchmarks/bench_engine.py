"""Engine benchmarks (run by hand, never a timed test).

On the shipped ``default`` profile and its calibrated 3 x 3 task design (D x W), 500 Hz:

1. accuracy: max |theta error| of ``engine.simulate`` against the per-trial ``solve_ivp``
   reference (``benchmarks/reference.py``: DOP853, rtol 1e-12, event at theta = alpha, the
   same torque lookup and the same corrector), relative to alpha, per phase, at the same
   sample times, on trials spread over the tasks plus the slowest (lowest-lambda, near
   stall) and fastest ones of the population;
2. throughput of the engine alone (``engine.simulate`` on the captured inputs, no RNG and
   no export), trials/s and output samples/s (all columns, in memory), one thread;
   best and median of ``--repeat`` runs, as one batch and in generate's default chunks;
3. the per-trial reference's throughput in the same run and the engine/reference ratio;
   the first call in a fresh process, with an empty numba cache (the kernels compiled) and
   with a warm one (loaded), against the second;
4. peak RSS against the number of trials: the engine streamed chunk by chunk
   (``Plan.iter_chunks``, chunks discarded) and one in-memory batch, each in a fresh
   subprocess.

Times are CPU seconds of this process (``time.process_time``; with one thread that is time
on one core), so that other load on the machine inflates them less than wall time; wall
time is reported too.

Usage::

    python benchmarks/bench_engine.py            # ~2-4 min
    python benchmarks/bench_engine.py --quick    # ~30 s
    python benchmarks/bench_engine.py --profile p50-minjerk   # another profile's corrector
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from benchmarks.reference import capture_inputs, select, simulate_reference  # noqa: E402
from dnapgen import engine  # noqa: E402
from dnapgen.generate import Plan  # noqa: E402

RATE = 500.0
CHUNK = 2000  # generate's default chunk size
PROFILE = ["default"]  # --profile


def inputs(trials_per_task: int, seed: int = 1) -> dict:
    """The engine inputs of the default profile on its calibrated tasks (one subject)."""
    plan = Plan(PROFILE[0], trials=trials_per_task, seed=seed, rate=RATE)
    calls = capture_inputs(plan, 0, plan.n_trials)
    assert len(calls) == 1
    return calls[0]


def pick_rows(inp: dict, n_spread: int, n_extreme: int) -> np.ndarray:
    n = inp["alpha"].size
    spread = np.linspace(0, n - 1, n_spread).round().astype(int)  # over the 9 tasks
    order = np.argsort(inp["lam"])  # lowest lambda: slowest, near stall; highest: fastest
    extreme = np.concatenate([order[:n_extreme - n_extreme // 3], order[-(n_extreme // 3):]])
    return np.unique(np.concatenate([spread, extreme]))


def accuracy(inp: dict, rows: np.ndarray) -> dict:
    sub = select(inp, rows)
    t0, w0 = time.process_time(), time.perf_counter()
    ref = simulate_reference(sub)
    ref_cpu, ref_wall = time.process_time() - t0, time.perf_counter() - w0
    tr, sa = engine.simulate(**sub)
    off = np.concatenate([[0], np.cumsum(tr["n_samples"])])
    err_b, err_c, err_ts, err_om = [], [], [], []
    mismatched = 0
    n_ref_samples = 0
    for i, (rt, rs) in enumerate(ref):
        n_ref_samples += rs["t"].size
        s = slice(off[i], off[i + 1])
        if sa["t"][s].size != rs["t"].size:
            mismatched += 1
            continue
        a = sub["alpha"][i]
        e = np.abs(sa["theta"][s] - rs["theta"]) / a
        ph = rs["phase"]
        err_b.append(e[ph == 0].max())
        err_c.append(e[ph == 1].max() if (ph == 1).any() else 0.0)
        err_ts.append(abs(tr["t_ballistic"][i] - rt["t_ballistic"]))
        err_om.append(abs(tr["omega_ballistic"][i] - rt["omega_ballistic"]) / a)
    worst = int(rows[int(np.argmax(np.maximum(err_b, err_c)))]) if err_b else -1
    return dict(trials=int(rows.size), mismatched_sample_counts=mismatched,
                max_err_ballistic=float(max(err_b)), max_err_corrective=float(max(err_c)),
                max_err=float(max(max(err_b), max(err_c))),
                max_err_t_ballistic_s=float(max(err_ts)),
                max_err_omega_switch=float(max(err_om)), worst_trial=worst,
                ref_cpu_s=ref_cpu, ref_wall_s=ref_wall,
                ref_trials_per_s=rows.size / ref_cpu,
                ref_samples_per_s=n_ref_samples / ref_cpu,
                ref_ms_per_trial=1e3 * ref_cpu / rows.size,
                ref_mean_nfev=float(np.mean([r[0]["nfev"] for r in ref])))


def _time(fn, repeat):
    cpu, wall = [], []
    out = None
    for _ in range(repeat):
        t0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        cpu.append(time.process_time() - t0)
        wall.append(time.perf_counter() - w0)
    return cpu, wall, out


def throughput(inp: dict, repeat: int) -> dict:
    n = inp["alpha"].size
    res = {}

    def one_batch():
        return engine.simulate(**inp)[1]["t"].size

    def chunked():
        tot = 0
        for a in range(0, n, CHUNK):
            tot += engine.simulate(**select(inp, np.arange(a, min(n, a + CHUNK))))[1]["t"].size
        return tot

    for name, fn in (("batch", one_batch), (f"chunks of {CHUNK}", chunked)):
        fn()  # warm-up
        cpu, wall, samples = _time(fn, repeat)
        best, med = min(cpu), statistics.median(cpu)
        res[name] = dict(trials=n, samples=samples, cpu_best_s=best, cpu_median_s=med,
                         wall_best_s=min(wall), trials_per_s=n / best,
                         samples_per_s=samples / best, trials_per_s_median=n / med,
                         samples_per_s_median=samples / med)
    return res


def components(inp: dict, repeat: int) -> dict:
    """CPU time of the parts of ``simulate`` that set its limit, each measured alone on the
    same batch: the ballistic phase (``engine.ballistic``, no recording: the integration
    without the output samples), the corrector's ``reference`` on exactly the corrective
    samples the engine evaluates (the moving ones: those at rest after the corrector's
    ``rest(plan)`` are filled, not evaluated; in the engine's blocks), and first-touch of
    fresh output arrays (page faults: 6 float64 columns + the int8 phase)."""
    t_max = inp.get("t_max", 10.0)
    plant, corr = inp["plant"], inp["corrector"]

    def ball():
        return engine.ballistic(plant, inp["psi"], inp["alpha"], inp["lam"], rate=RATE,
                                t_max=t_max, record=False)
    cpu_b, _, b = _time(ball, repeat)
    ts, ths, oms = b["t_switch"], b["theta_s"], b["omega_s"]
    acc = plant.forward(ths, oms, inp["lam"] * inp["alpha"] * engine.lookup(inp["psi"], ths / inp["alpha"]))
    plan = corr.plan(t_switch=ts, theta=ths, omega=oms, accel=acc, D=inp["D"], W=inp["W"],
                     uniforms=inp["uniforms"], plant=plant, t_max=t_max)
    t_end = np.where(b["timeout"], ts, np.maximum(np.minimum(corr.end_time(plan), t_max), ts))
    nb = engine.count_before(ts, RATE)
    nc = np.maximum(np.floor(t_end * RATE + 1e-9).astype(np.int64) + 1 - nb, 0)
    nc = engine._moving_counts(corr, plan, nb, nc, ts.size, RATE)[0]
    rows = np.repeat(np.arange(ts.size), nc)
    tc = (nb[rows] + np.arange(rows.size) - np.repeat(np.cumsum(nc) - nc, nc)) / RATE

    def ref():
        for a in range(0, rows.size, engine.BLOCK_REF):
            corr.reference(plan, rows[a:a + engine.BLOCK_REF], tc[a:a + engine.BLOCK_REF])
    cpu_r, _, _ = _time(ref, repeat)
    total = int((nb + 1 + np.maximum(np.floor(t_end * RATE + 1e-9).astype(np.int64) + 1 - nb,
                                     0)).sum())

    def alloc():
        cols = [np.empty(total) for _ in range(6)] + [np.zeros(total, np.int8)]
        for c in cols:
            c[::512] = 0
    cpu_a, _, _ = _time(alloc, repeat)
    return dict(ballistic_cpu_s=min(cpu_b), reference_cpu_s=min(cpu_r),
                reference_samples=int(rows.size), alloc_cpu_s=min(cpu_a), samples=total)


JIT_CHILD = r"""
import os, sys, json, time
sys.path.insert(0, sys.argv[1])
w0, c0 = time.perf_counter(), time.process_time()
import dnapgen
from dnapgen.generate import Plan
w1, c1 = time.perf_counter(), time.process_time()
plan = Plan(os.environ.get("DNAPGEN_BENCH_PROFILE", "default"), trials=10, seed=1)
plan.chunk(0, plan.n_trials)  # compiles the kernels, or loads them from the cache
w2, c2 = time.perf_counter(), time.process_time()
plan.chunk(0, plan.n_trials)
w3, c3 = time.perf_counter(), time.process_time()
print(json.dumps(dict(import_s=c1 - c0, first_chunk_s=c2 - c1, second_chunk_s=c3 - c2,
                      first_chunk_wall_s=w2 - w1)))
"""


def first_call() -> dict:
    """CPU time of the first ``Plan.chunk`` (90 trials) in a fresh process: with an empty
    numba cache (``NUMBA_CACHE_DIR`` a new directory: every kernel compiled), then again with
    that cache (kernels loaded), against the second call; import of dnapgen apart."""
    import tempfile
    out = {}
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        for name in ("cold_cache", "warm_cache"):
            r = subprocess.run([sys.executable, "-c", JIT_CHILD, str(HERE.parent)], env=env,
                               capture_output=True, text=True, check=True)
            out[name] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def generate_throughput(per_task: int, repeat: int) -> dict:
    """``Plan.iter_chunks`` in memory (RNG + noise + engine + chunk assembly), no export."""
    plan = Plan(PROFILE[0], trials=per_task, seed=1, rate=RATE)

    def gen():
        return sum(c.n_samples for c in plan.iter_chunks(CHUNK))
    gen()
    cpu, wall, samples = _time(gen, repeat)
    return dict(trials=plan.n_trials, samples=samples, cpu_best_s=min(cpu),
                trials_per_s=plan.n_trials / min(cpu), samples_per_s=samples / min(cpu))


RSS_CHILD = r"""
import os, sys, json, resource, time
for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[v] = "1"
sys.path.insert(0, sys.argv[4])


def status(key):  # this process's own figures (ru_maxrss would include the parent's at fork)
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


import numpy as np
from dnapgen.generate import Plan
mode, per_task, chunk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
plan = Plan(os.environ.get("DNAPGEN_BENCH_PROFILE", "default"), trials=per_task, seed=1)
base = status("VmRSS")
t0 = time.process_time()
samples = 0
if mode == "streamed":
    for c in plan.iter_chunks(chunk):
        samples += c.n_samples
else:
    c = plan.chunk(0, plan.n_trials)
    samples = c.n_samples
cpu = time.process_time() - t0
print(json.dumps(dict(mode=mode, trials=plan.n_trials, samples=samples, cpu_s=cpu,
                      peak_rss_mb=status("VmHWM"), rss_after_import_mb=base)))
"""


def peak_rss(mode: str, trials_per_task: int, chunk: int = CHUNK) -> dict:
    out = subprocess.run([sys.executable, "-c", RSS_CHILD, mode, str(trials_per_task),
                          str(chunk), str(HERE.parent)], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False, repeat: int | None = None, trials_per_task: int | None = None,
        rss_streamed=None, rss_batch=None, n_spread=None, n_extreme=None, log=print) -> dict:
    repeat = repeat or (3 if quick else 5)
    per_task = trials_per_task or (300 if quick else 1000)
    n_spread = n_spread or (9 if quick else 36)
    n_extreme = n_extreme or (6 if quick else 18)
    rss_streamed = rss_streamed or ([1000, 10000] if quick else [1000, 10000, 100000])
    rss_batch = rss_batch or ([100, 1000] if quick else [100, 1000, 5000])
    out = dict(machine=dict(cpus=os.cpu_count(), python=sys.version.split()[0],
                            numpy=np.__version__, load_avg=os.getloadavg()))
    log(f"inputs: {PROFILE[0]} profile, 9 tasks x {per_task} trials, {RATE:g} Hz")
    inp = inputs(per_task)
    rows = pick_rows(inp, n_spread, n_extreme)
    log(f"accuracy: {rows.size} trials through the per-trial reference ...")
    out["accuracy"] = accuracy(inp, rows)
    log(f"  max |theta err| / alpha {out['accuracy']['max_err']:.2e}, reference "
        f"{out['accuracy']['ref_ms_per_trial']:.0f} ms/trial")
    log(f"throughput: {inp['alpha'].size} trials, best of {repeat} ...")
    out["engine"] = throughput(inp, repeat)
    out["engine"]["split"] = components(inp, repeat)
    out["generate"] = generate_throughput(per_task, repeat)
    out["first_call"] = first_call()
    b = out["engine"]["batch"]
    log(f"  {b['trials_per_s']:,.0f} trials/s, {b['samples_per_s'] / 1e6:.1f} M samples/s")
    fc = out["first_call"]
    log(f"  first call in a fresh process (CPU): {fc['cold_cache']['first_chunk_s']:.2f} s "
        f"compiling, {fc['warm_cache']['first_chunk_s']:.2f} s from the numba cache, "
        f"then {1e3 * fc['warm_cache']['second_chunk_s']:.0f} ms")
    out["ratio_trials_per_s"] = b["trials_per_s"] / out["accuracy"]["ref_trials_per_s"]
    out["ratio_trials_per_s_chunked"] = (out["engine"][f"chunks of {CHUNK}"]["trials_per_s"]
                                         / out["accuracy"]["ref_trials_per_s"])
    out["rss"] = []
    for n in rss_streamed:
        log(f"peak RSS: {9 * n} trials streamed ...")
        out["rss"].append(peak_rss("streamed", n))
    for n in rss_batch:
        log(f"peak RSS: {9 * n} trials in one batch ...")
        out["rss"].append(peak_rss("batch", n))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--profile", default="default", help="profile (default: default)")
    ap.add_argument("--repeat", type=int)
    ap.add_argument("--trials-per-task", type=int)
    ap.add_argument("--json", action="store_true", help="print the result as JSON only")
    args = ap.parse_args(argv)
    PROFILE[0] = args.profile
    os.environ["DNAPGEN_BENCH_PROFILE"] = args.profile  # the child processes'
    res = run(args.quick, args.repeat, args.trials_per_task,
              log=(lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr)))
    print(json.dumps(res, indent=1, default=float))
    return res


if __name__ == "__main__":
    main()

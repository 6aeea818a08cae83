"""2-D pointing speed: samples/s of 2-D generation in memory (x, y, along, perp and the 1-D
columns) and time per cursor path of the batch API.

    python benchmarks/bench_pointing.py [--trials 9000] [--paths 2000] [--repeat 3]

CPU time of the best of ``--repeat`` runs (one thread); the first call compiles and is not
counted.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dnapgen.pointing import Plan2D, paths, ring


def best(fn, repeat):
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        r = fn()
        out.append(time.process_time() - t0)
    return min(out), r


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=9000)
    ap.add_argument("--paths", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    tasks = ring(9, 400, 40, centre=(960, 540))
    plan = Plan2D("default", tasks, trials=a.trials // len(tasks), seed=1)
    plan.chunk(0, 20)
    t, c = best(lambda: plan.chunk(0, plan.n_trials), a.repeat)
    n = c.n_samples
    print(f"2-D generation, {plan.n_trials} trials, {n} samples: {t:.3f} s CPU, "
          f"{n / t / 1e6:.1f} M samples/s (target >= 10)")
    t1, c1 = best(lambda: plan.plan.chunk(0, plan.n_trials), a.repeat)
    print(f"  1-D engine alone on the same trials: {c1.n_samples / t1 / 1e6:.1f} M samples/s")
    rng = np.random.default_rng(0)
    s = rng.uniform([200, 200], [1700, 900], size=(a.paths, 2))
    ang = rng.uniform(0, 2 * np.pi, a.paths)
    dist = rng.uniform(150, 380, a.paths)
    g = s + dist[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    w = rng.choice([20.0, 40.0, 80.0], a.paths)
    paths(s[:5], g[:5], w[:5], seed=0)
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tp, p = best(lambda: paths(s, g, w, seed=0), a.repeat)
    print(f"batch paths: {len(p)} paths in {tp:.3f} s CPU = {tp / len(p) * 1e3:.3f} ms per path "
          "(target < 1 ms)")


if __name__ == "__main__":
    main()

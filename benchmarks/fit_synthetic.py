"""Fit synthetic subjects on task designs other than the shipped recording's, with default
options, and compare each fitted profile's population with its own subject, per task.

    python benchmarks/fit_synthetic.py [--subjects 3] [--trials 15] [--seed 11] [--motion]

Each subject is drawn from the default profile by the default source; its recording is
``--trials`` trials per task of one design, written as a long-CSV cursor log (integer
pixels at 125 Hz on a tilted screen axis, a session clock). The fit sees only that file.
Per task: mean MT error, hit rate, endpoint spread (SD of the end along the axis) of 300
generated trials of the fitted profile against the subject's recording of
``--trials`` trials, and the same for 300 trials of the subject itself (the sampling
error a recording of that size allows). With ``--motion`` each fit adds the motion checks
of ``dnapgen.motion`` (the report's bands: motion time, speed peaks, rest, MT spread,
overshoot, peak speed, hits, corr(MT, motion time)) of the fitted profile's 300 trials per
task against the subject's own 300: whether the fit, corrector calibration included, gives
back the subject's motion, with little sampling noise on either side.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests import variants as V  # noqa: E402

import dnapgen  # noqa: E402
from benchmarks.fit_variants import print_motion  # noqa: E402
from dnapgen import motion  # noqa: E402
from dnapgen.pipeline.subjects import make_subjects  # noqa: E402

PX = 0.0025  # rad per pixel
DESIGNS = {
    "4x3 (ID 1.3-6.3)": [(D, W) for D in (0.15, 0.3, 0.6, 1.2) for W in (0.03, 0.06, 0.12)],
    "inside the parent's range": [(D, W) for D in (0.3, 0.45, 0.7, 0.9) for W in (0.06, 0.09, 0.15)],
    "one width": [(D, 0.08) for D in (0.2, 0.4, 0.8)],
    "wide targets": [(D, W) for D in (0.3, 0.6) for W in (0.15, 0.3)],
}


def cursor_log(pop, path, integer=True):
    """The recording of a synthetic subject: pixels (integers with ``integer``) on a screen
    axis tilted 25 degrees, a session clock of 4 s per trial."""
    return V.population_log(pop, path, PX, angle=25.0, origin=(900.0, 500.0), clock=4.0,
                            integer=integer)


def per_task(pop, ref):
    """Per task of ``ref`` (trials table): MT error, hit rates, spread ratio of ``pop``."""
    rows = []
    for (D, W), r in ref.groupby(["D", "W"]):
        g = pop[np.isclose(pop.D, D) & np.isclose(pop.W, W)]
        rows.append(dict(task=(D, W), mt=g.mt.mean() / r.mt.mean() - 1,
                         hit=g.hit.mean() - r.hit.mean(),
                         spread=np.std(g.theta_end - D) / max(np.std(r.theta_end - D), 1e-12)))
    return rows


def _inside(r):
    """The per-task limits: MT within 15 %, hit rate within 5 points, spread x0.67-1.5."""
    return abs(r["mt"]) <= 0.15, abs(r["hit"]) <= 0.05, 0.67 <= r["spread"] <= 1.5


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=3)
    ap.add_argument("--trials", type=int, default=15)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--motion", action="store_true",
                    help="also the motion checks of each fit against its subject")
    a = ap.parse_args(argv)
    motion_totals = {}
    warnings.simplefilter("ignore", UserWarning)  # a subject's tasks may extrapolate its parent
    subs = make_subjects("default", a.subjects, a.seed)
    tot = {"mt": [0, 0], "hit": [0, 0], "spread": [0, 0]}
    both = {"mt": [0, 0], "hit": [0, 0], "spread": [0, 0]}
    with tempfile.TemporaryDirectory() as tmp:
        for name, tasks in DESIGNS.items():
            for k, sub in enumerate(subs):
                t0 = time.time()
                rec = dnapgen.generate(sub, tasks=tasks, trials=a.trials, seed=100 + k,
                                       rate=125.0)
                path = Path(tmp) / f"s{k}.csv"
                cursor_log(rec, path)
                print(f"== {name}, subject {k}", flush=True)
                try:
                    fit = dnapgen.fit_profile([path], scale=PX, unit="rad", progress=False)
                except dnapgen.DnapgenError as exc:
                    print(f"   FIT FAILS: {exc}")
                    continue
                for w in fit.diagnostics.get("warnings", []):
                    print(f"   warning: {w}")
                gen_pop = dnapgen.generate(fit, tasks=tasks, trials=300, seed=7)
                big_pop = dnapgen.generate(sub, tasks=tasks, trials=300, seed=8)
                gen, big = gen_pop.trials, big_pop.trials
                rows = per_task(gen, rec.trials)
                base = per_task(big, rec.trials)
                for r, b in zip(rows, base):
                    ok, own = _inside(r), _inside(b)
                    for key, o, w in zip(("mt", "hit", "spread"), ok, own):
                        tot[key][0] += o
                        tot[key][1] += 1
                        both[key][0] += o and w
                        both[key][1] += w
                    print(f"   D={r['task'][0]:g} W={r['task'][1]:g}: MT {r['mt']:+.1%} "
                          f"(subject {b['mt']:+.1%})  hit {r['hit']:+.3f} ({b['hit']:+.3f})  "
                          f"spread x{r['spread']:.2f} (x{b['spread']:.2f})"
                          + ("" if all(ok) else "  *"))
                print(f"   sigma_alpha {fit.noise.sigma_alpha:.3f} (subject "
                      f"{sub.noise.sigma_alpha:.3f}), sigma_lambda {fit.noise.sigma_lambda:.3f} "
                      f"({sub.noise.sigma_lambda:.3f}); {time.time() - t0:.1f} s", flush=True)
                if a.motion:
                    print_motion(motion.compare(
                        motion.population_summary(big_pop.trials, big_pop.samples),
                        motion.population_summary(gen_pop.trials, gen_pop.samples)),
                        motion_totals, label="subject/fitted")
    print("\ncells inside the limit: " + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in tot.items()))
    print("of the cells where the subject's own population is inside the limit against its "
          "recording, the fit is inside in: "
          + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in both.items()))
    if motion_totals:
        print("motion checks of the fits against their subjects, tasks inside the band: "
              + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in motion_totals.items()))


if __name__ == "__main__":
    sys.exit(main())

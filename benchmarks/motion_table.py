"""The motion table (dnapgen.motion) of a profile against a recording.

    python benchmarks/motion_table.py [--profile default] [--recording P50.sd3]
        [--scale 0.0025] [--trials 200] [--seed 0] [--per-task]

Generates ``--trials`` trials per recorded task with the profile and prints, per task mean
over tasks, the recorded and generated motion metrics side by side (and per task with
``--per-task``). Default recording: the shipped P50 example at the default profile's scale.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import dnapgen
from dnapgen import motion
from dnapgen.examples import P50
from dnapgen.fit import read_recordings
from dnapgen.plugins import get_manager


def recorded_summary(paths, scale):
    trials = [t for f in read_recordings(paths, get_manager()) for t in f[2]]
    return motion.recorded_summary(trials, scale)


def generated_summary(profile, tasks, trials, seed):
    pop = dnapgen.generate(profile, tasks=tasks, trials=trials, seed=seed)
    s = motion.population_summary(pop.trials, pop.samples)
    st = pop.trials["status"].astype(str)
    s["overall"]["stalled"] = float(np.mean(st == "stalled"))
    return s


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="default")
    ap.add_argument("--recording", nargs="+", default=[str(P50)])
    ap.add_argument("--scale", type=float, default=0.0025)
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-task", action="store_true")
    a = ap.parse_args(argv)
    t0 = time.time()
    rec = recorded_summary(a.recording, a.scale)
    sim = generated_summary(a.profile, list(rec["tasks"]), a.trials, a.seed)
    print(f"profile {a.profile}, {a.trials} trials/task, seed {a.seed}; recording "
          f"{', '.join(a.recording)} (scale {a.scale:g})\n")
    print(motion.table(rec, sim))
    print(f"\nstalled share (generated): {sim['overall'].get('stalled', float('nan')):.4f}")
    if a.per_task:
        keys = ("mt", "motion_time", "rest_after", "peaks", "mt_cv", "overshoot",
                "peak_speed", "hit", "end_sd_w", "corr_mt_motion")
        print("\n| task D,W | " + " | ".join(keys) + " |")
        print("|---|" + "---|" * len(keys))
        for task, r in rec["tasks"].items():
            g = sim["tasks"][task]
            cells = [f"{r[k]:.3g} / {g[k]:.3g}" for k in keys]
            print(f"| {task[0]:g},{task[1]:g} | " + " | ".join(cells) + " |")
        print("(cells: recorded / generated)")
    print(f"\n({time.time() - t0:.1f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()

"""Where a per-task difference of ``submove`` comes from: the corrector itself, or the
hand-over it is given.

    python benchmarks/corrector_from_switches.py [--recording P50.sd3] [--scale 0.0025]
        [--reps 200] [--trials 300] [--seed 5]

Fits the recording with the default options (the corrector's calibration sees the fit's
per-trial records) and then, per task:

* runs the fitted corrector's submovement chain (``dnapgen_submove.model.chain``) from the
  *recorded* switch positions and times, ``--reps`` draws per recorded trial, and prints
  the number of submovements (switch to end of motion, the calibration's segmentation of
  the recording at its 10 Hz speed dips) and the corrective phase (switch to end of motion),
  recorded / simulated: what the corrector does when its input is right;
* generates ``--trials`` trials per task with the fitted profile and prints the median
  distance left at the switch, in target widths, recorded / generated: what the ballistic
  phase hands over.

A task where the first pair differs is the corrector's; one where only the second does is
the hand-over's. Recorded per-task figures come from the recording's few trials per task.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

import dnapgen
from dnapgen.examples import P50


def _calibration_records(path, scale):
    """(profile, records): the fit of ``path`` and the per-trial records its corrector's
    calibration received (the calibration is wrapped for the duration of the fit only)."""
    import dnapgen_submove

    seen = {}
    original = dnapgen_submove.SubMove.__dict__["calibrate"]

    def recording(data):
        seen["trials"], seen["fs"] = data.trials, float(data.fs)
        return original.__func__(data)

    dnapgen_submove.SubMove.calibrate = staticmethod(recording)
    try:
        prof = dnapgen.fit_profile([path], scale=scale, unit="rad", progress=False)
    finally:
        dnapgen_submove.SubMove.calibrate = original
    if "trials" not in seen:
        raise SystemExit("the fitted profile's corrector is not submove; nothing to compare")
    return prof, seen


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", default=str(P50))
    ap.add_argument("--scale", type=float, default=0.0025)
    ap.add_argument("--reps", type=int, default=200)
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=5)
    a = ap.parse_args(argv)
    t_start = time.time()
    from dnapgen_submove.calibrate import segments
    from dnapgen_submove.model import chain

    prof, rec = _calibration_records(Path(a.recording), a.scale)
    fs, s = rec["fs"], dict(prof.corrector["settings"])
    rows = []
    for p in rec["trials"]:
        x = np.asarray(p["grid_theta"], float)
        i_kf, i_on = int(p["i_kf"]), int(p["i_on"])
        segs, end = segments(x, fs, i_kf)
        target = float(p["target"]) + x[i_on]  # the fit's target is relative to the onset
        rows.append((p["D"], p["W"], x[i_kf] - x[i_on], (i_kf - i_on) / fs, target - x[i_on],
                     len(segs), (end - i_kf) / fs))
    D, W, x0, t0, T, n_rec, c_rec = (np.array(v, float) for v in zip(*rows))
    rng = np.random.default_rng(a.seed)
    z = rng.standard_normal((a.reps * D.size, 6, 5)).clip(-4, 4)
    Dr, Wr = np.tile(D, a.reps), np.tile(W, a.reps)
    S, Tk, _, act = chain(np.tile(x0, a.reps), np.tile(t0, a.reps), np.tile(T, a.reps), Wr,
                          s, z, int(s.get("k_max", 6)))
    n_sim = act.sum(axis=0)
    c_sim = np.where(act, S + Tk, -np.inf).max(axis=0) - np.tile(t0, a.reps)
    tasks = sorted({(float(d), float(w)) for d, w in zip(D, W)})
    pop = dnapgen.generate(prof, tasks=tasks, trials=a.trials, seed=a.seed)
    tr = pop.trials
    print(f"recording {a.recording} (scale {a.scale:g}); {a.reps} draws per recorded switch, "
          f"{a.trials} generated trials per task, seed {a.seed}\n")
    print("| task D,W | submovements rec / sim | corrective phase s, rec / sim | "
          "distance left at the switch / W, rec / gen |")
    print("|---|---|---|---|")
    lr_n, lr_c = [], []
    for d, w in tasks:
        m = (D == d) & (W == w)
        mr = (Dr == d) & (Wr == w)
        g = tr[(tr.D == d) & (tr.W == w)]
        left_rec = np.median((T[m] - x0[m]) / w)
        left_gen = np.median((d - g.alpha.to_numpy()) / w)
        lr_n.append(np.log(n_sim[mr].mean() / n_rec[m].mean()))
        lr_c.append(np.log(c_sim[mr].mean() / c_rec[m].mean()))
        print(f"| {d:g},{w:g} | {n_rec[m].mean():.2f} / {n_sim[mr].mean():.2f} | "
              f"{c_rec[m].mean():.3f} / {c_sim[mr].mean():.3f} | "
              f"{left_rec:+.2f} / {left_gen:+.2f} |")
    print(f"\nRMS over tasks of log(sim / rec): submovements {np.sqrt(np.mean(np.square(lr_n))):.3f}, "
          f"corrective phase {np.sqrt(np.mean(np.square(lr_c))):.3f}")
    print(f"\n({time.time() - t_start:.1f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()

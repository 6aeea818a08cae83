"""Whether the extra speed peaks of ``submove`` are extra corrections or the shape of its
first submovement.

    python benchmarks/first_submovement_shape.py [--profile default] [--trials 200]
        [--seed 0] [--scale 0.0025]

Generates ``--trials`` trials per P50 task with the profile (the corrector's plans are
kept for the duration of the run) and prints per task:

* speed peaks per trial (10 Hz, as :mod:`dnapgen.motion` counts them), split into those
  up to the onset of the second submovement (the primary and the first submovement) and
  those after it;
* the share of first submovements whose planned velocity (the quintic from the switch
  state, on a dense grid) changes sign: it overshoots its endpoint and comes back;
* the share whose 10 Hz speed after the switch rises above the switch speed over the peak
  counter's dip ratio (0.7): a re-acceleration that makes a peak of its own;
* beside that, the recording's first segment after the switch (switch to the first 10 Hz
  speed dip, the calibration's segmentation) measured the same way; the switch speed over
  the trial's peak speed and the distance left over the switch velocity (s: how long the
  carried speed alone would take to the target; for the generated side, to the first
  submovement's endpoint) on both sides, medians.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import dnapgen
from dnapgen import motion
from dnapgen.examples import P50


def _generated(profile, tasks, trials, seed):
    import dnapgen_submove
    from dnapgen.method.submovement import quintic_eval

    plans = []
    original = dnapgen_submove.SubMove.plan

    def keeping(self, **kw):
        p = original(self, **kw)
        plans.append({"t0": p["t0"], "S1": p["S"][1], "T1": p["T"][0], "coef": p["coef"],
                      "n_sub": p["n_sub"], "t_rest": p["t_rest"], "omega": kw["omega"],
                      "left": p["e1"] - kw["theta"]})
        return p

    dnapgen_submove.SubMove.plan = keeping
    try:
        pop = dnapgen.generate(profile, tasks=tasks, trials=trials, seed=seed)
    finally:
        dnapgen_submove.SubMove.plan = original
    if not plans:
        raise SystemExit("the profile's corrector is not submove; nothing to measure")
    P = {k: np.concatenate([p[k] for p in plans], axis=-1) for k in plans[0]}
    tr = pop.trials
    if P["t0"].size != len(tr):
        raise SystemExit("plans and trials do not line up")
    X, nv, D, W, tg = motion.from_population(tr, pop.samples)
    peaks = motion.measure(X, nv, D=D, W=W, target=tg)["peaks"]
    lat = tr["latency"].to_numpy(float) if "latency" in tr.columns else np.zeros(len(tr))
    F = motion.lowpass(motion._hold_last(X, nv), motion.CUTOFF)
    S10 = motion.speed(motion.lowpass(F, motion.PEAK_CUTOFF))
    cut = np.where(P["n_sub"] >= 2, P["S1"], P["t_rest"])
    i_cut = np.minimum(nv, ((cut + lat) * motion.FS).astype(int) + 1)
    i_sw = ((P["t0"] + lat) * motion.FS).astype(int)
    i_end1 = np.minimum(i_cut, ((P["t0"] + P["T1"] + lat) * motion.FS).astype(int) + 1)
    first = np.zeros(len(tr))
    hump = np.zeros(len(tr))
    for r in range(len(tr)):  # a measurement, not a hot path
        seg = np.r_[S10[r, :i_cut[r]], 0.0]
        first[r] = motion.count_peaks(seg[None, :], [seg.size])[0]
        after = S10[r, i_sw[r]:max(i_end1[r], i_sw[r] + 1)]
        hump[r] = after.max() / max(S10[r, i_sw[r]], 1e-12)
    u = np.linspace(0.0, 1.0, 801)
    reverse = np.zeros(len(tr), bool)
    for r in range(len(tr)):
        om = quintic_eval(P["coef"][:, r:r + 1], u * P["T1"][r])[1]
        reverse[r] = np.any(om * np.sign(om[0] if om[0] != 0 else 1.0)
                            < -1e-9 * np.abs(om).max())
    ratio = np.array([S10[r, i_sw[r]] for r in range(len(tr))]) / S10.max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        carry = P["left"] / P["omega"]
    return dict(D=D, W=W, peaks=peaks, first=first, reverse=reverse, hump=hump, ratio=ratio,
                carry=carry)


def _recorded(scale):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from corrector_from_switches import _calibration_records
    from dnapgen_submove.calibrate import segments

    _, rec = _calibration_records(P50, scale)
    fs = rec["fs"]
    D, W, hump, ratio, carry = [], [], [], [], []
    for p in rec["trials"]:
        x = np.asarray(p["grid_theta"], float)
        i_kf = int(p["i_kf"])
        (a, _, b), *_ = segments(x, fs, i_kf)[0]
        S = motion.speed(motion.lowpass(x[None, :], motion.PEAK_CUTOFF, fs), fs)[0][: x.size]
        D.append(p["D"])
        W.append(p["W"])
        hump.append(S[i_kf:b + 1].max() / max(S[i_kf], 1e-12))
        ratio.append(S[i_kf] / S.max())
        i_on = int(p["i_on"])
        v = np.gradient(x) * fs
        carry.append((float(p["target"]) + x[i_on] - x[i_kf]) / v[i_kf])
    return dict(D=np.array(D), W=np.array(W), hump=np.array(hump), ratio=np.array(ratio),
                carry=np.array(carry))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="default")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scale", type=float, default=0.0025)
    a = ap.parse_args(argv)
    t_start = time.time()
    rec = _recorded(a.scale)
    tasks = sorted({(float(d), float(w)) for d, w in zip(rec["D"], rec["W"])})
    gen = _generated(a.profile, tasks, a.trials, a.seed)
    rise = 1.0 / motion.DIP_FRAC
    print(f"profile {a.profile}, {a.trials} trials/task, seed {a.seed}; recording P50 "
          f"(scale {a.scale:g})\n")
    print("| task D,W | peaks | up to the 2nd submovement | after | first reverses | "
          f"first re-accelerates (> x{rise:.2f}), rec / gen | switch speed / peak, rec / gen | "
          "distance left / switch velocity s, rec / gen |")
    print("|---|---|---|---|---|---|---|---|")
    for d, w in tasks:
        g = (gen["D"] == d) & (gen["W"] == w)
        r = (rec["D"] == d) & (rec["W"] == w)
        print(f"| {d:g},{w:g} | {gen['peaks'][g].mean():.2f} | {gen['first'][g].mean():.2f} | "
              f"{gen['peaks'][g].mean() - gen['first'][g].mean():.2f} | "
              f"{gen['reverse'][g].mean():.2f} | {np.mean(rec['hump'][r] > rise):.2f} / "
              f"{np.mean(gen['hump'][g] > rise):.2f} | {np.median(rec['ratio'][r]):.2f} / "
              f"{np.median(gen['ratio'][g]):.2f} | {np.median(rec['carry'][r]):.2f} / "
              f"{np.median(gen['carry'][g]):.2f} |")
    print(f"\n({time.time() - t_start:.1f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()

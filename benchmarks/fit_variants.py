"""Fit variants of the shipped P50 recording with default options and compare each profile's
generated population with its own recording, per task: mean MT error, hit rate and endpoint
spread (SD of the end position along the axis).

    python benchmarks/fit_variants.py [--trials 300] [--seed 7] [--motion] [VARIANT ...]

Prints one block per variant: fit ok or the error, sigmas (the subject's; capped?), the fit's
warnings, the stalled share of the population and the per-task comparison. With
``--motion`` each block adds the motion checks of ``dnapgen.motion`` (the report's: motion
time, speed peaks, rest, MT spread, overshoot, peak speed, hits, corr(MT, motion time)),
overall (mean over tasks) and the tasks inside each band, measured the same way on the
recording and on the population, and the totals close with the tasks inside each band.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from tests import variants as V  # noqa: E402

import dnapgen  # noqa: E402
from dnapgen import motion  # noqa: E402
from dnapgen.examples import P50  # noqa: E402
from dnapgen.fit import read_recordings  # noqa: E402
from dnapgen.plugins import get_manager  # noqa: E402

SCALE = 0.0025

VARIANTS = {
    "p50": lambda d: P50,
    "interaction": lambda d: V.header_variant("interaction", d / "i.sd3"),
    "cursor_column": lambda d: V.header_variant("cursor", d / "c.sd3"),
    "mirrored": lambda d: V.mirrored(d / "m.sd3"),
    "slower_x1.4": lambda d: V.retimed(d / "s.sd3", 1.4),
    "faster_x0.7": lambda d: V.retimed(d / "f.sd3", 0.7),
    "braking_x0.6": lambda d: V.braking(d / "b6.sd3", 0.6),
    "braking_x0.4": lambda d: V.braking(d / "b4.sd3", 0.4),
    "frames_60hz": lambda d: V.cursor_log(d / "f60.csv"),
    "frames_60hz_dwell": lambda d: V.cursor_log(d / "f60d.csv", dwell=0.6, shift=5.0),
    "fast_frames_dwell": lambda d: V.cursor_log(d / "ffd.csv", dwell=0.6,
                                                src=V.retimed(d / "ff.sd3", 0.7)),
    "frames_30hz": lambda d: V.cursor_log(d / "f30.csv", rate=30.0),
    "frames_120hz_float": lambda d: V.cursor_log(d / "f120.csv", rate=120.0, integer=False),
    "frames_90hz_dwell": lambda d: V.cursor_log(d / "f90d.csv", rate=90.0, dwell=0.8,
                                                shift=3.0),
    "dropped_20pct": lambda d: V.dropped(d / "d.sd3", 0.2),
    "jitter_4ms": lambda d: V.jittered(d / "j.sd3", 4.0),
    "five_per_task": lambda d: V.first_per_task(d / "five.sd3", 5),
}


def recorded_by_task(trials, scale):
    """Per task (D, W): mean MT, hit rate, endpoint SD along the axis (scaled units) of the
    recorded ``trials``."""
    rows = {}
    for tr in trials:
        key = (round(tr.D * scale, 9), round(tr.W * scale, 9))
        end = (tr.theta[-1] - tr.target_distance) * scale
        rows.setdefault(key, []).append((tr.duration, abs(end) <= tr.W * scale / 2, end))
    return {k: np.array(v, float) for k, v in rows.items()}


def compare(tt, rec):
    """Per task of ``rec`` (:func:`recorded_by_task`): the generated trials table ``tt``
    against it."""
    out = []
    for D, W in sorted(rec):
        m = np.isclose(tt["D"], D) & np.isclose(tt["W"], W)
        g = tt[m]
        r = rec[(D, W)]
        spread_sim = float(np.std(g["theta_end"] - D))
        out.append(dict(task=(D, W), mt_err=float(g["mt"].mean() / r[:, 0].mean() - 1),
                        hit_sim=float(g["hit"].mean()), hit_rec=float(r[:, 1].mean()),
                        spread_ratio=spread_sim / float(np.std(r[:, 2])),
                        stalled=float((g["status"] == "stalled").mean())))
    return out


def print_motion(cmp, totals, label="recorded/generated"):
    """Overall values (``label``: which side is which) and the tasks inside each band of a
    ``dnapgen.motion.compare`` result; adds the per-task counts to ``totals``."""
    cells = []
    for name, _, _ in motion.CHECKS:
        o = cmp["overall"][name]
        r, g = o["recorded"], o["generated"]
        verdict = {True: "in", False: "OUT", None: "-"}[o["pass"]]
        passed = [row[name]["pass"] for row in cmp["tasks"].values()]
        judged = [p for p in passed if p is not None]
        tot = totals.setdefault(name, [0, 0])
        tot[0] += sum(judged)
        tot[1] += len(judged)
        cells.append(f"{name} {r:.3g}/{g:.3g} {verdict} ({sum(judged)}/{len(judged)})")
    print(f"   motion, {label} overall (tasks inside): " + "; ".join(cells))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("variants", nargs="*")
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--motion", action="store_true",
                    help="also the motion checks against each variant's own recording")
    a = ap.parse_args(argv)
    motion_totals = {}
    names = a.variants or list(VARIANTS)
    inside = {"MT within 15 %": 0, "hit within 5 points": 0, "spread x0.67-1.5": 0}
    cells = 0
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for name in names:
            path = VARIANTS[name](d)
            print(f"== {name}", flush=True)
            try:
                prof = dnapgen.fit_profile([path], scale=SCALE, unit="rad", name=name,
                                           progress=False)
            except dnapgen.DnapgenError as exc:
                print(f"   FIT FAILS: {exc}")
                continue
            dg = prof.diagnostics
            h = dg["handover_velocity_ratio"]
            print(f"   fit ok: {dg['trials_used']} used, {dg['trials_skipped']} skipped; "
                  f"sigma_alpha {prof.noise.sigma_alpha:.3f} (raw {dg['sigma_raw']['alpha']:.3f}) "
                  f"sigma_lambda {prof.noise.sigma_lambda:.3f} (raw {dg['sigma_raw']['lambda']:.3f}); "
                  f"hand-over rec {h['recorded_median']:.2f} sim {h['simulated_median']:.2f}; "
                  f"braking scale {dg['braking_balance']['scale']:.2f}")
            hr = dg["dnap_heldout_rms"]
            rs = hr.get("random_splits") or {}
            print(f"   DNAP held-out RMS even/odd knots {hr['knots']} mean {hr['mean']}; "
                  f"40 random splits knots {rs.get('knots')} mean {rs.get('mean')}")
            for w in dg["warnings"]:
                print(f"   warning: {w}")
            [(_, _, rec_trials, _)] = read_recordings([path], get_manager())
            rec = recorded_by_task(rec_trials, SCALE)
            pop = dnapgen.generate(prof, tasks=sorted(rec), trials=a.trials, seed=a.seed)
            rows = compare(pop.trials, rec)
            for r in rows:
                print(f"   D={r['task'][0]:.3g} W={r['task'][1]:.3g}: MT err {r['mt_err']:+.1%}  "
                      f"hit {r['hit_sim']:.1%} vs {r['hit_rec']:.1%}  spread x{r['spread_ratio']:.2f}"
                      f"  stalled {r['stalled']:.1%}")
            mt = max(abs(r["mt_err"]) for r in rows)
            hit = max(abs(r["hit_sim"] - r["hit_rec"]) for r in rows)
            sp = [r["spread_ratio"] for r in rows]
            print(f"   worst: |MT err| {mt:.1%}, |hit diff| {100 * hit:.1f} points, spread "
                  f"x{min(sp):.2f}-x{max(sp):.2f}", flush=True)
            if a.motion:
                print_motion(motion.compare(motion.recorded_summary(rec_trials, SCALE),
                                            motion.population_summary(pop.trials,
                                                                      pop.samples)),
                             motion_totals)
            cells += len(rows)
            inside["MT within 15 %"] += sum(abs(r["mt_err"]) <= 0.15 for r in rows)
            inside["hit within 5 points"] += sum(abs(r["hit_sim"] - r["hit_rec"]) <= 0.05
                                                 for r in rows)
            inside["spread x0.67-1.5"] += sum(0.67 <= r["spread_ratio"] <= 1.5 for r in rows)
    print(f"\ncells inside the limit, of {cells}: "
          + ", ".join(f"{k} {v}" for k, v in inside.items()))
    if motion_totals:
        print("motion checks, tasks inside the band: "
              + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in motion_totals.items()))


if __name__ == "__main__":
    main()

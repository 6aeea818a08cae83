"""How well the fit's per-trial detection finds the generator's own ballistic phase: the
fit's onset and k_f rules applied to generated trials, against what the engine did.

    python benchmarks/switch_detection.py [--profile default] [--trials 30] [--seed 0]

A fit can only give back the profile it was generated with when its detection, applied to
that profile's trials, finds the ballistic phase the engine ran: the onset at t = 0, k_f at
the switch (``t_ballistic``), alpha at the switch position. The script generates
``--trials`` trials per calibrated task of the profile, writes them as long-CSV cursor logs
(clean: float pixels at 500 Hz; as a frame-sampled log: integer pixels at 125 Hz, a screen
axis tilted 25 degrees), reads them back with the reader, runs the fit's preprocessing with
its default options, and prints per distance the medians (10th-90th percentiles) of

* the detected onset (s after the true one) and ``t_b`` detected less the engine's;
* alpha detected over the engine's;
* the hand-over ratio (speed at k_f over alpha / t_b) detected, and the engine's;
* the share of trials whose k_f is found more than 50 ms after the switch.

Beside it, from the engine's own samples: the acceleration at the switch over the trial's
peak, and the share of trials whose acceleration falls below zero again within 50 ms after
the switch (the first corrective submovement starts by braking: the speed has no minimum at
the switch, so a filtered record shows no k_f there).

Last, the ballistic time course, medians over trials: the share of t_b spent reaching zeta
0.1 and the time of peak speed over t_b, for the recording (``--recording``, ``--scale``;
default the shipped P50), the engine (its own switch) and each log (as the fit detects
it): a comparison with a recording is like for like only on the detected side.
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
import dnapgen  # noqa: E402
from benchmarks.fit_synthetic import PX, cursor_log  # noqa: E402
from dnapgen.components import make_plant  # noqa: E402
from dnapgen.examples import P50  # noqa: E402
from dnapgen.fit.pipeline import DEFAULTS  # noqa: E402
from dnapgen.fit.recordings import read_recordings  # noqa: E402
from dnapgen.method.signal import preprocess  # noqa: E402
from dnapgen.plugins import get_manager  # noqa: E402

LOGS = {"float px, 500 Hz": (500.0, False), "integer px, 125 Hz": (125.0, True)}
BRAKE_WINDOW = 0.05  # s after the switch


def time_course(zeta, t_frac, v):
    """(share of t_b to zeta 0.1, time of peak speed / t_b) of one ballistic phase sampled at
    ``zeta`` (theta / alpha), ``t_frac`` (t / t_b) with speeds ``v``."""
    return t_frac[int(np.argmax(zeta >= 0.1))], t_frac[int(np.argmax(v))]


def detected_rows(trials, plant, scale):
    """Per trial the fit keeps: (index, t_on, t_b, alpha, hand-over ratio, share of t_b to
    zeta 0.1, time of peak speed / t_b), as the fit's preprocessing finds them."""
    rows = []
    for tr in trials:
        try:
            q = preprocess(tr, plant, scale=scale, **DEFAULTS)
        except dnapgen.DnapgenError:
            continue  # skipped by the fit as well
        i_on, i_kf = int(q["i_on"]), int(q["i_kf"])
        x = q["grid_theta"][i_on:i_kf + 1]
        course = time_course((x - x[0]) / (x[-1] - x[0]), np.arange(x.size) / (x.size - 1),
                             np.gradient(x))
        rows.append((tr.index, q["t_on"], q["t_b"], q["alpha"],
                     q["v_b"] / (q["alpha"] / q["t_b"])) + course)
    return np.array(rows)


def detected(pop, rate, integer, plant, manager, tmp):
    """:func:`detected_rows` of the cursor log of ``pop``."""
    path = cursor_log(pop, Path(tmp) / f"log_{int(rate)}_{int(integer)}.csv", integer)
    [(_, _, trials, _)] = read_recordings([path], manager)
    return detected_rows(trials, plant, PX)


def engine_switch(pop):
    """Per trial (trials order): acceleration at the switch over the trial's peak |accel|,
    whether it is negative again within ``BRAKE_WINDOW`` after it, and the engine's
    hand-over ratio."""
    s, tr = pop.samples, pop.trials
    ids = tr.trial.to_numpy()
    order = np.argsort(ids)
    trial = order[np.searchsorted(ids, s.trial.to_numpy(), sorter=order)]  # row in ``tr``
    t, a, w = s.t.to_numpy(), s.accel.to_numpy(), s.omega.to_numpy()
    starts = np.r_[0, np.flatnonzero(np.diff(trial)) + 1]
    peak = np.maximum.reduceat(np.abs(a), starts)
    tb = tr.t_ballistic.to_numpy()
    rel = t - tb[trial]
    # the first sample at or after the switch: the trial's start plus its samples before it
    isw = starts + np.bincount(trial, weights=rel < 0, minlength=tb.size).astype(np.int64)
    after = (rel > 0) & (rel <= BRAKE_WINDOW) & (a < 0)
    brakes = np.bincount(trial, weights=after, minlength=tb.size) > 0
    return a[isw] / peak, brakes, w[isw] / (tr.alpha.to_numpy() / tb)


def engine_course(pop):
    """Per trial, :func:`time_course` of the engine's ballistic phase (its own switch)."""
    s, tr = pop.samples, pop.trials.set_index("trial")
    b = s[s.phase == "ballistic"]
    out = []
    for j, g in b.groupby("trial"):  # a benchmark's few hundred trials, not a hot path
        out.append(time_course(g.theta.to_numpy() / tr.alpha[j],
                               g.t.to_numpy() / tr.t_ballistic[j], g.omega.to_numpy()))
    return np.array(out)


def _q(x):
    return f"{np.median(x):+.3f} ({np.percentile(x, 10):+.3f}..{np.percentile(x, 90):+.3f})"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="default")
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--recording", default=str(P50))
    ap.add_argument("--scale", type=float, default=0.0025)
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore", UserWarning)
    t0 = time.time()
    prof = dnapgen.load_profile(a.profile)
    tasks = [tuple(x) for x in prof.tasks["calibrated"]]
    manager = get_manager()
    plant = make_plant(manager, prof.plant["name"], prof.plant["params"])
    ref = dnapgen.generate(prof, tasks=tasks, trials=a.trials, seed=a.seed, rate=500.0)
    tr = ref.trials
    acc, brakes, h_eng = engine_switch(ref)
    D = tr.D.to_numpy()
    print(f"profile {a.profile!r}: {len(tr)} trials, {len(tasks)} tasks")
    print("\nengine, per D: accel at switch / peak; share braking again within "
          f"{BRAKE_WINDOW * 1e3:.0f} ms; hand-over ratio")
    for d in np.unique(D):
        m = D == d
        print(f"  D {d:g}: {_q(acc[m])}; {brakes[m].mean():.2f}; {_q(h_eng[m])}")
    course = {"engine (its switch)": engine_course(ref)}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (rate, integer) in LOGS.items():
            pop = ref if rate == 500.0 else dnapgen.generate(
                prof, tasks=tasks, trials=a.trials, seed=a.seed, rate=rate)
            r = detected(pop, rate, integer, plant, manager, tmp)
            j = r[:, 0].astype(int)
            truth = pop.trials.set_index("trial").loc[j]
            print(f"\n{name}: {len(r)} of {len(pop.trials)} trials detected; per D: "
                  "onset shift s; t_b detected - engine s; alpha detected / engine; "
                  "hand-over detected; share of k_f over 50 ms late")
            late = r[:, 2] - truth.t_ballistic.to_numpy() > BRAKE_WINDOW
            for d in np.unique(truth.D):
                m = truth.D.to_numpy() == d
                print(f"  D {d:g}: {_q(r[m, 1])}; {_q(r[m, 2] - truth.t_ballistic[m])}; "
                      f"{_q(r[m, 3] / truth.alpha[m])}; {_q(r[m, 4])}; "
                      f"{np.mean(late[m]):.2f}")
            course[f"{name} (detected)"] = r[:, 5:7]
    [(_, _, rec, _)] = read_recordings([a.recording], manager)
    course = {f"recording {Path(a.recording).name} (detected)":
              detected_rows(rec, plant, a.scale)[:, 5:7], **course}
    print("\nballistic time course, medians: share of t_b to zeta 0.1; time of peak speed / t_b")
    for name, c in course.items():
        print(f"  {name}: {np.median(c[:, 0]):.3f}; {np.median(c[:, 1]):.3f}")
    print(f"\n{time.time() - t0:.1f} s")


if __name__ == "__main__":
    sys.exit(main())

"""Validation in 2-D: generated pointing movements beside a 2-D recording.

Every figure is computed by the same function for recorded and generated trials, each trial
in the frame of the line from its start to its target centre (``along``, ``perp``; D the
length of that line):

- perpendicular deviation profile: mean and SD over trials of perp / D at normalized time
  t / MT (51 points), and the RMS difference of the two mean profiles;
- maximum deviation max |perp| / D per trial: median and IQR (25th-75th percentile);
- endpoint ellipse: per task (A, W) the SD of the endpoint along the axis (along_end - D)
  and across it (perp_end), summarised as the RMS over tasks of SD / W; their ratio;
- effective width (ISO 9241-9): per task We = 4.133 SD(along_end - D), De = mean along_end,
  IDe = log2(De / We + 1); effective throughput = mean over tasks of IDe / mean MT (bit/s).

``compare`` gives generated / recorded for each, with the tolerances the 2-D checks hold them
to (:data:`TOLERANCES`). MT: the generator's movement time; for recordings the trial
duration (GoFitts: selection to selection), the quantity the profile's timing is fitted on.
"""

from __future__ import annotations

import numpy as np

from ..lateral import recorded_frame
from ..pointing import Task2D, generate_2d

TOLERANCES = {
    "ratio": [0.67, 1.5],
    "throughput_rel": 0.15,
    "why": "the 2-D acceptance bands: a generated population beside the recorded subject: "
           "median and IQR of max deviation / D and the endpoint SDs within x0.67-1.5, "
           "effective throughput within 15 %",
}
NT = 51
EFFECTIVE_WIDTH_FACTOR = 4.133  # sqrt(2 pi e): the 96 % width of a normal distribution


def _profile(t, perp, D):
    s = (t - t[0]) / max(t[-1] - t[0], 1e-12)
    return np.interp(np.linspace(0, 1, NT), s, perp / D)


def per_trial(traces) -> dict:
    """Per-trial arrays from an iterable of dicts with t (s), along, perp, D, A (task
    amplitude, the grouping key with W), W, mt (optional; else t[-1] - t[0])."""
    rows = list(traces)
    out = {k: np.array([r[k] for r in rows], float) for k in ("D", "A", "W")}
    out["mt"] = np.array([r.get("mt", r["t"][-1] - r["t"][0]) for r in rows], float)
    out["max_dev"] = np.array([np.max(np.abs(r["perp"])) / r["D"] for r in rows])
    out["along_err"] = np.array([r["along"][-1] - r["D"] for r in rows])
    out["along_end"] = np.array([r["along"][-1] for r in rows])
    out["across"] = np.array([r["perp"][-1] for r in rows])
    out["profile"] = np.array([_profile(np.asarray(r["t"]), np.asarray(r["perp"]), r["D"])
                               for r in rows])
    return out


def recorded_traces(trials, scale: float = 1.0) -> list:
    """Dicts for :func:`per_trial` and :func:`against_recording` from recorded trials that
    carry a perpendicular trace (readers' ``perp``/``target_perp``), each in its own task
    frame: start (0, 0), target (T, c) (recording unit x ``scale``); A = the task's D."""
    out = []
    for tr in trials:
        got = recorded_frame(tr, scale)
        if got is None or not np.all(np.isfinite(tr.t)):
            continue
        along, perp, D, target = got
        out.append(dict(t=np.asarray(tr.t, float), along=along, perp=perp, D=D,
                        A=float(tr.D) * scale, W=float(tr.W) * scale, start=(0.0, 0.0),
                        target=target))
    return out


def population_traces(pop, amplitude=None):
    """Dicts for :func:`per_trial` from a 2-D population (``amplitude`` per task index: the
    grouping key; default the task's D in the output unit)."""
    tr, sa = pop.trials, pop.samples
    trial = sa["trial"].to_numpy()
    starts = np.searchsorted(trial, tr["trial"].to_numpy())
    ends = np.append(starts[1:], trial.size)
    t, al, pe = (sa[c].to_numpy() for c in ("t", "along", "perp"))
    k = 1.0 / pop.manifest["scale"]
    for i, (a, b) in enumerate(zip(starts, ends)):
        D = tr["D"].iat[i] * k
        task = int(tr["task"].iat[i])
        yield dict(t=t[a:b], along=al[a:b], perp=pe[a:b], D=D, W=tr["width"].iat[i],
                   A=D if amplitude is None else amplitude[task], mt=tr["mt"].iat[i])


def summary(m: dict) -> dict:
    groups = {}
    for i, key in enumerate(zip(np.round(m["A"], 9), np.round(m["W"], 9))):
        groups.setdefault(key, []).append(i)
    sd_al, sd_ac, tp, we = [], [], [], []
    for (A, W), idx in sorted(groups.items()):
        idx = np.array(idx)
        if idx.size < 3:
            continue
        sa = np.std(m["along_err"][idx], ddof=1)
        sc = np.std(m["across"][idx], ddof=1)
        sd_al.append(sa / W)
        sd_ac.append(sc / W)
        We = EFFECTIVE_WIDTH_FACTOR * sa
        De = np.mean(m["along_end"][idx])
        we.append(We / W)
        tp.append(np.log2(De / We + 1) / np.mean(m["mt"][idx]))
    q25, q50, q75 = np.percentile(m["max_dev"], [25, 50, 75])
    al, ac = float(np.sqrt(np.mean(np.square(sd_al)))), float(np.sqrt(np.mean(np.square(sd_ac))))
    return {
        "n_trials": int(m["D"].size),
        "max_dev_over_D": {"median": float(q50), "q25": float(q25), "q75": float(q75),
                           "iqr": float(q75 - q25)},
        "endpoint_sd_along_per_W": al,
        "endpoint_sd_across_per_W": ac,
        "endpoint_along_across_ratio": al / ac if ac > 0 else float("nan"),
        "effective_width_per_W_mean": float(np.mean(we)),
        "effective_throughput": float(np.mean(tp)),
        "perp_profile_mean": np.mean(m["profile"], axis=0).tolist(),
        "perp_profile_sd": np.std(m["profile"], axis=0, ddof=1).tolist(),
    }


def compare(gen: dict, rec: dict, tol=TOLERANCES) -> dict:
    """Generated / recorded figures and whether each holds."""
    lo, hi = tol["ratio"]
    pairs = {
        "max_dev_median": (gen["max_dev_over_D"]["median"], rec["max_dev_over_D"]["median"]),
        "max_dev_iqr": (gen["max_dev_over_D"]["iqr"], rec["max_dev_over_D"]["iqr"]),
        "endpoint_sd_across": (gen["endpoint_sd_across_per_W"], rec["endpoint_sd_across_per_W"]),
        "along_across_ratio": (gen["endpoint_along_across_ratio"],
                               rec["endpoint_along_across_ratio"]),
    }
    out = {}
    for k, (g, r) in pairs.items():
        ratio = g / r if r > 0 else float("nan")
        out[k] = {"generated": g, "recorded": r, "ratio": ratio, "pass": bool(lo <= ratio <= hi)}
    g, r = gen["effective_throughput"], rec["effective_throughput"]
    out["effective_throughput"] = {"generated": g, "recorded": r, "rel_error": g / r - 1,
                                   "pass": bool(abs(g / r - 1) <= tol["throughput_rel"])}
    pm, rm = np.array(gen["perp_profile_mean"]), np.array(rec["perp_profile_mean"])
    out["perp_profile_rms_diff_over_D"] = float(np.sqrt(np.mean((pm - rm) ** 2)))
    out["pass"] = all(v["pass"] for v in out.values() if isinstance(v, dict))
    return out


def against_recording(traces, profile="default", trials_per_trial=20, seed=0, scale=None,
                      rate=500.0) -> dict:
    """Generate ``trials_per_trial`` movements on the geometry of every recorded trial
    (its own start point, target and width: the recorded design, whatever it is) and
    compare. ``traces`` as :func:`recorded_traces` returns them, in the output unit (the
    unit ``scale`` converts to the profile's)."""
    traces = list(traces)
    tasks = [Task2D(r["start"], r["target"], r["W"]) for r in traces]
    amp = np.array([r["A"] for r in traces])
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # start offsets stretch D slightly past the range
        pop = generate_2d(profile, tasks, trials=trials_per_trial, seed=seed, rate=rate,
                          scale=scale)
    gen = summary(per_trial(population_traces(pop, amp)))
    rec = summary(per_trial(traces))
    return {"generated": gen, "recorded": rec, "comparison": compare(gen, rec)}


def markdown(result: dict) -> str:
    """A report section: the 2-D figures beside the recording."""
    c = result["comparison"]
    lines = ["## 2-D pointing", "",
             "| figure | generated | recorded | gen/rec | holds |", "|---|---|---|---|---|"]
    for k in ("max_dev_median", "max_dev_iqr", "endpoint_sd_across", "along_across_ratio"):
        v = c[k]
        lines.append(f"| {k} | {v['generated']:.4g} | {v['recorded']:.4g} | {v['ratio']:.3f} "
                     f"| {'yes' if v['pass'] else 'NO'} |")
    v = c["effective_throughput"]
    lines.append(f"| effective throughput (bit/s) | {v['generated']:.3f} | {v['recorded']:.3f} "
                 f"| {v['rel_error']:+.1%} | {'yes' if v['pass'] else 'NO'} |")
    g, r = result["generated"], result["recorded"]
    lines.append(f"| endpoint SD along / W | {g['endpoint_sd_along_per_W']:.4g} | "
                 f"{r['endpoint_sd_along_per_W']:.4g} | | |")
    lines.append(f"| effective width / W | {g['effective_width_per_W_mean']:.4g} | "
                 f"{r['effective_width_per_W_mean']:.4g} | | |")
    lines.append("")
    lines.append(f"Mean perpendicular profiles over normalized time differ by an RMS of "
                 f"{c['perp_profile_rms_diff_over_D']:.4f} D. Tolerances: {TOLERANCES['why']}.")
    return "\n".join(lines) + "\n"


def report_section(profile, files, scale: float, seed: int = 0) -> dict | None:
    """The 2-D section of ``dnapgen report``: None unless the profile has a perpendicular
    channel and the recordings (``read_recordings`` output) carry perpendicular traces."""
    if profile is None or profile.lateral is None or not files:
        return None
    traces = recorded_traces([tr for f in files for tr in f[2]], scale)
    if len(traces) < 8:
        return None
    return against_recording(traces, profile, seed=seed, scale=1.0)

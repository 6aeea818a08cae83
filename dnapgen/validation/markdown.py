"""``report.md``: key figures, thresholds, verdicts and the sampling note, as text."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import __version__
from .thresholds import CHARACTERISTICS, RATE, THRESHOLDS



def _fmt(x, nd=3):
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        return "–"
    if x != 0 and (abs(x) < 1e-2 or abs(x) >= 1e4):
        return f"{x:.2e}"
    return f"{x:.{nd}g}"


def _fmt3(x):
    return "–" if x is None else f"{x:.3f}"


def key_figures(name, m):
    """One line of the figures that decide characteristic ``name``."""
    if m is None:
        return "–"
    o = m.get("overall", m)
    if name == "C1":
        return (f"max jump {_fmt(o['max_jump_rel']['max'])} of peak (median "
                f"{_fmt(o['max_jump_rel']['median'])}); sine r median {_fmt(o['sine_r'].get('median'))}; "
                f"accel/decel {_fmt(o['accel_decel_ratio'].get('median'))}")
    if name == "C2":
        return (f"identical pairs {o['identical_pairs']}; min distance "
                f"{_fmt(o['min_distance_rel_D'])} D")
    if name == "C3":
        per = [e for e in m["per_task"] if e["required"]]
        locs = [e["peak_location_rel_mt"] for e in per if e["peak_location_rel_mt"] is not None]
        return (f"peak/endpoint min {_fmt(o['min_peak_endpoint_ratio_ID_ge_3'])} (ID ≥ 3, "
                f"{o['tasks_assessed']} tasks); peak at {_fmt(min(locs) if locs else None, 2)}–"
                f"{_fmt(max(locs) if locs else None, 2)} MT")
    if name == "C4":
        return (f"single-peaked {_fmt(o['single_peak_share'])}; skewness "
                f"{_fmt(o['skewness'].get('median'))}; time-to-peak {_fmt(o['time_to_peak_rel'].get('median'))} t_b")
    if name == "C5":
        return (f"MT = {_fmt(o['a'])} s + {_fmt(o['b'])} s/bit·ID, r² {_fmt(o['r2'])}; "
                f"TP {_fmt(o['throughput_bits_per_s'])} bit/s; equal-ID spread "
                f"{_fmt(o['equal_ID_spread_max'])}")
    if name == "C6":
        return f"CV {_fmt(o['cv_min'])}–{_fmt(o['cv_max'])}"
    if name == "energy":
        if not m.get("applicable"):
            return "n/a"
        return f"max residual {_fmt(m['max_rel_residual'])} of energy added"
    if name == "handover":
        iqr = m.get("iqr") or [None, None]
        return (f"median {_fmt(m['ratio'].get('median'))} (IQR {_fmt(iqr[0])}–{_fmt(iqr[1])}); "
                f"stalled {_fmt(m['stalled_share'])}")
    return ""


def threshold_text(name, ref_iqr=None, c1=None):
    T = THRESHOLDS
    if name == "C1":
        t = c1 or T["C1"]
        src = (" (recorded max)" if t.get("max_jump_rel_source") in
               ("recordings", "profile fit diagnostics") else "")
        return (f"max jump ≤ {_fmt(t['max_jump_rel'])}{src}; sine r ≥ {t['sine_r_median']}; "
                f"ratio in {t['accel_decel_ratio_median']}")
    if name == "C2":
        return "no identical pair; min distance > 0"
    if name == "C3":
        t = T["C3"]
        return (f"peak/endpoint ≥ {t['peak_endpoint_ratio_min']:g} and peak in "
                f"{t['peak_location']} MT, tasks ID ≥ {t['applies_to_ID_ge']:g}")
    if name == "C4":
        t = T["C4"]
        return (f"share ≥ {t['single_peak_share_min']}; \\|skew\\| ≤ {t['skewness_median_abs_max']:g}; "
                f"time-to-peak in {t['time_to_peak_median']}")
    if name == "C5":
        t = T["C5"]
        return f"r² ≥ {t['r2_min']}; b ≥ {t['slope_min']} s/bit; spread ≤ {t['equal_ID_spread_max']}"
    if name == "C6":
        return f"CV in {T['C6']['cv_range']} per task"
    if name == "energy":
        return f"≤ {T['energy']['max_rel_residual']:g}"
    return ((f"median in {_fmt(ref_iqr[0])}–{_fmt(ref_iqr[1])}; " if ref_iqr else "")
            + f"stalled < {T['handover']['stalled_share_max']}")


def _verdict(v):
    return "–" if v is None else ("**pass**" if v else "**FAIL**")


def verdict_lines(result) -> list[str]:
    """One verdict per side: the simulated population, and the recorded humans held to
    the same thresholds (they can fail a characteristic the population passes: the
    thresholds describe the idealised characteristic)."""
    out = []
    pop, rec = result.get("population"), result.get("recorded")
    if pop is not None:
        failed = [k for k, v in pop.items() if v.get("pass") is False]
        out.append("Verdict: every characteristic passes (the simulated population)." if not failed
                   else f"Verdict: fails {', '.join(failed)} (the simulated population).")
    if rec is not None:
        failed = [k for k, v in rec.items() if v.get("pass") is False]
        out.append("Recorded humans: every characteristic passes under the same thresholds."
                   if not failed else
                   f"Recorded humans: fail {', '.join(failed)} under the same thresholds.")
    return out


def sampling_note(rec_info) -> str | None:
    """What the recordings' own sampling does to their metrics, from the data: the
    sentence is written only when they are sampled slower than 250 Hz or irregularly."""
    smp = (rec_info or {}).get("sampling")
    if not smp:
        return None
    med, p10, p90 = smp["median_interval_ms"], smp["interval_p10_ms"], smp["interval_p90_ms"]
    irregular = p90 > 1.5 * p10
    if med <= 4.0 and not irregular:
        return None
    how = (f"sampled {'irregularly ' if irregular else ''}every {med:.1f} ms (median; "
           f"10-90 % of the intervals {p10:.1f}-{p90:.1f} ms)")
    step = smp.get("smallest_step")
    res = (f", in displacement steps of about {step:.3g} {rec_info['unit']}"
           if step is not None else "")
    return (f"The recorded traces are {how}{res}: after the {rec_info['cutoff_hz']:g} Hz low-pass "
            "filter their acceleration keeps a jitter from that sampling, which lowers the "
            "sine correlation (C1) and the single-peaked share (C4) of the real trials; the "
            "thresholds describe the idealised characteristic of the method note.")


def recording_sampling(files, scale) -> dict | None:
    """Median and 10/90 % sampling interval (ms) of the raw recorded samples (repeated
    timestamps left out) and the median smallest non-zero displacement step."""
    dts, steps = [], []
    for _path, _reader, trials, _ in files:
        for tr in trials:
            t = np.asarray(tr.t, float)
            d = np.diff(t)
            d = d[d > 0]
            if d.size:
                dts.append(d)
            dth = np.abs(np.diff(np.asarray(tr.theta, float))) * scale
            dth = dth[dth > 0]
            if dth.size:
                steps.append(dth.min())
    if not dts:
        return None
    d = np.concatenate(dts) * 1e3
    return {"median_interval_ms": float(np.median(d)),
            "interval_p10_ms": float(np.percentile(d, 10)),
            "interval_p90_ms": float(np.percentile(d, 90)),
            "smallest_step": float(np.median(steps)) if steps else None}


def write_markdown(path, result, figures):
    pop, rec = result.get("population"), result.get("recorded")
    lines = ["# dnapgen validation report", ""]
    if result.get("run"):
        lines.append(f"Population: {result['run']}.  ")
    if result.get("recordings"):
        r = result["recordings"]
        lines.append(f"Recorded: {', '.join(r['files'])}: {r['trials_used']} trials "
                     f"({r['trials_skipped']} skipped), displacement × {r['scale']:g} → {r['unit']}.  ")
    lines.append(f"dnapgen {__version__}; metrics on a {RATE:g} Hz grid from movement onset; "
                 "all numbers in `metrics.json`.")
    lines.append("")
    for line in verdict_lines(result):
        lines += [f"**{line}**", ""]
    ref = (pop or {}).get("handover", {}).get("reference_iqr")
    c1t = ((pop or rec or {}).get("C1") or {}).get("threshold")
    head = "| | characteristic | threshold |"
    sep = "|---|---|---|"
    if pop is not None:
        head += " population | pass |"
        sep += "---|---|"
    if rec is not None:
        head += " recorded | pass |"
        sep += "---|---|"
    lines += [head, sep]
    for k in CHARACTERISTICS:
        row = f"| {k} | {CHARACTERISTICS[k]} | {threshold_text(k, ref, c1t)} |"
        if pop is not None:
            row += f" {key_figures(k, pop[k])} | {_verdict(pop[k].get('pass'))} |"
        if rec is not None:
            row += f" {key_figures(k, rec[k])} | {_verdict(rec[k].get('pass'))} |"
        lines.append(row)
    lines.append("")
    cmp_ = result.get("comparison")
    if cmp_ and cmp_["per_task"]:
        lines += ["| task | ID | mean MT sim / rec (s) | KS D (p) | mean \\|Δθ\\| 0-200 ms / D, "
                  "population mean (nominal) | var. peak time sim / rec (s) |",
                  "|---|---|---|---|---|---|"]
        for e in cmp_["per_task"]:
            lines.append(f"| {e['task']} | {e['ID']:.2f} | {e['mt_mean_sim']:.3f} / {e['mt_mean_rec']:.3f} "
                         f"| {e['mt_ks_statistic']:.2f} ({e['mt_ks_pvalue']:.2f}) "
                         f"| {e['mean_abs_displacement_error_200ms_rel_D']:.3f} "
                         f"({_fmt3(e['nominal_mean_abs_displacement_error_200ms_rel_D'])}) "
                         f"| {e['variance_peak_time_sim']:.2f} / {e['variance_peak_time_rec']:.2f} |")
        p = cmp_["mt_ks_pooled"]
        lines += ["", f"MT distributions, two-sample Kolmogorov-Smirnov, all tasks pooled (MT over "
                      f"the task's recorded mean): D = {p['statistic']:.3f}, p = {p['pvalue']:.3g}.", ""]
    note = sampling_note(result.get("recordings")) if rec is not None else None
    if note:
        lines += [note, ""]
    for name, title in figures:
        lines.append(f"![{title}]({name})")
    lines.append("")
    Path(path).write_text("\n".join(lines))

def _motion_markdown(res):
    from .. import motion

    if not res:
        return ""
    if "comparison" in res:
        return motion.markdown(res["comparison"])
    which = "generated" if "generated" in res else "recorded"
    o = res[which]["overall"]
    keys = ("motion_time", "latency", "rest_after", "peaks", "single_peaked", "overshoot",
            "corr_mt_motion", "mt_cv")
    return ("## Motion (independent method, dnapgen.motion), " + which + "\n\n| "
            + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n| "
            + " | ".join(f"{o[k]:.3g}" for k in keys) + " |\n")

"""The characteristics of a TraceSet (C1 to C6, energy balance, hand-over), each a vectorised
function judged against its threshold, and the comparison of a population with recordings."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
from scipy import stats

from .thresholds import RATE, THRESHOLDS
from .traces import TraceSet, task_index, task_label



def _stat(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return {"n": 0}
    return {"n": int(x.size), "median": float(np.median(x)), "mean": float(np.mean(x)),
            "p5": float(np.percentile(x, 5)), "p95": float(np.percentile(x, 95)),
            "min": float(np.min(x)), "max": float(np.max(x))}


def _f(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _ballistic_mask(ts: TraceSet):
    """Samples of the ballistic phase ``[0, t_b]`` (for recorded trials: onset to k_f)."""
    t = ts.t
    return (t[None, :] <= np.nan_to_num(ts.t_b, nan=-1.0)[:, None] + 1e-12) & \
        (np.arange(t.size)[None, :] < ts.n_valid[:, None])


BLOCK = 1024  # trials per block of the per-trial metrics (bounds temporary memory)


def _blocked(fn):
    """Apply a per-trial metric ``fn(ts)`` block by block and concatenate its arrays."""
    def wrapper(ts, *args, **kw):
        if ts.n <= BLOCK:
            return fn(ts, *args, **kw)
        parts = [fn(ts.select(np.isin(np.arange(ts.n), np.arange(a, min(a + BLOCK, ts.n)))),
                    *args, **kw) for a in range(0, ts.n, BLOCK)]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    wrapper.__doc__ = fn.__doc__
    wrapper.__name__ = fn.__name__
    return wrapper


@_blocked
def c1_per_trial(ts: TraceSet) -> dict:
    """Per trial: largest acceleration jump / peak, sine correlation over the ballistic
    phase, acceleration / deceleration period ratio."""
    a = ts.accel
    jump = np.nanmax(np.abs(np.diff(a, axis=1)), axis=1, initial=0.0, where=np.isfinite(np.diff(a, axis=1)))
    peak = np.nanmax(np.abs(np.nan_to_num(a)), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        jump_rel = np.where(peak > 0, jump / peak, np.nan)
    mb = _ballistic_mask(ts)
    t = ts.t[None, :]
    t_p = ts.t_b
    tb = np.where(t_p > 0, t_p, np.nan)[:, None]
    ph = 2 * np.pi * t / tb
    B = np.stack([np.sin(ph), np.cos(ph), np.ones_like(ph)], axis=-1)  # n, m, 3
    B = np.where(mb[..., None], np.nan_to_num(B), 0.0)
    y = np.where(mb, np.nan_to_num(a), 0.0)
    G = np.einsum("nmi,nmj->nij", B, B)
    r = np.einsum("nmi,nm->ni", B, y)
    ok = np.abs(np.linalg.det(G)) > 1e-12
    G[~ok] = np.eye(3)
    coef = np.linalg.solve(G, r[..., None])[..., 0]
    fit = np.einsum("nmi,ni->nm", B, coef)
    cnt = mb.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ym = y.sum(axis=1) / cnt
        fm = np.where(mb, fit, 0).sum(axis=1) / cnt
        dy = np.where(mb, y - ym[:, None], 0)
        df = np.where(mb, fit - fm[:, None], 0)
        sine_r = (dy * df).sum(axis=1) / np.sqrt((dy ** 2).sum(axis=1) * (df ** 2).sum(axis=1))
    sine_r = np.where(ok & (cnt >= 5), sine_r, np.nan)
    vb = np.where(mb, np.nan_to_num(ts.omega, nan=-np.inf), -np.inf)
    ipv = np.argmax(vb, axis=1)
    t_pv = ipv / RATE
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(t_p - t_pv > 0, t_pv / (t_p - t_pv), np.nan)
    return {"max_jump_rel": jump_rel, "sine_r": sine_r, "accel_decel_ratio": ratio}


@_blocked
def c4_per_trial(ts: TraceSet, tol=0.05) -> dict:
    """Per trial over the ballistic phase: single-peaked (``tol`` of peak), skewness of v(t),
    time-to-peak / t_b, peak velocity."""
    mb = _ballistic_mask(ts)
    v = np.where(mb, np.nan_to_num(ts.omega), np.nan)
    vneg = np.where(mb, np.nan_to_num(ts.omega), -np.inf)
    ipv = np.argmax(vneg, axis=1)
    vpk = vneg[np.arange(ts.n), ipv]
    cols = np.arange(v.shape[1])[None, :]
    before = mb & (cols <= ipv[:, None])
    after = mb & (cols >= ipv[:, None])
    # rising part: largest drop below the running maximum; falling part: largest rise above
    # the running minimum (both relative to the peak)
    vb = np.where(before, v, -np.inf)
    va = np.where(after, v, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        drop = np.where(before, np.maximum.accumulate(vb, axis=1) - vb, 0.0).max(axis=1)
        rise = np.where(after, va - np.minimum.accumulate(va, axis=1), 0.0).max(axis=1)
        single = (np.maximum(drop, rise) <= tol * vpk) & (vpk > 0)
        w = np.where(mb, np.clip(np.nan_to_num(v), 0, None), 0.0)
        tt = np.broadcast_to(np.arange(v.shape[1]) / RATE, v.shape)
        s0 = w.sum(axis=1)
        mu = (w * tt).sum(axis=1) / s0
        var = (w * (tt - mu[:, None]) ** 2).sum(axis=1) / s0
        skew = (w * (tt - mu[:, None]) ** 3).sum(axis=1) / s0 / var ** 1.5
        ttp = np.where(ts.t_b > 0, (ipv / RATE) / ts.t_b, np.nan)
    return {"single_peaked": single, "skewness": skew, "time_to_peak_rel": ttp,
            "peak_velocity": vpk}


def _task_entries(ts, fn):
    out = []
    for k, (D, W) in enumerate(ts.tasks):
        sel = ts.task == k
        if not sel.any():
            continue
        e = {"task": task_label(D, W), "D": D, "W": W, "ID": float(np.log2(2 * D / W)),
             "n": int(sel.sum())}
        e.update(fn(sel, k))
        out.append(e)
    return out


def metric_c1(ts, th=THRESHOLDS["C1"], jump_reference=None, jump_source=None):
    """``jump_reference``: the largest acceleration jump of recorded trials (relative to
    peak); when given it replaces the fixed ``max_jump_rel`` bound ("no jump larger than the
    recorded trials show")."""
    p = c1_per_trial(ts)
    th = dict(th)
    if jump_reference is not None and np.isfinite(jump_reference):
        th["max_jump_rel"] = float(jump_reference)
        th["max_jump_rel_source"] = jump_source or "recordings"
    else:
        th["max_jump_rel_source"] = "fixed (recorded 15-25 % of peak on the shipped recording)"

    def judge(sel, _k=None):
        j, r, q = p["max_jump_rel"][sel], p["sine_r"][sel], p["accel_decel_ratio"][sel]
        mj = np.nanmax(j) if np.isfinite(j).any() else np.nan
        rm = np.nanmedian(r) if np.isfinite(r).any() else np.nan
        qm = np.nanmedian(q) if np.isfinite(q).any() else np.nan
        ok = (mj <= th["max_jump_rel"]) and (rm >= th["sine_r_median"]) and \
            (th["accel_decel_ratio_median"][0] <= qm <= th["accel_decel_ratio_median"][1])
        return {"max_jump_rel": _stat(j), "sine_r": _stat(r), "accel_decel_ratio": _stat(q),
                "pass": bool(ok)}

    overall = judge(np.ones(ts.n, bool))
    return {"overall": overall, "per_task": _task_entries(ts, judge), "pass": overall["pass"],
            "threshold": th}


def pairwise_min_distance(X):
    """Smallest pairwise RMS distance between rows of X (n, m) and the count of exactly
    identical pairs. Gram-matrix search, the closest pair recomputed exactly."""
    n = X.shape[0]
    if n < 2:
        return np.nan, 0, (0, 0)
    _, inv, counts = np.unique(X, axis=0, return_inverse=True, return_counts=True)
    identical = int(np.sum(counts * (counts - 1) // 2))
    sq = np.einsum("ij,ij->i", X, X)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (X @ X.T)
    d2[np.diag_indices(n)] = np.inf
    i, j = np.unravel_index(np.argmin(d2), d2.shape)
    dmin = float(np.sqrt(np.mean((X[i] - X[j]) ** 2)))
    if identical:
        dmin = 0.0
    return dmin, identical, (int(i), int(j))


def metric_c2(ts, th=THRESHOLDS["C2"]):
    H = np.nan_to_num(ts.held(ts.theta))

    def judge(sel, k):
        d, ident, _ = pairwise_min_distance(H[sel])
        D = ts.tasks[k][0]
        ok = ident == th["identical_pairs"] and (np.isnan(d) or d / D > th["min_distance_rel_gt"])
        return {"min_distance": _f(d), "min_distance_rel_D": _f(d / D), "identical_pairs": ident,
                "pass": bool(ok)}

    per = _task_entries(ts, judge)
    return {"overall": {"identical_pairs": int(sum(e["identical_pairs"] for e in per)),
                        "min_distance_rel_D": _f(min((e["min_distance_rel_D"] if e["min_distance_rel_D"] is not None else np.inf) for e in per)),
                        "pass": all(e["pass"] for e in per)},
            "per_task": per, "pass": all(e["pass"] for e in per)}


def variance_curve(ts, sel):
    """Variance over the trials ``sel`` of the position (theta + offset) at each time."""
    m = int(ts.n_valid[sel].max())
    H = ts.held(ts.theta)[sel][:, :m] + ts.offset[sel][:, None]
    return np.var(H, axis=0)


def metric_c3(ts, th=THRESHOLDS["C3"]):
    def judge(sel, k):
        var = variance_curve(ts, sel)
        end = float(np.var(ts.theta_end[sel] + ts.offset[sel]))
        ip = int(np.argmax(var))
        peak = float(var[ip])
        floor = (1e-9 * ts.tasks[k][0]) ** 2  # below this, variance is rounding noise
        ratio = peak / max(end, floor) if peak > floor else 0.0
        loc = (ip / RATE) / float(np.median(ts.mt[sel]))
        ok = bool(ratio >= th["peak_endpoint_ratio_min"] and
                  th["peak_location"][0] <= loc <= th["peak_location"][1])
        ID = float(np.log2(2 * ts.tasks[k][0] / ts.tasks[k][1]))
        return {"peak_variance": peak, "endpoint_variance": end, "peak_endpoint_ratio": _f(ratio),
                "peak_time": ip / RATE, "peak_location_rel_mt": _f(loc), "pass": ok,
                "required": ID >= th["applies_to_ID_ge"]}

    per = _task_entries(ts, judge)
    req = [e for e in per if e["required"]]
    ok = bool(req) and all(e["pass"] for e in req)
    ratios = [e["peak_endpoint_ratio"] for e in req if e["peak_endpoint_ratio"] is not None]
    return {"overall": {"tasks_assessed": len(req),
                        "min_peak_endpoint_ratio_ID_ge_3": _f(min(ratios)) if ratios else None,
                        "pass": ok},
            "per_task": per, "pass": ok}


def metric_c4(ts, th=THRESHOLDS["C4"]):
    p = c4_per_trial(ts)

    def judge(sel, _k=None):
        defined = sel & (p["peak_velocity"] > 0)
        share = float(np.mean(p["single_peaked"][defined])) if defined.any() else np.nan
        sk, tp = p["skewness"][sel], p["time_to_peak_rel"][sel]
        skm = np.nanmedian(sk) if np.isfinite(sk).any() else np.nan
        tpm = np.nanmedian(tp) if np.isfinite(tp).any() else np.nan
        ok = (share >= th["single_peak_share_min"] and abs(skm) <= th["skewness_median_abs_max"]
              and th["time_to_peak_median"][0] <= tpm <= th["time_to_peak_median"][1])
        return {"single_peak_share": share, "skewness": _stat(sk), "time_to_peak_rel": _stat(tp),
                "peak_velocity": _stat(p["peak_velocity"][sel]), "pass": bool(ok)}

    overall = judge(np.ones(ts.n, bool))
    return {"overall": overall, "per_task": _task_entries(ts, judge), "pass": overall["pass"]}


def fitts(ts):
    ks = [k for k in range(len(ts.tasks)) if ts.mts(k).size]
    ID = np.array([np.log2(2 * ts.tasks[k][0] / ts.tasks[k][1]) for k in ks])
    D = np.array([ts.tasks[k][0] for k in ks])
    mt = np.array([ts.mts(k).mean() for k in ks])
    sd = np.array([ts.mts(k).std(ddof=1) if ts.mts(k).size > 1 else np.nan for k in ks])
    if len(ks) >= 2 and np.ptp(ID) > 0:
        b, a = np.polyfit(ID, mt, 1)
        ss = np.sum((mt - mt.mean()) ** 2)
        r2 = 1 - np.sum((mt - (a + b * ID)) ** 2) / ss if ss > 0 else np.nan
    else:
        a = b = r2 = np.nan
    return ks, ID, D, mt, sd, float(a), float(b), float(r2)


def metric_c5(ts, th=THRESHOLDS["C5"]):
    ks, ID, D, mt, sd, a, b, r2 = fitts(ts)
    tp = float(np.mean(ID / mt))
    groups = []
    rid = np.round(ID, 6)
    for v in np.unique(rid):
        g = rid == v
        if len(np.unique(D[g])) >= 2:
            groups.append({"ID": float(v), "D": D[g].tolist(), "mean_mt": mt[g].tolist(),
                           "spread_rel": float(np.ptp(mt[g]) / mt[g].mean())})
    spread = max((g["spread_rel"] for g in groups), default=np.nan)
    ok = bool(np.isfinite(r2) and r2 >= th["r2_min"] and b >= th["slope_min"]
              and (not groups or spread <= th["equal_ID_spread_max"]))
    per = []
    for k, i, m, s in zip(ks, ID, mt, sd):
        D_, W_ = ts.tasks[k]
        per.append({"task": task_label(D_, W_), "D": D_, "W": W_, "ID": float(i),
                    "mean_mt": float(m), "sd_mt": _f(s),
                    "deviation_from_line_rel": _f(m / (a + b * i) - 1) if np.isfinite(b) else None})
    return {"overall": {"a": _f(a), "b": _f(b), "r2": _f(r2), "throughput_bits_per_s": _f(tp),
                        "equal_ID_groups": groups, "equal_ID_spread_max": _f(spread), "pass": ok},
            "per_task": per, "pass": ok}


def metric_c6(ts, th=THRESHOLDS["C6"]):
    lo, hi = th["cv_range"]

    def judge(sel, k):
        x = ts.mts(k)
        cv = float(x.std(ddof=1) / x.mean()) if x.size > 1 else np.nan
        return {"cv": _f(cv), "n_mt": int(x.size), "mt": _stat(x),
                "skewness": _f(stats.skew(x)) if x.size > 2 and np.ptp(x) > 0 else None,
                "pass": bool(lo <= cv <= hi)}

    per = _task_entries(ts, judge)
    cvs = [e["cv"] for e in per if e["cv"] is not None]
    ok = bool(per) and all(e["pass"] for e in per)
    return {"overall": {"cv_min": min(cvs) if cvs else None, "cv_max": max(cvs) if cvs else None,
                        "mt": _stat(ts.timing[1]), "pass": ok},
            "per_task": per, "pass": ok}


def energy_residual(samples: pd.DataFrame, trials: pd.DataFrame, psi, plant):
    """Per-trial largest |E_in - E_stored - E_diss| / max E_in along the ballistic phase
    (method note eq. 12): E_in = lam alpha^2 int_0^zeta psi (exact for the linear
    interpolation of psi), E_stored = ``plant.energy(theta, omega)``, E_diss = the integral
    of ``plant.dissipation(theta, omega)`` over time (trapezoid over the samples, the last
    interval ending at the exact switch)."""
    psi = np.asarray(psi, float)
    L = psi.size - 1
    C = np.concatenate([[0.0], np.cumsum(0.5 * (psi[1:] + psi[:-1]) / L)])
    s = samples[(samples["phase"] == "ballistic").to_numpy()]
    if np.any(np.diff(s["trial"].to_numpy()) < 0):
        s = s.sort_values(["trial", "t"], kind="stable")
    tr = trials.set_index("trial")
    tid = s["trial"].to_numpy()
    lam = tr.loc[tid, "lam"].to_numpy(float)
    alpha = tr.loc[tid, "alpha"].to_numpy(float)
    th, om, t = (s[c].to_numpy(float) for c in ("theta", "omega", "t"))
    x = np.clip(th / alpha, 0, 1) * L
    k = np.minimum(x.astype(np.int64), L - 1)
    f = x - k
    ipsi = C[k] + (psi[k] * f + 0.5 * f * f * (psi[k + 1] - psi[k])) / L
    e_in = lam * alpha ** 2 * ipsi
    e_kin = np.asarray(plant.energy(th, om), float)
    p_diss = np.asarray(plant.dissipation(th, om), float)
    first = np.r_[True, tid[1:] != tid[:-1]]
    inc = np.r_[0.0, 0.5 * (p_diss[1:] + p_diss[:-1]) * np.diff(t)]
    inc[first] = 0.0
    cs = np.cumsum(inc)
    start = np.maximum.accumulate(np.where(first, np.arange(len(cs)), 0))
    e_diss = cs - cs[start]
    res = np.abs(e_in - e_kin - e_diss)
    u, inv = np.unique(tid, return_inverse=True)
    emax = np.zeros(u.size)
    np.maximum.at(emax, inv, e_in)
    rmax = np.zeros(u.size)
    np.maximum.at(rmax, inv, res)
    return u, np.where(emax > 0, rmax / emax, np.nan)


def metric_energy(population, th=THRESHOLDS["energy"], manager=None):
    if population is None:
        return {"applicable": False, "reason": "recorded trials have no DNAP actuation", "pass": None}
    from ..components import make_plant
    from ..interfaces import optional
    from ..plugins import get_manager

    trials, samples, manifest = population
    prof = manifest.get("profile") if manifest else None
    if isinstance(prof, list):
        prof = prof[0] if len({json.dumps(p.get("dnap"), sort_keys=True) for p in prof}) == 1 else None
    spec = (manifest or {}).get("plant", {})
    plant = None
    if spec.get("name"):
        plant = make_plant(manager or get_manager(), spec["name"], spec.get("params", {}))
    need = {"lam", "alpha"} - set(trials.columns)
    if not prof or "dnap" not in prof or plant is None or optional(plant, "energy") is None \
            or optional(plant, "dissipation") is None or need or "phase" not in samples.columns:
        return {"applicable": False, "pass": None,
                "reason": "needs the profile's psi in the manifest (one DNAP), a plant with "
                          "energy() and dissipation(), per-trial lam and alpha and the sample "
                          "phase"}
    u, r = energy_residual(samples, trials, prof["dnap"]["psi"], plant)
    mx = float(np.nanmax(r))
    tr = trials.set_index("trial").loc[u]
    per = []
    for (D, W), g in pd.DataFrame({"D": tr["D"].to_numpy(), "W": tr["W"].to_numpy(), "r": r}).groupby(["D", "W"]):
        per.append({"task": task_label(D, W), "D": float(D), "W": float(W),
                    "ID": float(np.log2(2 * D / W)), "n": int(len(g)),
                    "max_rel_residual": float(g["r"].max()),
                    "pass": bool(g["r"].max() <= th["max_rel_residual"])})
    return {"applicable": True, "max_rel_residual": mx, "rel_residual": _stat(r),
            "per_task": per, "pass": bool(mx <= th["max_rel_residual"])}


def handover_ratio(ts):
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ts.v_b / (ts.alpha / ts.t_b)
    return np.where(ts.stalled, np.nan, r)


def metric_handover(ts, reference_iqr=None, reference_source=None, th=THRESHOLDS["handover"]):
    r = handover_ratio(ts)
    share = float(np.mean(ts.stalled))
    med = float(np.nanmedian(r)) if np.isfinite(r).any() else np.nan
    out = {"ratio": _stat(r),
           "iqr": [float(np.nanpercentile(r, 25)), float(np.nanpercentile(r, 75))] if np.isfinite(r).any() else None,
           "stalled_share": share, "reference_iqr": reference_iqr,
           "reference": reference_source}
    ok = share < th["stalled_share_max"]
    if reference_iqr is not None:
        ok = ok and reference_iqr[0] <= med <= reference_iqr[1]
    out["pass"] = bool(ok)

    def judge(sel, _k):
        x = r[sel]
        fin = np.isfinite(x)
        return {"ratio": _stat(x), "stalled_share": float(np.mean(ts.stalled[sel])),
                "iqr": [float(np.percentile(x[fin], 25)), float(np.percentile(x[fin], 75))]
                if fin.any() else None}

    out["per_task"] = _task_entries(ts, judge)
    return out


def characteristics(ts: TraceSet, population=None, reference_iqr=None, reference_source=None,
                    jump_reference=None, jump_source=None, manager=None):
    """Every characteristic of ``ts``: one object each with its figures (``overall`` and
    ``per_task`` where it applies), its ``threshold`` and ``pass``. ``population`` =
    (trials, samples, manifest) enables the energy balance; the references are the recorded
    hand-over IQR and largest acceleration jump."""
    out = {"C1": metric_c1(ts, jump_reference=jump_reference, jump_source=jump_source),
           "C2": metric_c2(ts), "C3": metric_c3(ts), "C4": metric_c4(ts), "C5": metric_c5(ts),
           "C6": metric_c6(ts), "energy": metric_energy(population, manager=manager),
           "handover": metric_handover(ts, reference_iqr, reference_source)}
    for k, v in out.items():
        v.setdefault("threshold", dict(THRESHOLDS[k]))
    out["handover"]["threshold"]["median_in"] = reference_iqr
    return out


def comparison(sim: TraceSet, rec: TraceSet, nominal=None) -> dict:
    """Simulated against recorded, task by task (tasks matched by D and W). ``nominal``:
    {(D, W): (t, theta)} of the nominal simulation (eps = 0), compared as in paper Fig. 6."""
    out = []
    n200 = int(round(0.2 * RATE)) + 1
    ks_all = []
    for k, (D, W) in enumerate(sim.tasks):
        s = sim.task == k
        r = task_index(rec.tasks, np.array([D]), np.array([W]))[0]
        if r < 0 or not s.any():
            continue
        rr = rec.task == r
        ms = np.nanmean(sim.held(sim.theta)[s][:, :n200], axis=0)
        mr = np.nanmean(rec.held(rec.theta)[rr][:, :n200], axis=0)
        m = min(ms.size, mr.size)
        err = float(np.mean(np.abs(ms[:m] - mr[:m])))
        err_nom = None
        if nominal and (D, W) in nominal:
            tn, thn = nominal[(D, W)]
            tt = np.arange(mr.size) / RATE
            err_nom = float(np.mean(np.abs(np.interp(tt, tn, thn) - mr)))
        ms_, mr_ = sim.mts(k), rec.mts(r)
        ks = stats.ks_2samp(ms_, mr_)
        vs, vr = variance_curve(sim, s), variance_curve(rec, rr)
        ps, pr = c4_per_trial(sim.select(s)), c4_per_trial(rec.select(rr))
        out.append({"task": task_label(D, W), "D": D, "W": W, "ID": float(np.log2(2 * D / W)),
                    "n_sim": int(s.sum()), "n_rec": int(rr.sum()),
                    "mean_abs_displacement_error_200ms": err,
                    "mean_abs_displacement_error_200ms_rel_D": err / D,
                    "nominal_mean_abs_displacement_error_200ms_rel_D":
                        err_nom / D if err_nom is not None else None,
                    "mt_mean_sim": float(ms_.mean()), "mt_mean_rec": float(mr_.mean()),
                    "mt_ks_statistic": float(ks.statistic), "mt_ks_pvalue": float(ks.pvalue),
                    "variance_peak_sim": float(vs.max()), "variance_peak_rec": float(vr.max()),
                    "variance_peak_time_sim": float(np.argmax(vs) / RATE),
                    "variance_peak_time_rec": float(np.argmax(vr) / RATE),
                    "peak_velocity_median_sim": float(np.median(ps["peak_velocity"])),
                    "peak_velocity_median_rec": float(np.median(pr["peak_velocity"]))})
        # pooled test on MT relative to each task's recorded mean (tasks weigh alike)
        ks_all.append((ms_ / mr_.mean(), mr_ / mr_.mean()))
    pooled = None
    if ks_all:
        a = np.concatenate([x[0] for x in ks_all])
        b = np.concatenate([x[1] for x in ks_all])
        t = stats.ks_2samp(a, b)
        pooled = {"statistic": float(t.statistic), "pvalue": float(t.pvalue),
                  "note": "MT over the task's recorded mean MT, all matched tasks pooled"}
    return {"per_task": out, "mt_ks_pooled": pooled,
            "mean_abs_displacement_error_200ms_rel_D_mean":
                float(np.mean([e["mean_abs_displacement_error_200ms_rel_D"] for e in out])) if out else None,
            "tasks_matched": len(out)}

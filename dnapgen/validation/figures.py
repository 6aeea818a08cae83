"""The report's figures (matplotlib, headless Agg backend): DNAP, trajectories, variance,
velocity, Fitts' law, MT histograms and speed traces."""

from __future__ import annotations

import math

import numpy as np

from ..errors import DnapgenError
from .metrics import fitts, variance_curve
from .thresholds import RATE
from .traces import task_index, task_label



def _plt():
    try:
        import matplotlib
    except ImportError:
        raise DnapgenError("the report's figures need matplotlib, which is not installed; "
                           "install the extra: pip install 'dnapgen[report]'") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _grid(plt, n, size=3.0):
    cols = min(3, n)
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols + 1, size * rows * 0.8 + 0.8),
                             squeeze=False, sharex=False)
    for a in axes.flat[n:]:
        a.set_visible(False)
    return fig, axes.flat


def _task_order(ts):
    return [k for k in range(len(ts.tasks)) if np.any(ts.task == k)]


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)


def fig_dnap(plt, path, psi=None, rec=None, L=100):
    fig, ax = plt.subplots(figsize=(7, 4.5))
    zg = np.linspace(0, 1, L + 1)
    if rec is not None:
        from ..fit import build_dnap
        try:
            psi_rec, P, _, psi_mean = build_dnap(rec.per_trial, L)
        except DnapgenError:
            psi_rec, P, psi_mean = None, None, None
        if P is not None:
            scale = P.mean(axis=0).max()
            Pn = P / scale
            m, sd = Pn.mean(axis=0), Pn.std(axis=0)
            ax.fill_between(zg, m - sd, m + sd, color="0.85", label="recorded, all trials: mean ± 1 SD")
            cfg = sorted({(p["D"], p["W"]) for p in rec.per_trial})
            keys = np.array([cfg.index((p["D"], p["W"])) for p in rec.per_trial])
            cmap = plt.get_cmap("viridis", len(cfg))
            for i, (D, W) in enumerate(cfg):
                ax.plot(zg, Pn[keys == i].mean(axis=0), color=cmap(i), lw=0.9,
                        label=f"recorded mean, {task_label(D, W)}")
            ax.plot(zg, psi_mean, "k:", lw=1.2, label="smoothed mean of these recordings")
            ax.plot(zg, psi_rec, "k--", lw=1.5, label="DNAP of these recordings (8-knot spline)")
    if psi is not None:
        psi = np.asarray(psi)
        ax.plot(np.linspace(0, 1, psi.size), psi, "C3", lw=2.5, label="profile DNAP ψ (generator)")
    ax.axhline(0, color="0.5", lw=0.6)
    ax.set_xlabel("normalized displacement ζ = θ / α (–)")
    ax.set_ylabel("normalized actuation τ / max τ (–)")
    ax.set_title("DNAP and per-configuration normalized actuation (cf. paper Fig. 2)")
    ax.legend(fontsize=6.5, ncol=2, loc="upper right")
    _save(fig, path)


def fig_trajectories(plt, path, sim=None, rec=None, nominal=None):
    base = sim if sim is not None else rec
    ks = _task_order(base)
    fig, axes = _grid(plt, len(ks))
    for a, k in zip(axes, ks):
        D, W = base.tasks[k]
        tmax = 0.0
        for ts, color, name in ((sim, "C0", "simulated"), (rec, "C1", "recorded")):
            if ts is None:
                continue
            kk = task_index(ts.tasks, np.array([D]), np.array([W]))[0]
            sel = ts.task == kk
            if kk < 0 or not sel.any():
                continue
            H = ts.held(ts.theta)[sel]
            m = min(H.shape[1], int(np.percentile(ts.n_valid[sel], 90)))
            t = np.arange(m) / RATE
            mu, sd = H[:, :m].mean(axis=0), H[:, :m].std(axis=0)
            a.plot(t, mu, color=color, lw=1.8, label=f"{name} mean (n={sel.sum()})")
            a.fill_between(t, mu - sd, mu + sd, color=color, alpha=0.2, lw=0)
            tmax = max(tmax, t[-1])
        if nominal and (D, W) in nominal:
            tn, thn = nominal[(D, W)]
            a.plot(tn, thn, "k--", lw=1, label="nominal simulation (ε = 0)")
        a.axvline(0.2, color="0.4", ls=":", lw=1, label="200 ms")
        a.axhspan(D - W / 2, D + W / 2, color="0.9", zorder=0, label="target")
        a.set_title(task_label(D, W) + f" (ID {np.log2(2 * D / W):.2f})", fontsize=9)
        a.set_xlabel("time from onset (s)")
        a.set_ylabel(f"displacement θ ({base.unit})")
        a.set_xlim(0, tmax or 1)
    axes[0].legend(fontsize=7, loc="lower right")
    who = " vs ".join(n for ts, n in ((sim, "simulated"), (rec, "recorded")) if ts is not None)
    fig.suptitle(f"Mean trajectories ± 1 SD per task, {who} (cf. paper Fig. 6)")
    _save(fig, path)


def fig_variance(plt, path, task, sim_var=None, n_sim=0, rec=None, sim=None):
    D, W = task
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    unit = (sim or rec).unit
    if sim_var is not None:
        a1.plot(np.arange(sim_var.size) / RATE, sim_var, "C0", lw=2, label=f"simulated, {n_sim} trials")
    if rec is not None:
        kk = task_index(rec.tasks, np.array([D]), np.array([W]))[0]
        if kk >= 0 and np.any(rec.task == kk):
            v = variance_curve(rec, rec.task == kk)
            a1.plot(np.arange(v.size) / RATE, v, "C1", lw=1.5,
                    label=f"recorded, {int(np.sum(rec.task == kk))} trials")
    a1.set_xlabel("time from onset (s)")
    a1.set_ylabel(f"positional variance ({unit}²)")
    a1.set_title(f"{task_label(D, W)} (ID {np.log2(2 * D / W):.2f}) (cf. paper Fig. 7)", fontsize=10)
    a1.legend(fontsize=8)
    base = sim if sim is not None else rec
    cmap = plt.get_cmap("viridis", len(base.tasks))
    for k in _task_order(base):
        v = variance_curve(base, base.task == k)
        Dk, Wk = base.tasks[k]
        a2.plot(np.arange(v.size) / RATE, v / v.max(), color=cmap(k), lw=1,
                label=f"{task_label(Dk, Wk)}")
    a2.set_xlabel("time from onset (s)")
    a2.set_ylabel("variance / its peak (–)")
    a2.set_title(f"every task, {base.label}", fontsize=10)
    a2.legend(fontsize=6, ncol=2)
    _save(fig, path)


def fig_velocity(plt, path, task, traces=None, rec=None, unit="unit"):
    """``traces``: list of (t, omega, label, is_extreme)."""
    D, W = task
    if not traces or rec is None:  # one panel for what there is: no empty axes
        fig, a2 = plt.subplots(figsize=(6.5, 4.2))
        a1 = a2
    else:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    n_ext = 0
    for t, om, label, ext in traces or ():
        if ext:
            a1.plot(t, om, lw=2, color="C3" if n_ext == 0 else "C2", label=label)
            n_ext += 1
        else:
            a1.plot(t, om, lw=0.9, color="C0", alpha=0.7, label=label)
    if traces:
        a1.set_title(f"simulated, {task_label(D, W)}", fontsize=10)
    if rec is not None:
        kk = task_index(rec.tasks, np.array([D]), np.array([W]))[0]
        idx = np.flatnonzero(rec.task == kk) if kk >= 0 else []
        for j, i in enumerate(idx):
            n = rec.n_valid[i]
            a2.plot(np.arange(n) / RATE, rec.omega[i, :n], color="C1", lw=0.9, alpha=0.8,
                    label="recorded trials" if j == 0 else None)
        a2.set_title(f"recorded, {task_label(D, W)} ({len(idx)} trials)", fontsize=10)
        a2.legend(fontsize=8)
    for a in {a1, a2}:
        a.set_xlabel("time from onset (s)")
        a.axhline(0, color="0.5", lw=0.6)
    a1.set_ylabel(f"velocity ω ({unit}/s)")
    if traces:
        a1.legend(fontsize=7)
    fig.suptitle("Velocity traces" + (", extremes at ε = ±2σ" if traces else "") +
                 " (cf. paper Fig. 8)")
    _save(fig, path)


def fig_fitts(plt, path, sim=None, rec=None):
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for ts, color, name, mk in ((sim, "C0", "simulated", "o"), (rec, "C1", "recorded", "s")):
        if ts is None:
            continue
        ks, ID, D, mt, sd, a, b, r2 = fitts(ts)
        ax.errorbar(ID, mt, yerr=sd, fmt=mk, color=color, capsize=3, ms=5,
                    label=f"{name}: task mean ± 1 SD")
        if np.isfinite(b):
            x = np.linspace(0, ID.max() * 1.05, 10)
            ax.plot(x, a + b * x, color=color, lw=1.2,
                    label=f"{name}: MT = {a:.3f} s + {b:.3f} s/bit · ID (r² = {r2:.3f})")
    ax.set_xlabel("index of difficulty ID = log2(2D/W) (bit)")
    ax.set_ylabel("movement time MT (s)")
    ax.set_title("Fitts' law")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7.5)
    _save(fig, path)


def fig_mt_hist(plt, path, sim=None, rec=None):
    base = sim if sim is not None else rec
    ks = _task_order(base)
    fig, axes = _grid(plt, len(ks))
    for a, k in zip(axes, ks):
        D, W = base.tasks[k]
        data = []
        for ts, color, name in ((sim, "C0", "simulated"), (rec, "C1", "recorded")):
            if ts is None:
                continue
            kk = task_index(ts.tasks, np.array([D]), np.array([W]))[0]
            if kk >= 0 and ts.mts(kk).size:
                data.append((ts.mts(kk), color, name))
        lo = min(d[0].min() for d in data)
        hi = max(d[0].max() for d in data)
        bins = np.linspace(lo, hi if hi > lo else lo + 1e-3, 25)
        for x, color, name in data:
            a.hist(x, bins=bins, density=True, color=color, alpha=0.5,
                   label=f"{name} (n={x.size})")
        a.set_title(task_label(D, W) + f" (ID {np.log2(2 * D / W):.2f})", fontsize=9)
        a.set_xlabel("movement time MT (s)")
        a.set_ylabel("density (1/s)")
    axes[0].legend(fontsize=7)
    fig.suptitle("Movement-time distributions per task")
    _save(fig, path)

def fig_speed_traces(plt, path, mo, n=3):
    """A few speed traces (18 Hz, from each trial's start) per task: recorded (black) and
    generated (red), the same tasks side by side."""
    sets = [(mo[k], c, lab) for k, c, lab in (("rec", "k", "recorded"), ("sim", "tab:red", "generated"))
            if mo.get(k) is not None]
    tasks = sorted({(float(d), float(w)) for per, c, lab in sets for d, w in zip(per[1], per[2])})
    if sets and len(sets) == 2:
        rec_tasks = {(float(d), float(w)) for d, w in zip(sets[0][0][1], sets[0][0][2])}
        tasks = [t for t in tasks if t in rec_tasks] or tasks
    fig, axes = _grid(plt, max(1, len(tasks)))
    axes = list(axes)
    for ax, (d, w) in zip(axes, tasks):
        for (per, D, W), color, label in sets:
            idx = np.flatnonzero((D == d) & (W == w))[:n]
            for j, i in enumerate(idx):
                sp = per["speed"][i, :per["n_valid"][i]]
                ax.plot(np.arange(sp.size) / 500.0, sp, color=color, lw=0.8, alpha=0.8,
                        label=label if j == 0 else None)
        ax.set_title(f"D {d:g}, W {w:g}", fontsize=8)
        ax.set_xlabel("t from trial start, s", fontsize=7)
        ax.tick_params(labelsize=6)
    if tasks:
        axes[0].legend(fontsize=6)
    _save(fig, path)

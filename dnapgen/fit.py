"""Building a subject profile from recordings (method note, section 3).

Per trial: resample to a uniform grid (``fs`` Hz), zero-phase Butterworth low-pass
(``order``, ``cutoff``), velocity (fused with integrated acceleration when recorded),
movement onset and end of the ballistic phase ``k_f``, torque through the plant's inverse
dynamics (eq. 2), normalized actuation (eq. 3) against normalized displacement (eq. 4) on a
uniform zeta grid (eq. 5). Across trials: mean, peak rescaled to 1 -> the DNAP.

Detection rules (``rules="robust"``, default, or ``"literal"``):
- onset, literal: first sample where acceleration exceeds ``onset_frac`` of its peak;
  robust: walking back from the peak acceleration of the primary (before peak velocity)
  to the last sample below that level (zero-phase ringing before onset cannot trip it);
- k_f, literal: first upward zero crossing of acceleration after onset; robust: first
  upward crossing after the primary deceleration's minimum (the most negative acceleration
  between peak velocity and the time velocity falls below ``decel_frac`` of its peak), so
  that the 10-15 Hz jitter within the deceleration does not end the phase.

Per-trial factors: ``alpha_j = theta(k_f) - theta(onset)``; ``lam_j`` duration-matched (the
DNAP-driven simulation of trial j reaches ``alpha_j`` after exactly the trial's onset-to-k_f
time; monotone in lam, vectorised bisection). The alternative ``lam_j = max tau_j / alpha_j``
is computed and its held-out error reported. Nominal models are fitted on even trials and
validated on odd ones.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from scipy import optimize, signal

from . import __version__
from .dnap import DNAP, problems
from .engine import ballistic
from .errors import DnapgenError, PluginError, RecordingError
from .generate import check_stiffness, make_plant
from .plugins import get_manager
from .export import sha256_file
from .validate import positive
from .profile import AlphaModel, LamModel, Noise, Profile
from .recording import RecordedTrial
from . import knots as knotlib

DEFAULTS = dict(fs=500.0, order=9, cutoff=18.0, onset_frac=0.05, decel_frac=0.2, L=100,
                zeta_max=1.5, rules="robust", smooth=6, dnap="knots")
DNAP_RECIPES = ("knots", "mean")


def read_recordings(paths, manager, reader=None, *, strict=False):
    """Read recording files with their readers: a list of ``(path, reader name, trials,
    unreadable)``, ``trials`` the readable :class:`RecordedTrial` objects, ``unreadable`` the
    messages of the file's corrupt trials (a reader returns a :class:`RecordingError` in a
    corrupt trial's place; ``strict`` raises the first). A file that cannot be read at all,
    or has no readable trial, is a :class:`RecordingError`."""
    out = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise RecordingError(f"recording {str(p)!r} does not exist")
        if reader:
            comp = manager.get("reader", reader)
        else:
            comps = [c for c in manager.components["reader"].values() if p.suffix.lower() in c.suffixes]
            if not comps:
                known = ", ".join(f"{c.name} ({' '.join(c.suffixes)})" for c in manager.components["reader"].values())
                raise RecordingError(f"{p}: no reader for suffix {p.suffix!r}; pass --reader (known: {known})")
            comp = comps[0]
        who = f"reader {comp.name!r} of plugin {comp.plugin!r}"
        try:
            trials = comp.obj(p)
        except DnapgenError:
            raise
        except OSError as exc:
            raise RecordingError(f"{p}: cannot read ({exc.strerror or exc})") from None
        except Exception as exc:
            raise PluginError(f"{who} failed on {p}: {type(exc).__name__}: {exc}") from None
        if not trials:
            raise RecordingError(f"{p}: no trials")
        if not isinstance(trials, (list, tuple)) or not all(
                isinstance(t, (RecordedTrial, RecordingError)) for t in trials):
            raise PluginError(f"{who} returned {type(trials).__name__} for {p}; a reader must "
                              "return a list of dnapgen.recording.RecordedTrial (or "
                              "RecordingError in the place of a corrupt trial)")
        bad = [str(t) for t in trials if isinstance(t, RecordingError)]
        good = [t for t in trials if isinstance(t, RecordedTrial)]
        if bad and (strict or not good):
            raise RecordingError(bad[0] if strict else
                                 f"{p}: no readable trial ({len(bad)} corrupt; first: {bad[0]})")
        out.append((p, comp.name, good, bad))
    return out


MAX_TRIAL_SECONDS = 120.0  # a longer "trial" is a unit mistake (ms read as s) or a corrupt time


def preprocess(tr, plant, *, scale=1.0, fs, order, cutoff, onset_frac, decel_frac, rules, **_):
    """One trial -> dict of per-trial quantities, or raises RecordingError naming the problem."""
    t = np.asarray(tr.t, float)
    th = np.asarray(tr.theta, float) * scale
    if t.size < 4:
        raise RecordingError(f"{tr.label}: only {t.size} samples")
    for what, arr in (("displacement", tr.theta), ("velocity", tr.omega), ("acceleration", tr.accel)):
        if arr is not None and np.shape(arr) != t.shape:
            raise RecordingError(f"{tr.label}: {np.size(arr)} {what} values for {t.size} timestamps")
        if arr is not None and not np.all(np.isfinite(arr)):
            raise RecordingError(f"{tr.label}: {what} has NaN or infinite values")
    if not np.all(np.isfinite(t)):
        raise RecordingError(f"{tr.label}: timestamps have NaN or infinite values")
    if np.any(np.diff(t) < 0):
        raise RecordingError(f"{tr.label}: timestamps go backwards")
    if t[-1] - t[0] > MAX_TRIAL_SECONDS:
        raise RecordingError(f"{tr.label}: lasts {t[-1] - t[0]:.4g} s (more than "
                             f"{MAX_TRIAL_SECONDS:g} s): timestamps must be in seconds")
    if not (np.isfinite(tr.D) and np.isfinite(tr.W) and 0 < tr.W < 2 * tr.D):
        raise RecordingError(f"{tr.label}: task D={tr.D:g} W={tr.W:g} needs 0 < W < 2 D "
                             "(index of difficulty log2(2D/W) > 0)")
    tu, inv = np.unique(t, return_inverse=True)
    if tu.size < 4:
        raise RecordingError(f"{tr.label}: fewer than 4 distinct timestamps")
    cnt = np.bincount(inv)
    thu = np.bincount(inv, weights=th) / cnt  # duplicated timestamps: mean
    grid = np.arange(tu[0], tu[-1] + 0.5 / fs, 1.0 / fs)
    n = grid.size
    sos = signal.butter(order, cutoff, fs=fs, output="sos")
    pad = 3 * (2 * sos.shape[0] + 1)
    if n <= pad:
        raise RecordingError(f"{tr.label}: too short ({tu[-1] - tu[0]:.3f} s) for the "
                             f"{order}th-order filter; need more than {pad / fs:.3f} s")
    thg = signal.sosfiltfilt(sos, np.interp(grid, tu, thu))
    vd = np.gradient(thg, 1.0 / fs)
    if tr.accel is not None:
        ag = np.interp(grid, tu, np.bincount(inv, weights=np.asarray(tr.accel) * scale) / cnt)
        ag = signal.sosfiltfilt(sos, ag - ag.mean())  # accelerometer drift: zero mean
        vi = np.concatenate([[0.0], np.cumsum(0.5 * (ag[1:] + ag[:-1]) / fs)])
        v = 0.5 * (vd + vi)  # fusion of integrated acceleration and differentiated displacement
        a = ag
    else:
        v = vd
        a = np.gradient(v, 1.0 / fs)
    if tr.omega is not None and tr.accel is None:
        vr = np.interp(grid, tu, np.bincount(inv, weights=np.asarray(tr.omega) * scale) / cnt)
        v = 0.5 * (vd + signal.sosfiltfilt(sos, vr))
    ipv = int(np.argmax(v))
    if v[ipv] <= 0:
        raise RecordingError(f"{tr.label}: no forward movement")
    ipa = int(np.argmax(a[: ipv + 1]))
    pa = a[ipa]
    if pa <= 0:
        raise RecordingError(f"{tr.label}: no positive acceleration before peak velocity")
    if rules == "literal":
        on = int(np.argmax(a > onset_frac * pa))
        s = np.arange(on, n - 1)
    else:
        on = ipa
        while on > 0 and a[on] > onset_frac * pa:
            on -= 1
        below = np.flatnonzero(v[ipv:] < decel_frac * v[ipv])
        stop = ipv + (below[0] if below.size else n - 1 - ipv)
        imin = ipv + int(np.argmin(a[ipv:stop + 1]))
        s = np.arange(imin, n - 1)
    up = s[(a[s] < 0) & (a[s + 1] >= 0)]
    if not up.size:
        raise RecordingError(f"{tr.label}: acceleration never crosses zero upwards after the "
                             "primary deceleration (no end of the ballistic phase)")
    kf = int(up[0] + 1)
    if kf <= on + 2:
        raise RecordingError(f"{tr.label}: ballistic phase too short")
    theta = thg[on:] - thg[on]
    alpha = theta[kf - on]
    if not alpha > 0:
        raise RecordingError(f"{tr.label}: the trial moves backwards (alpha <= 0)")
    vv, aa = v[on:], a[on:]
    tau = plant.inverse(theta, vv, aa)
    nb = kf - on + 1
    taumax = tau[:nb].max()
    if not taumax > 0:
        raise RecordingError(f"{tr.label}: no positive actuation in the ballistic phase")
    jump = float(np.max(np.abs(np.diff(a))) / np.max(np.abs(a)))
    return dict(label=tr.label, D=tr.D * scale, accel_jump=jump, W=tr.W * scale, index=tr.index,
                target=tr.target_distance * scale - thg[on] + thg[0],
                t_on=grid[on] - grid[0], t_b=(kf - on) / fs, alpha=alpha,
                v_b=vv[kf - on], zeta=theta[:nb] / alpha, tau_bar=tau[:nb] / taumax,
                taumax=taumax, duration=tr.duration, end=theta[-1],
                t_settle=_settle(vv, kf - on, fs))


def _settle(v, kf, fs, frac=0.05):
    """Time (s, after k_f) of the last sample faster than ``frac`` of peak speed."""
    fast = np.flatnonzero(np.abs(v) > frac * np.abs(v).max())
    last = fast[-1] if fast.size else kf
    return max(0.0, (last - kf) / fs)


def smooth_pass(psi):
    """One [1/4, 1/2, 1/4] pass; odd reflection at the ends keeps psi(0) and psi(1)."""
    pp = np.concatenate([[2 * psi[0] - psi[1]], psi, [2 * psi[-1] - psi[-2]]])
    out = np.convolve(pp, [0.25, 0.5, 0.25], mode="valid")
    return out / out.max()


def mean_dnap(P, smooth):
    """Mean of per-trial normalized actuations ``P`` (rows on zeta = k / L), peak rescaled to
    1 (eq. 5), then ``smooth`` binomial passes (each a [1/4, 1/2, 1/4] kernel over
    d_zeta = 1/L; 6 passes at L = 100 have an SD of 0.017 in zeta)."""
    psi = P.mean(axis=0)
    psi = psi / psi.max()
    for _ in range(smooth):
        psi = smooth_pass(psi)
    return psi


def knot_dnap(psi):
    """The eight-knot PCHIP spline through the landmarks of ``psi`` on its own grid, peak 1
    (paper, end of Sec. III; :mod:`dnapgen.knots`)."""
    X, _ = knotlib.extract(psi)
    return knotlib.grid_dnap(X, psi.size - 1)


def build_dnap(per_trial, L, smooth=6, dnap="knots"):
    """The subject's DNAP on zeta = k / L from its per-trial normalized actuations.

    ``dnap="mean"``: the smoothed mean (:func:`mean_dnap`). ``dnap="knots"`` (default): the
    eight-knot spline through the landmarks of that smoothed mean (:func:`knot_dnap`). The
    spline predicts the actuation of held-out trials better than the mean does (split-half
    check in the fit diagnostics, ``dnap_heldout_rms``): with 40-80 trials the mean's
    wiggles between landmarks are noise. Returns ``(psi, P, passes, smoothed_mean)``."""
    zg = np.linspace(0, 1, L + 1)
    rows = []
    for p in per_trial:
        z = np.maximum.accumulate(p["zeta"])  # displacement back-steps: keep zeta monotone
        rows.append(np.interp(zg, z, p["tau_bar"]))
    P = np.array(rows)
    psi = mean_dnap(P, smooth)
    smoothed = smooth
    # psi is taken to vary smoothly (paper, Sec. III); while jitter leaves the mean invalid,
    # more passes (at most 20 more)
    while problems(psi) and smoothed < smooth + 20:
        psi = smooth_pass(psi)
        smoothed += 1
    bad = problems(psi)
    if bad:
        raise DnapgenError("the recordings do not give a valid DNAP: " + "; ".join(bad))
    mean = psi
    if dnap == "knots":
        psi = knot_dnap(mean)
        bad = problems(psi)
        if bad:
            raise DnapgenError("the eight-knot spline of the recordings' mean DNAP is not a "
                               "valid DNAP (" + "; ".join(bad) + "); try fit --dnap mean")
    return psi, P, smoothed, mean


def heldout_rms(P, even, smooth):
    """Split-half check of the DNAP recipes: RMS (over zeta) between the DNAP built from one
    half of the trials and the plain mean (peak 1) of the other half, averaged over both
    directions; ``{"mean": ..., "knots": ...}`` (``None`` where a half gives no landmarks)."""
    out = {}
    halves = [(even, ~even), (~even, even)]
    for recipe in DNAP_RECIPES:
        errs = []
        for a, b in halves:
            if a.sum() < 2 or b.sum() < 2:
                continue
            ref = mean_dnap(P[b], 0)
            psi = mean_dnap(P[a], smooth)
            try:
                if recipe == "knots":
                    psi = knot_dnap(psi)
            except DnapgenError:
                continue
            errs.append(float(np.sqrt(np.mean((psi - ref) ** 2))))
        out[recipe] = float(np.mean(errs)) if len(errs) == 2 else None
    return out


KNOTS_SOURCE = ("bootstrap over trials (one subject): covariance of the knots of 400 "
                "resampled-trial DNAPs; the uncertainty of this subject's mean DNAP, not the "
                "spread between people (see knots.between)")


def fit_knots(psi, P, smoothed, n_trials):
    """Knot statistics of one recorded subject (dnapgen.knots): bootstrap over its trials,
    each resampled DNAP built like the DNAP itself (peak 1, the same smoothing passes), plus
    the default between-subject covariance calibrated to the issue-3 reference."""
    boot = knotlib.bootstrap_means(P)
    boot = boot / boot.max(axis=1, keepdims=True)
    trials = P / P.max(axis=1, keepdims=True)
    for _ in range(smoothed):
        boot = np.apply_along_axis(smooth_pass, 1, boot)
        trials = np.apply_along_axis(smooth_pass, 1, trials)
    k = knotlib.knot_statistics(psi, boot, n_trials=n_trials, source=KNOTS_SOURCE,
                                trial_psi=trials)
    k["between"] = knotlib.calibrate_between(k["mean"], k["cov"], L=psi.size - 1)
    return k


def ballistic_time(plant, psi, alpha, lam, t_max):
    b = ballistic(plant, psi, alpha, lam, rate=1000.0, t_max=t_max, record=False)
    T = b["t_switch"].copy()
    T[b["stalled"] | b["timeout"]] = np.inf
    return T, b


def stall_lambda(plant, psi, alpha, iters=40):
    """Smallest lam for which the ballistic phase reaches alpha (per alpha), by bisection."""
    alpha = np.asarray(alpha, float)
    lo = np.full(alpha.size, math.log(1e-4))
    hi = np.full(alpha.size, math.log(1e5))
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        T, _ = ballistic_time(plant, psi, alpha, np.exp(mid), 20.0)
        ok = np.isfinite(T)
        hi = np.where(ok, mid, hi)
        lo = np.where(ok, lo, mid)
    return np.exp(hi)


STALL_SHARE = 0.02


def sigma_for_stall_share(ratio, lo, hi, share):
    """Largest sigma such that a truncated normal eps on [lo sigma, hi sigma] falls below
    ``1 / ratio - 1`` (the stall threshold for lam_hat = ratio * lam_stall) with probability
    at most ``share``."""
    from scipy import special
    if ratio <= 1.0:
        return 0.0
    e_s = 1.0 / ratio - 1.0
    def p(sig):
        a, b = special.ndtr(lo), special.ndtr(hi)
        return (special.ndtr(max(e_s / sig, lo)) - a) / (b - a)
    if e_s < lo * 1.0:  # threshold below the bound even for sigma = 1
        pass
    s_lo, s_hi = 1e-6, 1.0
    if p(s_hi) <= share:
        return s_hi
    for _ in range(60):
        mid = 0.5 * (s_lo + s_hi)
        s_lo, s_hi = (mid, s_hi) if p(mid) <= share else (s_lo, mid)
    return s_lo


def match_lambda(plant, psi, alpha, t_b, iters=40):
    """Duration-matched lam_j: the simulated ballistic phase lasts t_b (vectorised bisection
    in log lam; the duration decreases monotonically with lam)."""
    alpha = np.asarray(alpha, float)
    t_b = np.asarray(t_b, float)
    t_max = 1.05 * float(t_b.max()) + 0.01
    lo = np.full(alpha.size, math.log(1e-4))
    hi = np.full(alpha.size, math.log(1e5))
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        T, _ = ballistic_time(plant, psi, alpha, np.exp(mid), t_max)
        slow = T > t_b
        lo = np.where(slow, mid, lo)
        hi = np.where(slow, hi, mid)
    return np.exp(0.5 * (lo + hi))


def _fit_model(kind, D, ID, y):
    """Least squares of relative residuals (soft-L1) for alpha or lam models."""
    if kind == "alpha":
        f = lambda p: p[0] * np.power(D, p[1]) + p[2] * ID
        x0 = [np.median(y / D), 1.0, 0.0]
        bounds = ([1e-12, 0.2, -np.inf], [np.inf, 2.0, np.inf])
    else:
        f = lambda p: p[0] * np.power(ID, p[1]) + p[2] * D
        x0 = [np.median(y), -0.5, 0.0]
        bounds = ([1e-12, -6.0, -np.inf], [np.inf, 3.0, np.inf])
    def resid(p):  # log residuals: symmetric, robust to the few very small factors
        m = f(p)
        return np.where(m > 0, np.log(np.maximum(m, 1e-300) / y), 10.0 + np.abs(m))

    res = optimize.least_squares(resid, x0, bounds=bounds, loss="soft_l1", f_scale=0.3)
    return res.x, f


def _r2(y, pred):
    ss = np.sum((y - y.mean()) ** 2)
    return float(1 - np.sum((y - pred) ** 2) / ss) if ss > 0 else float("nan")


def _robust_sd(x):
    x = np.asarray(x, float)
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _check_options(opts):
    """Filter and detection options: one clear error instead of a scipy traceback."""
    def num(name):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise DnapgenError(f"{name.replace('_', '-')} must be a finite number, got {v!r}")
        return float(v)
    fs = num("fs")
    if not fs > 0:
        raise DnapgenError(f"fs must be > 0 Hz, got {fs}")
    cutoff = num("cutoff")
    if not 0 < cutoff < fs / 2:
        raise DnapgenError(f"cutoff must be between 0 and {fs / 2:g} Hz (half the {fs:g} Hz "
                           f"resampling rate), got {cutoff:g}")
    if opts["dnap"] not in DNAP_RECIPES:
        raise DnapgenError(f"dnap must be one of {', '.join(DNAP_RECIPES)}, got {opts['dnap']!r}")
    smooth = opts["smooth"]
    if isinstance(smooth, bool) or not isinstance(smooth, int) or not 0 <= smooth <= 200:
        raise DnapgenError(f"smooth must be a whole number of passes from 0 to 200, got {smooth!r}")
    order = opts["order"]
    if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= 20:
        raise DnapgenError(f"order must be a whole number from 1 to 20, got {order!r}")
    for name in ("onset_frac", "decel_frac"):
        if not 0 < num(name) < 1:
            raise DnapgenError(f"{name.replace('_', '-')} must be between 0 and 1 (a fraction "
                               f"of the peak), got {opts[name]:g}")


def fit_profile(recordings, *, plant="rotary", plant_params=None, scale=1.0, unit=None,
                name="subject", reader=None, strict=False, corrector="minjerk", manager=None,
                command=None, progress=True, **options):
    """Fit a subject profile from recording files (see module docstring).

    ``scale`` multiplies recorded displacements (e.g. px -> rad) and ``unit`` names the
    result's unit. Returns a :class:`~dnapgen.profile.Profile`.
    """
    manager = manager or get_manager()
    opts = {**DEFAULTS, **options}
    if opts["rules"] not in ("robust", "literal"):
        raise DnapgenError(f"rules must be 'robust' or 'literal', got {opts['rules']!r}")
    scale = positive(scale, "scale")
    _check_options(opts)
    if not recordings:
        raise RecordingError("no recording given; pass at least one file")
    plant_obj = make_plant(manager, plant, plant_params or {})
    check_stiffness(plant_obj, 1000.0)  # the rate of the fit's own simulations
    files = read_recordings(recordings, manager, reader, strict=strict)
    per, skipped = [], [m for f in files for m in f[3]]
    literal = []
    durations = []  # (D, W, MT) of every trial read, also those skipped for the DNAP
    # progress in units of one trial's preprocessing; the models and the knot statistics
    # after the trials cost about 1x and 7x the whole preprocessing (measured on P50)
    tick = progress.update if callable(getattr(progress, "update", None)) else None
    n_read = sum(len(f[2]) for f in files)
    steps, done = 9 * n_read, 0
    for path, rname, trials, _ in files:
        for tr in trials:
            if tick:
                tick(done, steps, "preprocessing trials")
                done += 1
            if (tr.t.size >= 2 and np.all(np.isfinite(tr.t))
                    and 0 < tr.duration <= MAX_TRIAL_SECONDS and 0 < tr.W < 2 * tr.D):
                durations.append((tr.D * scale, tr.W * scale, tr.duration))
            try:
                per.append(preprocess(tr, plant_obj, scale=scale, **opts))
            except RecordingError as exc:
                if strict:
                    raise
                skipped.append(str(exc))
            try:
                literal.append(preprocess(tr, plant_obj, scale=scale, **{**opts, "rules": "literal"}))
            except RecordingError:
                pass
    if len(per) < 4:
        raise RecordingError(f"only {len(per)} usable trials in {', '.join(str(f[0]) for f in files)} "
                             f"(skipped {len(skipped)}: {skipped[:1]}); need at least 4")
    if skipped:
        print(f"dnapgen fit: skipped {len(skipped)} trial(s); first: {skipped[0]}", file=sys.stderr)
    psi, P, smoothed, psi_mean = build_dnap(per, opts["L"], opts["smooth"], opts["dnap"])
    D = np.array([p["D"] for p in per])
    W = np.array([p["W"] for p in per])
    ID = np.log2(2 * D / W)
    alpha = np.array([p["alpha"] for p in per])
    t_b = np.array([p["t_b"] for p in per])
    even = np.array([p["index"] % 2 == 0 for p in per])
    odd = ~even
    if even.sum() < 3 or odd.sum() < 1:
        even = np.arange(len(per)) % 2 == 0
        odd = ~even
    if tick:
        tick(n_read, steps, "DNAP and models")
    lam = match_lambda(plant_obj, psi, alpha, t_b)
    lam_alt = np.array([p["taumax"] for p in per]) / alpha

    pa, fa = _fit_model("alpha", D[even], ID[even], alpha[even])
    amodel = AlphaModel(a=float(pa[0]), b=float(pa[1]), c=float(pa[2]))
    pl, fl = _fit_model("lam", D[even], ID[even], lam[even])
    lmodel = LamModel(d=float(pl[0]), e=float(pl[1]), f=float(pl[2]))
    pl2, _ = _fit_model("lam", D[even], ID[even], lam_alt[even])
    lmodel_alt = LamModel(d=float(pl2[0]), e=float(pl2[1]), f=float(pl2[2]))
    a_pred = amodel(D, ID)
    l_pred = lmodel(D, ID)
    res_a = alpha / a_pred - 1
    res_l = lam / l_pred - 1
    noise0 = Noise()
    sig_a_raw, sig_l_raw = _robust_sd(res_a[even]), _robust_sd(res_l[even])
    # alpha stays > 0.2 alpha_hat at the lower bound
    sig_a = min(sig_a_raw, 0.8 / abs(noise0.alpha_bounds[0]))
    # stalls: at most STALL_SHARE of the trials of the slowest corner of the calibrated task
    # box may stall (eps_lambda below lam_stall / lam_hat - 1); sigma_lambda is capped so
    tD = np.array([D.min(), D.min(), D.max(), D.max()])
    tID = np.array([ID.min(), ID.max(), ID.min(), ID.max()])
    lam_stall = stall_lambda(plant_obj, psi, amodel(tD, tID))
    ratio = float(np.min(lmodel(tD, tID) / lam_stall))
    sig_l_cap = sigma_for_stall_share(ratio, *noise0.lambda_bounds, STALL_SHARE)
    sig_l = min(sig_l_raw, sig_l_cap)

    # held-out reproduction of the ballistic duration by each lam definition
    def heldout(lm):
        T, _ = ballistic_time(plant_obj, psi, alpha[odd], lm(D[odd], ID[odd]), 10.0)
        rel = T / t_b[odd] - 1
        return {"median_abs_rel_error_t_ballistic": float(np.median(np.abs(rel))),
                "stalled_share": float(np.mean(~np.isfinite(T)))}

    T_own, _ = ballistic_time(plant_obj, psi, alpha, lam_alt, 10.0)
    handover_sim = _handover(plant_obj, psi, alpha, lam)
    handover_alt = _handover(plant_obj, psi, alpha, lam_alt)

    # corrector calibration
    mt = np.array([p["duration"] for p in per])
    corr_settings, corr_diag = (calibrate_minjerk(per, amodel, even, odd, np.array(durations))
                                if corrector == "minjerk" else ({}, {}))

    tasks = sorted({(float(d), float(w)) for d, w in zip(D, W)})
    ratio_rec = np.array([p["v_b"] / (p["alpha"] / p["t_b"]) for p in per])
    lit = {}
    if literal:
        lit = {"median_t_ballistic_s": float(np.median([q["t_b"] for q in literal])),
               "median_alpha_over_D": float(np.median([q["alpha"] / q["D"] for q in literal])),
               "handover_velocity_ratio_median": float(np.median([q["v_b"] / (q["alpha"] / q["t_b"]) for q in literal]))}
    diagnostics = {
        "trials_used": len(per), "trials_skipped": len(skipped), "skipped": skipped[:50],
        "dnap_smoothing_passes": smoothed,
        "dnap_recipe": opts["dnap"],
        # max |spline through the eight knots - smoothed mean| and the split-half check
        "dnap_mean_spline_max_abs_error": knotlib.spline_error(psi_mean),
        "dnap_heldout_rms": heldout_rms(P, even, smoothed),
        "detection": {
            "rules": opts["rules"],
            "robust" if opts["rules"] == "robust" else "literal": {
                "median_t_ballistic_s": float(np.median(t_b)),
                "median_alpha_over_D": float(np.median(alpha / D)),
                "median_onset_s": float(np.median([p["t_on"] for p in per])),
            },
            "literal": lit,
        },
        "handover_velocity_ratio": {
            "recorded_median": float(np.median(ratio_rec)),
            "recorded_iqr": [float(np.percentile(ratio_rec, 25)), float(np.percentile(ratio_rec, 75))],
            "simulated_median": float(np.median(handover_sim)),
            "simulated_median_max_tau_lambda": (float(np.median(handover_alt))
                                                if handover_alt.size else None),
            "simulated_stalled_share_max_tau_lambda": float(1 - handover_alt.size / len(per)),
        },
        "alpha_model": {"r2_even": _r2(alpha[even], a_pred[even]), "r2_odd": _r2(alpha[odd], a_pred[odd]),
                        "median_abs_rel_error_odd": float(np.median(np.abs(res_a[odd])))},
        "lam_model": {"definition": "duration-matched",
                      "r2_even": _r2(np.log(lam[even]), np.log(l_pred[even])),
                      "r2_odd": _r2(np.log(lam[odd]), np.log(l_pred[odd])),
                      "median_abs_rel_error_odd": float(np.median(np.abs(res_l[odd]))),
                      "heldout": heldout(lmodel)},
        "lam_model_alternative": {"definition": "max tau_j / alpha_j",
                                  "d": lmodel_alt.d, "e": lmodel_alt.e, "f": lmodel_alt.f,
                                  "own_trials_median_abs_rel_error_t_ballistic":
                                      float(np.median(np.abs(T_own / t_b - 1))),
                                  "heldout": heldout(lmodel_alt)},
        "sigma_raw": {"alpha": sig_a_raw, "lambda": sig_l_raw,
                      "lambda_cap_no_stall": sig_l_cap, "lam_stall": [float(x) for x in lam_stall]},
        "corrector": corr_diag,
        "recorded_mt_per_task": {f"{d:g},{w:g}": float(np.mean([m for dd, ww, m in durations
                                                                if dd == d and ww == w]))
                                 for d, w in tasks},
        "recorded_accel_jump": {"median": float(np.median([p["accel_jump"] for p in per])),
                                "max": float(np.max([p["accel_jump"] for p in per])),
                                "note": "largest jump of acceleration between consecutive "
                                        "samples after the filter, relative to the trial's peak"},
        "recorded_hit_rate": float(np.mean([abs(p["end"] - p["target"]) <= p["W"] / 2 for p in per])),
    }
    if tick:
        tick(2 * n_read, steps, "knot statistics")
    knots = fit_knots(psi, P, smoothed, len(per))
    if tick:
        tick(steps, steps, "done")
    provenance = {
        "command": command or "dnapgen.fit_profile(...)",
        "dnapgen_version": __version__,
        "inputs": [{"file": Path(f[0]).name, "sha256": sha256_file(f[0]), "reader": f[1],
                    "trials": len(f[2])} for f in files],
        "plant": plant, "scale": scale,
        "options": {k: opts[k] for k in sorted(opts)},
        "knots_source": knots["source"],
    }
    unit = unit or ("rad" if scale != 1.0 else "recording unit")
    lin = bool(getattr(plant_obj, "linear", False))
    IDs = [math.log2(2 * d / w) for d, w in tasks]
    return Profile(
        name=name, unit=unit,
        description=f"fitted by dnapgen {__version__} from {len(per)} trials",
        plant={"name": plant, "params": plant_obj.params(), "linear": lin},
        dnap=DNAP(psi=psi), alpha_model=amodel, lam_model=lmodel,
        noise=Noise(sigma_alpha=sig_a, sigma_lambda=sig_l),
        corrector={"name": corrector, "settings": corr_settings},
        tasks={"calibrated": [list(t) for t in tasks],
               "D_range": [min(t[0] for t in tasks), max(t[0] for t in tasks)],
               "ID_range": [min(IDs), max(IDs)]},
        max_duration=float(max(10.0, 3 * mt.max())),
        provenance=provenance, diagnostics=diagnostics, knots=knots)


def _handover(plant, psi, alpha, lam):
    """Velocity at the end of the simulated ballistic phase over alpha / t_ballistic."""
    T, b = ballistic_time(plant, psi, alpha, lam, 10.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = b["omega_s"] / (alpha / b["t_switch"])
    return r[np.isfinite(T)]


def calibrate_minjerk(per, amodel, even, odd, durations):
    """Selection-time law, corrective-submovement law and aim spread from the recordings.

    ``durations`` (rows D, W, MT) covers every trial read, also those whose ballistic phase
    could not be detected: their movement time is still a valid observation."""
    D = np.array([p["D"] for p in per])
    W = np.array([p["W"] for p in per])
    ID = np.log2(2 * D / W)
    mt = np.array([p["duration"] for p in per])
    X = np.c_[np.ones_like(ID), ID]
    # selection-time law: least squares on per-task means of all trials (tasks weigh
    # equally); the even-half fit is reported as the held-out check
    dD, dW, dM = durations.T
    keys = sorted({(d, w) for d, w in zip(dD, dW)})
    tm = np.array([[1.0, math.log2(2 * d / w), dM[(dD == d) & (dW == w)].mean()] for d, w in keys])
    coef, *_ = np.linalg.lstsq(tm[:, :2], tm[:, 2], rcond=None)
    coef_even, *_ = np.linalg.lstsq(X[even], mt[even], rcond=None)
    pred = X @ coef
    pred_even = X @ coef_even
    rel = mt / pred - 1
    rem = np.abs(np.array([p["target"] - p["alpha"] for p in per]))
    xs = np.log2(1 + rem / W)
    ts = np.array([p["t_settle"] for p in per])
    Xs = np.c_[np.ones_like(xs), xs]
    cs, *_ = np.linalg.lstsq(Xs[even], ts[even], rcond=None)
    sub_min = float(max(0.05, np.percentile(ts, 5)))
    aim = np.array([(p["end"] - p["target"]) / p["W"] for p in per])
    settings = {"mt_a": float(coef[0]), "mt_b": float(coef[1]),
                "mt_sigma": float(min(_robust_sd(rel), 0.4)), "mt_bounds": [-2.0, 2.0],
                "sub_a": float(cs[0]), "sub_b": float(cs[1]), "sub_min": sub_min,
                "aim_sd": float(_robust_sd(aim))}
    diag = {"mt_law_r2_task_means": _r2(tm[:, 2], tm[:, :2] @ coef),
            "mt_law_even_fit": [float(coef_even[0]), float(coef_even[1])],
            "mt_law_even_fit_r2_odd": _r2(mt[odd], pred_even[odd]),
            "mt_law_even_fit_median_abs_rel_error_odd": float(np.median(np.abs(mt[odd] / pred_even[odd] - 1))),
            "submovement_law_r2_even": _r2(ts[even], (Xs @ cs)[even])}
    return settings, diag

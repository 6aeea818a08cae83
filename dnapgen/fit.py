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

from . import __version__
from .dnap import DNAP, problems
from .engine import ballistic
from .errors import DnapgenError, PluginError, RecordingError
from .components import check_stiffness, make_corrector, make_plant
from .rng import sigma_for_stall_share  # noqa: F401  (part of fit's public names)
from .plugins import get_manager
from .export import sha256_file
from .validate import positive
from .interfaces import CalibrationData
from .profile import AlphaModel, LamModel, Noise, Profile
from .recording import RecordedTrial, Trials
from . import knots as knotlib

DEFAULTS = dict(fs=500.0, order=9, cutoff=18.0, onset_frac=0.05, decel_frac=0.2, L=100,
                zeta_max=1.5, rules="robust", smooth=6, dnap="knots", balance=True)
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
        good = Trials((t for t in trials if isinstance(t, RecordedTrial)),
                      notes=[str(n) for n in getattr(trials, "notes", ())])
        if bad and (strict or not good):
            raise RecordingError(bad[0] if strict else
                                 f"{p}: no readable trial ({len(bad)} corrupt; first: {bad[0]})")
        out.append((p, comp.name, good, bad))
    return out


ONSET_SPEED_LIMIT = 0.2  # onset speed / peak speed above which the start is not recorded
MAX_TRIAL_SECONDS = 120.0  # a longer "trial" is a unit mistake (ms read as s) or a corrupt time


def check_trial(tr, *, fs, order, **_):
    """The checks of one trial that need no filtering (shapes, finite values, time order,
    duration, task, length for the filter): ``(t, unique t, inverse index)`` or a
    RecordingError. Cheap: run on every trial before any is preprocessed, so that a file
    without enough usable trials fails at once."""
    t = np.asarray(tr.t, float)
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
    pad = 3 * (2 * ((order + 1) // 2) + 1)  # scipy's sosfiltfilt padding for butter(order)
    if int(np.ceil((tu[-1] + 0.5 / fs - tu[0]) * fs)) <= pad:  # samples of the 1/fs grid
        raise RecordingError(f"{tr.label}: too short ({tu[-1] - tu[0]:.3f} s) for the "
                             f"{order}th-order filter; need more than {pad / fs:.3f} s")
    return t, tu, inv


def preprocess(tr, plant, *, scale=1.0, fs, order, cutoff, onset_frac, decel_frac, rules, **_):
    """One trial -> dict of per-trial quantities, or raises RecordingError naming the problem."""
    from scipy import signal  # here, not at import: every command's start-up would pay ~0.4 s
    t, tu, inv = check_trial(tr, fs=fs, order=order)
    th = np.asarray(tr.theta, float) * scale
    cnt = np.bincount(inv)
    thu = np.bincount(inv, weights=th) / cnt  # duplicated timestamps: mean
    grid = np.arange(tu[0], tu[-1] + 0.5 / fs, 1.0 / fs)
    n = grid.size
    sos = signal.butter(order, cutoff, fs=fs, output="sos")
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
        # the primary movement starts from rest: the acceleration pulse that carries the
        # velocity through onset_frac of its peak for the last time before peak velocity (a
        # pause between submovements ends the search), walked back to its start (the last
        # sample with acceleration at most onset_frac of the peak that follows). Walking back
        # from the largest acceleration instead stops in any dip of acceleration during the
        # movement and leaves its kinetic energy uncounted at onset.
        rest = np.flatnonzero(v[: ipv + 1] <= onset_frac * v[ipv])
        r0 = int(rest[-1]) if rest.size else 0
        pa = float(a[r0: ipv + 1].max())
        if pa <= 0:
            raise RecordingError(f"{tr.label}: no positive acceleration before peak velocity")
        thr = onset_frac * pa
        on = r0
        if a[on] > thr:
            while on > 0 and a[on] > thr:
                on -= 1
        else:
            on = max(r0, r0 + int(np.argmax(a[r0: ipv + 1] > thr)) - 1)
        if v[on] > ONSET_SPEED_LIMIT * v[ipv]:
            raise RecordingError(f"{tr.label}: already moving at {v[on] / v[ipv]:.0%} of peak "
                                 "speed where the recording starts; the movement's start is "
                                 "not recorded")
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
                t_settle=_settle(vv, kf - on, fs), grid_theta=thg - thg[0], i_on=on, i_kf=kf)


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


def _one_braking_lobe(psi, floor=1e-3):
    """The braking lobe is the negative run that holds the minimum: brief dips below zero
    before it (a pause between submovements of slow trials, where damping carries most of
    the actuation) are lifted to ``floor`` x the peak, so that psi crosses zero once."""
    psi = psi.copy()
    imin = int(np.argmin(psi))
    start = imin
    while start > 0 and psi[start - 1] < 0:
        start -= 1
    early = psi[:start] < floor
    psi[:start] = np.where(early, floor, psi[:start])
    return psi / psi.max()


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
    if problems(psi):
        psi = _one_braking_lobe(psi)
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


def scale_braking(psi, c, dnap="knots"):
    """``psi`` with its braking (negative) lobe multiplied by ``c``. For the knot recipe the
    knots of the lobe (brake, minimum, end when negative) are scaled and the spline redrawn,
    so the DNAP stays the eight-knot spline; for the mean, the negative samples."""
    if dnap == "knots":
        X, _ = knotlib.extract(psi)
        X = X.copy()
        y = X[8:]
        y[5:] = np.where(y[5:] < 0, c * y[5:], y[5:])
        return knotlib.grid_dnap(X, psi.size - 1)
    return np.where(psi < 0, c * psi, psi)


def handover_ratio(plant, psi, alpha, lam):
    """Per trial: velocity at the end of the simulated ballistic phase over alpha / t_b; a
    stalled phase (velocity 0 before alpha) counts as 0, a timeout as NaN."""
    b = ballistic(plant, psi, alpha, lam, rate=1000.0, t_max=10.0, record=False)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = b["omega_s"] / (alpha / b["t_switch"])
    r = np.where(b["stalled"], 0.0, r)
    return np.where(b["timeout"], np.nan, r)


BALANCE_STEPS = 12


def balance_braking(plant, psi, dnap, alpha, t_b, iqr, progress=None):
    """Scale the braking lobe of ``psi`` as little as needed for the median simulated
    hand-over ratio (velocity at the end of the ballistic phase over alpha / t_b, each trial
    with its duration-matched lam) to fall inside the recorded interquartile range ``iqr``:
    unchanged when it already does, else moved inside it (``iqr`` = the recorded 25th, 75th,
    30th and 70th percentiles).

    Why: the mean over trials in zeta is flatter than any trial (the trials' peaks sit at
    different zeta; the mean's peak is 0.3-0.6 of theirs before it is rescaled to 1), so one
    lam per trial cannot match both the trial's duration and its end speed: matched on
    duration, the kinetic energy left at k_f (the difference of the two lobes) comes out
    wrong, most for subjects who brake to a near stop (dwell selection). The scale ``c``
    restores the recorded energy balance; the shape of each lobe is unchanged. Returns
    ``(psi_c, c, info)``."""
    def ratio(c):
        q = scale_braking(psi, c, dnap)
        if problems(q):
            return None, q
        lam = match_lambda(plant, q, alpha, t_b, iters=22)
        return float(np.nanmedian(handover_ratio(plant, q, alpha, lam))), q

    lam1 = match_lambda(plant, psi, alpha, t_b, iters=22)
    r1 = float(np.nanmedian(handover_ratio(plant, psi, alpha, lam1)))
    q25, q75 = (float(x) for x in iqr[:2])
    info = {"recorded_iqr": [q25, q75], "before": r1, "scale": 1.0, "after": r1}
    if q25 <= r1 <= q75:
        return psi, 1.0, info
    # to the nearer of the 30th / 70th percentiles: inside the IQR by a margin, so that the
    # sampling noise of a generated population does not put its median back on the edge
    target = float(iqr[3] if r1 > q75 else iqr[2])
    info["target"] = target
    # the ratio falls as the braking lobe grows: bisection on c between lo (ratio above the
    # target) and hi (below it, or not a valid DNAP)
    if r1 > target:
        lo, hi = 1.0, 1.5
        while hi < 8.0:
            r, _ = ratio(hi)
            if r is None or r <= target:
                break
            lo, hi = hi, hi * 1.5
    else:
        lo, hi = 0.0, 1.0
    for k in range(BALANCE_STEPS):
        mid = 0.5 * (lo + hi)
        r, _ = ratio(mid)
        if r is None or r < target:
            hi = mid
        else:
            lo = mid
        if progress:
            progress(k + 1, BALANCE_STEPS)
    r, q = ratio(lo)
    if r is None:
        return psi, 1.0, info
    info.update(scale=float(lo), after=r)
    return q, float(lo), info


def _split_rms(P, even, smooth):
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


HELDOUT_SPLITS = 40
HELDOUT_SEED = 20142


def heldout_rms(P, even, smooth):
    """Split-half check of the DNAP recipes: RMS (over zeta) between the DNAP built from one
    half of the trials and the plain mean (peak 1) of the other half, averaged over both
    directions; ``{"mean": ..., "knots": ...}`` (``None`` where a half gives no landmarks)
    for the even/odd split, and under ``random_splits`` the averages over
    :data:`HELDOUT_SPLITS` random halvings (fixed seed) with the SD of the per-split
    difference knots - mean: a single split decides the comparison by chance when the
    difference is smaller than that SD."""
    out = _split_rms(P, even, smooth)
    n = P.shape[0]
    rng = np.random.default_rng(HELDOUT_SEED)
    rows = []
    for _ in range(HELDOUT_SPLITS):
        a = np.zeros(n, bool)
        a[rng.permutation(n)[: n // 2]] = True
        r = _split_rms(P, a, smooth)
        if r["knots"] is not None and r["mean"] is not None:
            rows.append((r["knots"], r["mean"]))
    if len(rows) >= 2:
        k, m = np.array(rows).T
        out["random_splits"] = {"n": len(rows), "seed": HELDOUT_SEED, "knots": float(k.mean()),
                                "mean": float(m.mean()),
                                "knots_minus_mean_sd": float(np.std(k - m, ddof=1)),
                                "knots_better_share": float(np.mean(k < m))}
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


ALPHA_FLOOR = 0.2  # smallest alpha / alpha_hat a draw may give


def stall_share_for_sigma(ratio, lo, hi, sigma):
    """Share of ballistic phases that stall when lam_hat = ``ratio`` x lam_stall and
    eps_lambda is a normal of SD ``sigma`` truncated to [lo, hi] sigma: the probability that
    eps falls below ``1 / ratio - 1``."""
    from scipy import special
    if ratio <= 0:
        return 1.0
    e_s = 1.0 / ratio - 1.0
    if not sigma > 0:
        return float(e_s >= 0)
    a, b = special.ndtr(lo), special.ndtr(hi)
    z = min(max(e_s / sigma, lo), hi)
    return float((special.ndtr(z) - a) / (b - a))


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

    from scipy import optimize  # here: importing it costs every command's start-up
    res = optimize.least_squares(resid, x0, bounds=bounds, loss="soft_l1", f_scale=0.3)
    return res.x, f


def _r2(y, pred):
    ss = np.sum((y - y.mean()) ** 2)
    return float(1 - np.sum((y - pred) ** 2) / ss) if ss > 0 else float("nan")


def _robust_sd(x):
    x = np.asarray(x, float)
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


RHO_MAX = 0.95  # |correlation| of the noise normals: a degenerate copula is not a subject


def _normal_score_corr(x, y):
    """Correlation of the normal scores behind ``x`` and ``y`` from Spearman's rank
    correlation (``2 sin(pi r_s / 6)``, exact for a Gaussian copula, robust to the heavy
    tails of relative residuals); 0 with fewer than 4 pairs."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if x.size < 4 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return 0.0
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    rs = float(np.corrcoef(rx, ry)[0, 1])
    return float(np.clip(2.0 * math.sin(math.pi * rs / 6.0), -RHO_MAX, RHO_MAX))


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


def fit_profile(recordings, *, plant=None, plant_params=None, scale=1.0, unit=None,
                name="subject", reader=None, strict=False, corrector=None, manager=None,
                command=None, progress=True, **options):
    """Fit a subject profile from recording files (see module docstring).

    ``scale`` multiplies recorded displacements (e.g. px -> rad) and ``unit`` names the
    result's unit. ``plant`` and ``corrector`` default to the registry's defaults
    (:meth:`dnapgen.plugins.Manager.default`). Returns a :class:`~dnapgen.profile.Profile`.
    """
    manager = manager or get_manager()
    plant = plant if plant is not None else manager.default("plant").name
    corrector = corrector if corrector is not None else manager.default("corrector").name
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
    tick = _Stages(progress)
    notes = [n for f in files for n in getattr(f[2], "notes", ())]
    for n in notes:
        tick.say(f"dnapgen fit: note: {n}")
    per, skipped = [], [m for f in files for m in f[3]]
    literal = []
    durations = []  # (D, W, MT) of every trial read, also those skipped for the DNAP
    intervals = []  # median sampling interval (s) of each trial
    n_read = sum(len(f[2]) for f in files)
    cheap_ok, first_bad = 0, None
    for path, rname, trials, _ in files:  # cheap checks of every trial first: fail fast
        for tr in trials:
            try:
                check_trial(tr, **opts)
                cheap_ok += 1
            except RecordingError as exc:
                first_bad = first_bad or str(exc)
    if cheap_ok < 4 and not strict:  # --strict stops at the first bad trial, in file order
        raise RecordingError(f"only {cheap_ok} of {n_read} trials in "
                             f"{', '.join(str(f[0]) for f in files)} can be used (first problem: "
                             f"{first_bad or skipped[:1]}); need at least 4")
    for path, rname, trials, _ in files:
        for tr in trials:
            tick("reading trials", len(per) + len(skipped), n_read)
            if tr.t.size >= 2:
                dt = np.diff(np.asarray(tr.t, float))
                dt = dt[dt > 0]
                if dt.size:
                    intervals.append(float(np.median(dt)))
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
        tick.say(f"dnapgen fit: skipped {len(skipped)} trial(s); first: {skipped[0]}")
    psi, P, smoothed, psi_mean = build_dnap(per, opts["L"], opts["smooth"], opts["dnap"])
    tick("DNAP")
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
    ratio_rec = np.array([p["v_b"] / (p["alpha"] / p["t_b"]) for p in per])
    balance = None
    if opts["balance"]:
        psi, _, balance = balance_braking(
            plant_obj, psi, opts["dnap"], alpha, t_b,
            np.percentile(ratio_rec, [25, 75, 30, 70]),
            progress=lambda k, n: tick("balancing the braking lobe", k, n))
    lam = match_lambda(plant_obj, psi, alpha, t_b)
    tick("lambda per trial")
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
    sig_a, sig_l = _robust_sd(res_a[even]), _robust_sd(res_l[even])
    rho_al = _normal_score_corr(res_a[even], res_l[even])
    # alpha draws stay above ALPHA_FLOOR alpha_hat: the lower truncation bound (in units of
    # sigma_alpha) moves in for a noisy subject instead of the subject's sigma shrinking
    a_lo = noise0.alpha_bounds[0]
    if sig_a > 0 and 1 + a_lo * sig_a < ALPHA_FLOOR:
        a_lo = -(1 - ALPHA_FLOOR) / sig_a
        notes.append(f"sigma_alpha {sig_a:.3f} (the subject's): alpha draws truncated at "
                     f"{a_lo:.2f} sigma so that alpha stays above {ALPHA_FLOOR:g} alpha_hat")
    # stalls are a hand-over like any other (the corrector starts where the ballistic phase
    # stopped); the expected share at the calibrated task most prone to them is a diagnostic
    tk = np.array(sorted({(float(d), float(w)) for d, w in zip(D, W)}))
    tD, tID = tk[:, 0], np.log2(2 * tk[:, 0] / tk[:, 1])
    lam_stall = stall_lambda(plant_obj, psi, amodel(tD, tID))
    ratio = float(np.min(lmodel(tD, tID) / lam_stall))
    stall_share = stall_share_for_sigma(ratio, *noise0.lambda_bounds, sig_l)
    tick("noise model")

    # held-out reproduction of the ballistic duration by each lam definition
    def heldout(lm):
        T, _ = ballistic_time(plant_obj, psi, alpha[odd], lm(D[odd], ID[odd]), 10.0)
        fin = np.isfinite(T)
        rel = T[fin] / t_b[odd][fin] - 1
        # over the trials that reach alpha; None when every held-out trial stalls
        return {"median_abs_rel_error_t_ballistic": float(np.median(np.abs(rel))) if rel.size else None,
                "stalled_share": float(np.mean(~fin))}

    T_own, _ = ballistic_time(plant_obj, psi, alpha, lam_alt, 10.0)
    handover_sim = _handover(plant_obj, psi, alpha, lam)
    handover_alt = _handover(plant_obj, psi, alpha, lam_alt)

    # corrector calibration
    mt = np.array([p["duration"] for p in per])
    corr_settings, corr_diag = calibrate_corrector(
        manager, corrector, CalibrationData(
            trials=per, alpha_model=amodel, even=np.flatnonzero(even), odd=np.flatnonzero(odd),
            durations=np.array(durations), plant=plant_obj, fs=float(opts["fs"]), unit=unit or "",
            psi=psi, lam=lam))

    tasks = sorted({(float(d), float(w)) for d, w in zip(D, W)})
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
        "braking_balance": balance,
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
                                      (float(np.median(np.abs(T_own / t_b - 1)[np.isfinite(T_own)]))
                                       if np.isfinite(T_own).any() else None),
                                  "heldout": heldout(lmodel_alt)},
        "sigma_raw": {"alpha": sig_a, "lambda": sig_l, "capped": False,
                      "lam_stall": [float(x) for x in lam_stall],
                      "stall_share_worst_task": stall_share},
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
    tick("knot statistics")
    knots = fit_knots(psi, P, smoothed, len(per))
    warnings = fit_warnings(diagnostics, corr_settings, balance, len(per) + len(skipped),
                            intervals, opts, stall_share)
    tick.done()
    for w in warnings:
        tick.say(f"dnapgen fit: warning: {w}")
    diagnostics["warnings"] = warnings
    diagnostics["notes"] = notes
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
    from .lateral import from_recorded
    lateral = from_recorded([tr for f in files for tr in f[2]], scale)
    return Profile(
        name=name, unit=unit,
        description=f"fitted by dnapgen {__version__} from {len(per)} trials",
        plant={"name": plant, "params": plant_obj.params(), "linear": lin},
        dnap=DNAP(psi=psi), alpha_model=amodel, lam_model=lmodel,
        noise=Noise(sigma_alpha=sig_a, sigma_lambda=sig_l,
                    alpha_bounds=(float(a_lo), noise0.alpha_bounds[1]), rho_alpha_lambda=rho_al),
        corrector={"name": corrector, "settings": corr_settings},
        tasks={"calibrated": [list(t) for t in tasks],
               "D_range": [min(t[0] for t in tasks), max(t[0] for t in tasks)],
               "ID_range": [min(IDs), max(IDs)]},
        max_duration=float(max(10.0, 3 * mt.max())),
        provenance=provenance, diagnostics=diagnostics, knots=knots,
        lateral=lateral)


class _Stages:
    """Progress of a fit on stderr, shown once it has taken more than ``after`` s: the stage
    and, where known, how far it is."""

    def __init__(self, enabled=True, after=2.0, stream=None):
        import time
        self.clock = time.monotonic
        self.t0 = self.clock()
        self.enabled, self.after = bool(enabled), after
        self.stream = stream if stream is not None else sys.stderr
        self.shown = False

    def __call__(self, stage, done=None, total=None):
        if not self.enabled:
            return
        el = self.clock() - self.t0
        if el < self.after:
            return
        self.shown = True
        part = f" {done}/{total}" if total else ""
        self.stream.write(f"\rdnapgen fit: {stage}{part}  {el:5.1f}s\033[K")
        self.stream.flush()

    def say(self, line):
        """Print one message line on stderr, clearing a progress line first."""
        if self.shown:
            self.stream.write("\r\033[K")
        print(line, file=self.stream)
        self.stream.flush()

    def done(self):
        if self.enabled and self.shown:
            self.stream.write(f"\rdnapgen fit: done in {self.clock() - self.t0:.1f}s\033[K\n")
            self.stream.flush()


SKIPPED_WARN = 0.2  # share of skipped trials worth a warning
HANDOVER_SLACK = 0.02  # simulated median hand-over ratio this far outside the recorded IQR: warning
STALL_WARN = 0.25  # expected stall share (slowest calibrated corner) worth a warning


def fit_warnings(diag, corr_settings, balance, n_trials, intervals, opts, stall_share):
    """One line per implausible or unreliable figure of a fit (also kept in the profile's
    ``diagnostics.warnings``): what is wrong, the value, and what it means for the user."""
    out = []
    n_skip = diag["trials_skipped"]
    if n_trials and n_skip / n_trials > SKIPPED_WARN:
        out.append(f"{n_skip} of {n_trials} trials skipped ({n_skip / n_trials:.0%}); the "
                   "profile rests on the rest (diagnostics.skipped lists why)")
    for what, key in (("alpha model", "alpha_model"), ("lambda model", "lam_model")):
        r2 = diag[key].get("r2_odd")
        if r2 is not None and math.isfinite(r2) and r2 < 0:
            out.append(f"{what}: held-out r^2 {r2:.3f} < 0 (it predicts the odd trials worse "
                       "than their mean)")
    r2 = diag.get("corrector", {}).get("mt_law_even_fit_r2_odd")
    if r2 is not None and math.isfinite(r2) and r2 < 0:
        out.append(f"selection-time law: held-out r^2 {r2:.3f} < 0")
    for key, what in (("mt_a", "selection-time intercept"), ("sub_a", "submovement-time intercept")):
        v = corr_settings.get(key)
        if v is not None and v < 0:
            out.append(f"{what} {v:.3f} s is negative (implausible: a movement time below zero "
                       "at low ID); more tasks with low ID would pin it")
    h = diag["handover_velocity_ratio"]
    lo, hi = h.get("recorded_iqr", (h["recorded_median"],) * 2)
    if not lo - HANDOVER_SLACK <= h["simulated_median"] <= hi + HANDOVER_SLACK:
        out.append(f"hand-over velocity ratio: simulated median {h['simulated_median']:.2f} "
                   f"outside the recorded interquartile range {lo:.2f}-{hi:.2f} "
                   f"(median {h['recorded_median']:.2f})")
    if balance is not None and balance.get("scale") is not None and not 0.25 <= balance["scale"] <= 4:
        out.append(f"braking lobe scaled by {balance['scale']:.2f} to match the recorded "
                   "hand-over; the mean DNAP is far from the trials' energy balance")
    if stall_share > STALL_WARN:
        out.append(f"{stall_share:.0%} of ballistic phases are expected to stall at the slowest "
                   "calibrated task (sigma_lambda {:.3f}); they hand over to the corrector "
                   "early".format(diag["sigma_raw"]["lambda"]))
    if intervals:
        dt = float(np.median(intervals))
        if 1.0 / dt < 2 * opts["cutoff"]:
            out.append(f"recording sampled at {1 / dt:.3g} Hz, below twice the {opts['cutoff']:g} Hz "
                       "low-pass cut-off: accelerations, onset and k_f are poorly resolved "
                       "(lower --cutoff or record faster)")
    return out


def _handover(plant, psi, alpha, lam):
    """Velocity at the end of the simulated ballistic phase over alpha / t_ballistic."""
    T, b = ballistic_time(plant, psi, alpha, lam, 10.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = b["omega_s"] / (alpha / b["t_switch"])
    return r[np.isfinite(T)]


def calibrate_corrector(manager, name, data):
    """``(settings, diagnostics)`` of corrector ``name`` from its factory's optional
    ``calibrate(data)`` (a dict of settings; a ``"diagnostics"`` entry, if any, goes to the
    profile's diagnostics). Without ``calibrate``: the corrector's defaults (empty
    settings). The settings are checked by building the corrector from them."""
    comp = manager.get("corrector", name)
    cal = getattr(comp.obj, "calibrate", None)
    if cal is None:
        return {}, {}
    who = f"corrector {name!r} of plugin {comp.plugin!r}"
    try:
        settings = cal(data)
    except DnapgenError:
        raise
    except Exception as exc:
        raise PluginError(f"{who}: calibrate() failed: {type(exc).__name__}: {exc}") from None
    if not isinstance(settings, dict):
        raise PluginError(f"{who}: calibrate() must return a dict of settings, got "
                          f"{type(settings).__name__}")
    settings = dict(settings)
    diag = settings.pop("diagnostics", {})
    make_corrector(manager, name, settings)
    return settings, diag

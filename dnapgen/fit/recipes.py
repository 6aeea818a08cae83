"""The DNAP from the per-trial normalized actuations: the recipes (the eight-knot spline
through the smoothed mean's landmarks, or the smoothed mean), the braking balance against
the recorded hand-over, the held-out error and the knots' statistics."""

from __future__ import annotations

import numpy as np

from .. import knots as knotlib
from ..dnap import problems
from ..engine import ballistic
from ..errors import DnapgenError
from .timing import match_lambda

DNAP_RECIPES = ("knots", "mean")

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
    the default between-subject covariance calibrated to a public reference (Balabit users
    7, 9, 20; docs/subjects.md)."""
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

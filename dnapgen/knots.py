"""Eight-knot spline DNAPs (end of Section III of the paper): landmarks, spline, statistics.

Landmarks
---------
Every valid DNAP (``psi(0) > 0``, peak 1, one positive-to-negative zero crossing, positive
lobe larger than the negative one) has these eight points, in this order of ``zeta``:

====  =========  ==================================================================
 k    name       definition (on the linear-interpolated DNAP)
====  =========  ==================================================================
 0    ``start``  initial amplitude ``(0, psi(0))``
 1    ``rise``   half rise: first ``zeta`` with ``psi = (psi(0) + 1) / 2``
 2    ``peak``   the maximum ``(zeta_peak, 1)`` (first maximal grid point)
 3    ``fall``   half peak on the falling flank: first ``zeta > zeta_peak`` with ``psi = 1/2``
 4    ``zero``   zero crossing ``(zeta_0, 0)``: the sign change to negative that opens the
                 minimum's lobe (on a valid DNAP the only one), located linearly between
                 the two grid points around it
 5    ``brake``  the braking flank: ``zeta_0 + (2/3) (zeta_min - zeta_0)``, ``psi`` there
 6    ``min``    the negative minimum ``(zeta_min, psi_min)`` (grid points after the peak,
                 the last grid point excluded so that it differs from ``end``)
 7    ``end``    final amplitude ``(1, psi(1))``
====  =========  ==================================================================

The paper names initial and final amplitude, peak value and zero crossing; the two level
points (half rise, half peak) exist in every valid DNAP (by the intermediate value theorem
each lies strictly between its neighbours) and are robust: a small change of ``psi`` moves
them a little, unlike argmax-type points.

The ``brake`` knot is placed by ``zeta``, not by a level: a level point of the braking lobe
(such as 90 % of the minimum) sits wherever the lobe happens to pass that level, which for a
deep, late minimum reached by a steep final descent is a fraction of a grid cell before the
minimum; two knots that close leave the spline between zero crossing and brake to span
almost the whole lobe, and the knot moves by whole cells between resampled trials. At
:data:`BRAKE_FRACTION` of the way from the zero crossing to the minimum the knot is always
separated from both by a fixed share of the lobe's width (1/3 and 2/3 of
``zeta_min - zeta_0``), and it depends continuously on the zero crossing, the minimum's
location and ``psi``, whatever the lobe's depth or timing. Its ``psi`` (between ``psi_min``
and 0, since the lobe is negative from its opening crossing to the minimum) is a free
coordinate. On the recorded P50 subject the even/odd held-out RMS of the spline
(``dnap_heldout_rms``, see ``dnapgen.fit.heldout_rms``) is 0.21 with fractions 0.6-0.8
(0.22 at 0.5; 0.31 with the level point at 0.9 psi_min; 0.22 for the smoothed mean
itself); 2/3 is a round value inside that flat range, not a fit to one recording.

Coordinates
-----------
A knot vector has 16 coordinates ``(zeta_0 .. zeta_7, psi_0 .. psi_7)``. Five are fixed by
the definitions (``zeta_start = 0``, ``zeta_end = 1``, ``psi_peak = 1``, ``psi_fall = 1/2``,
``psi_zero = 0``) and two follow from others (``psi_rise = (1 + psi_start) / 2``,
``zeta_brake = zeta_zero + BRAKE_FRACTION (zeta_min - zeta_zero)``), so 9 are free
(:data:`FREE`): the zeta of rise, peak, fall, zero and min and psi of start, brake, min
and end. Statistics are a mean vector (16) and a covariance
(16 x 16) of the form ``A C A^T`` (:data:`MAP_A`) whose 9 x 9 block ``C`` of the free
coordinates must be positive definite; sampling draws the free coordinates and maps them.

Spline
------
Piecewise cubic Hermite with the PCHIP (Fritsch-Butland) slopes of
:class:`scipy.interpolate.PchipInterpolator` (zero at a local extremum, else a weighted
harmonic mean of the neighbouring secants; at the ends the three-point formula), vectorised
over many knot vectors at once, with one change: the slope at ``zeta = 1`` is capped at
1.5 times the end interval's secant (:data:`END_SLOPE_LIMIT`; scipy caps it at 3 times, and
only across a sign change). Shape-preserving either way: monotone between knots, extrema
only at knots, so no wiggles and no overshoot above the peak. Why the cap: the recorded
braking torque is released steeply over the last few percent of displacement (``min`` to
``end``; the smoothed mean's last 0.02 of zeta rises with slope 40), the three-point formula
makes the end slope 47 there, and the acceleration then jumps between 500 Hz samples just
before the hand-over by up to 0.26 of its peak (recorded maximum 0.258); with the cap
(slope 41) the largest jump is 0.25, as with the linear-interpolated mean (0.24). On a
smooth sine-shaped DNAP (``tests/test_knots.py``) the cap raises the error over the last
segment from 0.018 to 0.030 (the largest error, 0.044, is elsewhere). A synthetic
DNAP is the spline evaluated on the uniform grid ``zeta = k / L`` and divided by its grid
maximum (peak exactly 1).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DnapgenError, ProfileError

NAMES = ("start", "rise", "peak", "fall", "zero", "brake", "min", "end")
N_KNOTS = 8
N_COORDS = 16
COORD_NAMES = tuple([f"zeta_{n}" for n in NAMES] + [f"psi_{n}" for n in NAMES])
RISE_LEVEL = 0.5   # fraction of the rise from psi(0) to 1
FALL_LEVEL = 0.5   # psi level on the falling flank
BRAKE_FRACTION = 2.0 / 3.0  # brake knot's share of the way from zero crossing to minimum
FIXED = {0: 0.0, 7: 1.0, 8 + 2: 1.0, 8 + 3: FALL_LEVEL, 8 + 4: 0.0}
"""Index -> value of the coordinates fixed by the landmark definitions."""
FREE = np.array([1, 2, 3, 4, 6, 8, 13, 14, 15])
"""The 9 free coordinates: zeta of rise, peak, fall, zero and min, psi of start, brake, min
and end. The psi of the rise knot and the zeta of the brake knot follow from them
(``psi_rise = RISE_LEVEL + (1 - RISE_LEVEL) psi_start``,
``zeta_brake = (1 - BRAKE_FRACTION) zeta_zero + BRAKE_FRACTION zeta_min``)."""


def _affine_map():
    """``X = b + A @ x_free``: how the 16 coordinates follow from the 9 free ones."""
    A = np.zeros((N_COORDS, FREE.size))
    b = np.zeros(N_COORDS)
    for j, i in enumerate(FREE):
        A[i, j] = 1.0
    for i, v in FIXED.items():
        b[i] = v
    b[8 + 1] = RISE_LEVEL
    A[8 + 1, list(FREE).index(8)] = 1.0 - RISE_LEVEL
    A[5, list(FREE).index(4)] = 1.0 - BRAKE_FRACTION
    A[5, list(FREE).index(6)] = BRAKE_FRACTION
    return A, b


MAP_A, MAP_B = _affine_map()


def _trapz(y, dx):
    return dx * (y[..., 1:] + y[..., :-1]).sum(-1) * 0.5


# -- extraction ---------------------------------------------------------------------------------
def _first_level(psi, z, start_idx, stop_idx, level, rising):
    """First crossing of ``level`` by the linear DNAP after grid index ``start_idx`` (row-wise),
    searching cells ``[i, i+1]`` with ``start_idx <= i < stop_idx``."""
    M, n = psi.shape
    i = np.arange(n - 1)[None, :]
    a, b = psi[:, :-1], psi[:, 1:]
    lv = level[:, None]
    hit = (b >= lv) & (a < lv) if rising else (b <= lv) & (a > lv)
    hit &= (i >= start_idx[:, None]) & (i < stop_idx[:, None])
    ok = hit.any(1)
    k = np.argmax(hit, 1)
    r = np.arange(M)
    pa, pb = a[r, k], b[r, k]
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(pb != pa, (level - pa) / (pb - pa), 0.0)
    L = n - 1
    return z[k] + np.clip(f, 0.0, 1.0) / L, ok


def extract(psi, *, strict=True):
    """Knot vectors of DNAPs ``psi`` (shape ``(L+1,)`` or ``(M, L+1)``; peak need not be 1,
    rows are divided by their maximum first). Vectorised over rows.

    Returns ``(X, ok)``: ``X`` shape ``(M, 16)`` (or ``(16,)``), ``ok`` the rows whose
    landmarks exist. With ``strict`` a row without landmarks raises :class:`DnapgenError`
    naming the missing landmark.
    """
    psi = np.asarray(psi, float)
    one = psi.ndim == 1
    psi = np.atleast_2d(psi)
    M, n = psi.shape
    if n < 5:
        raise DnapgenError(f"a DNAP needs at least 5 grid points for eight knots, got {n}")
    psi = psi / psi.max(axis=1, keepdims=True)
    L = n - 1
    z = np.linspace(0.0, 1.0, n)
    r = np.arange(M)
    idx = np.arange(n)[None, :]
    ip = np.argmax(psi, 1)
    problems = {}
    problems["peak"] = ip == 0
    problems["start"] = psi[:, 0] <= 0
    # the minimum first, then the zero crossing that opens its lobe: on a valid DNAP that is
    # the only crossing; on a per-trial profile with a brief dip below zero before a second
    # push it is the last one before the minimum, so that the braking lobe between zero and
    # min stays negative
    neg = (idx > ip[:, None]) & (idx <= L - 1) & (psi < 0)
    problems["min"] = ~neg.any(1)
    im = np.argmin(np.where(neg, psi, np.inf), 1)
    im = np.where(problems["min"], L - 1, im)
    prev = np.concatenate([psi[:, :1], psi[:, :-1]], 1)
    opens = (idx > ip[:, None]) & (idx <= im[:, None]) & (psi < 0) & (prev >= 0)
    problems["zero"] = ~opens.any(1)
    j = n - 1 - np.argmax(opens[:, ::-1], 1)
    j = np.where(problems["zero"], L, j)
    pa, pb = psi[r, j - 1], psi[r, j]
    zc = z[j - 1] + np.where(pa > 0, pa / (pa - pb), 0.0) / L
    pmin = psi[r, im]
    p0 = psi[:, 0]
    zr, ok_r = _first_level(psi, z, np.zeros(M, int), ip, p0 + RISE_LEVEL * (1 - p0), True)
    zf, ok_f = _first_level(psi, z, ip, j, np.full(M, FALL_LEVEL), False)
    zb = (1.0 - BRAKE_FRACTION) * zc + BRAKE_FRACTION * z[im]
    kb = np.clip(np.floor(zb * L).astype(int), 0, L - 1)
    fb = np.clip(zb * L - kb, 0.0, 1.0)
    pbk = psi[r, kb] + fb * (psi[r, np.minimum(kb + 1, L)] - psi[r, kb])
    problems["rise"] = ~ok_r
    problems["fall"] = ~ok_f
    # the lobe is negative from its opening crossing to the minimum, so the brake knot lies
    # strictly between zero and the minimum unless the lobe is flat there
    problems["brake"] = ~((pbk < 0) & (pbk > pmin))
    X = np.empty((M, N_COORDS))
    X[:, 0:8] = np.stack([np.zeros(M), zr, z[ip], zf, zc, zb, z[im], np.ones(M)], 1)
    X[:, 8:16] = np.stack([p0, p0 + RISE_LEVEL * (1 - p0), np.ones(M), np.full(M, FALL_LEVEL),
                           np.zeros(M), pbk, pmin, psi[:, -1]], 1)
    bad = np.zeros(M, bool)
    for v in problems.values():
        bad |= v
    ok = ~bad & np.all(np.diff(X[:, :8], axis=1) > 0, axis=1)
    if strict and not ok.all():
        row = int(np.flatnonzero(~ok)[0])
        which = [k for k, v in problems.items() if v[row]] or ["knot order"]
        raise DnapgenError(f"DNAP{'' if one else f' row {row}'} has no eight-knot landmarks: "
                           f"{', '.join(which)} not found (is it a valid DNAP?)")
    return (X[0], bool(ok[0])) if one else (X, ok)


# -- spline ----------------------------------------------------------------------------------------
END_SLOPE_LIMIT = 1.5
"""The slope at ``zeta = 1`` is at most this multiple of the end interval's secant."""


def _edge(h0, h1, m0, m1, limit=3.0):
    """End slope: the three-point (non-centred) formula, set to 0 where its sign differs
    from the end secant ``m0`` and capped at ``limit * m0``. With ``limit = 3`` this is
    scipy's PCHIP end slope (scipy caps at ``3 m0`` only across a sign change of the
    secants, but with equal signs the formula stays below ``2 m0``)."""
    d = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    d = np.where(np.sign(d) != np.sign(m0), 0.0, d)
    return np.where(np.abs(d) > limit * np.abs(m0), limit * m0, d)


def pchip_slopes(x, y):
    """PCHIP slopes at the knots, row-wise (``x``, ``y`` shape ``(M, K)``), the last one
    capped at ``END_SLOPE_LIMIT`` times the last secant."""
    h = np.diff(x, axis=-1)
    m = np.diff(y, axis=-1) / h
    d = np.empty_like(y)
    m0, m1 = m[:, :-1], m[:, 1:]
    h0, h1 = h[:, :-1], h[:, 1:]
    w1, w2 = 2 * h1 + h0, h1 + 2 * h0
    flat = (np.sign(m0) != np.sign(m1)) | (m0 == 0) | (m1 == 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = (w1 + w2) / (w1 / m0 + w2 / m1)
    d[:, 1:-1] = np.where(flat, 0.0, inner)
    d[:, 0] = _edge(h[:, 0], h[:, 1], m[:, 0], m[:, 1])
    d[:, -1] = _edge(h[:, -1], h[:, -2], m[:, -1], m[:, -2], END_SLOPE_LIMIT)
    return d


def spline(X, zeta):
    """The PCHIP spline through knot vectors ``X`` (``(16,)`` or ``(M, 16)``) at ``zeta``
    (1-D, shared by all rows); returns ``(len(zeta),)`` or ``(M, len(zeta))``."""
    X = np.asarray(X, float)
    one = X.ndim == 1
    X = np.atleast_2d(X)
    x, y = X[:, :8], X[:, 8:]
    zq = np.asarray(zeta, float)
    d = pchip_slopes(x, y)
    # interval 0..6 = number of inner knots <= zeta: +1 where each knot enters the grid
    # (zeta is shared by all rows, so one flat searchsorted), then a running sum
    pos = np.searchsorted(zq, x[:, 1:-1].ravel(), side="left").reshape(x.shape[0], -1)
    marks = np.zeros((x.shape[0], zq.size + 1), np.int64)
    np.add.at(marks, (np.arange(x.shape[0])[:, None], pos), 1)
    k = np.minimum(np.cumsum(marks, axis=1)[:, :-1], 6)
    rows = np.arange(X.shape[0])[:, None]
    x0, x1 = x[rows, k], x[rows, k + 1]
    y0, y1 = y[rows, k], y[rows, k + 1]
    d0, d1 = d[rows, k], d[rows, k + 1]
    h = x1 - x0
    t = (zq[None, :] - x0) / h
    t2, t3 = t * t, t * t * t
    s = ((2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + t) * h * d0
         + (-2 * t3 + 3 * t2) * y1 + (t3 - t2) * h * d1)
    return s[0] if one else s


def grid_dnap(X, L=100):
    """Synthetic DNAPs on ``zeta = k / L``: the spline through ``X``, divided by its grid
    maximum (peak exactly 1). Shape ``(M, L+1)`` (or ``(L+1,)``)."""
    s = spline(X, np.linspace(0.0, 1.0, L + 1))
    return s / s.max(axis=-1, keepdims=True)


def spline_error(psi):
    """Max abs difference on [0, 1] between a DNAP (linear between grid points) and the
    spline through its own knots, on a grid 20 times finer than the DNAP's."""
    psi = np.asarray(psi, float)
    L = psi.size - 1
    X, _ = extract(psi)
    zf = np.linspace(0.0, 1.0, 20 * L + 1)
    return float(np.max(np.abs(spline(X, zf) - np.interp(zf, np.linspace(0, 1, L + 1), psi / psi.max()))))


# -- validity ----------------------------------------------------------------------------------------
def grid_problems_mask(psi):
    """Row-wise mask of DNAPs on a grid that :func:`dnapgen.dnap.problems` would reject
    (non-finite, psi(0) <= 0, peak != 1, not exactly one + to - crossing, positive area not
    larger than negative area). Vectorised."""
    psi = np.atleast_2d(np.asarray(psi, float))
    fin = np.all(np.isfinite(psi), 1)
    p = np.where(np.isfinite(psi), psi, 0.0)
    s = np.sign(p)
    # sign changes ignoring exact zeros: carry the last non-zero sign forward
    idx = np.where(s != 0, np.arange(s.shape[1])[None, :], 0)
    idx = np.maximum.accumulate(idx, axis=1)
    carried = np.take_along_axis(s, idx, 1)
    nz = s != 0
    prev = np.concatenate([np.zeros((s.shape[0], 1)), carried[:, :-1]], 1)
    cross = np.sum(nz & (s < 0) & (prev > 0), 1)
    pos = _trapz(np.clip(p, 0, None), 1.0)
    neg = -_trapz(np.clip(p, None, 0), 1.0)
    return ~fin | (p[:, 0] <= 0) | (np.abs(p.max(1) - 1.0) > 1e-9) | (cross != 1) | ~(pos > neg)


def valid_knots(X, L=100):
    """Row-wise validity of knot vectors: the landmark semantics (zeta strictly increasing
    from 0 to 1, fixed coordinates at their values, ``psi_start > 0``, rise and fall knots
    positive, brake and min knots negative with the min the lowest knot, every knot below the
    peak) and the grid DNAP valid (:func:`grid_problems_mask`). Returns
    ``(ok, grid_psi)``."""
    X = np.atleast_2d(np.asarray(X, float))
    z, p = X[:, :8], X[:, 8:]
    ok = np.all(np.isfinite(X), 1)
    Xs = np.where(np.isfinite(X), X, 0.0)
    z, p = Xs[:, :8], Xs[:, 8:]
    ok &= np.all(np.diff(z, axis=1) > 1e-9, 1)
    for i, v in FIXED.items():
        ok &= Xs[:, i] == v
    ok &= (p[:, 0] > 0) & (p[:, 1] > 0) & (p[:, 3] > 0)
    ok &= (p[:, 5] < 0) & (p[:, 6] < p[:, 5]) & np.all(p[:, 6:7] <= p, 1)
    ok &= np.all(np.delete(p, 2, axis=1) < 1.0, 1)
    g = np.zeros((X.shape[0], L + 1))
    if ok.any():
        g[ok] = grid_dnap(Xs[ok], L)
        ok[ok] &= ~grid_problems_mask(g[ok])
    return ok, g


# -- statistics ----------------------------------------------------------------------------------
def check_stats(mean, cov, field="knots"):
    """Validated ``(mean (16,), cov (16, 16))`` arrays; :class:`ProfileError` naming the field
    on a wrong length, non-finite value, asymmetry, a fixed coordinate with a wrong value or
    non-zero variance, or a free block that is not positive definite."""
    try:
        m = np.asarray(mean, dtype=float)
    except (TypeError, ValueError):
        raise ProfileError(f"field {field}.mean must be a list of {N_COORDS} numbers") from None
    if m.shape != (N_COORDS,):
        raise ProfileError(f"field {field}.mean must have {N_COORDS} numbers "
                           f"(zeta_0..7, psi_0..7), got shape {list(m.shape)}")
    if not np.all(np.isfinite(m)):
        bad = COORD_NAMES[int(np.flatnonzero(~np.isfinite(m))[0])]
        raise ProfileError(f"field {field}.mean has a non-finite value ({bad})")
    try:
        c = np.asarray(cov, dtype=float)
    except (TypeError, ValueError):
        raise ProfileError(f"field {field}.cov must be a {N_COORDS} x {N_COORDS} list of lists") from None
    if c.shape != (N_COORDS, N_COORDS):
        raise ProfileError(f"field {field}.cov must be {N_COORDS} x {N_COORDS}, got shape {list(c.shape)}")
    if not np.all(np.isfinite(c)):
        raise ProfileError(f"field {field}.cov has non-finite values")
    if not np.allclose(c, c.T, rtol=1e-9, atol=1e-15):
        raise ProfileError(f"field {field}.cov is not symmetric")
    want_m = MAP_B + MAP_A @ m[FREE]
    for i in range(N_COORDS):
        if abs(m[i] - want_m[i]) > 1e-9:
            raise ProfileError(f"field {field}.mean: {COORD_NAMES[i]} is {m[i]:.6g} but the "
                               f"landmark definitions make it {want_m[i]:.6g}")
    cf = c[np.ix_(FREE, FREE)]
    want_c = MAP_A @ cf @ MAP_A.T
    scale = max(float(np.max(np.abs(cf))), 1e-300)
    badc = np.abs(c - want_c) > 1e-9 * scale
    if badc.any():
        i = int(np.flatnonzero(badc.any(1))[0])
        raise ProfileError(f"field {field}.cov: row {COORD_NAMES[i]} does not follow the "
                           "landmark definitions (fixed coordinates have zero variance; "
                           "psi_rise follows psi_start, zeta_brake zeta_zero and zeta_min)")
    try:
        np.linalg.cholesky(cf)
    except np.linalg.LinAlgError:
        ev = np.linalg.eigvalsh(cf).min()
        raise ProfileError(f"field {field}.cov is not positive definite on the {FREE.size} "
                           f"free coordinates (smallest eigenvalue {ev:.3g})") from None
    return m, c


def check_knots_field(knots, where="knots"):
    """Validate a profile's ``knots`` object (mean, cov and, when present, between.cov)."""
    if not isinstance(knots, dict):
        raise ProfileError(f"field {where} must be an object")
    for key in ("mean", "cov"):
        if key not in knots:
            raise ProfileError(f"missing field {where}.{key}")
    check_stats(knots["mean"], knots["cov"], where)
    if knots.get("between") is not None:
        b = knots["between"]
        if not isinstance(b, dict) or "cov" not in b:
            raise ProfileError(f"field {where}.between must be an object with a cov")
        check_stats(knots["mean"], b["cov"], f"{where}.between")


def _affine(mean, cov, factor):
    Lc = np.linalg.cholesky(cov[np.ix_(FREE, FREE)])
    return mean, factor * Lc


def transform(Z, mean, chol):
    """Knot vectors from standard normals ``Z`` ``(..., 9)``: free coordinates
    ``mean_free + chol @ z``, mapped to all 16 (:data:`MAP_A`, :data:`MAP_B`)."""
    Z = np.asarray(Z, float)
    xf = np.asarray(mean, float)[FREE] + Z @ chol.T
    X = xf @ MAP_A.T + MAP_B
    for i, v in FIXED.items():  # exact (no rounding from the product)
        X[..., i] = v
    return X


def draw(mean, cov, n, rng, *, factor=1.0, L=100, batch=None, min_acceptance=0.01):
    """``n`` valid knot vectors from ``N(mean, factor^2 cov)`` restricted to valid DNAPs, by
    rejection with one Generator ``rng``. Returns ``(X (n, 16), acceptance_rate)``; raises
    :class:`DnapgenError` when fewer than ``min_acceptance`` of the draws are valid."""
    mean, cov = check_stats(mean, cov)
    _, chol = _affine(mean, cov, float(factor))
    out, drawn, got = [], 0, 0
    cap = max(1000, int(math.ceil(n / min_acceptance)))
    while got < n:
        b = batch or max(64, int(1.2 * (n - got) / max(got / drawn if drawn else 1.0, min_acceptance)))
        b = min(b, cap - drawn)
        if b <= 0:
            raise DnapgenError(_rare_msg(got, drawn, factor))
        X = transform(rng.standard_normal((b, FREE.size)), mean, chol)
        ok, _ = valid_knots(X, L)
        drawn += b
        out.append(X[ok])
        got += int(ok.sum())
        if drawn >= 1000 and got / drawn < min_acceptance:
            raise DnapgenError(_rare_msg(got, drawn, factor))
    return np.concatenate(out)[:n], got / drawn


def _rare_msg(got, drawn, factor):
    return (f"knot statistics give valid DNAPs too rarely: {got} of {drawn} draws valid "
            f"(spread factor {factor:g}); narrow the spread or check the profile's knots.cov")


def draw_streams(mean, cov, rngs, *, factor=1.0, L=100, batch=16, max_draws=4096,
                 min_acceptance=0.01):
    """One valid knot vector per Generator in ``rngs`` (one per subject): each Generator
    proposes ``batch`` candidates per round and its first valid one is kept, so a subject's
    draw depends on its own Generator only. Candidates of all subjects are transformed and
    checked in one vectorised call per round. Returns ``(X (N, 16), grid psi (N, L+1),
    tries (N,))``, ``tries`` the number of candidates each subject drew up to its accepted
    one (its own, whatever the other subjects); :class:`DnapgenError` if a subject finds no valid draw within
    ``max_draws``, or when fewer than ``min_acceptance`` of the first 1000+ draws are valid
    (rare valid draws end in an error, never in a different subject: a returned subject
    never depends on the others)."""
    mean, cov = check_stats(mean, cov)
    _, chol = _affine(mean, cov, float(factor))
    N = len(rngs)
    X = np.full((N, N_COORDS), np.nan)
    G = np.full((N, L + 1), np.nan)
    tries = np.zeros(N, np.int64)
    todo = np.arange(N)
    drawn = accepted = 0
    rounds = max(1, max_draws // batch)
    for _ in range(rounds):
        if not todo.size:
            break
        Z = np.stack([rngs[i].standard_normal((batch, FREE.size)) for i in todo])
        C = transform(Z.reshape(-1, FREE.size), mean, chol)
        ok, g = valid_knots(C, L)
        ok = ok.reshape(todo.size, batch)
        drawn += ok.size
        accepted += int(ok.sum())
        has = ok.any(1)
        first = np.argmax(ok, 1)
        sel = np.flatnonzero(has) * batch + first[has]
        X[todo[has]] = C[sel]
        G[todo[has]] = g[sel]
        tries[todo] += np.where(has, first + 1, batch)
        todo = todo[~has]
        if todo.size and drawn >= 1000 and accepted / drawn < min_acceptance:
            raise DnapgenError(_rare_msg(accepted, drawn, factor))
    if todo.size:
        raise DnapgenError(_rare_msg(accepted, drawn, factor) +
                           f" ({todo.size} subject(s) found none in {max_draws} draws)")
    return X, G, tries


# -- statistics from data ------------------------------------------------------------------------
def curve_stats(G):
    """Per-row summaries of grid DNAPs used for calibration: peak location, zero crossing,
    minimum value, negative lobe area (``integral of min(psi, 0) d zeta``, as a positive
    number)."""
    G = np.atleast_2d(G)
    X, _ = extract(G, strict=False)
    L = G.shape[1] - 1
    return dict(peak_zeta=X[:, 2], zero_zeta=X[:, 4], min_psi=X[:, 14],
                neg_area=-_trapz(np.clip(G, None, 0), 1.0 / L))


def bootstrap_means(P, n_boot=400, seed=20140):
    """``n_boot`` bootstrap-over-trials mean profiles from the per-trial profiles ``P``
    (trials x (L+1), as built by :func:`dnapgen.fit.build_dnap`, before peak normalisation
    and smoothing). Resampling weights are multinomial counts, so the bootstrap is one matrix
    product; the seed is fixed so a refit gives the same statistics."""
    P = np.asarray(P, float)
    n = P.shape[0]
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(n, np.full(n, 1.0 / n), size=n_boot)
    means = counts @ P / n
    return means


TRIAL_REFERENCE = {"zero_zeta_sd": 0.09, "min_psi_sd": 0.34}
"""Trial-to-trial SDs on the Balabit users, for comparison with a fitted subject."""


def knot_statistics(psi, boot_psi, *, n_trials, source, trial_psi=None):
    """Knot statistics of one subject: ``mean`` = the knots of its DNAP ``psi``; ``cov`` =
    covariance of the knots of the bootstrap DNAPs ``boot_psi`` (rows, already smoothed like
    ``psi``), plus the grid quantisation variance ``(1/L)^2 / 12`` on the free zeta
    coordinates of grid-point landmarks (peak, min), so that the covariance stays positive
    definite when a landmark never leaves its grid point. With ``trial_psi`` (per-trial
    profiles, built like ``psi``) the trial-to-trial SDs of the landmarks are reported too
    (``trial_to_trial``; a diagnostic, not used for drawing)."""
    psi = np.asarray(psi, float)
    L = psi.size - 1
    mean, _ = extract(psi)
    Xb, ok = extract(boot_psi, strict=False)
    Xb = Xb[ok]
    if Xb.shape[0] < N_COORDS + 2:
        raise DnapgenError(f"only {Xb.shape[0]} bootstrap DNAPs have eight-knot landmarks; "
                           "too few for a knot covariance")
    cf = np.cov(Xb[:, FREE], rowvar=False)
    for i in (2, 6):  # zeta of peak and min: grid points
        j = list(FREE).index(i)
        cf[j, j] += (1.0 / L) ** 2 / 12.0
    ev = np.linalg.eigvalsh(cf)
    ridge = 0.0
    if ev.min() <= 1e-12 * max(ev.max(), 1e-300):
        ridge = 1e-10 * max(ev.max(), 1e-12)
        cf += ridge * np.eye(FREE.size)
    cov = full_cov(cf)
    check_stats(mean, cov)
    return {
        "layout": list(COORD_NAMES),
        "mean": [float(v) for v in mean],
        "cov": [[float(v) for v in row] for row in cov],
        "source": source,
        "n": int(n_trials),
        "n_boot": int(boot_psi.shape[0]),
        "n_boot_valid": int(Xb.shape[0]),
        "ridge": ridge,
        "spline_max_abs_error": spline_error(psi),
        "levels": {"rise": RISE_LEVEL, "fall": FALL_LEVEL, "brake_zeta_fraction": BRAKE_FRACTION},
        **({"trial_to_trial": _trial_sds(trial_psi)} if trial_psi is not None else {}),
    }


def _trial_sds(trial_psi):
    Xt, ok = extract(trial_psi, strict=False)
    Xt = Xt[ok]
    sd = lambda i: float(np.std(Xt[:, i], ddof=1)) if Xt.shape[0] > 1 else float("nan")
    return {"share_with_landmarks": float(ok.mean()), "peak_zeta_sd": sd(2),
            "zero_zeta_sd": sd(4), "min_psi_sd": sd(14), "reference": dict(TRIAL_REFERENCE)}


def full_cov(cf):
    """The 16 x 16 covariance ``A cf A^T`` from the free block ``cf`` (9 x 9)."""
    c = MAP_A @ np.asarray(cf, float) @ MAP_A.T
    return 0.5 * (c + c.T)


# -- between-subject calibration -------------------------------------------------------------------
BALABIT_REFERENCE = {
    "peak_zeta_sd": 0.013, "zero_zeta_sd": 0.008, "min_psi_sd": 0.084, "neg_area_sd": 0.022,
    "curve_rms_between": 0.067,
}
"""Between-user spread measured on the Balabit Mouse Dynamics Challenge (users 7, 9, 20, same
DNAP recipe): SDs of peak location, zero crossing, minimum value and negative lobe
area, and the mean RMS difference between two users' DNAPs."""

ANCHORS = {2: "peak_zeta_sd", 4: "zero_zeta_sd", 8 + 6: "min_psi_sd"}


def between_cov(mean, cov, c, ref=BALABIT_REFERENCE):
    """``D R D``: ``R`` the correlation of ``cov`` (the subject's bootstrap), ``D`` the SDs:
    the reference SDs on the anchored coordinates (peak zeta, zero zeta, min psi) and ``c``
    times the bootstrap SDs on the other free coordinates (all on the 9 free coordinates;
    the dependent ones follow)."""
    cf = np.asarray(cov, float)[np.ix_(FREE, FREE)]
    sd = np.sqrt(np.diag(cf))
    R = cf / np.outer(sd, sd)
    D = c * sd
    for i, key in ANCHORS.items():
        D[list(FREE).index(i)] = ref[key]
    return full_cov(R * np.outer(D, D))


def population_figures(G):
    """Between-subject figures of grid DNAPs ``G`` (subjects x (L+1)): SDs of the curve
    summaries and the mean RMS difference of independent pairs (rows 2i, 2i+1)."""
    s = curve_stats(G)
    m = G.shape[0] // 2 * 2
    rms = np.sqrt(np.mean((G[0:m:2] - G[1:m:2]) ** 2, axis=1))
    return {"peak_zeta_sd": float(np.std(s["peak_zeta"], ddof=1)),
            "zero_zeta_sd": float(np.std(s["zero_zeta"], ddof=1)),
            "min_psi_sd": float(np.std(s["min_psi"], ddof=1)),
            "neg_area_sd": float(np.std(s["neg_area"], ddof=1)),
            "curve_rms_between": float(np.mean(rms))}


def calibrate_between(mean, cov, L=100, ref=BALABIT_REFERENCE, n=4000, seed=20141):
    """The default between-subject knot covariance: :func:`between_cov` with the factor ``c``
    found by bisection so that the mean RMS difference between two synthetic subjects' DNAPs
    equals the reference ``curve_rms_between`` (common random numbers: the same ``n``
    standard normal draws at every ``c``). Returns the ``knots.between`` object."""
    mean = np.asarray(mean, float)
    rng = np.random.default_rng(seed)
    Z = rng.standard_normal((n, FREE.size))

    def figures(c):
        B = between_cov(mean, cov, c, ref)
        chol = np.linalg.cholesky(B[np.ix_(FREE, FREE)])
        ok, g = valid_knots(transform(Z, mean, chol), L)
        return population_figures(g[ok]), float(ok.mean())

    lo, hi = 0.0, 1.0
    while figures(hi)[0]["curve_rms_between"] < ref["curve_rms_between"] and hi < 1e4:
        lo, hi = hi, hi * 2
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if figures(mid)[0]["curve_rms_between"] < ref["curve_rms_between"]:
            lo = mid
        else:
            hi = mid
    c = 0.5 * (lo + hi)
    B = between_cov(mean, cov, c, ref)
    fig, acc = figures(c)
    check_stats(mean, B, "knots.between")
    return {
        "cov": [[float(v) for v in row] for row in B],
        "source": ("between-subject covariance calibrated to the Balabit Mouse Dynamics Challenge reference (users 7, 9, 20): "
                   "correlations and relative SDs from the bootstrap covariance; SDs of peak "
                   "zeta, zero zeta and min psi set to the reference; other SDs = bootstrap SD "
                   "x bootstrap_sd_factor, chosen so the mean RMS between two subjects' DNAPs "
                   "matches the reference"),
        "bootstrap_sd_factor": c,
        "reference": dict(ref),
        "achieved": fig,
        "acceptance_rate": acc,
        "n_mc": n, "seed": seed,
    }


def pool(profiles_knots, names=None):
    """Population-level knot statistics from several subjects' ``knots`` objects: mean = mean
    of the subjects' knot means; cov = sample covariance of the means across subjects (the
    between-subject spread) plus the average within-subject covariance (each subject's knots
    are known only up to its bootstrap covariance; this also keeps the result positive
    definite with fewer than 13 subjects)."""
    if len(profiles_knots) < 2:
        raise DnapgenError("pooling needs at least 2 profiles with knot statistics")
    Ms, Cs = [], []
    for i, k in enumerate(profiles_knots):
        label = names[i] if names else f"profile {i}"
        if k is None:
            raise DnapgenError(f"{label} has no knot statistics (field knots); refit it with "
                               "`dnapgen fit`")
        check_knots_field(k, f"knots of {label}")
        Ms.append(np.asarray(k["mean"], float))
        Cs.append(np.asarray(k["cov"], float))
    Ms = np.array(Ms)
    mean = MAP_B + MAP_A @ Ms.mean(0)[FREE]
    between = np.cov(Ms, rowvar=False)
    within = np.mean(Cs, axis=0)
    cov = full_cov((between + within)[np.ix_(FREE, FREE)])
    check_stats(mean, cov, "pooled knots")
    return {
        "layout": list(COORD_NAMES),
        "mean": [float(v) for v in mean],
        "cov": [[float(v) for v in row] for row in cov],
        "source": f"pooled across {len(Ms)} subjects (between-subject covariance of their "
                  "knot means + mean within-subject covariance)",
        "n": len(Ms),
        "subjects": list(names) if names else None,
        "levels": {"rise": RISE_LEVEL, "fall": FALL_LEVEL, "brake_zeta_fraction": BRAKE_FRACTION},
    }

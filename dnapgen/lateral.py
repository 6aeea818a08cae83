"""The perpendicular channel of a 2-D aimed movement (see docs/pointing2d.md).

The along-axis motion is the 1-D engine's (DNAP ballistic phase, corrector). The
perpendicular deviation ``perp`` from the straight line start -> target centre is modelled as a
function of the normalized displacement along that line, ``z = theta / theta_max``
(``theta_max`` the trial's furthest along-axis displacement)::

    perp(z) = e z + D z (1 - z) sum_k s_k P_k(2 z - 1)

(continued along its tangent for theta < 0, a start backwards). ``e`` is the offset across the
axis at the furthest point (profile unit; the endpoint of a movement that does not
overshoot), ``s`` the shape coefficients
(dimensionless: deviation per unit of D) on shifted Legendre polynomials ``P_k``, k < K. The
basis vanishes at z = 0 and z = 1, so a path starts at the start point and reaches the
offset ``e`` at its furthest point whatever its shape. A movement that overshoots returns
along the same curve (z < 1 again) to its endpoint; at the turn the along-axis velocity is
zero, so ``perp`` = D g(z) has continuous velocity and acceleration wherever the engine's
displacement does.

Trial-to-trial variation (fitted from the recorded trials' deviations, one call in ``fit``):
``s = mean + V c`` with ``V`` the principal directions of the recorded shape coefficients
(functional principal components of the deviation in z, in the basis above) and independent
scores ``c_j``; ``e ~ mu_e W + sd_e``. Every score's and the endpoint's standard deviation
depends on the task through ``ln sd = a + b ln D + c ln W`` (least squares of the log of the
squared scores, corrected for the mean of log chi^2_1), so paths and endpoints scatter more
or less with distance and width as the subject's do. Scores and endpoint are truncated
normal (+-3 sd) drawn by inverse CDF from the trial's own counter-based uniforms (streams
after ``STREAM0``), so they depend only on (seed, subject, trial).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import legendre as npleg
from numpy.polynomial import polynomial as nppoly

from .errors import ProfileError, RecordingError
from .rng import _GOLDEN, _STREAM, _mix, truncnorm_from_uniform

K_SHAPE = 6  # shape basis functions: enough for one or two bends and an end hook
Z_GRID = np.linspace(0.0, 1.0, 101)
STREAM0 = 1001  # first uniform stream of the perpendicular channel (1-D streams come first)
TRUNC = 3.0  # scores truncated at +-3 sd: no wild paths from the far tails
LOG_CHI2_1_MEAN = -1.2703628454614782  # E[ln X], X ~ chi^2_1 (= -gamma - ln 2)
MIN_TRIALS = 8
MIN_PROGRESS = 0.5  # a trial whose final displacement is below half of D teaches no shape


# -- the basis ---------------------------------------------------------------------------------
def basis(z: np.ndarray, k: int = K_SHAPE) -> np.ndarray:
    """(len(z), k) matrix of z (1 - z) P_j(2 z - 1)."""
    z = np.asarray(z, float)
    L = npleg.legvander(2 * z - 1, k - 1)
    return (z * (1 - z))[:, None] * L


def power_coefficients(s: np.ndarray) -> np.ndarray:
    """Rows of shape coefficients -> power-series coefficients (ascending, degree K+1) of
    ``z (1 - z) sum_k s_k P_k(2 z - 1)`` for Horner evaluation."""
    s = np.atleast_2d(np.asarray(s, float))
    k = s.shape[1]
    # P_j(2z - 1) in powers of z, one row per j
    rows = np.zeros((k, k))
    for j in range(k):
        c = np.zeros(j + 1)
        c[j] = 1.0
        pz = npleg.leg2poly(c)  # powers of u = 2z - 1
        acc = np.zeros(1)
        for p, a in enumerate(pz):
            acc = nppoly.polyadd(acc, a * nppoly.polypow([-1.0, 2.0], p))
        rows[j, :acc.size] = acc
    inner = s @ rows  # (n, k): powers 0..k-1
    out = np.zeros((s.shape[0], k + 2))
    out[:, 1:k + 1] += inner      # * z
    out[:, 2:k + 2] -= inner      # * -z^2
    return out


# -- recorded deviations ---------------------------------------------------------------------
def frame(x, y, start, target):
    """Along and perpendicular coordinates of the samples (x, y) in the frame of the line
    from ``start`` to ``target`` (perpendicular positive to the left of the direction of
    movement in a y-up frame). Returns (along, perp, D) in the input unit."""
    sx, sy = start
    ux, uy = target[0] - sx, target[1] - sy
    D = math.hypot(ux, uy)
    if not D > 0:
        raise RecordingError("start and target coincide; no movement axis")
    ux, uy = ux / D, uy / D
    dx, dy = np.asarray(x, float) - sx, np.asarray(y, float) - sy
    return dx * ux + dy * uy, -dx * uy + dy * ux, D


def shape_of(along, perp, D):
    """Curve of one recorded trial: (e, s) with e the final perpendicular offset and s the
    least-squares shape coefficients of (perp - e z) / D sampled at the first passage of each
    z on ``Z_GRID`` (z = along / max along, up to the first arrival at the furthest point).
    None when the trial does not progress."""
    along = np.asarray(along, float)
    perp = np.asarray(perp, float)
    end = float(np.max(along))
    if not (np.isfinite(end) and end >= MIN_PROGRESS * D) or along.size < 4:
        return None
    z = np.maximum.accumulate(np.clip(along / end, 0.0, 1.0))
    # first passage of every grid level (z is non-decreasing; interpolate between samples)
    idx = np.searchsorted(z, Z_GRID, side="left")
    idx = np.clip(idx, 1, z.size - 1)
    z0, z1 = z[idx - 1], z[idx]
    w = np.where(z1 > z0, (Z_GRID - z0) / np.where(z1 > z0, z1 - z0, 1.0), 1.0)
    w = np.clip(w, 0.0, 1.0)
    g = perp[idx - 1] + w * (perp[idx] - perp[idx - 1])
    g[0] = 0.0
    e = float(g[-1])  # the offset at the first arrival at the furthest point
    r = (g - e * Z_GRID) / D
    B = basis(Z_GRID)
    s, *_ = np.linalg.lstsq(B, r, rcond=None)
    return e, s


def _logsd_fit(score, D, W):
    """ln sd = a + b ln D + c ln W by maximum likelihood of zero-mean normal scores
    (heteroscedastic: sd per trial from its task), started from the least-squares fit of
    ln score^2 (corrected by E ln chi^2_1). A coefficient whose covariate does not vary
    (one D or one W) is 0."""
    from scipy.optimize import minimize
    X = np.column_stack([np.ones_like(D), np.log(D), np.log(W)])
    for j in (1, 2):
        if np.unique(np.round(X[:, j], 9)).size < 2:
            X[:, j] = 0.0
    y = np.log(np.maximum(score ** 2, 1e-300))
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    coef[0] -= LOG_CHI2_1_MEAN
    r2 = score ** 2

    def nll(c):
        eta = X @ c  # ln sd^2
        return float(np.sum(eta + r2 * np.exp(-eta)))

    def grad(c):
        eta = X @ c
        return X.T @ (1.0 - r2 * np.exp(-eta))
    res = minimize(nll, coef, jac=grad, method="BFGS")
    best = res.x if np.all(np.isfinite(res.x)) and res.fun <= nll(coef) else coef
    return [float(0.5 * c) for c in best]


def fit_lateral(curves) -> dict:
    """The profile's ``lateral`` block from recorded trials.

    ``curves``: iterable of dicts with ``along``, ``perp`` (arrays in the profile unit, in the
    frame of the line from the trial's start to the target centre; see :func:`frame`),
    ``D`` (length of that line) and ``W``. Raises RecordingError with fewer than
    ``MIN_TRIALS`` usable trials.
    """
    E, F, S, Ds, Ws = [], [], [], [], []
    for c in curves:
        got = shape_of(c["along"], c["perp"], c["D"])
        if got is None:
            continue
        E.append(got[0])
        F.append(float(np.asarray(c["perp"])[-1]))
        S.append(got[1])
        Ds.append(float(c["D"]))
        Ws.append(float(c["W"]))
    if len(E) < MIN_TRIALS:
        raise RecordingError(f"only {len(E)} trials with a usable 2-D trace; the perpendicular "
                             f"channel needs at least {MIN_TRIALS}")
    E, F, S, Ds, Ws = map(np.asarray, (E, F, S, Ds, Ws))
    mean = S.mean(axis=0)
    U, sv, Vt = np.linalg.svd(S - mean, full_matrices=False)
    scores = (S - mean) @ Vt.T
    mu_e = float(np.mean(E / Ws))
    sd_models = [_logsd_fit(scores[:, j], Ds, Ws) for j in range(Vt.shape[0])]
    end_model = _logsd_fit(E - mu_e * Ws, Ds, Ws)
    mu_f = float(np.mean(F / Ws))
    final_model = _logsd_fit(F - mu_f * Ws, Ds, Ws)

    def standardized(x, mu, m):
        return (x - mu * Ws) / np.exp(m[0] + m[1] * np.log(Ds) + m[2] * np.log(Ws))
    rho = float(np.corrcoef(standardized(E, mu_e, end_model), standardized(F, mu_f, final_model))[0, 1])
    var = sv ** 2 / max(len(E) - 1, 1)
    return {
        "model": "perp(z) = e z + D z (1 - z) sum_k s_k P_k(2z - 1), z = theta / theta_max (furthest point), tangent for z < 0",
        "K": int(S.shape[1]),
        "shape_mean": mean.tolist(),
        "components": Vt.tolist(),
        "component_sd_model": sd_models,
        "endpoint_mean_per_W": mu_e,
        "endpoint_sd_model": end_model,
        "final_mean_per_W": mu_f,
        "final_sd_model": final_model,
        "final_offset_correlation": rho,
        "sd_model_form": "ln sd = a + b ln D + c ln W (profile unit)",
        "explained_variance": (var / var.sum()).tolist() if var.sum() > 0 else [],
        "n_trials": int(len(E)),
    }


def check_lateral_field(d) -> None:
    """Validate a profile's ``lateral`` block (ProfileError naming the field)."""
    if not isinstance(d, dict):
        raise ProfileError("field lateral must be an object")
    try:
        K = int(d["K"])
        mean = np.asarray(d["shape_mean"], float)
        V = np.asarray(d["components"], float)
        sdm = np.asarray(d["component_sd_model"], float)
        em = np.asarray(d["endpoint_sd_model"], float)
        float(d["endpoint_mean_per_W"])
        float(d["final_mean_per_W"])
        fm = np.asarray(d["final_sd_model"], float)
        rho = float(d["final_offset_correlation"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ProfileError(f"field lateral is malformed ({type(exc).__name__}: {exc}); refit "
                           "with `dnapgen fit` from a 2-D recording") from None
    if not (K >= 1 and mean.shape == (K,) and V.ndim == 2 and V.shape[1] == K
            and sdm.shape == (V.shape[0], 3) and em.shape == (3,) and fm.shape == (3,)
            and -1 <= rho <= 1):
        raise ProfileError("field lateral has inconsistent shapes; refit with `dnapgen fit`")
    if not all(np.all(np.isfinite(a)) for a in (mean, V, sdm, em, fm)):
        raise ProfileError("field lateral has non-finite numbers; refit with `dnapgen fit`")


# -- drawing -------------------------------------------------------------------------------------
def stream_uniforms(key, trial, first: int, n: int) -> np.ndarray:
    """Uniforms of streams ``first .. first+n-1`` of each trial: the same numbers
    :func:`dnapgen.rng.uniforms` gives for those streams (one SplitMix64 hash each)."""
    trial = np.asarray(trial, dtype=np.uint64)
    with np.errstate(over="ignore"):
        base = _mix(np.uint64(key) ^ (trial * _GOLDEN + _GOLDEN))
        s = (np.arange(first, first + n, dtype=np.uint64) * _STREAM)[None, :]
        z = _mix(base[:, None] + s)
    return ((z >> np.uint64(11)).astype(np.float64) + 0.5) * 2.0**-53


def draw(lat: dict, D, W, u):
    """Offsets ``e`` at the furthest point (profile unit), shape coefficient rows ``s`` and
    final offsets ``f`` (profile unit) for trials of tasks (D, W) (profile unit) from their
    uniforms ``u`` (n, :func:`n_uniforms`)."""
    D = np.asarray(D, float)
    W = np.asarray(W, float)
    V = np.asarray(lat["components"], float)
    sdm = np.asarray(lat["component_sd_model"], float)
    z = truncnorm_from_uniform(u, 1.0, -TRUNC, TRUNC)
    a, b, c = np.asarray(lat["endpoint_sd_model"], float)
    e = lat["endpoint_mean_per_W"] * W + np.exp(a + b * np.log(D) + c * np.log(W)) * z[:, 0]
    sd = np.exp(sdm[:, 0][None, :] + sdm[:, 1][None, :] * np.log(D)[:, None]
                + sdm[:, 2][None, :] * np.log(W)[:, None])
    s = np.asarray(lat["shape_mean"], float)[None, :] + (sd * z[:, 1:1 + V.shape[0]]) @ V
    fa, fb, fc = np.asarray(lat["final_sd_model"], float)
    rho = float(lat["final_offset_correlation"])
    zf = rho * z[:, 0] + math.sqrt(max(1 - rho * rho, 0.0)) * z[:, -1]
    f = lat["final_mean_per_W"] * W + np.exp(fa + fb * np.log(D) + fc * np.log(W)) * zf
    return e, s, f


def n_uniforms(lat: dict) -> int:
    return 2 + len(lat["components"])


# quintic Hermite basis on [0, 1] (ascending powers of s) for the end values p0, h v0, h^2 a0,
# h^2 a1, h v1, p1: the motion between two samples from their displacement, velocity and
# acceleration (the minimum-jerk quintic exactly)
HERMITE5 = np.array([
    [1, 0, 0, -10, 15, -6],
    [0, 1, 0, -6, 8, -3],
    [0, 0, 0.5, -1.5, 1.5, -0.5],
    [0, 0, 0, 0.5, -1, 0.5],
    [0, 0, 0, -4, 7, -3],
    [0, 0, 0, 10, -15, 6],
], float)


def _turn_max(i0, t, theta, omega, accel, H):
    """The largest displacement of the motion between samples i0 and i0 + 1 whose
    velocities have opposite signs: the quintic through their states at its turn."""
    h = t[i0 + 1] - t[i0]
    E = (theta[i0], h * omega[i0], h * h * accel[i0], h * h * accel[i0 + 1], h * omega[i0 + 1],
         theta[i0 + 1])
    c = np.zeros(6)
    for i in range(6):
        for j in range(6):
            c[j] += E[i] * H[i, j]
    w0, w1 = omega[i0], omega[i0 + 1]
    s = w0 / (w0 - w1)
    for _ in range(30):  # Newton on the velocity; bracketed, so it cannot leave [0, 1]
        v = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
        dv = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
        if dv == 0.0:
            break
        step = v / dv
        s_new = min(max(s - step, 0.0), 1.0)
        if abs(s_new - s) < 1e-15:
            s = s_new
            break
        s = s_new
    return c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))


def _paths_loop(first, end, t, theta, omega, accel, t_ballistic, t_rest, D, e, f, P, start, ux,
                uy, k, min_blend, H, x, y, along, perp, theta_max, t_a, t_s, delta):
    for r in range(first.size):
        a0, a1 = first[r], end[r]
        if a1 <= a0:
            theta_max[r], t_a[r], t_s[r], delta[r] = 0.0, 0.0, 0.0, 0.0
            continue
        tm = theta[a0]
        im = a0
        stop = a0
        for i in range(a0, a1):
            if theta[i] > tm:
                tm = theta[i]
                im = i
            if omega[i] != 0.0:
                stop = i
        # the furthest point of the motion, not of its samples (the same path at every rate):
        # at a turn between samples, the maximum of the motion through their states
        if omega[im] > 0.0 and im + 1 < a1 and omega[im + 1] < 0.0:
            tm = max(tm, _turn_max(im, t, theta, omega, accel, H))
        elif omega[im] < 0.0 and im > a0 and omega[im - 1] > 0.0:
            tm = max(tm, _turn_max(im - 1, t, theta, omega, accel, H))
        elif omega[im] > 0.0 and im == a1 - 1 and t[im] < t_rest[r] < math.inf:
            # the samples end before the motion comes to rest at t_rest (zero velocity there):
            # the cubic through the last sample's state that stops at t_rest
            tau = t_rest[r] - t[im]
            tm = theta[im] + tau * (2.0 * omega[im] / 3.0 + tau * accel[im] / 6.0)
        theta_max[r] = tm
        te = tm if tm > 0 else D[r]
        # the corrective phase also corrects across the axis: from the curve's offset at the
        # endpoint to the final offset f, between the hand-over and the moment the motion
        # comes to rest (the corrector's, not a sample's: the same path at every rate; the
        # last moving sample when the corrector does not say), by a minimum-jerk blend (zero
        # velocity and acceleration at both ends)
        ts = t_rest[r] if t_rest[r] < math.inf else t[stop]
        ta = min(t_ballistic[r], ts - min_blend)
        if ta < 0.0:
            ta = 0.0
        dl = f[r] * k - _curve(theta[a1 - 1], te, e[r], D[r], P, r) * k
        t_a[r], t_s[r], delta[r] = ta, ts, dl
        T = ts - ta
        sx, sy, cx, cy = start[r, 0], start[r, 1], ux[r], uy[r]
        for i in range(a0, a1):  # one pass: curve, blend and the point in the plane
            th = theta[i]
            a = th * k
            q = _curve(th, te, e[r], D[r], P, r) * k
            u = (t[i] - ta) / T if T > 0 else 1.0
            if u > 0.0:
                if u > 1.0:
                    u = 1.0
                q += u * u * u * (10.0 + u * (-15.0 + 6.0 * u)) * dl
            along[i] = a
            perp[i] = q
            x[i] = sx + a * cx - q * cy
            y[i] = sy + a * cy + q * cx


def _curve(th, te, e, D, P, r):
    """The curve's offset e z + D g(z) at displacement ``th`` (profile unit); below 0 (a
    start backwards) and beyond 1 it goes on along its tangent."""
    z = th / te
    zc = min(max(z, 0.0), 1.0)
    acc = 0.0
    der = 0.0
    for j in range(P.shape[1] - 1, -1, -1):
        der = der * zc + acc
        acc = acc * zc + P[r, j]
    return e * z + D * (acc + der * (z - zc))


_COMPILED: list = []


def _compiled_paths():
    """The per-trial path kernel, compiled on first use (numba is not imported when a
    profile is only read or validated)."""
    if not _COMPILED:
        import numba
        global _turn_max, _curve
        _turn_max = numba.njit(cache=True, nogil=True)(_turn_max)
        _curve = numba.njit(cache=True, nogil=True, inline="always")(_curve)
        _COMPILED.append(numba.njit(cache=True, nogil=True)(_paths_loop))
    return _COMPILED[0]


def paths(first, end, t, theta, omega, t_ballistic, D, e, f, s, start, direction, k,
          min_blend, t_rest=None, accel=None):
    """Sample columns of 2-D paths, trial by trial (rows' samples ``first[r]:end[r]``):
    ``t`` (s), ``theta`` along-axis displacement and ``omega`` its rate from the engine,
    per row the hand-over time, ``D``, the offsets ``e`` at the furthest point and ``f`` at
    the end (profile unit), shape rows ``s``, ``start`` (n, 2) and unit ``direction`` (n, 2)
    in output units, ``k`` output units per profile unit, ``min_blend`` (s) the shortest
    perpendicular correction, ``t_rest`` (s, inf: unknown) per row when the motion comes
    to rest, ``accel`` the engine's acceleration (locates a turn between samples). Returns x, y, along, perp (output unit) and per row
    theta_max, blend start and stop (s) and the correction (output unit)."""
    n, m = theta.size, first.size
    x, y, along, perp = (np.empty(n) for _ in range(4))
    theta_max, t_a, t_s, delta = (np.empty(m) for _ in range(4))
    c = np.ascontiguousarray
    _compiled_paths()(c(first, np.int64), c(end, np.int64), c(t, float), c(theta, float), c(omega, float),
           c(np.zeros(n) if accel is None else accel, float), c(t_ballistic, float),
           c(np.full(m, np.inf) if t_rest is None else t_rest, float), c(D, float), c(e, float), c(f, float),
           c(power_coefficients(s)), c(start, float), c(direction[:, 0], float),
           c(direction[:, 1], float), float(k), float(min_blend), HERMITE5, x, y, along, perp,
           theta_max, t_a, t_s, delta)
    return x, y, along, perp, theta_max, t_a, t_s, delta


def rescaled(lat: dict | None, k: float) -> dict | None:
    """The block for displacements expressed ``k`` times larger (theta' = k theta): shape
    scores are per unit of D (sd' = sd), the endpoint offset a length (sd' = k sd), each
    taken at D' = k D, W' = k W."""
    if lat is None:
        return None
    lk = math.log(k)
    out = dict(lat)
    out["component_sd_model"] = [[a - (b + c) * lk, b, c] for a, b, c in lat["component_sd_model"]]
    a, b, c = lat["endpoint_sd_model"]
    out["endpoint_sd_model"] = [a + (1 - b - c) * lk, b, c]
    a, b, c = lat["final_sd_model"]
    out["final_sd_model"] = [a + (1 - b - c) * lk, b, c]
    return out


def for_subject(lat: dict | None, endpoint_factor: float, shape_factor: float) -> dict | None:
    """The block of a subject whose endpoint offsets (``e`` and ``f``) scatter
    ``endpoint_factor`` times and whose path-shape scores scatter ``shape_factor`` times as
    much as the parent's, at every task (the log-sd intercepts move by the logs; means,
    components, slopes and the offset correlation are the parent's)."""
    if lat is None:
        return None
    for name, v in (("endpoint_factor", endpoint_factor), ("shape_factor", shape_factor)):
        if not (math.isfinite(v) and v > 0):
            raise ProfileError(f"lateral {name} {v} must be a positive number")
    le, ls = math.log(endpoint_factor), math.log(shape_factor)
    out = dict(lat)
    out["component_sd_model"] = [[a + ls, b, c] for a, b, c in lat["component_sd_model"]]
    for key in ("endpoint_sd_model", "final_sd_model"):
        a, b, c = lat[key]
        out[key] = [a + le, b, c]
    return out


def recorded_frame(tr, scale: float = 1.0):
    """A recorded trial that carries a perpendicular trace (attribute ``perp``: deviation
    across the task axis from the trial's first sample, as ``theta`` is along it; optional
    ``target_perp``: the target centre's offset across that axis) in the frame of the line
    from its first sample to its target centre, displacements times ``scale``: (along,
    perp, D, (T, c)) with (T, c) the target centre in the task axis frame. None without
    ``perp``."""
    perp = getattr(tr, "perp", None)
    if perp is None:
        return None
    T = float(tr.target_distance) * scale
    c = float(getattr(tr, "target_perp", None) or 0.0) * scale
    D = math.hypot(T, c)
    if not D > 0:
        return None
    cs, sn = T / D, c / D
    a, p = np.asarray(tr.theta, float) * scale, np.asarray(perp, float) * scale
    return a * cs + p * sn, -a * sn + p * cs, D, (T, c)


def from_recorded(trials, scale: float = 1.0) -> dict | None:
    """``fit_lateral`` of the recorded trials that carry a perpendicular trace (see
    :func:`recorded_frame`). None when no trial carries one (a 1-D recording)."""
    curves = []
    for tr in trials:
        got = recorded_frame(tr, scale)
        if got is not None:
            curves.append({"along": got[0], "perp": got[1], "D": got[2],
                           "W": float(tr.W) * scale})
    if not curves:
        return None
    return fit_lateral(curves)


def path_derivatives(row, theta, omega, accel, theta_max, D, e, s, direction, k):
    """Exact velocity and acceleration (output unit/s, /s^2) of the 2-D path of
    :func:`paths`: along-axis ``omega``, ``accel`` from the engine, perpendicular by the chain
    rule through z = theta / theta_max. Returns vx, vy, ax, ay."""
    te = np.where(theta_max > 0, theta_max, D)[row]
    z_raw = theta / te
    inside = (z_raw > 0) & (z_raw <= 1)  # outside [0, 1] the curve is its tangent: g'' = 0
    z = np.clip(z_raw, 0.0, 1.0)
    P = power_coefficients(s)
    j = np.arange(1, P.shape[1])
    d1 = P[:, 1:] * j  # power-series derivative, row by row
    d2 = d1[:, 1:] * j[:-1]
    g1 = e[row] + D[row] * _horner(d1, row, z)
    g2 = D[row] * _horner(d2, row, z)
    zd, zdd = omega / te, accel / te
    pd = g1 * zd * k
    pdd = (np.where(inside, g2 * zd ** 2, 0.0) + g1 * zdd) * k
    ad, add = omega * k, accel * k
    ux, uy = direction[row, 0], direction[row, 1]
    return ad * ux - pd * uy, ad * uy + pd * ux, add * ux - pdd * uy, add * uy + pdd * ux


def path_position(row, t, theta, theta_max, D, e, s, t_a, t_s, delta, k):
    """Along and perp (output unit) of the path of :func:`paths` at any along-axis
    displacement ``theta`` and time ``t`` (e.g. between samples), for trial rows ``row``
    with the per-trial values :func:`paths` returned; the same curve, tangents beyond
    [0, 1] and minimum-jerk correction."""
    te = np.where(theta_max > 0, theta_max, D)[row]
    z = theta / te
    zc = np.clip(z, 0.0, 1.0)
    P = power_coefficients(s)
    j = np.arange(1, P.shape[1])
    g = _horner(P, row, zc) + _horner(P[:, 1:] * j, row, zc) * (z - zc)
    T = (t_s - t_a)[row]
    ok = T > 0
    u = np.clip(np.where(ok, (t - t_a[row]) / np.where(ok, T, 1.0), 1.0), 0.0, 1.0)
    blend = u ** 3 * (10.0 + u * (-15.0 + 6.0 * u)) * delta[row]
    return theta * k, (e[row] * z + D[row] * g) * k + blend


def _horner(P, row, z):
    acc = np.zeros_like(z)
    for j in range(P.shape[1] - 1, -1, -1):
        acc = acc * z + P[row, j]
    return acc


def blend_derivatives(row, t, t_a, t_s, delta):
    """First and second time derivatives (per sample) of the perpendicular correction of
    :func:`paths`: ``delta`` times the blend 10u^3 - 15u^4 + 6u^5, u = (t - t_a) / (t_s - t_a)."""
    T = (t_s - t_a)[row]
    ok = T > 0
    u = np.where(ok, (t - t_a[row]) / np.where(ok, T, 1.0), 1.0)
    inside = ok & (u > 0) & (u < 1)
    u = np.clip(u, 0, 1)
    Ts = np.where(ok, T, 1.0)
    d1 = np.where(inside, 30 * u ** 2 * (1 - u) ** 2 / Ts, 0.0) * delta[row]
    d2 = np.where(inside, 60 * u * (1 - u) * (1 - 2 * u) / Ts ** 2, 0.0) * delta[row]
    return d1, d2

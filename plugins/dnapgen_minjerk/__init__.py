"""Built-in corrector ``minjerk``: a jerk-minimal corrective submovement, then dwell.

At the switch (end of the ballistic phase, or a stall) the corrector plans a quintic from
the full state ``(theta_s, omega_s, accel_s)`` to an aim point ``x_f`` drawn inside the
target (``x_f = D + aim_sd * W * z``, z standard normal: a spread of ``aim_sd`` target widths;
ISO 9241-9's effective width is 4.133 SD), with zero final velocity and acceleration. It
lasts ``T_sub = sub_a + sub_b * log2(1 + |D - theta_s| / W)`` s (a Fitts' law of the
correction), clipped to ``[sub_min, mt - t_switch]``. The link then dwells at ``x_f`` until the
selection time ``t_sel = (mt_a + mt_b * ID) * (1 + eps_mt)`` (eps_mt truncated normal, sigma
``mt_sigma``, bounds ``mt_bounds`` sigmas), the time at which a human confirms the target
(GoFitts' movement time runs from one selection to the next, so it includes the latency
before the motion starts; here t = 0 is the onset of motion and that latency is part of the
dwell). The movement ends at ``mt = max(t_sel, t_switch + sub_min)``: settled (zero velocity)
at x_f.

The reference is tracked by PD feedback around the feedforward ``plant.inverse(reference)``;
on the exact planning model the tracking error is identically zero, so the closed loop equals
the reference, which the engine evaluates in closed form (``closed_form = True``). Actuation
is continuous at the switch because the plan starts from the measured acceleration.
All settings are calibrated from the recordings by ``calibrate`` (``dnapgen fit`` calls it
through the registry).
"""

from __future__ import annotations

import math

import attrs
import numpy as np

from dnapgen.submovement import finite_setting as _finite, quintic, quintic_eval  # noqa: F401

import dnapgen

__version__ = dnapgen.__version__




def _bounds(value):
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"setting mt_bounds must be [low, high] in sigmas, got {value!r}") from None
    return (lo, hi)


def _check_bounds(inst, attribute, value):
    lo, hi = value
    if not (np.isfinite(lo) and np.isfinite(hi) and -10 <= lo < 0 < hi <= 10):
        raise ValueError(f"setting mt_bounds must satisfy -10 <= low < 0 < high <= 10 (sigmas), "
                         f"got {list(value)}")


@attrs.frozen(kw_only=True)
class MinJerk:
    mt_a: float = attrs.field(default=0.37, converter=float, validator=_finite)
    """Selection-time law intercept, s."""
    mt_b: float = attrs.field(default=0.365, converter=float, validator=_finite)
    """Selection-time law slope, s/bit."""
    mt_sigma: float = attrs.field(default=0.15, converter=float,
                             validator=[_finite, attrs.validators.ge(0), attrs.validators.le(1)])
    """Relative trial-to-trial SD of the selection time (at most 1)."""
    mt_bounds: tuple = attrs.field(default=(-2.0, 2.0), converter=_bounds, validator=_check_bounds)
    """Truncation of eps_mt in sigmas."""
    sub_a: float = attrs.field(default=0.2, converter=float, validator=_finite)
    """Corrective submovement duration intercept, s."""
    sub_b: float = attrs.field(default=0.1, converter=float, validator=_finite)
    """Corrective submovement duration slope, s/bit of log2(1 + remaining / W)."""
    sub_min: float = attrs.field(default=0.1, converter=float,
                            validator=[_finite, attrs.validators.gt(0)])
    """Shortest corrective submovement, s."""
    aim_sd: float = attrs.field(default=0.242, converter=float,
                           validator=[_finite, attrs.validators.ge(0), attrs.validators.le(10)])
    """SD of the aim point in target widths (1 / 4.133: ISO effective width; at most 10)."""

    name = "minjerk"
    closed_form = True
    n_uniforms = 2

    @staticmethod
    def calibrate(data):
        """Settings (and ``diagnostics``) from a :class:`dnapgen.interfaces.CalibrationData`."""
        even = np.zeros(len(data.trials), bool)
        even[data.even] = True
        odd = np.zeros(len(data.trials), bool)
        odd[data.odd] = True
        settings, diag = calibrate(data.trials, even, odd, np.asarray(data.durations, float))
        return {**settings, "diagnostics": diag}

    def settings(self):
        d = attrs.asdict(self)
        d["mt_bounds"] = list(self.mt_bounds)
        return d

    def summary(self, diagnostics):
        """The line ``dnapgen fit`` prints about the fitted selection-time law."""
        r2 = (diagnostics or {}).get("mt_law_even_fit_r2_odd", float("nan"))
        return [f"selection time = {self.mt_a:.3f} s + {self.mt_b:.3f} s/bit ID"
                f"   held-out (even fit on odd) r2 {r2:.3f}"]

    def for_subject(self, *, tempo, timing, aim, timing_max, aim_max):
        """Settings of a synthetic subject: the selection-time law and the submovement
        durations times ``tempo``; ``mt_sigma`` (a relative timing spread) through the
        source's law ``timing`` below ``timing_max``, ``aim_sd`` through ``aim`` below
        ``aim_max`` and this corrector's own limits (1 and 10): truncated laws
        (:class:`dnapgen.rng.LognormalSpread`), so no subject sits on a bound."""
        st = self.settings()
        for key in ("mt_a", "mt_b", "sub_a", "sub_b", "sub_min"):
            st[key] = float(st[key] * tempo)
        st["mt_sigma"] = float(timing(st["mt_sigma"], hi=min(timing_max, 1.0)))
        st["aim_sd"] = float(aim(st["aim_sd"], hi=min(aim_max, 10.0)))
        return st

    def plan(self, *, t_switch, theta, omega, accel, D, W, uniforms, plant=None, t_max=np.inf):
        from scipy import special

        from dnapgen.rng import truncnorm_from_uniform

        ID = np.log2(2 * D / W)
        z = special.ndtri(uniforms[:, 0])
        aim = D + self.aim_sd * W * np.clip(z, -4, 4)
        remaining = np.abs(D - theta)
        eps = truncnorm_from_uniform(uniforms[:, 1], self.mt_sigma, *self.mt_bounds)
        t_sel = (self.mt_a + self.mt_b * ID) * (1 + eps)
        end = np.maximum(t_sel, t_switch + self.sub_min)
        T = self.sub_a + self.sub_b * np.log2(1 + remaining / W)
        T = np.clip(T, self.sub_min, end - t_switch)
        T = np.maximum(np.minimum(T, t_max - t_switch), 1e-3)
        return {"t0": t_switch, "T": T, "coef": quintic(theta, omega, accel, aim, T),
                "aim": aim, "end": end, "eps_mt": eps}

    def end_time(self, plan):
        return plan["end"]

    def rest(self, plan):
        """(t_rest, theta_rest): from ``t_rest`` on, ``reference`` is exactly (theta_rest, 0,
        0) (the dwell at the aim point), so the engine fills those samples without calling it.

        ``reference`` dwells where ``t - t0 >= T`` in floating point; ``t_rest`` is the float
        after ``t0 + T``, so ``t >= t_rest`` implies ``t > t0 + T`` exactly and hence
        ``fl(t - t0) >= T`` (rounding is monotone and T is a float). A subclass with its own
        ``reference`` gets ``t_rest = inf`` (never at rest) unless it overrides this too."""
        if type(self).reference is not MinJerk.reference and type(self).rest is MinJerk.rest:
            return np.full(plan["t0"].shape, np.inf), plan["aim"]
        return np.nextafter(plan["t0"] + plan["T"], np.inf), plan["aim"]

    def reference(self, plan, trial, t):
        """theta, omega, accel of the plan at times ``t`` (s) for plan rows ``trial``.

        During the submovement the quintic; during the dwell (s >= T) the link rests exactly at
        the aim point (no polynomial evaluation there). One compiled loop over the samples
        (numba), the same arithmetic as the numpy expressions in :func:`_reference_numpy`."""
        trial, t = np.broadcast_arrays(np.asarray(trial), np.asarray(t, float))
        shape = t.shape
        trial = np.ascontiguousarray(trial, np.int64).reshape(-1)
        t = np.ascontiguousarray(t).reshape(-1)
        t0, T, aim = (np.ascontiguousarray(plan[k], float) for k in ("t0", "T", "aim"))
        coef = np.ascontiguousarray(plan["coef"], float)
        if trial.size:
            lo, hi = trial.min(), trial.max()
            if lo < -t0.size or hi >= t0.size:
                raise IndexError(f"plan rows out of range: {lo}..{hi} of {t0.size}")
            if lo < 0:
                trial = np.where(trial < 0, trial + t0.size, trial)
        th, om, ac = np.empty(t.size), np.empty(t.size), np.empty(t.size)
        _compiled()(t0, T, aim, coef, trial, t, th, om, ac)
        return th.reshape(shape), om.reshape(shape), ac.reshape(shape)


def _reference_numpy(plan, trial, t):
    """The reference in numpy (what the compiled loop computes, operation for operation)."""
    s = t - plan["t0"][trial]
    moving = s < plan["T"][trial]
    th = plan["aim"][trial]
    om = np.zeros(t.shape)
    ac = np.zeros(t.shape)
    sm = np.maximum(s[moving], 0.0)
    c = plan["coef"][:, trial[moving]]
    th[moving], om[moving], ac[moving] = quintic_eval(c, sm)
    return th, om, ac


def _reference_loop(t0, T, aim, coef, trial, t, th, om, ac):
    for i in range(t.size):
        r = trial[i]
        s = t[i] - t0[r]
        if s < T[r]:
            sm = s if s >= 0.0 else 0.0  # np.maximum(s, 0.0) (s is not NaN here)
            c0, c1, c2, c3, c4, c5 = (coef[0, r], coef[1, r], coef[2, r], coef[3, r],
                                      coef[4, r], coef[5, r])
            th[i] = c0 + sm * (c1 + sm * (c2 + sm * (c3 + sm * (c4 + sm * c5))))
            om[i] = c1 + sm * (2 * c2 + sm * (3 * c3 + sm * (4 * c4 + sm * 5 * c5)))
            ac[i] = 2 * c2 + sm * (6 * c3 + sm * (12 * c4 + sm * 20 * c5))
        else:
            th[i] = aim[r]
            om[i] = 0.0
            ac[i] = 0.0


_COMPILED = []


def _compiled():
    """:func:`_reference_loop` compiled by numba on first use (cached on disk)."""
    if not _COMPILED:
        import numba

        _COMPILED.append(numba.njit(cache=True, error_model="numpy", nogil=True)(_reference_loop))
    return _COMPILED[0]


def _robust_sd(x):
    x = np.asarray(x, float)
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _r2(y, pred):
    ss = np.sum((y - y.mean()) ** 2)
    return float(1 - np.sum((y - pred) ** 2) / ss) if ss > 0 else float("nan")


def calibrate(per, even, odd, durations):
    """Selection-time law, corrective-submovement law and aim spread from the recordings.

    ``per``: the fit's per-trial records; ``even``/``odd``: boolean masks of the fit and
    validation halves; ``durations`` (rows D, W, MT) covers every trial read, also those
    whose ballistic phase could not be detected: their movement time is still a valid
    observation."""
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
                "mt_sigma": float(min(_robust_sd(rel), MT_SIGMA_MAX)), "mt_bounds": [-2.0, 2.0],
                "sub_a": float(cs[0]), "sub_b": float(cs[1]), "sub_min": sub_min,
                "aim_sd": float(_robust_sd(aim))}
    diag = {"mt_law_r2_task_means": _r2(tm[:, 2], tm[:, :2] @ coef),
            "mt_law_even_fit": [float(coef_even[0]), float(coef_even[1])],
            "mt_law_even_fit_r2_odd": _r2(mt[odd], pred_even[odd]),
            "mt_law_even_fit_median_abs_rel_error_odd": float(np.median(np.abs(mt[odd] / pred_even[odd] - 1))),
            "submovement_law_r2_even": _r2(ts[even], (Xs @ cs)[even])}
    warnings = calibration_warnings(settings, diag, _robust_sd(rel))
    if warnings:
        diag["warnings"] = warnings
    return settings, diag


MT_SIGMA_MAX = 0.4  # relative selection-time spread above this is capped (and said so)


def calibration_warnings(settings, diag, mt_sigma_raw):
    """One line per implausible figure of this corrector's calibration (``dnapgen fit``
    prints them and keeps them in the profile's ``diagnostics.warnings``)."""
    out = []
    r2 = diag.get("mt_law_even_fit_r2_odd")
    if r2 is not None and math.isfinite(r2) and r2 < 0:
        out.append(f"selection-time law: held-out r^2 {r2:.3f} < 0 (it predicts the odd "
                   "trials worse than their mean)")
    for key, what in (("mt_a", "selection-time intercept"), ("sub_a", "submovement-time intercept")):
        if settings[key] < 0:
            out.append(f"{what} {settings[key]:.3f} s is negative (implausible: a movement time "
                       "below zero at low ID); more tasks with low ID would pin it")
    if mt_sigma_raw > MT_SIGMA_MAX:
        out.append(f"selection-time spread capped at {MT_SIGMA_MAX:g} (raw {mt_sigma_raw:.3f}): "
                   "the recorded times vary more than the law's lognormal factor allows")
    return out


@dnapgen.hookimpl
def dnapgen_register_correctors(register):
    register.corrector("minjerk", MinJerk)

"""Built-in corrector ``submove``: intermittent corrective submovements, then a dwell.

After the ballistic (DNAP) phase, the corrective phase is a superposition of up to
``k_max`` submovements (docs/correctors.md):

* the first starts at the switch: a quintic from the full switch state ``(theta_s, omega_s,
  accel_s)`` to rest at its endpoint ``e_1`` over ``T_1`` (acceleration continuous at the
  switch);
* submovement ``k + 1`` is planned when the endpoint of the movement planned so far
  (``E_k``) is predictable, at the peak speed of submovement ``k`` (``T_k / 2`` after its
  onset), and starts a visual-feedback and planning delay ``delta`` later (lognormal,
  ``delay_median`` s, log-SD ``delay_sd``): ``s_{k+1} = s_k + T_k / 2 + delta``. It is
  made only when ``E_k`` is seen outside the acceptance zone: ``|E_k + see_sd z - D| >
  accept * W / 2 * (W / accept_w_ref) ** accept_exp`` (a normal error of seeing, in the
  profile's unit: the eye's resolution does not grow with the target, so a wide target's
  edge is seen as well as a narrow one's; the accepted share of the target is a power law
  of its width);
* every submovement aims at a point drawn in the target (``D + aim_sd * W * z``), is planned
  to travel ``gain * (aim - E_k)`` and misses that plan by motor noise of SD ``speed_sd``
  times the mean speed of the movement it completes (Meyer et al. 1988: distance / time;
  for the first submovement the whole primary movement from onset, for later ones their
  own amplitude / duration), so a submovement can miss and be followed by another; submovements after the first are minimum-jerk displacements
  (Flash & Hogan 1985) superposed on what is already planned (Flash & Henis 1991), so
  position, velocity and acceleration stay continuous;
* durations follow a Fitts-like law of the planned amplitude ``T = (dur_a + dur_b log2(1 +
  |A| / W)) exp(dur_sd z - dur_sd^2 / 2)`` (a lognormal factor of mean 1; at least ``dur_min``);
* after the last submovement the link rests at the final endpoint for a selection dwell
  (lognormal of mean ``exp(dwell_a + dwell_b ID)``, log-SD ``dwell_sd``); or, with a share
  that falls with ID (:func:`early_share`), the selection is made before the last
  submovement has come to rest: at a uniform time after its peak speed and after the
  movement has at most ``EARLY_SHORT`` target widths left to go (:func:`early_window`),
  and the trial ends there, still moving. Before movement onset the link rests for a reaction
  latency (lognormal, ``latency_median``, ``latency_sd``; 0 when the recording's MT does
  not include it), reported as the trial's ``latency`` (the samples start at onset).

MT = latency + ballistic + corrective submovements + dwell (or less the unfinished part of
the last submovement for an early selection): nothing is padded to a Fitts line, so MT,
its slope over ID and its spread come from the simulated movement.

The reference is closed form (``closed_form = True``): the engine replays it through
``plant.inverse``, so the plant equation holds exactly. One compiled loop evaluates it
(numba), the same arithmetic as :func:`_reference_numpy`. ``calibrate(data)`` fits every
setting from the recording's corrective phases (:mod:`dnapgen_submove.calibrate`).
"""

from __future__ import annotations

import math

import attrs
import numpy as np

from dnapgen.submovement import finite_setting as _finite, quintic, quintic_eval  # noqa: F401

import dnapgen

from .model import chain

__version__ = dnapgen.__version__

K_MAX = 6  # submovements that can be planned (the first + 5 corrections)
EARLY_SHORT = 0.25  # an early selection is made within this many target widths of the endpoint
Z_CLIP = 4.0  # normal draws are clipped to +-4 SD




def _pos(inst, attribute, value):
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"setting {attribute.name} must be a finite number > 0, got {value}")


def _nonneg(inst, attribute, value):
    if not (np.isfinite(value) and 0 <= value <= 10):
        raise ValueError(f"setting {attribute.name} must be between 0 and 10, got {value}")


def _kmax(inst, attribute, value):
    if not 1 <= value <= K_MAX:
        raise ValueError(f"setting k_max must be a whole number from 1 to {K_MAX}, got {value}")


def early_share(a, b, ID):
    """Share of early selections at ``ID``: ``1 / (1 + exp(-(a + b ID)))``; 0 when ``a``
    and ``b`` are both 0 (no early selections)."""
    ID = np.asarray(ID, float)
    if a == 0.0 and b == 0.0:
        return np.zeros(ID.shape)
    return 1.0 / (1.0 + np.exp(-(a + b * ID)))


def _last(X, active):
    """Per trial, the value of ``X`` ((K, n): a duration or amplitude) for the last
    submovement made."""
    k = active.shape[0] - 1 - np.argmax(active[::-1], axis=0)
    return X[k, np.arange(X.shape[1])]


def mj_left(u):
    """Share of a minimum-jerk displacement still to go at the share ``u`` of its duration."""
    return 1.0 - u ** 3 * (10.0 + u * (-15.0 + u * 6.0))


def early_window(T, A, active, W):
    """Per trial, ``(u_e, T_last)``: an early selection falls at a share ``u`` in ``[u_e,
    1)`` of the last submovement's duration ``T_last``, after its peak speed (``u_e >=
    1/2``) and once the movement has at most :data:`EARLY_SHORT` target widths left to go
    (the minimum-jerk share left ``1 - (10 u^3 - 15 u^4 + 6 u^5)``, solved by bisection): a
    subject selects early only when the cursor is about to come to rest in the target."""
    T_last, A_last = _last(T, active), np.abs(_last(A, active))
    q = np.minimum(1.0, EARLY_SHORT * W / np.maximum(A_last, 1e-300))
    lo, hi = np.full(W.shape, 0.5), np.ones(W.shape)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        far = mj_left(mid) > q
        lo = np.where(far, mid, lo)
        hi = np.where(far, hi, mid)
    return hi, T_last


def early_draw(u, p):
    """``(early, v)``: which uniforms ``u`` fall below the early share ``p``, and for those
    ``u`` rescaled to a uniform of its own on [0, 1) (where it places the selection)."""
    early = u < p
    return early, u / np.where(early, p, 1.0)


def early_lead(T, A, active, W, v):
    """Per trial, how long (s) before its last submovement ends an early selection at the
    share ``v`` of its window (:func:`early_window`) is made."""
    u_e, T_last = early_window(T, A, active, W)
    return (1.0 - u_e) * T_last * v


def _lognormal(u, median, sd):
    from scipy.special import ndtri  # on first use: loading the plugin stays light
    return median * np.exp(sd * np.clip(ndtri(u), -Z_CLIP, Z_CLIP))


@attrs.frozen(kw_only=True)
class SubMove:
    latency_median: float = attrs.field(default=0.0, converter=float, validator=_nonneg)
    """Median reaction latency at rest before onset, s (0: no latency)."""
    latency_sd: float = attrs.field(default=0.0, converter=float, validator=_nonneg)
    """Log-SD of the latency."""
    dwell_a: float = attrs.field(default=-2.5, converter=float, validator=_finite)
    """Selection dwell at rest after the last submovement: its mean is
    ``exp(dwell_a + dwell_b ID)`` s (a smaller target is checked longer before selecting)."""
    dwell_b: float = attrs.field(default=0.3, converter=float, validator=_finite)
    """Growth of the log mean dwell per bit of ID."""
    dwell_sd: float = attrs.field(default=0.5, converter=float, validator=_nonneg)
    """Log-SD of the dwell's lognormal factor (of mean 1)."""
    dur_a: float = attrs.field(default=0.15, converter=float, validator=_finite)
    """Submovement duration law intercept, s."""
    dur_b: float = attrs.field(default=0.08, converter=float, validator=_finite)
    """Submovement duration law slope, s/bit of log2(1 + |A| / W)."""
    dur_sd: float = attrs.field(default=0.3, converter=float, validator=_nonneg)
    """Log-SD of submovement durations."""
    dur_min: float = attrs.field(default=0.05, converter=float, validator=_pos)
    """Shortest submovement, s."""
    gain: float = attrs.field(default=1.0, converter=float, validator=_nonneg)
    """Mean travelled / intended amplitude of a submovement."""
    speed_sd: float = attrs.field(default=0.05, converter=float, validator=_nonneg)
    """Execution noise, s: the SD of a submovement's endpoint is ``speed_sd`` times the mean
    speed of the movement it completes (Meyer et al. 1988)."""
    aim_sd: float = attrs.field(default=0.2, converter=float, validator=_nonneg)
    """SD of each submovement's aim point, in target widths."""
    accept: float = attrs.field(default=1.0, converter=float, validator=_nonneg)
    """Accepted share of the target at the width ``accept_w_ref``: a further submovement is
    made while the endpoint as seen is farther from the target centre than the zone's
    half-width ``accept W / 2 (W / accept_w_ref) ^ accept_exp``."""
    accept_exp: float = attrs.field(default=0.0, converter=float, validator=_finite)
    """Exponent of the zone's law of the target width: the zone's half-width is ``accept W / 2
    (W / accept_w_ref) ^ accept_exp`` (> 0: a smaller share of a smaller target is
    accepted; 0: ``accept`` at every width)."""
    accept_w_ref: float = attrs.field(default=1.0, converter=float, validator=_pos)
    """Target width at which ``accept`` is the accepted share, in the profile's unit."""
    see_sd: float = attrs.field(default=0.0, converter=float, validator=_nonneg)
    """SD of the error with which a submovement's endpoint is seen, in the profile's unit (the
    decision to correct is made on the seen endpoint)."""
    delay_median: float = attrs.field(default=0.15, converter=float, validator=_nonneg)
    """Median delay from the previous submovement's peak speed to the next onset, s."""
    delay_sd: float = attrs.field(default=0.3, converter=float, validator=_nonneg)
    """Log-SD of that delay."""
    k_max: int = attrs.field(default=K_MAX, converter=int, validator=_kmax)
    """Most submovements in the corrective phase."""
    early_a: float = attrs.field(default=0.0, converter=float, validator=_finite)
    """Log-odds of a selection made before the last submovement has come to rest (in the
    window of :func:`early_window`) at ID 0: the share is ``1 / (1 + exp(-(early_a +
    early_b ID)))`` (:func:`early_share`; ``early_a`` and ``early_b`` both 0: none)."""
    early_b: float = attrs.field(default=0.0, converter=float, validator=_finite)
    """Change of those log-odds per bit of ID."""

    name = "submove"
    closed_form = True
    length_settings = ("accept_w_ref", "see_sd")  # lengths, in the profile's unit
    n_uniforms = 2 + 5 * K_MAX

    @staticmethod
    def calibrate(data):
        """The settings fitted from recorded trials (:mod:`dnapgen_submove.calibrate`,
        imported here: it needs scipy and the motion metrics)."""
        from .calibrate import calibrate
        return calibrate(data)

    def settings(self):
        return attrs.asdict(self)

    def for_subject(self, *, tempo, timing, aim, timing_max, aim_max):
        """Settings of a synthetic subject: every duration (latency, the dwell's mean, the duration
        law, the shortest submovement, the feedback delay) times ``tempo``; the log-SDs of
        the latency, dwell, durations and delay through the source's law ``timing`` (one
        factor for all four), bounded by this corrector's limit 10 (``timing_max`` bounds
        a relative SD, not a log-SD); ``aim_sd`` through ``aim`` below ``aim_max``.
        Truncated laws (:class:`dnapgen.rng.LognormalSpread`): no subject sits on a bound."""
        st = self.settings()
        for key in ("latency_median", "dur_a", "dur_b", "dur_min", "delay_median"):
            st[key] = float(st[key] * tempo)
        st["dwell_a"] = float(st["dwell_a"] + math.log(tempo))  # the dwell's mean times tempo
        for key in ("latency_sd", "dwell_sd", "dur_sd", "delay_sd"):
            st[key] = float(timing(st[key], hi=10.0))
        st["aim_sd"] = float(aim(st["aim_sd"], hi=min(aim_max, 10.0)))
        return st

    def plan(self, *, t_switch, theta, omega, accel, D, W, uniforms, plant=None, t_max=np.inf):
        n = t_switch.size
        K = K_MAX
        from scipy.special import ndtri
        z = ndtri(uniforms[:, 2:].reshape(n, K, 5)).clip(-Z_CLIP, Z_CLIP)
        latency = (_lognormal(uniforms[:, 0], self.latency_median, self.latency_sd)
                   if self.latency_median > 0 else np.zeros(n))
        ID = np.log2(2 * D / W)
        sd = self.dwell_sd
        # one uniform decides an early selection (below the share) and places it, or draws
        # the dwell (above it; rescaled to a uniform of its own)
        u = uniforms[:, 1]
        p = early_share(self.early_a, self.early_b, ID)
        early, v = early_draw(u, p)
        ud = np.where(early, 0.5, (u - p) / np.where(p < 1.0, 1.0 - p, 1.0))
        dwell = _lognormal(ud, np.exp(self.dwell_a + self.dwell_b * ID - 0.5 * sd * sd), sd)
        S, T, A, active = chain(theta, t_switch, D, W, attrs.asdict(self), z, self.k_max)
        # the first submovement carries the switch state: its quintic ends at e_1 at rest
        e1 = theta + A[0]
        coef = quintic(theta, omega, accel, e1, T[0])
        ends = np.where(active, S + T, -np.inf).max(axis=0)
        final = e1
        for k in range(1, K):  # the same additions, in the same order, as the reference
            final = final + A[k]
        end = ends + dwell
        if early.any():  # the window is solved only where a selection falls in it
            end = np.where(early, ends - early_lead(T, A, active, W, v), end)
        return {"t0": t_switch, "S": S, "T": T, "A": A, "coef": coef, "e1": e1,
                "final": final, "t_rest": ends, "end": end, "latency": latency,
                "n_sub": active.sum(axis=0)}

    def end_time(self, plan):
        return plan["end"]

    def latency(self, plan):
        return plan["latency"]

    def rest(self, plan):
        """(t_rest, theta_rest): from the float after the end of the last submovement on,
        every term of the reference is exactly at its end value, so the reference is exactly
        ``final`` (the same sum in the same order)."""
        return np.nextafter(plan["t_rest"], np.inf), plan["final"]

    def reference(self, plan, trial, t):
        """theta, omega, accel of the plan at times ``t`` (s) for plan rows ``trial``."""
        trial, t = np.broadcast_arrays(np.asarray(trial), np.asarray(t, float))
        shape = t.shape
        trial = np.ascontiguousarray(trial, np.int64).reshape(-1)
        t = np.ascontiguousarray(t).reshape(-1)
        n = plan["t0"].size
        if trial.size:
            lo, hi = trial.min(), trial.max()
            if lo < -n or hi >= n:
                raise IndexError(f"plan rows out of range: {lo}..{hi} of {n}")
            if lo < 0:
                trial = np.where(trial < 0, trial + n, trial)
        th, om, ac = np.empty(t.size), np.empty(t.size), np.empty(t.size)
        args = [np.ascontiguousarray(plan[k], float) for k in ("t0", "S", "T", "A", "coef", "e1")]
        _compiled()(*args, trial, t, th, om, ac)
        return th.reshape(shape), om.reshape(shape), ac.reshape(shape)


def _reference_numpy(plan, trial, t):
    """The reference in numpy (what the compiled loop computes, operation for operation)."""
    s = t - plan["t0"][trial]
    T0 = plan["T"][0, trial]
    moving = s < T0
    th = plan["e1"][trial].copy()
    om = np.zeros(t.shape)
    ac = np.zeros(t.shape)
    sm = np.maximum(s[moving], 0.0)
    c = plan["coef"][:, trial[moving]]
    th[moving], om[moving], ac[moving] = quintic_eval(c, sm)
    for k in range(1, plan["A"].shape[0]):
        A, T = plan["A"][k, trial], plan["T"][k, trial]
        x = np.clip((t - plan["S"][k, trial]) / T, 0.0, 1.0)
        x2 = x * x
        th = th + A * (x2 * x * (10.0 + x * (-15.0 + x * 6.0)))
        om = om + A / T * (x2 * (30.0 + x * (-60.0 + x * 30.0)))
        ac = ac + A / (T * T) * (x * (60.0 + x * (-180.0 + x * 120.0)))
    return th, om, ac


def _reference_loop(t0, S, T, A, coef, e1, trial, t, th, om, ac):
    K = A.shape[0]
    # the per-trial terms (loads and quotients) once per run of samples of one trial (the
    # engine asks for whole trials): the same values, so the same bits, as per sample
    Sk = np.zeros(K)
    Tk = np.ones(K)
    Ak = np.zeros(K)
    AT = np.zeros(K)
    ATT = np.zeros(K)
    r_prev = -1
    for i in range(t.size):
        r = trial[i]
        if r != r_prev:
            r_prev = r
            t0r = t0[r]
            T0 = T[0, r]
            c0, c1, c2, c3, c4, c5 = (coef[0, r], coef[1, r], coef[2, r], coef[3, r],
                                      coef[4, r], coef[5, r])
            e1r = e1[r]
            for k in range(1, K):
                Ak[k] = A[k, r]
                Tk[k] = T[k, r]
                Sk[k] = S[k, r]
                AT[k] = A[k, r] / T[k, r]
                ATT[k] = A[k, r] / (T[k, r] * T[k, r])
        ti = t[i]
        s = ti - t0r
        if s < T0:
            sm = s if s >= 0.0 else 0.0
            x_ = c0 + sm * (c1 + sm * (c2 + sm * (c3 + sm * (c4 + sm * c5))))
            v_ = c1 + sm * (2 * c2 + sm * (3 * c3 + sm * (4 * c4 + sm * 5 * c5)))
            a_ = 2 * c2 + sm * (6 * c3 + sm * (12 * c4 + sm * 20 * c5))
        else:
            x_ = e1r
            v_ = 0.0
            a_ = 0.0
        for k in range(1, K):
            A_ = Ak[k]
            if A_ == 0.0:  # not made: adds (signed) zeros only
                continue
            x = (ti - Sk[k]) / Tk[k]
            if x <= 0.0:  # not started: its terms are (signed) zeros
                continue
            if x >= 1.0:  # ended: exactly Ak, velocity and acceleration zero
                x_ = x_ + A_
                continue
            x2 = x * x
            x_ = x_ + A_ * (x2 * x * (10.0 + x * (-15.0 + x * 6.0)))
            v_ = v_ + AT[k] * (x2 * (30.0 + x * (-60.0 + x * 30.0)))
            a_ = a_ + ATT[k] * (x * (60.0 + x * (-180.0 + x * 120.0)))
        th[i] = x_
        om[i] = v_
        ac[i] = a_


_COMPILED = []


def _compiled():
    """:func:`_reference_loop` compiled by numba on first use (cached on disk)."""
    if not _COMPILED:
        import numba

        _COMPILED.append(numba.njit(cache=True, error_model="numpy", nogil=True)(_reference_loop))
    return _COMPILED[0]


@dnapgen.hookimpl
def dnapgen_register_correctors(register):
    register.corrector("submove", SubMove, default=True)

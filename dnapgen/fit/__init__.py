"""Building a subject profile from recordings (method note, section 3).

Per trial: resample to a uniform grid (``fs`` Hz), zero-phase Butterworth low-pass
(``order``, ``cutoff``), velocity (fused with integrated acceleration when recorded),
movement onset and end of the ballistic phase ``k_f``, torque through the plant's inverse
dynamics (eq. 2), normalized actuation (eq. 3) against normalized displacement (eq. 4) on a
uniform zeta grid (eq. 5). Across trials: mean, peak rescaled to 1, smoothed in zeta; the
DNAP is the eight-knot spline through that mean's landmarks (``dnap="knots"``, the default)
or the smoothed mean itself (``dnap="mean"``; :mod:`.recipes`).

Detection rules: :mod:`dnapgen.method.signal`, the signal chain the report shares.

Per-trial factors: ``alpha_j = theta(k_f) - theta(onset)``; ``lam_j`` duration-matched (the
DNAP-driven simulation of trial j reaches ``alpha_j`` after exactly the trial's onset-to-k_f
time; monotone in lam, vectorised bisection). The alternative ``lam_j = max tau_j / alpha_j``
is computed and its held-out error reported. Nominal models are fitted on even trials and
validated on odd ones. Noise: ``sigma_alpha`` the robust SD of the relative residuals of
alpha, ``sigma_lambda`` that of the log residuals of lam (the profile's ``noise.lambda_law``
``"log"``), ``rho_alpha_lambda`` the correlation of their normal scores (Gaussian copula;
held within +-0.95, with a warning, as a degenerate copula is not a subject); no SD is
capped, the expected stall share is a diagnostic and, when large, a warning.

Modules: ``recordings`` (reading through the reader components), ``recipes`` (the DNAP),
``timing`` (lam and the timing models), ``pipeline`` (:func:`fit_profile` and its warnings);
the per-trial signal chain is :mod:`dnapgen.method.signal`.
"""

from ..method.signal import (MAX_TRIAL_SECONDS, ONSET_SPEED_LIMIT, _settle,  # noqa: F401
                             check_trial, preprocess)
from ..rng import sigma_for_stall_share, stall_share_for_sigma  # noqa: F401  (part of fit's public names)
from .pipeline import (DEFAULTS, HANDOVER_SLACK, SKIPPED_WARN, STALL_WARN,  # noqa: F401
                       _check_options, _handover, _Stages, calibrate_corrector, fit_profile,
                       fit_warnings)
from .recipes import (BALANCE_STEPS, DNAP_RECIPES, KNOTS_SOURCE, _one_braking_lobe,  # noqa: F401
                      balance_braking, build_dnap, fit_knots, handover_ratio, heldout_rms,
                      knot_dnap, mean_dnap, scale_braking, smooth_pass)
from .recordings import read_recordings  # noqa: F401
from .timing import (ALPHA_FLOOR, RHO_MAX, _normal_score_corr, ballistic_time,  # noqa: F401
                     match_lambda, stall_lambda)

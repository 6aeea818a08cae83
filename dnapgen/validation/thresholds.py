"""Every threshold a characteristic of the validation report is held to, with the reason for
its value, and the characteristics' names (method note, section 1)."""

from __future__ import annotations



RATE = 500.0  # Hz: the grid every metric is measured on (the paper's and the filter's rate)
MAX_PER_TASK = 2000  # trajectories kept per task (timing metrics use every trial)

THRESHOLDS = {
    "C1": {
        "max_jump_rel": 0.25,
        "sine_r_median": 0.9,
        "accel_decel_ratio_median": [0.5, 2.0],
        "why": "acceleration jumps between 500 Hz samples no larger than the recorded trials "
               "show after the paper's filter (15-25 % of peak on the shipped recording): "
               "the largest over all trials <= the largest recorded one (the "
               "recordings given, else the profile's fit diagnostics, else 0.25); a "
               "one-period sine fits the "
               "ballistic acceleration (median r >= 0.9; a square or trapezoidal profile "
               "reaches about 0.9 only with a discontinuity, which the jump test catches); "
               "'about equal' acceleration and deceleration periods: median ratio in "
               "[0.5, 2]",
    },
    "C2": {
        "identical_pairs": 0,
        "min_distance_rel_gt": 0.0,
        "why": "every trial unique (method note C2): no two trials of a task identical, "
               "smallest pairwise RMS distance > 0",
    },
    "C3": {
        "peak_endpoint_ratio_min": 3.0,
        "applies_to_ID_ge": 3.0,
        "peak_location": [0.05, 0.9],
        "why": "acceptance: for tasks with ID >= 3 the positional variance peaks "
               "mid-movement at >= 3x its endpoint value; mid-movement: the peak lies "
               "between 5 % and 90 % of the task's median MT (it rises and falls)",
    },
    "C4": {
        "single_peak_share_min": 0.9,
        "time_to_peak_median": [0.3, 0.7],
        "skewness_median_abs_max": 1.0,
        "why": "bell-shaped primary velocity: >= 90 % of traces single-peaked (5 % "
               "tolerance), peak in the middle part of the primary movement (median "
               "time-to-peak / t_b in [0.3, 0.7]) and a moderately skewed bell "
               "(|median skewness| <= 1)",
    },
    "C5": {
        "r2_min": 0.9,
        "slope_min": 0.05,
        "equal_ID_spread_max": 0.2,
        "why": "acceptance: mean MT vs ID linear with r^2 >= 0.9; MT grows with ID "
               "(slope >= 0.05 s/bit, a tenth of the recorded 0.365 s/bit); equal ID with "
               "different D gives equal MT within 20 % (the recorded task means carry "
               "6-12 % standard error each, so recorded equal-ID tasks differ by up to "
               "~18 %)",
    },
    "C6": {
        "cv_range": [0.03, 0.40],
        "why": "acceptance: MT varies from trial to trial, coefficient of variation "
               "between 3 % and 40 % for every task",
    },
    "energy": {
        "max_rel_residual": 1e-3,
        "why": "acceptance: the energy balance of method note section 5 holds along "
               "every ballistic phase within 1e-3 of the energy added",
    },
    "handover": {
        "stalled_share_max": 0.05,
        "why": "acceptance: median hand-over velocity ratio inside the recorded "
               "interquartile range (the recordings given, else the profile's fit "
               "diagnostics); fewer than 5 % stalled trials",
    },
}

CHARACTERISTICS = {
    "C1": "acceleration roughly sinusoidal, continuous, equal accel/decel periods",
    "C2": "every trial unique",
    "C3": "positional variance rises and falls",
    "C4": "velocity bell-shaped",
    "C5": "Fitts' law",
    "C6": "movement durations vary",
    "energy": "energy balance along the ballistic phase",
    "handover": "hand-over velocity at the end of the ballistic phase",
}

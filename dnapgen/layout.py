"""The column layout of a population, shared by the engine, the population tables and the
exporters (a module without dependencies, so that exporters can name their columns
without importing the engine).

``SAMPLE_COLUMNS``: ``trial`` (int64), ``t`` (s), ``theta`` (profile unit), ``omega``
(unit/s), ``accel`` (unit/s^2), ``torque`` (the plant's actuation unit), ``phase`` (int8
index into ``PHASES``). ``TRIAL_COLUMNS``: the per-trial factors and outcome; ``status``
is an int8 index into ``STATUS``.
"""

STATUS = ("ok", "miss", "stalled", "timeout")
"""Trial outcomes: hit inside the target, ended outside it, the ballistic phase stopped
before the ballistic limit (omega = 0 first), or the movement reached ``max_duration``."""

PHASES = ("ballistic", "corrective")

TRIAL_COLUMNS = ("trial", "subject", "task", "D", "W", "ID", "alpha", "lam", "eps_alpha",
                 "eps_lambda", "t_ballistic", "latency", "mt", "theta_end", "hit", "status")
SAMPLE_COLUMNS = ("trial", "t", "theta", "omega", "accel", "torque", "phase")

"""The protocols that plugin components follow.

Notation (method note): ``theta`` displacement (profile unit, rad for the rotary default),
``omega`` its rate (unit/s), ``accel`` (unit/s^2), ``tau`` actuation (N m for a rotary
plant), ``zeta = theta / alpha`` normalized displacement. Arrays are population-axis first.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import attrs
import numpy as np


@runtime_checkable
class Plant(Protocol):
    """A single-DOF plant. All methods are vectorised over arrays of any (equal) shape."""

    name: str

    def forward(self, theta: np.ndarray, omega: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Acceleration (unit/s^2) from displacement, velocity and actuation."""

    def inverse(self, theta: np.ndarray, omega: np.ndarray, accel: np.ndarray) -> np.ndarray:
        """Actuation that produces ``accel`` at (``theta``, ``omega``) (eq. 2)."""

    def params(self) -> dict[str, float]:
        """JSON-able parameters; ``factory(**plant.params())`` rebuilds the plant."""


@runtime_checkable
class Corrector(Protocol):
    """The feedback controller of the corrective phase.

    ``plan`` receives, for every trial that leaves the ballistic phase, the state at the
    switch and the task, and returns an opaque dict of arrays (the plan, one row per trial).
    ``reference(plan, trial, t)`` returns (theta, omega, accel) of plan rows ``trial`` at
    absolute times ``t`` (s), flat arrays of equal length. The tracking loop is taken to be
    exact on the planning model, so the engine evaluates the reference in closed form and
    applies ``plant.inverse`` of it as the torque (``closed_form = True``, the fast path).
    ``end_time(plan)`` is the time (s) at which each trial's movement ends; ``n_uniforms``
    how many uniforms per trial ``plan`` consumes.

    A feedback law instead (``closed_form = False``): ``torque(plan, trial, t, theta_obs,
    omega_obs)`` returns the actuation of plan rows ``trial`` at times ``t`` from the state
    observed ``delay`` s earlier (attribute, s; 0 = the current state, otherwise at least one
    output sample plus one integration step); the engine integrates it with the plant (RK4,
    vectorised over trials, any plant) from the switch state until ``end_time`` (before the
    switch the observed state is held at the switch state). Observation noise is the law's
    own, drawn in ``plan`` from its uniforms. ``reference`` is not called.

    Optional: ``latency(plan)`` (s per trial, >= 0): rest before movement onset; the
    samples start at onset (t = 0) and the trial's MT adds the latency. A factory (the
    registered class) may have ``calibrate(data) -> dict``: the settings fitted from a
    :class:`CalibrationData` (``dnapgen fit`` calls it; a ``"diagnostics"`` entry goes to
    the profile's diagnostics).

    Optional: ``rest(plan)`` returns ``(t_rest, theta_rest)``, one value per plan row, when
    the reference ends at rest: for every ``t >= t_rest[i]``, ``reference(plan, i, t)`` is
    exactly ``(theta_rest[i], 0.0, 0.0)``. The engine then fills those samples (torque
    ``plant.inverse(theta_rest, 0, 0)``) instead of calling ``reference`` for them, so the
    output is bit-identical either way; ``t_rest`` may be later than the true start of the
    rest (conservative) and ``inf`` (or NaN) where a row never rests. ``minjerk`` returns
    the float after ``t0 + T`` (the end of its submovement) and its aim point.
    """

    name: str
    closed_form: bool
    n_uniforms: int

    def plan(self, *, t_switch, theta, omega, accel, D, W, uniforms, plant, t_max) -> dict[str, np.ndarray]:
        ...

    def reference(self, plan: dict[str, np.ndarray], trial: np.ndarray, t: np.ndarray):
        ...

    def end_time(self, plan: dict[str, np.ndarray]) -> np.ndarray:
        ...

    # optional: def rest(self, plan) -> tuple[np.ndarray, np.ndarray]  (t_rest, theta_rest)

    def settings(self) -> dict[str, Any]:
        ...


class Writer(Protocol):
    def write(self, chunk) -> None: ...
    def close(self) -> None: ...
    def abort(self) -> None: ...


class Exporter(Protocol):
    """``open(path, manifest)`` returns a :class:`Writer` that receives population chunks
    (``dnapgen.population.Chunk``) in trial order. ``close`` makes the output appear under
    its final name; ``abort`` removes everything written."""

    def open(self, path, manifest: dict) -> Writer: ...


class Source(Protocol):
    """Where subjects' profiles come from.

    ``subjects(profile, n, seed, **options)`` returns ``n`` profiles (subject 0..n-1), the
    k-th depending only on ``seed`` and ``k``.
    """

    def subjects(self, profile, n: int, seed: int, **options) -> list: ...


@attrs.frozen(kw_only=True)
class CalibrationData:
    """What ``dnapgen fit`` hands to a corrector factory's ``calibrate(data) -> dict``.

    ``trials``: one dict per usable recorded trial, as the fit's preprocessing builds it
    (task ``D``, ``W``, ``target``; ``alpha``, ``t_b`` (s), ``t_on`` (s), ``v_b``, ``end``,
    ``duration`` (s, the trial's MT); ``grid_theta``: the filtered displacement on the
    ``fs`` grid from the trial's first sample, with ``i_on``/``i_kf`` the grid indices of the
    ballistic onset and switch; the unit is the profile's). ``durations``: rows (D, W, MT) of
    every trial read, also those not usable for the DNAP. ``even``/``odd``: index arrays
    into ``trials`` (fit / validation halves). ``lam``: the per-trial fitted lam; ``psi`` the
    DNAP table; ``plant`` the plant object."""

    trials: list
    alpha_model: Any
    even: np.ndarray
    odd: np.ndarray
    durations: np.ndarray
    plant: Any
    fs: float
    unit: str
    psi: np.ndarray | None = None
    lam: np.ndarray | None = None

"""Recorded trials, as readers return them."""

from __future__ import annotations

import attrs
import numpy as np


def _arr(x):
    if x is None:
        return None
    a = np.asarray(x, dtype=float)
    a.setflags(write=False)
    return a


@attrs.frozen(kw_only=True)
class RecordedTrial:
    """One recorded aimed movement, projected on its from->to axis.

    ``t`` (s, increasing, may be irregular or duplicated), ``theta`` displacement along the
    movement axis from the trial's first sample (recording unit), optional ``omega`` and
    ``accel`` if recorded, task ``D``/``W`` (recording unit), ``target`` the signed distance
    from the first sample to the target centre (defaults to D), ``index`` the trial number
    within its configuration (even trials fit, odd validate), ``label`` for messages.
    """

    t: np.ndarray = attrs.field(converter=_arr, eq=False)
    theta: np.ndarray = attrs.field(converter=_arr, eq=False)
    D: float = attrs.field(converter=float)
    W: float = attrs.field(converter=float)
    index: int = attrs.field(converter=int)
    label: str
    target: float | None = None
    omega: np.ndarray | None = attrs.field(default=None, converter=_arr, eq=False)
    accel: np.ndarray | None = attrs.field(default=None, converter=_arr, eq=False)

    @property
    def target_distance(self) -> float:
        return self.D if self.target is None else float(self.target)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

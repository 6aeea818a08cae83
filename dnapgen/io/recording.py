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

    2-D recordings keep the rest of the trace: ``perp`` is the signed deviation
    perpendicular to the movement axis at the same samples, from the trial's first sample
    (recording unit; positive is the axis direction turned by +90 degrees in the recording's
    own x, y frame), and ``target_perp`` the target centre's perpendicular offset from the
    first sample. Both are ``None`` for 1-D recordings.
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
    perp: np.ndarray | None = attrs.field(default=None, converter=_arr, eq=False)
    target_perp: float | None = None

    @property
    def target_distance(self) -> float:
        return self.D if self.target is None else float(self.target)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


class Trials(list):
    """What a reader returns: a list of :class:`RecordedTrial` (or a
    :class:`~dnapgen.errors.RecordingError` in a corrupt trial's place), plus ``notes``,
    one-line remarks about the file that are not errors (columns ignored, say); ``dnapgen
    fit`` prints them on stderr and keeps them in the profile's diagnostics. A plain list
    is accepted too (no notes)."""

    def __init__(self, items=(), notes=()):
        super().__init__(items)
        self.notes = list(notes)

"""Displacement units: re-expressing a profile in the unit a user asks for (``--unit``).

A profile states the unit of D, W, alpha and theta (``profile.unit``). For a linear plant
it can be re-expressed exactly in any unit ``k`` times smaller (:meth:`Profile.rescaled`),
so ``--unit`` accepts

- the profile's own unit (nothing changes);
- another unit of the same family, by its exact definition: angles ``rad``, ``deg``
  (pi / 180 rad), ``mrad``, ``turn`` (2 pi rad); lengths ``m``, ``cm``, ``mm``;
- ``recording``: the unit of the recordings the profile was fitted from (pixels for the
  shipped ``default``), through the fit's ``--scale`` (one recording unit = scale profile
  units), which the profile keeps in ``provenance.scale``.
"""

from __future__ import annotations

import math

from .errors import DnapgenError, option

# size of each unit in its family's base unit (rad, m): exact by definition
SIZES = {
    "rad": ("angle", 1.0), "deg": ("angle", math.pi / 180.0), "mrad": ("angle", 1e-3),
    "turn": ("angle", 2.0 * math.pi),
    "m": ("length", 1.0), "cm": ("length", 1e-2), "mm": ("length", 1e-3),
}
RECORDING = "recording"


def recording_scale(profile) -> float | None:
    """Profile units per recording unit (the fit's ``--scale``), if the profile says."""
    s = (profile.provenance or {}).get("scale")
    try:
        s = float(s)
    except (TypeError, ValueError):
        return None
    return s if math.isfinite(s) and s > 0 else None


def factor(profile, unit: str) -> float:
    """``k`` such that a displacement of ``x`` profile units is ``k x`` in ``unit``."""
    have = profile.unit
    if unit == have:
        return 1.0
    if unit == RECORDING:
        s = recording_scale(profile)
        if s is None:
            raise DnapgenError(f"profile {profile.name!r} does not record the scale it was "
                               "fitted with, so its recording unit is unknown; give a unit "
                               f"of its family instead ({_family_names(have)})")
        return 1.0 / s
    if unit not in SIZES:
        raise DnapgenError(f"unknown unit {unit!r}; use {profile.unit!r} (the profile's), "
                           f"{_family_names(have)} or {RECORDING!r}")
    if have not in SIZES or SIZES[have][0] != SIZES[unit][0]:
        raise DnapgenError(f"profile {profile.name!r} is in {have!r}, which cannot be converted "
                           f"to {unit!r} exactly; use {_family_names(have)} or {RECORDING!r}")
    return SIZES[have][1] / SIZES[unit][1]


def _family_names(unit: str) -> str:
    if unit not in SIZES:
        return f"{unit!r}"
    fam = SIZES[unit][0]
    return ", ".join(repr(u) for u, (f, _) in SIZES.items() if f == fam)


def in_unit(profile, unit: str | None, manager=None):
    """``profile`` re-expressed in ``unit`` (itself when ``unit`` is None or its own);
    the new profile's ``provenance.scale`` follows, so ``recording`` still works."""
    if unit is None or unit == profile.unit:
        return profile
    k = factor(profile, unit)
    out = profile.rescaled(k, unit, manager)
    s = recording_scale(profile)
    if s is not None:
        import attrs
        out = attrs.evolve(out, provenance={**profile.provenance, "scale": s * k})
    return out


def unit_hint(profile, D: float) -> str:
    """For a distance far outside the profile's range: what it would be if it were in
    the recording unit, and how to say the unit."""
    s = recording_scale(profile)
    lo, hi = (profile.tasks or {}).get("D_range", (0.0, math.inf))
    if s is not None and lo <= D * s <= hi:  # it fits the calibrated range in that unit
        return (f" (the profile's unit is {profile.unit!r}; in the unit it was fitted from, "
                f"{D:g} is {D * s:g} {profile.unit} (scale {s:g}): pass "
                f"{option('--unit recording', 'unit=' + repr(RECORDING))} or convert the task)")
    return (f" (the profile's unit is {profile.unit!r}; convert the task or say its unit "
            f"with {option('--unit UNIT', 'unit=...')})")

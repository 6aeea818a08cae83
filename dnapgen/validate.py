"""Small argument checks shared by the commands: one-line errors naming the argument."""

from __future__ import annotations

import math

from .errors import DnapgenError


def whole(value, what: str, minimum: int = 1) -> int:
    """``value`` as an int >= ``minimum``, else a DnapgenError naming ``what``."""
    try:
        v = int(value)
    except (TypeError, ValueError, OverflowError):
        raise DnapgenError(f"{what} must be a whole number, got {value!r}") from None
    if isinstance(value, float) and value != v:
        raise DnapgenError(f"{what} must be a whole number, got {value!r}")
    if v < minimum:
        raise DnapgenError(f"{what} must be >= {minimum}, got {value}")
    return v


def positive(value, what: str) -> float:
    """``value`` as a finite float > 0, else a DnapgenError naming ``what``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise DnapgenError(f"{what} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise DnapgenError(f"{what} must be a positive number, got {value}")
    return v

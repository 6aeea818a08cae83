"""The displacement-normalized actuation program psi(zeta) on a uniform grid.

``psi`` is tabulated at ``zeta_k = k / L`` (k = 0..L) and taken to vary linearly between
grid points (``interpolation = "linear"``): ``psi(z) = psi_k + (z L - k)(psi_{k+1} - psi_k)``
with ``k = floor(z L)``, clamped to the end values outside [0, 1]. A uniform grid makes the
lookup arithmetic (no search), which is what the engine's hot loop needs.
"""

from __future__ import annotations

import attrs
import numpy as np

from ..errors import ProfileError

INTERPOLATIONS = ("linear",)


def _readonly(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def crossings_pos_to_neg(psi: np.ndarray) -> int:
    """Number of sign changes from > 0 to <= 0 (ignoring exact zeros in between)."""
    s = np.sign(psi)
    s = s[s != 0]
    return int(np.count_nonzero((s[:-1] > 0) & (s[1:] < 0)))


def problems(psi: np.ndarray) -> list[str]:
    """Why ``psi`` is not a valid DNAP (empty when valid). Axis -1 is zeta."""
    psi = np.asarray(psi, float)
    out = []
    if not np.all(np.isfinite(psi)):
        return ["psi has non-finite values"]
    if psi[0] <= 0:
        out.append(f"psi(0) = {psi[0]:.4g} must be > 0 (the program could not start)")
    if abs(psi.max() - 1.0) > 1e-9:
        out.append(f"peak of psi is {psi.max():.6g}, must be exactly 1")
    n = crossings_pos_to_neg(psi)
    if n != 1:
        out.append(f"psi must cross zero from positive to negative exactly once (found {n})")
    pos = np.trapezoid(np.clip(psi, 0, None)) if hasattr(np, "trapezoid") else np.trapz(np.clip(psi, 0, None))
    neg = -(np.trapezoid(np.clip(psi, None, 0)) if hasattr(np, "trapezoid") else np.trapz(np.clip(psi, None, 0)))
    if not pos > neg:
        out.append(f"positive lobe area {pos:.4g} must exceed negative lobe area {neg:.4g}")
    return out


@attrs.frozen(kw_only=True)
class DNAP:
    """A DNAP ``psi`` on the uniform grid ``zeta = linspace(0, 1, L + 1)``."""

    psi: np.ndarray = attrs.field(converter=_readonly, eq=attrs.cmp_using(eq=np.array_equal))
    """Normalized actuation at ``zeta_k = k / L``, peak exactly 1 (unit-free)."""
    interpolation: str = attrs.field(default="linear", validator=attrs.validators.in_(INTERPOLATIONS))
    """Rule between grid points; only ``"linear"``."""

    def __attrs_post_init__(self):
        if self.psi.ndim != 1 or self.psi.size < 3:
            raise ProfileError("dnap.psi must be a list of at least 3 numbers")
        bad = problems(self.psi)
        if bad:
            raise ProfileError("dnap.psi is not a valid DNAP: " + "; ".join(bad))

    @property
    def L(self) -> int:
        return self.psi.size - 1

    @property
    def zeta(self) -> np.ndarray:
        return np.linspace(0.0, 1.0, self.L + 1)

    def __call__(self, zeta) -> np.ndarray:
        """psi at ``zeta`` (any shape), linear between grid points, clamped outside [0, 1]."""
        return lookup(self.psi, zeta)

    def area(self, zeta=1.0) -> np.ndarray:
        """``integral_0^zeta psi`` (exact for the linear rule), vectorised over ``zeta``."""
        L = self.L
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (self.psi[1:] + self.psi[:-1]) / L)])
        z = np.clip(np.asarray(zeta, float), 0.0, 1.0)
        x = z * L
        k = np.minimum(np.floor(x).astype(np.int64), L - 1)
        f = x - k
        p0 = self.psi[k]
        p1 = self.psi[k + 1]
        return cum[k] + (p0 * f + 0.5 * (p1 - p0) * f * f) / L

    def to_dict(self) -> dict:
        return {"zeta": self.zeta.round(12).tolist(), "psi": self.psi.tolist(),
                "interpolation": self.interpolation}

    @classmethod
    def from_dict(cls, d: dict) -> "DNAP":
        if not isinstance(d, dict) or "psi" not in d:
            raise ProfileError("dnap must be an object with fields zeta, psi, interpolation")
        try:
            psi = np.asarray(d["psi"], dtype=float)
        except (TypeError, ValueError):
            raise ProfileError("dnap.psi must be a list of numbers") from None
        if "zeta" in d:
            try:
                zeta = np.asarray(d["zeta"], dtype=float)
            except (TypeError, ValueError):
                raise ProfileError("dnap.zeta must be a list of numbers") from None
            if zeta.shape != psi.shape:
                raise ProfileError(f"dnap.zeta has {zeta.size} values but dnap.psi has {psi.size}")
            if psi.size >= 2 and not np.allclose(zeta, np.linspace(0, 1, psi.size), atol=1e-9):
                raise ProfileError("dnap.zeta must be the uniform grid 0, 1/L, ..., 1 "
                                   "(strictly increasing from 0 to 1)")
        interp = d.get("interpolation", "linear")
        if interp not in INTERPOLATIONS:
            raise ProfileError(f"dnap.interpolation {interp!r} is not supported; use 'linear'")
        return cls(psi=psi, interpolation=interp)


def lookup(psi: np.ndarray, zeta) -> np.ndarray:
    """Linear interpolation of the uniform table ``psi`` (grid 0..1) at ``zeta``."""
    L = psi.size - 1
    x = np.clip(np.asarray(zeta, float), 0.0, 1.0) * L
    k = np.minimum(x.astype(np.int64), L - 1)
    f = x - k
    p0 = psi[k]
    return p0 + f * (psi[k + 1] - p0)

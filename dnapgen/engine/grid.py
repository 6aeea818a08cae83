"""The engine's step sizes, block sizes and output grid, shared by every path."""

from __future__ import annotations

import math

import numpy as np

H_MAX = 1e-3  # s, largest RK4 step in time (generic plants, first table segment)
H_SLOW = 2e-3  # s, largest RK4 step in time for slow stretches of linear plants
DZ_MAX = 0.005  # largest zeta step of the zeta-grid (linear plants)
DZ_START = 0.00125  # largest zeta step below ZETA_START
ZETA_START = 0.1
DT_NODE_MAX = 5e-3  # s, a longer node interval sends the trial to the time-domain path
BLOCK_REF = 65536  # samples per call of corrector.reference
BLOCK_FWD = 16384  # samples per call of plant.forward on the ballistic samples
PHASE_BALLISTIC = 0  # index into layout.PHASES
PHASE_CORRECTIVE = 1


def substeps(rate: float, h_max: float | None = None) -> int:
    h_max = H_MAX if h_max is None else h_max
    return max(1, math.ceil(1.0 / (rate * h_max) - 1e-9))


def count_before(t, rate):
    """Number of grid points ``k / rate`` (k >= 0) strictly before ``t`` (at least 1)."""
    t = np.asarray(t, float)
    nb = np.floor(t * rate).astype(np.int64) + 1
    nb = np.where((nb - 1) / rate >= t, nb - 1, nb)
    return np.maximum(nb, 1)

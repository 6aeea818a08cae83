"""The vectorised DNAP engine: ballistic phase (eq. 7) then the corrective phase.

Ballistic phase, from rest at theta = 0 until theta = alpha (the switch) or a stall
(omega = 0 first), with the scaled DNAP ``Psi(theta) = lam * alpha * psi(theta / alpha)``
(eq. 6), ``psi`` linear between the uniform table points ``zeta_k = k / L``. Two paths, both
vectorised over trials:

* Generic plants (any ``plant.forward``): classical RK4 in time with a fixed step
  ``h = 1 / (rate * m)`` (``m`` substeps per output sample, h <= ``H_MAX``), one table
  segment at a time: the step that reaches the next table point ``alpha * (k + 1) / L`` is
  re-taken with a Newton-refined length so that it ends on it, and each segment uses its own
  linear psi, so no step straddles a kink of psi (RK4 keeps its order; a plain fixed-step
  RK4 across the kinks is only second order). The same refinement lands the switch exactly
  on ``theta = alpha`` (or on ``omega = 0``, a stall); a step that would pass ``t_max`` ends
  on it (the duration guard).

* Plants with ``linear = True`` (``forward`` affine in (theta, omega, tau) with no offset,
  checked by probing): the normalized dynamics ``zeta'' = f(zeta, zeta', lam psi(zeta))``
  do not depend on alpha (method note section 5), so each trial is integrated once in
  ``zeta`` and scaled by alpha. Because the motion is monotone, the integration runs with
  ``zeta`` as the independent variable on a node grid aligned with the table points (state
  ``e = zeta'^2`` and ``t``; ``de/dzeta = 2 zeta''``, ``dt/dzeta = 1 / zeta'``). On that grid
  the right-hand side is smooth inside every step (no table kink is ever straddled), so RK4
  keeps its full order, the grid is the same for all trials (the table values are scalars, no
  per-trial lookup), and the switch is a node: ``theta = alpha`` exactly. Output samples
  inside a node interval come from the quintic Hermite interpolant of (zeta, zeta', zeta'')
  at its two nodes. The first table segment (from rest, where ``1 / zeta'`` is singular) is
  integrated in time as above (no kink inside it); a trial whose rate becomes small (a stall
  or near-stall, or a node interval longer than ``DT_NODE_MAX``) continues in time, segment
  by segment as above (step ``H_SLOW``), from its last good node.

Accuracy (benchmarks/bench_engine.py, default profile): max |theta error| ~5e-7 alpha
against a per-trial DOP853 rtol 1e-12 solution.

The corrective phase is planned by the corrector from the full state at the switch and
evaluated in closed form; its torque is ``plant.inverse`` of the reference, so actuation is
continuous across the switch. ``corrector.reference`` is called in blocks of whole trials
(``BLOCK_REF`` samples) for the samples still moving; when the corrector says where its
reference comes to rest (optional ``rest(plan)``, see :class:`dnapgen.interfaces.Corrector`)
the samples from then on are filled with that state, not evaluated.

Samples: the uniform grid ``t = k / rate`` up to the first grid time at or after the end of
the movement (the last grid time before ``t_max`` for a trial the guard cuts), plus one
sample at the exact switch time (phase ``ballistic``). Every trial's result depends only on its own
inputs (element-wise arithmetic only on per-trial data; no reductions across trials), so
the output does not depend on how trials are split into batches.

Compiled kernels: the engine's own arithmetic on the linear path (the time-domain RK4 with
its refined crossing steps, the zeta-grid RK4, the node-interval samples with the DNAP
torque) and the output assembly (each sample written once, in place, trial by trial) run as
numba-compiled loops (compiled on first use and cached on disk). They perform the same
floating-point operations in the same order as the numpy expressions of the same method (no
fastmath: no reassociation, no fused multiply-add), so their output is bit-identical; the
tests run them uncompiled (``NUMBA_DISABLE_JIT=1``) against the compiled ones. Plugin code
(``plant.forward``/``inverse``, ``corrector.plan``/``reference``) is always called with numpy
arrays; generic (non-linear) plants take the numpy RK4 path.

Modules (one concept each):

* :mod:`.grid`: step sizes, block sizes and the output grid (``substeps``, ``count_before``).
* :mod:`.kernels`: the compiled loops, and the RK4 step and sample-buffer growth that every
  path shares (one copy each).
* :mod:`.timedomain`: the numpy time-domain path of generic plants.
* :mod:`.linear`: the linear-plant path (first segment in time, then the zeta grid).
* :mod:`.sources`: the ballistic grid samples each path leaves, written on demand.
* :mod:`.feedback`: the integrated corrective phase of feedback-law correctors.
* :mod:`.batch`: :func:`simulate` and :func:`ballistic`, both phases of a batch.
"""

from ..dnap import lookup  # noqa: F401  (the table lookup the engine uses)
from ..errors import DnapgenError
from ..layout import STATUS  # trial outcomes; the index is the status code
from .batch import _check_finite, _moving_counts, ballistic, simulate  # noqa: F401
from .grid import (BLOCK_FWD, BLOCK_REF, DT_NODE_MAX, DZ_MAX, DZ_START, H_MAX, H_SLOW,
                   PHASE_BALLISTIC, PHASE_CORRECTIVE, ZETA_START, count_before, substeps)
from .kernels import k_tlin as _k_tlin, k_zeta as _k_zeta, kernel as _kernel
from .linear import linear_coefficients, zeta_nodes
from .sources import NodeSamples as _NodeSamples

__all__ = ["DnapgenError", "STATUS", "PHASE_BALLISTIC", "PHASE_CORRECTIVE", "ballistic",
           "simulate", "substeps", "count_before", "linear_coefficients", "zeta_nodes"]

"""Sources of the ballistic grid samples: each path of the ballistic phase leaves its grid
samples in a source, and the batch writes them straight into the output columns (and the
grid arrays of :func:`dnapgen.engine.ballistic`) on demand."""

from __future__ import annotations

import numpy as np

from .grid import blocks, lookup_slopes
from .kernels import k_node_samples, kernel


class Samples:
    """Ballistic grid samples (rows, k, theta, omega) from the time-domain integration
    (``scale``: normalized zeta, scaled by alpha per row)."""

    def __init__(self, rows, k, th, om, scale=None):
        self.rows, self.k, self.th, self.om, self.scale = rows, k, th, om, scale
        self.n = rows.size

    def write(self, base, stride, nbound, th_out, om_out, tq_out, la, psi, alpha):
        """Samples with k < nbound[row] into ``*_out[base[row] + k * stride]``; with
        ``tq_out`` also the DNAP torque ``la[row] psi(theta / alpha[row])``."""
        dpsi = np.diff(psi)
        for a, b in blocks(self.n):
            r, k, th, om = self.rows[a:b], self.k[a:b], self.th[a:b], self.om[a:b]
            keep = k < nbound[r]
            if not keep.all():
                r, k, th, om = r[keep], k[keep], th[keep], om[keep]
            if self.scale is None:
                z = th / alpha[r] if tq_out is not None else None
            else:
                s = self.scale[r]
                z = th
                th = s * z
                om = s * om
            pos = base[r] + k * stride
            th_out[pos] = th
            om_out[pos] = om
            if tq_out is not None:
                tq_out[pos] = la[r] * lookup_slopes(psi, dpsi, z)


class NodeSamples:
    """Grid samples inside the zeta-node intervals (linear plants), written by
    :func:`kernels.k_node_samples` straight from the node arrays."""

    def __init__(self, go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale):
        self.args = (go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale)

    def write(self, base, stride, nbound, th_out, om_out, tq_out, la, psi, alpha):
        want = tq_out is not None
        kernel(k_node_samples)(*self.args, la, psi, np.diff(psi), base, stride, nbound,
                                 th_out, om_out, tq_out if want else th_out, want)

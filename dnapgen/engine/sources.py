"""Sources of the ballistic grid samples: each path of the ballistic phase leaves its grid
samples in a source, and the batch writes them straight into the output columns (and the
grid arrays of :func:`dnapgen.engine.ballistic`) on demand."""

from __future__ import annotations

import numpy as np

from .kernels import k_node_samples, k_put_samples, kernel


class Samples:
    """Ballistic grid samples (rows, k, theta, omega) from the time-domain integration
    (``scale``: normalized zeta, scaled by alpha per row)."""

    def __init__(self, rows, k, th, om, scale=None):
        self.rows, self.k, self.th, self.om, self.scale = rows, k, th, om, scale
        self.n = rows.size

    def write(self, base, stride, nbound, th_out, om_out, tq_out, la, psi, alpha):
        """Samples with k < nbound[row] into ``*_out[base[row] + k * stride]``; with
        ``tq_out`` also the DNAP torque ``la[row] psi(theta / alpha[row])``."""
        want = tq_out is not None
        scaled = self.scale is not None
        kernel(k_put_samples)(self.rows, self.k, self.th, self.om,
                              self.scale if scaled else alpha, scaled, base, stride, nbound,
                              th_out, om_out, tq_out if want else th_out, want,
                              la if want else alpha, psi, np.diff(psi), alpha)


class NodeSamples:
    """Grid samples inside the zeta-node intervals (linear plants), written by
    :func:`kernels.k_node_samples` straight from the node arrays."""

    def __init__(self, go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale):
        self.args = (go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale)

    def write(self, base, stride, nbound, th_out, om_out, tq_out, la, psi, alpha):
        want = tq_out is not None
        kernel(k_node_samples)(*self.args, la, psi, np.diff(psi), base, stride, nbound,
                                 th_out, om_out, tq_out if want else th_out, want)

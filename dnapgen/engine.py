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
numba-compiled loops (``_k_*``; compiled on first use and cached on disk). They perform the
same floating-point operations in the same order as the numpy expressions they replace (no
fastmath: no reassociation, no fused multiply-add), so the output is bit-identical to that
of the numpy engine they replaced (checked on stalls, timeouts, slow trials, stiff plants and
other rates when they were written); the tests run them uncompiled (``NUMBA_DISABLE_JIT=1``)
against the compiled ones. Plugin code (``plant.forward``/``inverse``, ``corrector.plan``/``reference``) is
always called with numpy arrays; generic (non-linear) plants keep the numpy RK4 path.
"""

from __future__ import annotations

import math

import numpy as np

from .dnap import lookup
from .errors import DnapgenError
from .layout import STATUS  # trial outcomes; the index is the status code

H_MAX = 1e-3  # s, largest RK4 step in time (generic plants, first table segment)
H_SLOW = 2e-3  # s, largest RK4 step in time for slow stretches of linear plants
DZ_MAX = 0.005  # largest zeta step of the zeta-grid (linear plants)
DZ_START = 0.00125  # largest zeta step below ZETA_START
ZETA_START = 0.1
DT_NODE_MAX = 5e-3  # s, a longer node interval sends the trial to the time-domain path
BLOCK = 8192  # samples per block of the numpy-evaluated ballistic samples (cache-sized)
BLOCK_REF = 65536  # samples per call of corrector.reference
BLOCK_FWD = 16384  # samples per call of plant.forward on the ballistic samples
PHASE_BALLISTIC = 0
PHASE_CORRECTIVE = 1


def substeps(rate: float, h_max: float | None = None) -> int:
    h_max = H_MAX if h_max is None else h_max
    return max(1, math.ceil(1.0 / (rate * h_max) - 1e-9))


def _lookup(psi, dpsi, z):
    """``dnap.lookup`` (bit-identical) with the table slopes ``dpsi = diff(psi)`` given."""
    L = psi.size - 1
    x = np.clip(z, 0.0, 1.0) * L
    k = x.astype(np.int64)
    np.minimum(k, L - 1, out=k)
    return psi[k] + (x - k) * dpsi[k]


def count_before(t, rate):
    """Number of grid points ``k / rate`` (k >= 0) strictly before ``t`` (at least 1)."""
    t = np.asarray(t, float)
    nb = np.floor(t * rate).astype(np.int64) + 1
    nb = np.where((nb - 1) / rate >= t, nb - 1, nb)
    return np.maximum(nb, 1)


# --------------------------------------------------------------------- compiled kernels
#
# The engine's own per-sample arithmetic (never a plugin's) runs in numba-compiled loops,
# compiled on first use and cached on disk (``cache=True``). They perform exactly the
# operations, in the same order, of the numpy expressions they replace (no fastmath, so no
# reassociation or fused multiply-add), so results are bit-identical to numpy's; the tests
# check them against the same functions run uncompiled (NUMBA_DISABLE_JIT=1).

_JIT = {}


def _kernel(fn):
    """``fn`` compiled by numba (first call compiles or loads the on-disk cache)."""
    k = _JIT.get(fn.__name__)
    if k is None:
        import numba

        k = _JIT[fn.__name__] = numba.njit(cache=True, error_model="numpy", nogil=True)(fn)
    return k


def _k_zeta(zs, ps, pm, g2, c2, c_th, e0, t0, t_max, dt_max, V, T, last):
    """RK4 in zeta on the nodes ``zs`` for every trial column (state e = zeta'^2 and t), in
    blocks of trials, the inner loop over the block branch-free as numpy's vectorised one
    (it compiles to SIMD); stores trial-major ``V[col, j] = sqrt(e)`` and ``T[col, j]``;
    ``last[col]``: the last good node (the step after it is too long, past t_max, or its
    rate is not positive or NaN: sqrt(e) > 0 exactly when e > 0)."""
    nn = zs.size
    ng = g2.size
    cth2 = 2.0 * c_th
    nblk = 32
    e = np.empty(nblk)
    t = np.empty(nblk)
    fb = np.empty(nblk)
    gl = np.empty(nblk)
    vb = np.empty((nn, nblk))
    tb = np.empty((nn, nblk))
    for c0 in range(0, ng, nblk):
        w = min(ng, c0 + nblk) - c0
        for i in range(w):
            e[i] = e0[c0 + i]
            t[i] = t0[c0 + i]
            tb[0, i] = t0[c0 + i]
            gl[i] = g2[c0 + i]
            f = g2[c0 + i] * ps[0]
            if c_th != 0.0:
                f = f + cth2 * zs[0]
            fb[i] = f
        for j in range(nn - 1):
            dz = zs[j + 1] - zs[j]
            hdz = 0.5 * dz
            dz6 = dz / 6.0
            pmj = pm[j]
            psj = ps[j + 1]
            # stiffness terms (0.0 without stiffness: adding +0.0 changes no bit of a
            # non-zero sum)
            cm = cth2 * (zs[j] + hdz)
            cb = cth2 * zs[j + 1]
            for i in range(w):
                ei = e[i]
                g = gl[i]
                fa = fb[i]
                fm = g * pmj + cm
                fbn = g * psj + cb
                v1 = np.sqrt(ei)
                k1 = fa + c2 * v1
                v2 = np.sqrt(ei + hdz * k1)
                k2 = fm + c2 * v2
                v3 = np.sqrt(ei + hdz * k2)
                k3 = fm + c2 * v3
                v4 = np.sqrt(ei + dz * k3)
                k4 = fbn + c2 * v4
                e[i] = ei + ((k2 + k3) * 2.0 + k1 + k4) * dz6
                tn = t[i] + ((1.0 / v1 + 1.0 / v4) + (1.0 / v2 + 1.0 / v3) * 2.0) * dz6
                t[i] = tn
                fb[i] = fbn
                vb[j, i] = v1
                tb[j + 1, i] = tn
        for i in range(w):
            vb[nn - 1, i] = np.sqrt(e[i])
        for i in range(w):
            col = c0 + i
            for j in range(nn):
                V[col, j] = vb[j, i]
                T[col, j] = tb[j, i]
            lj = nn - 1
            for j in range(nn - 1):
                if not ((tb[j + 1, i] - tb[j, i] <= dt_max) and (tb[j + 1, i] <= t_max)
                        and (vb[j + 1, i] > 0.0)):
                    lj = j
                    break
            last[col] = lj


def _k_node_samples(go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale, la, psi, dpsi,
                    base, stride, nbound, th_out, om_out, tq_out, want_tq):
    """The grid samples k / rate in [T_j, T_{j+1}) of every node interval j < last of every
    trial column: quintic Hermite in time from (zeta, zeta', zeta'') at both nodes, scaled;
    written at ``base[r] + k * stride`` (r = go[col]) for k < nbound[r], with the DNAP torque
    ``la[r] psi(zeta)`` when ``want_tq``. Interior node times round up to the grid
    (either side of a grid point on a node is fine); the two ends use count_before, the
    exact rule where other sources meet."""
    L = psi.size - 1
    for col in range(go.size):
        r = go[col]
        lj = last[col]
        s = scale[r]
        lar = la[r]
        gh = g2[col] * 0.5
        kb = nbound[r]
        p0 = base[r]
        tb = Tt[col, 0]  # count_before(tb), inlined
        cb0 = np.int64(np.floor(tb * rate)) + 1
        if (cb0 - 1) / rate >= tb:
            cb0 -= 1
        cb0 = max(cb0, 1)
        for j in range(lj):
            t0 = Tt[col, j]
            t1 = Tt[col, j + 1]
            if j + 1 == lj:  # count_before(t1), inlined
                cb1 = np.int64(np.floor(t1 * rate)) + 1
                if (cb1 - 1) / rate >= t1:
                    cb1 -= 1
                cb1 = max(cb1, 1)
            else:
                cb1 = np.int64(np.ceil(t1 * rate))
            if cb1 > cb0 and cb0 < kb:
                V0n = Vt[col, j]
                V1n = Vt[col, j + 1]
                A0n = V0n * c_om + gh * ps[j]
                A1n = V1n * c_om + gh * ps[j + 1]
                if c_th != 0.0:
                    A0n = A0n + c_th * zs[j]
                    A1n = A1n + c_th * zs[j + 1]
                dt = t1 - t0
                z0 = zs[j]
                V0 = V0n * dt
                dt2 = dt * dt
                A0 = A0n * dt2
                D = zs[j + 1] - z0 - V0 - 0.5 * A0
                Vd = V1n * dt - V0 - A0
                Ad = A1n * dt2 - A0
                c3 = 10.0 * D - 4.0 * Vd + 0.5 * Ad
                c4 = -15.0 * D + 7.0 * Vd - Ad
                c5 = 6.0 * D - 3.0 * Vd + 0.5 * Ad
                for k in range(cb0, min(cb1, kb)):
                    x = (k / rate - t0) / dt
                    z = z0 + x * (V0 + x * (0.5 * A0 + x * (c3 + x * (c4 + x * c5))))
                    v = (V0 + x * (A0 + x * (3.0 * c3 + x * (4.0 * c4 + x * (5.0 * c5))))) / dt
                    p = p0 + k * stride
                    th_out[p] = s * z
                    om_out[p] = s * v
                    if want_tq:
                        zc = min(max(z, 0.0), 1.0) if z == z else z
                        xl = zc * L
                        kk = min(np.int64(xl), L - 1) if xl == xl else 0
                        tq_out[p] = lar * (psi[kk] + (xl - kk) * dpsi[kk])
            cb0 = cb1


def _k_assemble(nb, kc, nm, nc, offsets, ts, rate, th_rest, tq_rest, t, theta, omega, accel,
                tau, phase, trial_local):
    """``t = k / rate`` (the switch: its time), phase and trial of every sample, and the
    samples at rest at the end of each trial (the ballistic and moving corrective values are
    written elsewhere). ``kc``: the first corrective grid index (k / rate > the switch)."""
    for i in range(nb.size):
        p = offsets[i]
        n1 = nb[i] + 1
        for k in range(n1):
            t[p + k] = k / rate
            phase[p + k] = 0
            trial_local[p + k] = i
        t[p + nb[i]] = ts[i]
        p += n1
        for j in range(nm[i]):
            t[p + j] = (kc[i] + j) / rate
            phase[p + j] = 1
            trial_local[p + j] = i
        thr = th_rest[i]
        tqr = tq_rest[i]
        for j in range(nm[i], nc[i]):
            t[p + j] = (kc[i] + j) / rate
            theta[p + j] = thr
            omega[p + j] = 0.0
            accel[p + j] = 0.0
            tau[p + j] = tqr
            phase[p + j] = 1
            trial_local[p + j] = i


def _k_runs_get(i0, i1, offsets, cnt, a, b, c, ra, rb, rc):
    """The runs ``[offsets[i], offsets[i] + cnt[i])`` of a, b, c for trials i0..i1-1, packed."""
    q = 0
    for i in range(i0, i1):
        p = offsets[i]
        for j in range(cnt[i]):
            ra[q] = a[p + j]
            rb[q] = b[p + j]
            rc[q] = c[p + j]
            q += 1


def _k_runs_fill(offsets, cnt, value, a):
    """``value`` into the runs ``[offsets[i], offsets[i] + cnt[i])`` of a, every trial."""
    for i in range(cnt.size):
        p = offsets[i]
        for j in range(cnt[i]):
            a[p + j] = value


def _k_runs_put(i0, i1, offsets, cnt, r, a):
    """Packed runs back: the inverse of :func:`_k_runs_get` for one array."""
    q = 0
    for i in range(i0, i1):
        p = offsets[i]
        for j in range(cnt[i]):
            a[p + j] = r[q]
            q += 1


def _k_put_moving(i0, i1, nb, nm, offsets, th, om, ac, tq, theta, omega, accel, tau):
    """The moving corrective samples of trials i0..i1-1 (consecutive in th, om, ac, tq) into
    the output columns: trial i's j-th at offsets[i] + nb[i] + 1 + j."""
    c = 0
    for i in range(i0, i1):
        p = offsets[i] + nb[i] + 1
        for j in range(nm[i]):
            theta[p + j] = th[c]
            omega[p + j] = om[c]
            accel[p + j] = ac[c]
            tau[p + j] = tq[c]
            c += 1


def _k_tlin(g, c_th, c_om, psi, dpsi, th0, om0, t0, kseg0, one, za, rate, m, t_max,
            t_end, th_end, om_end, stalled, timeout, cap):
    """:func:`_segments` (``one``: :func:`_tdomain` on the first table segment, target
    ``za``) of the normalized linear dynamics ``z'' = q z + c_om z' + p`` (q, p of the
    segment), row by row: the same operations as the numpy functions, in the same order.
    Returns the grid samples (rows, k, zeta, zeta')."""
    L = psi.size - 1
    h = 1.0 / (rate * m)
    big = np.finfo(np.float64).max
    n = g.size
    cap = max(cap, 64)  # the caller's estimate of the number of samples
    sr = np.empty(cap, np.int64)
    sk = np.empty(cap, np.int64)
    sz = np.empty(cap)
    sv = np.empty(cap)
    ns = 0
    for i in range(n):
        th = th0[i]
        om = om0[i]
        t = t0[i]
        kseg = kseg0[i]
        gs = g[i]
        while True:
            if one:
                target = za
                q = c_th + gs * (dpsi[0] * L)
                p = gs * psi[0]
            else:
                target = 1.0 * ((kseg + 1) / L)
                if kseg == L - 1:
                    target = 1.0
                p = gs * (psi[kseg] - kseg * dpsi[kseg])
                q = gs * (dpsi[kseg] * L) + c_th
            # ---- _tdomain_ for this row, from (th, om) at t to theta = target
            st = False
            to = False
            k = np.int64(np.floor(t / h)) + 1
            hs = k * h - t
            k0 = k - 1
            if t > 0 and k0 % m == 0 and (k0 // m) / rate >= t:
                if ns == cap:  # grow the sample buffers by half
                    cap += cap // 2 + 64
                    sr = np.concatenate((sr[:ns], np.empty(cap - ns, np.int64)))
                    sk = np.concatenate((sk[:ns], np.empty(cap - ns, np.int64)))
                    sz = np.concatenate((sz[:ns], np.empty(cap - ns)))
                    sv = np.concatenate((sv[:ns], np.empty(cap - ns)))
                sr[ns] = i
                sk[ns] = k0 // m
                sz[ns] = th
                sv[ns] = om
                ns += 1
            if t >= t_max:
                to = True
                te = t
                ze = th
                ve = om
            else:
                tprev = t
                first = True
                km = k % m  # k % m and k // m, kept up to date as k steps by one
                kq = k // m
                while True:
                    if not first:
                        tprev = (k - 1) * h
                    beyond = k * h > t_max
                    if beyond:
                        hs = t_max - tprev
                    # rk4(th, om, hs)
                    hh = 0.5 * hs
                    k1v = om
                    k1a = q * th + c_om * om + p
                    k2v = om + hh * k1a
                    k2a = q * (th + hh * k1v) + c_om * k2v + p
                    k3v = om + hh * k2a
                    k3a = q * (th + hh * k2v) + c_om * k3v + p
                    k4v = om + hs * k3a
                    k4a = q * (th + hs * k3v) + c_om * k4v + p
                    h6 = hs / 6.0
                    th1 = th + h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
                    om1 = om + h6 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
                    crossed = th1 >= target
                    stall = (not crossed) and om1 <= 0.0
                    if crossed or stall:
                        # _refine: Newton on the step length, then the step re-taken
                        hd = hs
                        if crossed:
                            s = hd * (target - th) / (th1 - th)
                        else:
                            s = hd * om / (om - om1)
                        if s != s:
                            s = hd
                        elif s > big:
                            s = big
                        elif s < -big:
                            s = -big
                        s = s if s > 0.0 else 0.0
                        s = s if s < hd else hd
                        for it in range(7):
                            hh = 0.5 * s
                            k1v = om
                            k1a = q * th + c_om * om + p
                            k2v = om + hh * k1a
                            k2a = q * (th + hh * k1v) + c_om * k2v + p
                            k3v = om + hh * k2a
                            k3a = q * (th + hh * k2v) + c_om * k3v + p
                            k4v = om + s * k3a
                            k4a = q * (th + s * k3v) + c_om * k4v + p
                            h6 = s / 6.0
                            ths = th + h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
                            oms = om + h6 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
                            if it == 6:
                                break
                            accs = q * ths + c_om * oms + p
                            if crossed:
                                gg = ths - target
                                dg = oms
                            else:
                                gg = oms
                                dg = accs
                            step = gg / dg if dg != 0 else 0.0
                            if step != step:
                                step = 0.0
                            elif step > big:
                                step = big
                            elif step < -big:
                                step = -big
                            s = s - step
                            s = s if s > 0.0 else 0.0
                            s = s if s < hd else hd
                        if crossed:
                            ths = target
                        else:
                            oms = 0.0
                        te = tprev + s
                        ze = ths
                        ve = oms
                        st = not crossed
                        if km == 0 and kq / rate < te and k * h <= t_max:
                            if ns == cap:  # grow the sample buffers by half
                                cap += cap // 2 + 64
                                sr = np.concatenate((sr[:ns], np.empty(cap - ns, np.int64)))
                                sk = np.concatenate((sk[:ns], np.empty(cap - ns, np.int64)))
                                sz = np.concatenate((sz[:ns], np.empty(cap - ns)))
                                sv = np.concatenate((sv[:ns], np.empty(cap - ns)))
                            sr[ns] = i
                            sk[ns] = kq
                            sz[ns] = ths
                            sv[ns] = oms
                            ns += 1
                        break
                    if beyond:
                        to = True
                        te = t_max
                        ze = th1
                        ve = om1
                        break
                    th = th1
                    om = om1
                    if km == 0:
                        if ns == cap:  # grow the sample buffers by half
                            cap += cap // 2 + 64
                            sr = np.concatenate((sr[:ns], np.empty(cap - ns, np.int64)))
                            sk = np.concatenate((sk[:ns], np.empty(cap - ns, np.int64)))
                            sz = np.concatenate((sz[:ns], np.empty(cap - ns)))
                            sv = np.concatenate((sv[:ns], np.empty(cap - ns)))
                        sr[ns] = i
                        sk[ns] = kq
                        sz[ns] = th
                        sv[ns] = om
                        ns += 1
                    k += 1
                    km += 1
                    if km == m:
                        km = 0
                        kq += 1
                    first = False
                    hs = h
            if one or st or to or kseg == L - 1:
                t_end[i] = te
                th_end[i] = ze
                om_end[i] = ve
                stalled[i] = st
                timeout[i] = to
                break
            th = ze
            om = ve
            t = te
            kseg += 1
    return sr[:ns], sk[:ns], sz[:ns], sv[:ns]


# ----------------------------------------------------------------------------- time domain

def _rk4(acc, th, om, h):
    k1v = om
    k1a = acc(th, om)
    k2v = om + 0.5 * h * k1a
    k2a = acc(th + 0.5 * h * k1v, k2v)
    k3v = om + 0.5 * h * k2a
    k3a = acc(th + 0.5 * h * k2v, k3v)
    k4v = om + h * k3a
    k4a = acc(th + h * k3v, k4v)
    th1 = th + (h / 6.0) * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    om1 = om + (h / 6.0) * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
    return th1, om1


def _refine(acc, target, th, om, th1, om1, crossed, h, iters=6):
    """Length ``s`` in (0, h] of the RK4 step from (th, om) that ends on theta = target
    (crossed) or omega = 0 (stall); Newton on the step length, vectorised."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s_cross = h * (target - th) / (th1 - th)
        s_stall = h * om / (om - om1)
    s = np.where(crossed, s_cross, s_stall)
    s = np.clip(np.nan_to_num(s, nan=h), 0.0, h)
    for _ in range(iters):
        ths, oms = _rk4(acc, th, om, s)
        accs = acc(ths, oms)
        g = np.where(crossed, ths - target, oms)
        dg = np.where(crossed, oms, accs)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(dg != 0, g / dg, 0.0)
        s = np.clip(s - np.nan_to_num(step), 0.0, h)
    ths, oms = _rk4(acc, th, om, s)
    ths = np.where(crossed, target, ths)  # exact on the crossing (residual ~1e-15)
    oms = np.where(crossed, oms, 0.0)
    return ths, oms, s


def _tdomain(make_acc, target, th0, om0, t0, rate, m, t_max, samples, labels=None):
    """RK4 in time for the trials of a batch, each from its own state (th0, om0) at its own
    time t0, until theta >= target (per trial), omega <= 0 (stall) or t_max.

    ``make_acc(sel)`` returns ``acc(theta, omega)`` for batch rows ``sel``. Steps end on the
    multiples of ``h``; the state at every multiple of ``m h`` (an output sample) after t0
    is appended to ``samples`` as (rows, k, theta, omega). Returns (t_end, theta_end,
    omega_end, stalled, timeout) per row. ``labels`` (default: the rows themselves) names
    the rows in ``samples``.
    """
    out = []
    res = _tdomain_(make_acc, target, th0, om0, t0, rate, m, t_max, out)
    if labels is None:
        samples.extend(out)
    else:
        samples.extend((labels[r], k, a, b) for r, k, a, b in out)
    return res


def _tdomain_(make_acc, target, th0, om0, t0, rate, m, t_max, samples):
    n = th0.size
    h = 1.0 / (rate * m)
    t_end = np.zeros(n)
    th_end = np.zeros(n)
    om_end = np.zeros(n)
    stalled = np.zeros(n, bool)
    timeout = np.zeros(n, bool)
    if n == 0:
        return t_end, th_end, om_end, stalled, timeout
    # first step: from t0 to the next multiple of h (a full step when t0 is one)
    k = np.floor(t0 / h).astype(np.int64) + 1
    hs = k * h - t0
    # a grid point within rounding of t0 that the caller's samples (k / rate < t0) miss
    k0 = k - 1
    at0 = (t0 > 0) & (k0 % m == 0) & ((k0 // m) / rate >= t0)
    if at0.any():
        r = np.flatnonzero(at0)
        samples.append((r, k0[r] // m, np.asarray(th0, float)[r], np.asarray(om0, float)[r]))
    idx = np.arange(n)
    th, om, tg = np.asarray(th0, float), np.asarray(om0, float), np.asarray(target, float)
    tprev = np.asarray(t0, float)
    late0 = tprev >= t_max  # already at the duration guard
    if late0.any():
        g = np.flatnonzero(late0)
        timeout[g] = True
        t_end[g] = tprev[g]
        th_end[g] = th[g]
        om_end[g] = om[g]
        keep = np.flatnonzero(~late0)
        idx, th, om, tg, k, hs, tprev = (x[keep] for x in (idx, th, om, tg, k, hs, tprev))
    acc = make_acc(idx)
    first = True
    fin = []  # (rows, t at step start, state before, state after, step length, crossed, k)
    while idx.size:
        # steps end on k h; the one that would pass the guard t_max ends on t_max instead
        if not first:
            tprev = (k - 1) * h
        beyond = k * h > t_max
        if beyond.any():
            hs = np.where(beyond, t_max - tprev, hs)
        th1, om1 = _rk4(acc, th, om, hs)
        crossed = th1 >= tg
        stall = ~crossed & (om1 <= 0.0)
        over = ~crossed & ~stall & beyond
        done = crossed | stall | over
        if done.any():
            dd = np.flatnonzero(crossed | stall)
            if dd.size:
                hd = hs[dd] if np.ndim(hs) else np.full(dd.size, h)
                fin.append((idx[dd], tprev[dd], th[dd], om[dd], th1[dd], om1[dd], hd,
                            crossed[dd], k[dd]))
            do = np.flatnonzero(over)
            if do.size:
                g = idx[do]
                timeout[g] = True
                t_end[g] = t_max
                th_end[g] = th1[do]
                om_end[g] = om1[do]
            keep = np.flatnonzero(~done)
            idx, th1, om1, tg, k = idx[keep], th1[keep], om1[keep], tg[keep], k[keep]
            beyond = beyond[keep]
            if np.ndim(hs):
                hs = hs[keep]
            acc = make_acc(idx)
        th, om = th1, om1
        rec = (k % m == 0) & ~beyond
        if rec.all():
            samples.append((idx, k // m, th, om))
        elif rec.any():
            r = np.flatnonzero(rec)
            samples.append((idx[r], k[r] // m, th[r], om[r]))
        k = k + 1
        first = False
        hs = h
    if fin:  # the crossing / stalling steps, re-taken with refined lengths, all at once
        g, tp, a, b, a1, b1, hd, cr, kc = (np.concatenate(x) for x in zip(*fin))
        ths, oms, s = _refine(make_acc(g), np.asarray(target, float)[g], a, b, a1, b1, cr, hd)
        te = tp + s
        t_end[g] = te
        th_end[g] = ths
        om_end[g] = oms
        stalled[g] = ~cr
        # a grid point at the end of the crossing step that is still before t_end (the
        # crossing fell on the step end within rounding): the end state is its sample
        late = (kc % m == 0) & ((kc // m) / rate < te) & (kc * h <= t_max)
        if late.any():
            r = np.flatnonzero(late)
            samples.append((g[r], kc[r] // m, ths[r], oms[r]))
    return t_end, th_end, om_end, stalled, timeout


def _segments(make_acc, scale, L, th0, om0, t0, rate, m, t_max, samples):
    """:func:`_tdomain` one table segment at a time, so that no RK4 step straddles a kink
    of psi: each pass integrates every row from its state to the next table point
    ``scale * (k + 1) / L`` (a refined step lands on it), with the segment's own linear
    psi (``make_acc(sel, kseg)``), until theta = scale (the switch), a stall or t_max.
    Returns (t_end, theta_end, omega_end, stalled, timeout)."""
    n = th0.size
    t_end = np.zeros(n)
    th_end = np.zeros(n)
    om_end = np.zeros(n)
    stalled = np.zeros(n, bool)
    timeout = np.zeros(n, bool)
    rows = np.arange(n)
    th, om, t = np.asarray(th0, float), np.asarray(om0, float), np.asarray(t0, float)
    kseg = np.clip(np.floor(th / scale * L + 1e-9).astype(np.int64), 0, L - 1)
    sc = scale
    while rows.size:
        target = sc * ((kseg + 1) / L)
        last = kseg == L - 1
        target[last] = sc[last]
        ks = kseg
        te, ze, ve, st, to = _tdomain(lambda sel: make_acc(rows[sel], ks[sel]), target, th, om,
                                      t, rate, m, t_max, samples, rows)
        fin = st | to | last
        g = rows[fin]
        t_end[g] = te[fin]
        th_end[g] = ze[fin]
        om_end[g] = ve[fin]
        stalled[g] = st[fin]
        timeout[g] = to[fin]
        keep = ~fin
        rows, th, om, t = rows[keep], ze[keep], ve[keep], te[keep]
        kseg, sc = kseg[keep] + 1, sc[keep]
    return t_end, th_end, om_end, stalled, timeout


# --------------------------------------------------------------------------- linear plants

def linear_coefficients(plant):
    """(c_theta, c_omega, c_tau) with ``plant.forward(th, om, tau) == c_theta th + c_omega om
    + c_tau tau``, or None when the plant is not declared linear or does not behave so."""
    if not getattr(plant, "linear", False):
        return None
    try:
        pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
                        [0.37, -1.3, 2.9], [-2.1, 0.6, -0.45]])
        a = np.asarray(plant.forward(pts[:, 0], pts[:, 1], pts[:, 2]), float)
    except Exception:
        return None
    if a.shape != (6,) or not np.all(np.isfinite(a)):
        return None
    c = a[1:4] - a[0]
    scale = np.abs(c).max()
    if not scale > 0 or abs(a[0]) > 1e-12 * scale:
        return None
    pred = pts[4:] @ c
    if np.any(np.abs(pred - a[4:]) > 1e-10 * scale * (1 + np.abs(pts[4:]).sum(1))):
        return None
    if not c[2] > 0:
        return None
    return float(c[0]), float(c[1]), float(c[2])


def zeta_nodes(L: int) -> np.ndarray:
    """The zeta grid of the linear path: every table point from 1/L to 1, each segment cut
    into equal steps of at most DZ_MAX (DZ_START below ZETA_START)."""
    zs = [np.array([1.0 / L])]
    for k in range(1, L):
        z0 = k / L
        dz = DZ_START if z0 < ZETA_START - 1e-12 else DZ_MAX
        s = max(1, math.ceil((1.0 / L) / dz - 1e-9))
        zs.append(z0 + np.arange(1, s + 1) / (L * s))
    z = np.concatenate(zs)
    z[-1] = 1.0
    return z


class _Samples:
    """Ballistic grid samples (rows, k, theta, omega) from the time-domain integration
    (``scale``: normalized zeta, scaled by alpha per row)."""

    def __init__(self, rows, k, th, om, scale=None):
        self.rows, self.k, self.th, self.om, self.scale = rows, k, th, om, scale
        self.n = rows.size

    def write(self, base, stride, nbound, th_out, om_out, tq_out, la, psi, alpha):
        """Samples with k < nbound[row] into ``*_out[base[row] + k * stride]``; with
        ``tq_out`` also the DNAP torque ``la[row] psi(theta / alpha[row])``."""
        dpsi = np.diff(psi)
        for a, b in _blocks(self.n):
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
                tq_out[pos] = la[r] * _lookup(psi, dpsi, z)


class _NodeSamples:
    """Grid samples inside the zeta-node intervals (linear plants), written by
    :func:`_k_node_samples` straight from the node arrays."""

    def __init__(self, go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale):
        self.args = (go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale)

    def write(self, base, stride, nbound, th_out, om_out, tq_out, la, psi, alpha):
        want = tq_out is not None
        _kernel(_k_node_samples)(*self.args, la, psi, np.diff(psi), base, stride, nbound,
                                 th_out, om_out, tq_out if want else th_out, want)


def _linear_ballistic(coef, psi, alpha, lam, rate, t_max):
    """Ballistic phase of a linear plant, integrated normalized (alpha = 1) and scaled by
    alpha; returns (t_switch, theta_s, omega_s, stalled, timeout, sources)."""
    c_th, c_om, c_tau = coef
    L = psi.size - 1
    n = lam.size
    g = c_tau * lam  # zeta'' = c_th zeta + c_om zeta' + g psi(zeta)
    m = substeps(rate)
    dpsi = np.diff(psi)

    # 1. first table segment, in time, from rest
    za = 1.0 / L
    zeros = np.zeros(n)
    t_sw, z_sw, v_sw = np.empty(n), np.empty(n), np.empty(n)
    stalled, timeout = np.empty(n, bool), np.empty(n, bool)
    with np.errstate(divide="ignore", invalid="ignore"):  # samples: ~ the time to za at g psi(0)
        est = np.sqrt(2.0 * za / (g * psi[0])) * rate + 2.0
    cap = int(np.minimum(np.nan_to_num(est, nan=0.0, posinf=0.0), t_max * rate + 2).sum()) + 64
    r, kk, zz, vv = _kernel(_k_tlin)(g, float(c_th), float(c_om), psi, dpsi, zeros, zeros,
                                     zeros, np.zeros(n, np.int64), True, za, float(rate), m,
                                     float(t_max), t_sw, z_sw, v_sw, stalled, timeout, cap)
    sources = [_Samples(r, kk, zz, vv, scale=alpha)] if r.size else []
    go = np.flatnonzero(~stalled & ~timeout)
    if go.size:
        _zeta_grid(go, g, c_th, c_om, psi, L, rate, t_max, t_sw, z_sw, v_sw, stalled, timeout,
                   sources, alpha)
    return t_sw, alpha * z_sw, alpha * v_sw, stalled, timeout, sources


def _zeta_grid(go, g, c_th, c_om, psi, L, rate, t_max, t_sw, z_sw, v_sw, stalled, timeout,
               sources, alpha):
    """From zeta = 1/L to 1 on the zeta nodes (rows ``go``); updates the switch arrays."""
    zs = zeta_nodes(L)
    ps = lookup(psi, zs)
    pm = lookup(psi, 0.5 * (zs[:-1] + zs[1:]))
    g2 = 2.0 * g[go]
    c2 = 2.0 * c_om
    nn = zs.size
    ng = go.size
    Vt = np.empty((ng, nn))  # trial-major node arrays: zeta' and t
    Tt = np.empty((ng, nn))
    last = np.empty(ng, np.int64)
    v0 = v_sw[go]
    _kernel(_k_zeta)(zs, ps, pm, g2, c2, float(c_th), v0 * v0, t_sw[go], float(t_max),
                     DT_NODE_MAX, Vt, Tt, last)
    ok = last == nn - 1
    done = go[ok]
    t_sw[done] = Tt[ok, -1]
    z_sw[done] = 1.0
    v_sw[done] = Vt[ok, -1]
    # node-interval samples: grid points in [T_j, T_{j+1}) for j < last, written on demand
    sources.append(_NodeSamples(go, Vt, Tt, last, zs, ps, float(c_om), float(c_th), g2, rate,
                                alpha))
    # slow trials: in time, from their last good node
    slow = np.flatnonzero(~ok)
    if slow.size:
        rows = go[slow]
        jl = last[slow]
        ms = substeps(rate, H_SLOW)
        ns = rows.size
        z0 = zs[jl]
        kseg = np.clip(np.floor(z0 / np.ones(ns) * L + 1e-9).astype(np.int64), 0, L - 1)
        te, ze, ve = np.empty(ns), np.empty(ns), np.empty(ns)
        st, to = np.empty(ns, bool), np.empty(ns, bool)
        r, kk, zz, vv = _kernel(_k_tlin)(g[rows], float(c_th), float(c_om), psi, np.diff(psi),
                                         z0, Vt[slow, jl], Tt[slow, jl], kseg, False, 0.0,
                                         float(rate), ms, float(t_max), te, ze, ve, st, to,
                                         64 + 32 * ns)
        if r.size:
            sources.append(_Samples(rows[r], kk, zz, vv, scale=alpha))
        t_sw[rows] = te
        z_sw[rows] = ze
        v_sw[rows] = ve
        stalled[rows] = st
        timeout[rows] = to


# ---------------------------------------------------------------------------- public API

def _ballistic_core(plant, psi, alpha, lam, rate, t_max):
    """Switch state per trial and the ballistic grid samples (k / rate < t_switch, k >= 1)
    as sources with ``n`` and ``get(a, b) -> (rows, k, theta, omega)``."""
    coef = linear_coefficients(plant)
    if coef is not None:
        return _linear_ballistic(coef, psi, alpha, lam, rate, t_max)
    m = substeps(rate)
    dpsi = np.diff(psi)
    L = psi.size - 1

    def make_acc(sel, kseg):  # psi linear on segment kseg (extrapolated past its ends)
        a_, la = alpha[sel], lam[sel] * alpha[sel]
        p0, sl = psi[kseg] - kseg * dpsi[kseg], dpsi[kseg] * L

        def acc(th, om):
            return plant.forward(th, om, la * (p0 + sl * (th / a_)))
        return acc

    src = []
    zeros = np.zeros(alpha.size)
    ts, ths, oms, st, to = _segments(make_acc, alpha, L, zeros, zeros, zeros, rate, m, t_max,
                                     src)
    sources = [_Samples(*(np.concatenate(x) for x in zip(*src)))] if src else []
    return ts, ths, oms, st, to, sources


def _blocks(n, size=None):
    size = size or BLOCK
    for a in range(0, n, size):
        yield a, min(n, a + size)


def _check_inputs(alpha, lam, rate, t_max):
    """Direct API callers get a one-line error, not an IndexError deep in the lookup."""
    if alpha.size and not (np.all(np.isfinite(alpha)) and np.all(alpha > 0)):
        raise DnapgenError("engine: every alpha must be a finite number > 0")
    if lam.size and not np.all(np.isfinite(lam)):  # lam <= 0: a trial that never starts
        raise DnapgenError("engine: every lam must be a finite number")
    if not (math.isfinite(rate) and rate > 0 and math.isfinite(t_max) and t_max > 0):
        raise DnapgenError("engine: rate (Hz) and t_max (s) must be finite and > 0")


def ballistic(plant, psi, alpha, lam, *, rate=500.0, t_max=10.0, record=True):
    """Integrate the ballistic phase of every trial.

    Returns a dict with ``t_switch``, ``theta_s``, ``omega_s`` (state at the switch),
    ``stalled`` and ``timeout`` flags, and with ``record`` the grid states ``theta_grid``,
    ``omega_grid`` (output steps x trials; valid where ``k / rate < t_switch``, the state at
    the switch after it).
    """
    alpha = np.asarray(alpha, float).ravel()
    lam = np.ascontiguousarray(np.broadcast_to(np.asarray(lam, float), alpha.shape))
    psi = np.asarray(psi, float)
    _check_inputs(alpha, lam, rate, t_max)
    m = substeps(rate)
    ts, ths, oms, st, to, sources = _ballistic_core(plant, psi, alpha, lam, rate, t_max)
    out = dict(t_switch=ts, theta_s=ths, omega_s=oms, stalled=st, timeout=to,
               substeps=m, h=1.0 / (rate * m))
    if record:
        nb = count_before(ts, rate)
        rows = int(nb.max()) if alpha.size else 1
        gth = np.broadcast_to(ths, (rows, alpha.size)).copy()
        gom = np.broadcast_to(oms, (rows, alpha.size)).copy()
        gth[0] = 0.0
        gom[0] = 0.0
        base = np.arange(alpha.size, dtype=np.int64)  # gth[k, r]: r + k * n
        for src in sources:
            src.write(base, alpha.size, nb, gth.reshape(-1), gom.reshape(-1), None,
                      lam * alpha, psi, alpha)
        out["theta_grid"] = gth
        out["omega_grid"] = gom
    return out


def _moving_counts(corrector, plan, kc, nc, n, rate):
    """Corrective samples per trial that need the reference (the rest are at rest at
    ``theta_rest``: the corrector's optional ``rest(plan)``), ``theta_rest`` (or None) and
    ``t_rest`` (inf without one).
    ``kc``: the first corrective grid index of each trial, ``nc``: its corrective samples."""
    rest = getattr(corrector, "rest", None)
    if rest is None:
        return nc, None, np.full(n, np.inf)
    t_rest, theta_rest = (np.asarray(x, float) for x in rest(plan))
    if t_rest.shape != (n,) or theta_rest.shape != (n,):
        raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: rest(plan) must "
                           f"return two arrays of one value per trial, got {t_rest.shape} and "
                           f"{theta_rest.shape}")
    # grid points k / rate < t_rest are moving (count_before; t_rest past the end: all)
    ok = np.isfinite(t_rest) & (t_rest > 0)
    tr = np.where(ok, np.minimum(t_rest, (kc + nc + 1) / rate), (kc + nc + 1) / rate)
    km = count_before(tr, rate)
    km += km / rate < tr  # first k with k / rate >= t_rest, exactly as the engine's t
    nm = np.clip(km - kc, 0, nc)
    return nm, theta_rest, np.where(ok, t_rest, np.inf)


def simulate(*, plant, psi, corrector, D, W, alpha, lam, uniforms, rate=500.0, t_max=10.0):
    """Simulate a batch of trials; returns (per-trial dict, per-sample dict).

    ``uniforms`` (trials x k) feeds the corrector's own randomness (aim point, timing).
    """
    D = np.asarray(D, float)
    W = np.asarray(W, float)
    alpha = np.asarray(alpha, float)
    lam = np.asarray(lam, float)
    psi = np.asarray(psi, float)
    _check_inputs(alpha, lam, rate, t_max)
    n = D.size
    ts, ths, oms, stalled, timeout, sources = _ballistic_core(plant, psi, alpha, lam, rate,
                                                              t_max)
    tau_s = lam * alpha * lookup(psi, ths / alpha)
    acc_s = plant.forward(ths, oms, tau_s)
    plan = corrector.plan(t_switch=ts, theta=ths, omega=oms, accel=acc_s, D=D, W=W,
                          uniforms=uniforms, plant=plant, t_max=t_max)
    t_end = np.minimum(corrector.end_time(plan), t_max)
    t_end = np.where(timeout, ts, np.maximum(t_end, ts))

    # per trial: grid points k/rate < t_switch, the switch, grid points k/rate in (ts, t_end]
    # (moving: the reference evaluated; at rest: the corrector's constant tail)
    nb = count_before(ts, rate)
    # a switch exactly on a grid point (a timeout at t_max, or a crossing that lands on the
    # grid) is that grid point: the corrective grid starts after it, so no time repeats
    kc = nb + (nb / rate <= ts)
    # grid points up to the first one at or after t_end: a movement that ends between two
    # grid points is sampled once more, at rest, so its last sample shows the end state
    # (velocity and acceleration zero where the corrector rests by its end time); a trial
    # cut by the max_duration guard (or a ballistic timeout) ends at the last point <= t_end
    cut = timeout | (t_end >= t_max)
    ne = np.where(cut, np.floor(t_end * rate + 1e-9).astype(np.int64) + 1,
                  count_before(t_end, rate) + 1)
    nc = np.maximum(ne - kc, 0)
    nm, theta_rest, t_rest = _moving_counts(corrector, plan, kc, nc, n, rate)
    counts = nb + 1 + nc
    offsets = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    total = int(offsets[-1])
    zeros = np.zeros(n)

    t = np.empty(total)
    theta = np.empty(total)
    omega = np.empty(total)
    accel = np.empty(total)
    tau = np.empty(total)
    phase = np.empty(total, np.int8)
    trial_local = np.empty(total, np.int64)
    cols = (t, theta, omega, accel, tau, phase, trial_local)
    # the ballistic samples (grid k < nb, then the switch) straight into the output: theta,
    # omega and the DNAP torque; their acceleration from plant.forward on packed blocks
    o0 = offsets[:-1]
    nb1 = nb + 1
    _kernel(_k_runs_fill)(offsets, nb1, np.nan, theta)  # a sample never written would show
    theta[o0] = 0.0  # k = 0, at rest
    omega[o0] = 0.0
    tau[o0] = lam * alpha * psi[0]
    sw = o0 + nb
    theta[sw] = ths
    omega[sw] = oms
    tau[sw] = tau_s
    la = lam * alpha
    for src in sources:  # grid samples k >= 1
        src.write(o0, 1, nb, theta, omega, tau, la, psi, alpha)
    bcum = np.zeros(n + 1, np.int64)
    np.cumsum(nb1, out=bcum[1:])
    get, setr = _kernel(_k_runs_get), _kernel(_k_runs_put)
    buf = np.empty((3, min(int(bcum[-1]), BLOCK_FWD + int(nb1.max()) if n else 0)))
    i0 = 0
    while i0 < n:
        i1 = int(np.searchsorted(bcum, bcum[i0] + BLOCK_FWD, side="right")) - 1
        i1 = min(max(i1, i0 + 1), n)
        m_ = int(bcum[i1] - bcum[i0])
        th_, om_, tq_ = buf[0, :m_], buf[1, :m_], buf[2, :m_]
        get(i0, i1, offsets, nb1, theta, omega, tau, th_, om_, tq_)
        ab = np.ascontiguousarray(plant.forward(th_, om_, tq_), float).reshape(-1)
        if ab.size != m_:
            raise DnapgenError(f"plant {getattr(plant, 'name', '?')!r}: forward() must "
                               "return one value per sample")
        setr(i0, i1, offsets, nb1, ab, accel)
        i0 = i1

    if not getattr(corrector, "closed_form", True):  # a feedback law, integrated
        nm, theta_rest = nc, None
        rt, ro, ra, tq = _feedback_path(plant, corrector, plan, ts, ths, oms, nb, nc, rate)
        _kernel(_k_put_moving)(0, n, nb, nm, offsets, rt, ro, ra, tq, theta, omega, accel, tau)
        n_ref = 0  # nothing left for the reference loop below
    else:
        n_ref = n
    # the moving corrective samples: the reference in blocks of whole trials
    ccum = np.zeros(n + 1, np.int64)
    np.cumsum(nm, out=ccum[1:])
    put = _kernel(_k_put_moving)
    i0 = 0
    while i0 < n_ref:
        i1 = int(np.searchsorted(ccum, ccum[i0] + BLOCK_REF, side="right")) - 1
        i1 = min(max(i1, i0 + 1), n)
        c0, c1 = int(ccum[i0]), int(ccum[i1])
        if c1 > c0:
            rows = np.repeat(np.arange(i0, i1, dtype=np.int64), nm[i0:i1])
            within = np.arange(c1 - c0, dtype=np.int64)
            within -= ccum[rows] - c0
            tc = (kc[rows] + within) / rate
            rt, ro, ra = (np.ascontiguousarray(x, float).reshape(-1)
                          for x in corrector.reference(plan, rows, tc))
            tq = np.ascontiguousarray(plant.inverse(rt, ro, ra), float).reshape(-1)
            if not rt.size == ro.size == ra.size == tq.size == c1 - c0:
                raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: "
                                   f"reference() must return one value per sample")
            put(i0, i1, nb, nm, offsets, rt, ro, ra, tq, theta, omega, accel, tau)
        i0 = i1
    if theta_rest is not None:
        theta_rest = np.asarray(theta_rest, float)
        tau_rest = np.asarray(plant.inverse(theta_rest, zeros, zeros), float)
    else:
        theta_rest = tau_rest = zeros  # no samples at rest
    _kernel(_k_assemble)(nb, kc, nm, nc, offsets, ts, float(rate), theta_rest, tau_rest, *cols)

    theta_end = theta[offsets[1:] - 1]
    hit = np.abs(theta_end - D) <= W / 2
    status = np.where(timeout | (t_end >= t_max), 3,
                      np.where(stalled, 2, np.where(hit, 0, 1))).astype(np.int8)
    latency = _latency(corrector, plan, n)
    trials = dict(t_ballistic=ts, theta_ballistic=ths, omega_ballistic=oms,
                  latency=latency, mt=latency + t_end if latency.any() else t_end,
                  theta_end=theta_end, hit=hit, status=status, n_samples=counts,
                  t_rest=t_rest)
    samples = dict(trial_local=trial_local, t=t, theta=theta, omega=omega, accel=accel,
                   torque=tau, phase=phase)
    _check_finite(samples)
    return trials, samples


class _History:
    """The corrective-phase states of every trial on its step grid (step 0 at the switch
    ``ts``, step 1 at the first output grid point ``g``, then every ``h``), read back at any
    earlier time by cubic Hermite interpolation (theta from theta and omega, omega from omega
    and accel: fourth order, like the RK4 that wrote them). Before the switch the observed
    state is the switch state (the history is held)."""

    def __init__(self, steps, ts, g, h, th0, om0):
        n = ts.size
        self.TH = np.zeros((steps + 1, n))
        self.OM = np.zeros((steps + 1, n))
        self.AC = np.zeros((steps + 1, n))
        self.TH[0], self.OM[0] = th0, om0
        self.ts, self.g, self.h = ts, g, h
        self.cols = np.arange(n)

    def time(self, j):
        return self.ts if j == 0 else self.g + (j - 1) * self.h

    def at(self, tq, last):
        """(theta, omega) at times ``tq`` (shape (..., n)) from the complete nodes 0..last
        (a later time is read at node ``last``)."""
        ts, g, h = self.ts, self.g, self.h
        tq = np.maximum(tq, ts)
        first = tq < g
        x = np.where(first, 0.0, 1.0 + (tq - g) / h)
        upto = max(last, 0)
        j0 = np.minimum(np.floor(x).astype(np.int64), max(upto - 1, 0))
        t0 = np.where(j0 == 0, ts, g + (j0 - 1) * h)
        t1 = g + j0 * h
        dt = t1 - t0
        with np.errstate(invalid="ignore", divide="ignore"):
            u = np.where(dt > 0, (tq - t0) / dt, 0.0)
        j1 = np.minimum(j0 + 1, upto)
        u = np.where(j1 == j0, 0.0, np.clip(u, 0.0, 1.0))
        c = np.broadcast_to(self.cols, tq.shape)
        h00 = (1 + 2 * u) * (1 - u) ** 2
        h10 = u * (1 - u) ** 2
        h01 = u * u * (3 - 2 * u)
        h11 = u * u * (u - 1)
        th = (h00 * self.TH[j0, c] + h10 * dt * self.OM[j0, c] + h01 * self.TH[j1, c]
              + h11 * dt * self.OM[j1, c])
        om = (h00 * self.OM[j0, c] + h10 * dt * self.AC[j0, c] + h01 * self.OM[j1, c]
              + h11 * dt * self.AC[j1, c])
        return th, om


def _feedback_path(plant, corrector, plan, ts, ths, oms, nb, nc, rate):
    """The corrective phase of a feedback-law corrector (``closed_form = False``),
    integrated with the plant: classical RK4 in time, vectorised over trials, a first step
    from the switch to the first output grid point, then ``substeps(rate)`` steps per output
    sample. The torque is ``corrector.torque(plan, trial, t, theta_obs, omega_obs)``, the law
    of the state observed ``corrector.delay`` s earlier (0: the current state; otherwise at
    least one step), read from the integrated history (:class:`_History`). Returns the packed
    corrective samples (theta, omega, accel, torque), trial by trial, ``nc`` per trial."""
    n = ts.size
    m = substeps(rate)
    h = 1.0 / (rate * m)
    delay = float(getattr(corrector, "delay", 0.0))
    if not (math.isfinite(delay) and (delay == 0.0 or delay >= 1.0 / rate + h)):
        raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: delay must be 0 or "
                           f"at least {1.0 / rate + h:g} s (one sample and one step at "
                           f"{rate:g} Hz), got {delay}")
    nmax = int(nc.max()) if n else 0
    if nmax == 0:
        e = np.empty(0)
        return e, e, e, e
    g = nb / rate
    steps = 1 + (nmax - 1) * m
    hist = _History(steps, ts, g, h, ths, oms)
    rows = np.arange(n)
    law = corrector.torque

    def deriv(j, t, th, om):
        if delay == 0.0:
            tho, omo = th, om
        else:
            tho, omo = hist.at(t - delay, j - 1)
        tq = np.asarray(law(plan, rows, t, tho, omo), float)
        return om, np.asarray(plant.forward(th, om, tq), float)

    th, om = ths.copy(), oms.copy()
    for j in range(steps):
        t = hist.time(j)
        dt = (g - ts) if j == 0 else h
        k1t, k1o = deriv(j, t, th, om)
        hist.AC[j] = k1o
        k2t, k2o = deriv(j, t + dt / 2, th + dt / 2 * k1t, om + dt / 2 * k1o)
        k3t, k3o = deriv(j, t + dt / 2, th + dt / 2 * k2t, om + dt / 2 * k2o)
        k4t, k4o = deriv(j, t + dt, th + dt * k3t, om + dt * k3o)
        th = th + dt / 6 * (k1t + 2 * k2t + 2 * k3t + k4t)
        om = om + dt / 6 * (k1o + 2 * k2o + 2 * k3o + k4o)
        hist.TH[j + 1], hist.OM[j + 1] = th, om
    hist.AC[steps] = deriv(steps, hist.time(steps), th, om)[1]
    # output grid point q (q < nc) of every trial is step 1 + q m
    q = np.arange(nmax)
    step_of = 1 + q * m
    keep = (q[None, :] < nc[:, None])  # trial-major
    r_ = np.broadcast_to(rows[:, None], keep.shape)[keep]
    jj = np.broadcast_to(step_of[None, :], keep.shape)[keep]
    t_out = g[r_] + (jj - 1) * h
    th_out = hist.TH[jj, r_]
    om_out = hist.OM[jj, r_]
    if delay == 0.0:
        tho, omo = th_out, om_out
    else:
        a, b = hist.at(g[None, :] + (step_of[:, None] - 1) * h - delay, steps)
        tho, omo = a.T[keep], b.T[keep]
    tq_out = np.asarray(law(plan, r_, t_out, tho, omo), float)
    ac_out = np.asarray(plant.forward(th_out, om_out, tq_out), float)
    return th_out, om_out, ac_out, tq_out


def _latency(corrector, plan, n):
    """Rest before movement onset per trial (s): the corrector's optional ``latency(plan)``
    (0 without it). The samples start at onset (t = 0); the trial's MT counts the latency
    too (a GoFitts MT runs from the previous selection)."""
    fn = getattr(corrector, "latency", None)
    if fn is None:
        return np.zeros(n)
    lat = np.asarray(fn(plan), float)
    if lat.shape != (n,) or not np.all(np.isfinite(lat) & (lat >= 0)):
        raise DnapgenError(f"corrector {getattr(corrector, 'name', '?')!r}: latency(plan) must "
                           "return one finite value >= 0 (s) per trial")
    return lat


def _check_finite(samples):
    """One-line error when a state or torque overflowed (e.g. ``J = 1e308`` in a profile, or a
    lam model giving 1e308): a column's sum is finite exactly when all its values are (or a
    sum of finite values overflowed, which needs values near 1e300 anyway); one cheap
    reduction per column, the search for the first bad sample only on failure."""
    for name in ("theta", "omega", "accel", "torque"):
        col = samples[name]
        if math.isfinite(float(np.add.reduce(col))):
            continue
        bad = np.flatnonzero(~np.isfinite(col))
        where = (f"trial {int(samples['trial_local'][bad[0]])} of the batch, t = "
                 f"{float(samples['t'][bad[0]]):.4g} s" if bad.size else "values near 1e308")
        raise DnapgenError(f"the simulation produced non-finite {name} ({where}): the plant "
                           "parameters or the alpha/lam models of the profile overflow; check "
                           "their magnitudes (e.g. J, beta, lam_model)")

"""The engine's compiled loops (numba), and the RK4 step and sample-buffer growth that the
compiled and the numpy paths share.

The engine's own per-sample arithmetic (never a plugin's) runs in numba-compiled loops
(``k_*``), compiled on first use by :func:`kernel` and cached on disk (``cache=True``). They
perform exactly the operations, in the same order, of the numpy expressions of the same
method (no fastmath, so no reassociation or fused multiply-add), so their results are
bit-identical; the tests check them against the same functions run uncompiled
(NUMBA_DISABLE_JIT=1) and against an independent RK4 written in the tests.

:func:`rk4_step` is the one classical RK4 step of ``theta'' = acc(par, t, theta, omega)`` in
the engine: the compiled time-domain kernel (its steps and its refined crossing steps), the
numpy path of generic plants and the integrated feedback path all take it. It and
:func:`push_sample` live in this file, beside the kernels that call them, because numba's
on-disk cache keys a compiled kernel on the file that defines it: a helper edited in
another file would leave stale kernels in the cache. The zeta-grid kernel is the one other
RK4: it integrates another system (``e = zeta'^2`` and ``t`` against ``zeta``) with stage
sums ordered for its vectorised inner loop, so it keeps its own stages.
"""

from __future__ import annotations

import threading

import numpy as np

_JIT = {}
_REGISTERED = []
_HELPERS_LOCK = threading.Lock()


def kernel(fn):
    """``fn`` compiled by numba (first call compiles or loads the on-disk cache). numba is
    imported here, on first use, not with the engine (start-up time of the commands that
    never simulate)."""
    k = _JIT.get(fn.__name__)
    if k is None:
        import numba
        from numba.extending import register_jitable

        with _HELPERS_LOCK:  # once per process, also with tasks in threads (Dask)
            if not _REGISTERED:  # the helpers the kernels call, callable from compiled code;
                # inlined into each kernel's IR: called as separate functions, the step's
                # function argument and the returned buffers (reference counts on every
                # sample) halve the ballistic kernel's speed; same operations, same bits
                for helper in HELPERS:
                    register_jitable(inline="always")(helper)
                _REGISTERED.append(True)
        k = _JIT[fn.__name__] = numba.njit(cache=True, error_model="numpy", nogil=True)(fn)
    return k


def rk4_step(acc, par, t, th, om, h):
    """One classical RK4 step of length ``h`` (scalar or per trial) of ``theta' = omega``,
    ``omega' = acc(par, t, theta, omega)`` from (th, om) at t. Returns (theta, omega) after
    the step and the acceleration at its start. Element-wise: numpy arrays from the numpy
    paths, scalars in the compiled loops, the same operations in the same order."""
    hh = 0.5 * h
    k1v = om
    k1a = acc(par, t, th, om)
    k2v = om + hh * k1a
    k2a = acc(par, t + hh, th + hh * k1v, k2v)
    k3v = om + hh * k2a
    k3a = acc(par, t + hh, th + hh * k2v, k3v)
    k4v = om + h * k3a
    k4a = acc(par, t + h, th + h * k3v, k4v)
    h6 = h / 6.0
    th1 = th + h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    om1 = om + h6 * (k1a + 2.0 * k2a + 2.0 * k3a + k4a)
    return th1, om1, k1a


def accel_linear(par, t, th, om):
    """``q theta + c_omega omega + p`` with ``par = (q, c_omega, p)``: the normalized linear
    dynamics on one table segment (psi linear there)."""
    acc = par[0] * th + par[1] * om + par[2]
    return acc


def push_sample(sr, sk, sz, sv, ns, row, k, z, v):
    """Store the grid sample (row, k, zeta, zeta') at position ``ns`` of the buffers if they
    have room; returns ``ns + 1`` either way (a kernel that counted past its buffers grows
    them, see :func:`grown`, and takes that row again). The buffers are never replaced in
    the loops over samples: a buffer reassigned there, or returned on every call, costs
    reference counting on every sample (about twice the RK4 step itself)."""
    if ns < sr.size:
        sr[ns] = row
        sk[ns] = k
        sz[ns] = z
        sv[ns] = v
    return ns + 1


def grown(cap, ns):
    """Buffer size after a row needed ``ns`` samples of buffers of ``cap``: by half, or
    more."""
    return max(ns, cap + cap // 2 + 64)


HELPERS = (rk4_step, accel_linear, push_sample, grown)


def k_zeta(zs, ps, pm, g2, c2, c_th, e0, t0, t_max, dt_max, V, T, last):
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


def k_node_samples(go, Vt, Tt, last, zs, ps, c_om, c_th, g2, rate, scale, la, psi, dpsi,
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


def k_put_samples(rows, k, th, om, scale, scaled, base, stride, nbound, th_out, om_out,
                  tq_out, want_tq, la, psi, dpsi, alpha):
    """The time-domain grid samples (rows, k, theta, omega) with k < nbound[row] into
    ``*_out[base[row] + k * stride]``: normalized (``scaled``: theta = scale[row] zeta) or
    already in the plant's unit; with ``want_tq`` also the DNAP torque ``la[row] psi(zeta)``
    (:func:`dnapgen.dnap.lookup`, operation for operation)."""
    L = psi.size - 1
    for q in range(rows.size):
        r = rows[q]
        kq = k[q]
        if kq >= nbound[r]:
            continue
        if scaled:
            s = scale[r]
            z = th[q]
            thq = s * z
            omq = s * om[q]
        else:
            thq = th[q]
            omq = om[q]
            z = thq / alpha[r] if want_tq else 0.0
        p = base[r] + kq * stride
        th_out[p] = thq
        om_out[p] = omq
        if want_tq:
            zc = min(max(z, 0.0), 1.0) if z == z else z
            xl = zc * L
            kk = min(np.int64(xl), L - 1) if xl == xl else 0
            tq_out[p] = la[r] * (psi[kk] + (xl - kk) * dpsi[kk])


def k_assemble(nb, kc, nm, nc, offsets, ts, rate, th_rest, tq_rest, t, theta, omega, accel,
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


def k_runs_get(i0, i1, offsets, cnt, a, b, c, ra, rb, rc):
    """The runs ``[offsets[i], offsets[i] + cnt[i])`` of a, b, c for trials i0..i1-1, packed."""
    q = 0
    for i in range(i0, i1):
        p = offsets[i]
        for j in range(cnt[i]):
            ra[q] = a[p + j]
            rb[q] = b[p + j]
            rc[q] = c[p + j]
            q += 1


def k_runs_fill(offsets, cnt, value, a):
    """``value`` into the runs ``[offsets[i], offsets[i] + cnt[i])`` of a, every trial."""
    for i in range(cnt.size):
        p = offsets[i]
        for j in range(cnt[i]):
            a[p + j] = value


def k_runs_put(i0, i1, offsets, cnt, r, a):
    """Packed runs back: the inverse of :func:`k_runs_get` for one array."""
    q = 0
    for i in range(i0, i1):
        p = offsets[i]
        for j in range(cnt[i]):
            a[p + j] = r[q]
            q += 1


def k_moving_times(i0, i1, nm, kc, rate, rows, tc):
    """Plan row and time ``(kc[i] + j) / rate`` of the moving corrective samples
    j < nm[i] of trials i0..i1-1, consecutive (what the corrector's reference is asked)."""
    q = 0
    for i in range(i0, i1):
        for j in range(nm[i]):
            rows[q] = i
            tc[q] = (kc[i] + j) / rate
            q += 1


def k_put_moving(i0, i1, nb, nm, offsets, th, om, ac, tq, theta, omega, accel, tau):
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


def k_tlin(g, c_th, c_om, psi, dpsi, th0, om0, t0, kseg0, one, za, rate, m, t_max,
           t_end, th_end, om_end, stalled, timeout, cap):
    """:func:`timedomain.segments` (``one``: :func:`timedomain.tdomain` on the first table
    segment, target ``za``) of the normalized linear dynamics ``z'' = q z + c_om z' + p`` (q, p of the
    segment), row by row: the same operations as the numpy functions, in the same order.
    Returns the grid samples (rows, k, zeta, zeta')."""
    L = psi.size - 1
    h = 1.0 / (rate * m)
    big = np.finfo(np.float64).max
    n = g.size
    cap = max(cap, 64)  # the caller's estimate of the number of samples (grown when short)
    sr = np.empty(cap, np.int64)
    sk = np.empty(cap, np.int64)
    sz = np.empty(cap)
    sv = np.empty(cap)
    ns = 0
    i = 0
    while i < n:
        ns0 = ns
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
            # ---- timedomain._tdomain_ for this row, from (th, om) at t to theta = target
            st = False
            to = False
            k = np.int64(np.floor(t / h)) + 1
            hs = k * h - t
            k0 = k - 1
            if t > 0 and k0 % m == 0 and (k0 // m) / rate >= t:
                ns = push_sample(sr, sk, sz, sv, ns, i, k0 // m, th, om)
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
                    th1, om1, _ = rk4_step(accel_linear, (q, c_om, p), 0.0, th, om, hs)
                    crossed = th1 >= target
                    stall = (not crossed) and om1 <= 0.0
                    if crossed or stall:
                        # timedomain.refine: Newton on the step length, then the step re-taken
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
                            ths, oms, _ = rk4_step(accel_linear, (q, c_om, p), 0.0, th, om, s)
                            if it == 6:
                                break
                            accs = accel_linear((q, c_om, p), 0.0, ths, oms)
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
                            s1 = s - step
                            s1 = s1 if s1 > 0.0 else 0.0
                            s1 = s1 if s1 < hd else hd
                            if s1 == s:  # a fixed point: every later iteration repeats
                                break  # this one, so (ths, oms) is already the final step
                            s = s1
                        if crossed:
                            ths = target
                        else:
                            oms = 0.0
                        te = tprev + s
                        ze = ths
                        ve = oms
                        st = not crossed
                        if km == 0 and kq / rate < te and k * h <= t_max:
                            ns = push_sample(sr, sk, sz, sv, ns, i, kq, ths, oms)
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
                        ns = push_sample(sr, sk, sz, sv, ns, i, kq, th, om)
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
        if ns > cap:  # this row's samples did not all fit: larger buffers, the row again
            cap = grown(cap, ns)
            sr = np.concatenate((sr[:ns0], np.empty(cap - ns0, np.int64)))
            sk = np.concatenate((sk[:ns0], np.empty(cap - ns0, np.int64)))
            sz = np.concatenate((sz[:ns0], np.empty(cap - ns0)))
            sv = np.concatenate((sv[:ns0], np.empty(cap - ns0)))
            ns = ns0
            continue
        i += 1
    return sr[:ns], sk[:ns], sz[:ns], sv[:ns]

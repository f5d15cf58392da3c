"""The compiled loops of :class:`baxter_sim.ik.BoneIK` (numba, cached on disk per CPU): the arm kinematics, the
damped least-squares step and solve, and the same with the self-collision term of :mod:`baxter_sim.spheres`
(:func:`_solve_clear`, per frame; :func:`_path_terms`, for the whole-clip smoothing). See :mod:`baxter_sim.ik`
for the equations; units m, rad.
"""

from __future__ import annotations

import numba
import numpy as np

from .sphere_kernels import _pair_gradients


@numba.njit(cache=True, nogil=True)
def _arm_kinematics(qa, MR, Mp, cur, J):
    """Bone vectors and their Jacobians of both arms at arm joint angles ``qa`` (2, 7) rad.

    ``MR`` (2, 6, 3, 3), ``Mp`` (2, 6, 3): Pinocchio's ``jointPlacements`` of s0, s1, e0, e1,
    w0, w1 (each in its parent joint's frame; s0's parent is the world), every joint a
    revolute about its own z axis (checked in :class:`BoneIK`), so that joint k's world
    placement is its parent's times ``M_k`` times Rz(q_k), as Pinocchio computes it. Writes
    ``cur`` (2, 6) = [e1 - s1, w1 - e1] (origins, m) and ``J`` (2, 6, 7): a point p moves
    with z_k x (p - o_k) on each joint k before it in the chain (origin o_k, world axis z_k);
    w2 (column 6) moves none of the three points.
    """
    R = np.empty((3, 3))
    Rm = np.empty((3, 3))
    o = np.empty((6, 3))
    z = np.empty((6, 3))
    Jp = np.empty((3, 3, 7))
    for a in range(2):
        for i in range(3):
            for j in range(3):
                R[i, j] = 1.0 if i == j else 0.0
        px, py, pz = 0.0, 0.0, 0.0
        for k in range(6):
            M, t = MR[a, k], Mp[a, k]
            npx = px + R[0, 0] * t[0] + R[0, 1] * t[1] + R[0, 2] * t[2]
            npy = py + R[1, 0] * t[0] + R[1, 1] * t[1] + R[1, 2] * t[2]
            npz = pz + R[2, 0] * t[0] + R[2, 1] * t[1] + R[2, 2] * t[2]
            px, py, pz = npx, npy, npz
            for i in range(3):
                for j in range(3):
                    Rm[i, j] = R[i, 0] * M[0, j] + R[i, 1] * M[1, j] + R[i, 2] * M[2, j]
            c, s = np.cos(qa[a, k]), np.sin(qa[a, k])
            for i in range(3):  # R = Rm Rz(q): columns x, y turn about z, which stays
                R[i, 0] = c * Rm[i, 0] + s * Rm[i, 1]
                R[i, 1] = -s * Rm[i, 0] + c * Rm[i, 1]
                R[i, 2] = Rm[i, 2]
                z[k, i] = Rm[i, 2]
            o[k, 0], o[k, 1], o[k, 2] = px, py, pz
        for i in range(3):  # the points s1, e1, w1: origins of chain joints 1, 3, 5
            c = 2 * i + 1
            for k in range(7):
                if k <= c:
                    dx, dy, dz = o[c, 0] - o[k, 0], o[c, 1] - o[k, 1], o[c, 2] - o[k, 2]
                    Jp[i, 0, k] = z[k, 1] * dz - z[k, 2] * dy
                    Jp[i, 1, k] = z[k, 2] * dx - z[k, 0] * dz
                    Jp[i, 2, k] = z[k, 0] * dy - z[k, 1] * dx
                else:
                    Jp[i, 0, k] = 0.0
                    Jp[i, 1, k] = 0.0
                    Jp[i, 2, k] = 0.0
        for x in range(3):
            cur[a, x] = o[3, x] - o[1, x]
            cur[a, 3 + x] = o[5, x] - o[3, x]
            for k in range(7):
                J[a, x, k] = Jp[1, x, k] - Jp[0, x, k]
                J[a, 3 + x, k] = Jp[2, x, k] - Jp[1, x, k]


@numba.njit(cache=True, nogil=True)
def _bone_vectors(X, MR, Mp, out):
    """``out`` (T, 2, 6) = the bone vectors of :func:`_arm_kinematics` at each frame of ``X`` (T, 14) rad."""
    qa = np.empty((2, 7))
    J = np.empty((2, 6, 7))
    for k in range(len(X)):
        for i in range(14):
            qa[i // 7, i % 7] = X[k, i]
        _arm_kinematics(qa, MR, Mp, out[k], J)


@numba.njit(cache=True, nogil=True)
def _solve_spd7(A, b, x):
    """x = A^-1 b for a symmetric positive definite 7x7 A (Cholesky; A is overwritten by L)."""
    for i in range(7):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = np.sqrt(s) if i == j else s / A[j, j]
    for i in range(7):  # L y = b
        s = b[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(6, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, 7):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]


@numba.njit(cache=True, nogil=True)
def _dls_step(cur, J, targets, qa, pull, w, lam, lower, upper, max_step, freeze):
    """One damped least-squares step of both arms (see the module docstring) from the bones
    ``cur`` and Jacobians ``J`` at ``qa`` (2, 7), in place on ``qa``; returns the largest joint
    change (rad)."""
    dq = np.empty((2, 7))
    JtJ = np.empty((7, 7))
    A = np.empty((7, 7))
    g = np.empty(7)
    gf = np.empty(7)
    free = np.empty(7)
    d = np.empty(7)
    for a in range(2):
        for i in range(7):
            s = pull[a, i] - w * qa[a, i]
            for x in range(6):
                s += J[a, x, i] * (targets[a, x] - cur[a, x])
            g[i] = s
            for j in range(i + 1):
                s = 0.0
                for x in range(6):
                    s += J[a, x, i] * J[a, x, j]
                JtJ[i, j] = s
                JtJ[j, i] = s
        for i in range(7):
            for j in range(7):
                A[i, j] = JtJ[i, j]
            A[i, i] += lam
        _solve_spd7(A, g, d)
        # Active set: a joint at a limit that the step pushes further out is frozen
        # (its row and column cleared, a large diagonal) and the step re-solved without
        # it, so the other joints compensate.
        nb = 0
        for i in range(7):
            if (qa[a, i] <= lower[a, i] + 1e-9 and d[i] < 0) or (qa[a, i] >= upper[a, i] - 1e-9 and d[i] > 0):
                free[i] = 0.0
                nb += 1
            else:
                free[i] = 1.0
        if nb:
            for i in range(7):
                for j in range(7):
                    A[i, j] = JtJ[i, j] * free[i] * free[j]
                A[i, i] += lam + freeze * (1.0 - free[i])
                gf[i] = g[i] * free[i]
            _solve_spd7(A, gf, d)
        for i in range(7):
            dq[a, i] = d[i]
    big = np.abs(dq).max()
    if big > max_step:  # trust region: keeps the Gauss-Newton step in its valid range
        dq *= max_step / big
    step = 0.0
    for a in range(2):
        for k in range(7):
            v = min(max(qa[a, k] + dq[a, k], lower[a, k]), upper[a, k])
            step = max(step, abs(v - qa[a, k]))
            qa[a, k] = v
    return step


@numba.njit(cache=True, nogil=True)
def _solve(qa, MR, Mp, targets, pull, w, lam, lower, upper, max_step, freeze, step_tol, iters):
    """Up to ``iters`` steps of :func:`_dls_step` on ``qa`` (2, 7), in place, until the largest
    joint step is below ``step_tol``; returns the number of iterations."""
    cur = np.empty((2, 6))
    J = np.empty((2, 6, 7))
    n = 0
    for n in range(1, iters + 1):
        _arm_kinematics(qa, MR, Mp, cur, J)
        if _dls_step(cur, J, targets, qa, pull, w, lam, lower, upper, max_step, freeze) < step_tol:
            break
    return n


@numba.njit(cache=True, nogil=True)
def _solve_spd(A, b, x, n):
    """x = A^-1 b for a symmetric positive definite n x n A (Cholesky; A is overwritten by L)."""
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = np.sqrt(s) if i == j else s / A[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]


#: m: no point of an arm is farther than this from any joint before it (s0 to the finger tips ~1.2 m), so
#: a joint step dq moves every point by at most LEVER * sum |dq| (the collision term's skip bound)
LEVER = 1.5


@numba.njit(cache=True, nogil=True)
def _solve_clear(qa, MR, Mp, targets, pull, w, lam, lower, upper, max_step, freeze, step_tol, iters,
                 sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, fvals, pairs, kind, offset, groups, bounds,
                 links, supers, gsuper, reach, weight, out_k, out_d, out_g, least):
    """:func:`_solve` with the collision term: sphere pairs (:func:`baxter_sim.sphere_kernels._pair_gradients`)
    closer than ``reach`` (m) add ``weight`` (reach - d)^2 to the cost, both arms then solved as one
    14 x 14 system (arm-arm pairs couple them). The pairs are not evaluated again while the joint steps
    since the last evaluation cannot have closed the gap to ``reach`` (bound :data:`LEVER`)."""
    cur = np.empty((2, 6))
    J = np.empty((2, 6, 7))
    A = np.empty((14, 14))
    b = np.empty(14)
    d = np.empty(14)
    free = np.empty(14)
    n = 0
    budget = -1.0  # m a point may still move before the pairs must be evaluated again
    for n in range(1, iters + 1):
        _arm_kinematics(qa, MR, Mp, cur, J)
        m = 0
        if budget <= 0.0:
            m = _pair_gradients(qa, MR, Mp, sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, fvals, pairs,
                                kind, offset, groups, bounds, links, supers, gsuper, reach, out_k, out_d, out_g, least)
            budget = least[0] - reach
            if m:
                budget = 0.0  # near: evaluate every iteration
        if m == 0:
            step = _dls_step(cur, J, targets, qa, pull, w, lam, lower, upper, max_step, freeze)
            if budget > 0.0:
                budget -= LEVER * step * 14  # sum |dq| <= 14 max |dq|
            if step < step_tol:
                break
            continue
        for i in range(14):
            for j in range(14):
                A[i, j] = 0.0
            a, ii = i // 7, i % 7
            s = pull[a, ii] - w * qa[a, ii]
            for x in range(6):
                s += J[a, x, ii] * (targets[a, x] - cur[a, x])
            b[i] = s
        for a in range(2):
            for i in range(7):
                for j in range(i + 1):
                    s = 0.0
                    for x in range(6):
                        s += J[a, x, i] * J[a, x, j]
                    A[7 * a + i, 7 * a + j] = s
                    A[7 * a + j, 7 * a + i] = s
        for p in range(m):
            h = reach - out_d[p]
            if h <= 0.0:
                continue
            for i in range(14):
                gi = out_g[p, i]
                if gi == 0.0:
                    continue
                b[i] += weight * h * gi
                for j in range(14):
                    A[i, j] += weight * gi * out_g[p, j]
        for i in range(14):
            A[i, i] += lam
        for i in range(14):
            free[i] = 1.0
        Af = A.copy()
        _solve_spd(Af, b, d, 14)
        nb = 0
        for i in range(14):
            a, ii = i // 7, i % 7
            if (qa[a, ii] <= lower[a, ii] + 1e-9 and d[i] < 0) or (qa[a, ii] >= upper[a, ii] - 1e-9 and d[i] > 0):
                free[i] = 0.0
                nb += 1
        if nb:
            for i in range(14):
                for j in range(14):
                    Af[i, j] = A[i, j] * free[i] * free[j] if i != j else A[i, j]
                if free[i] == 0.0:
                    Af[i, i] = lam + freeze
                b[i] *= free[i]
            _solve_spd(Af, b, d, 14)
        big = np.abs(d).max()
        if big > max_step:
            d *= max_step / big
        step = 0.0
        for i in range(14):
            a, ii = i // 7, i % 7
            v = min(max(qa[a, ii] + d[i], lower[a, ii]), upper[a, ii])
            step = max(step, abs(v - qa[a, ii]))
            qa[a, ii] = v
        if step < step_tol:
            break
    return n


@numba.njit(cache=True, nogil=True)
def _path_terms(X, MR, Mp, sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, fvals, pairs, kind, offset, groups,
                bounds, links, supers, gsuper, reach, weight, out_k, out_d, out_g, least, Mc, gc):
    """The collision term of :meth:`BoneIK.smooth_path`, linearised at the frames ``X`` (T, 14) rad, added to
    ``Mc`` (T, 2, 7, 7) and ``gc`` (T, 2, 7): per pair closer than ``reach`` (m), ``weight`` (reach - d -
    g.(x - x_k))^2, each arm's part with the other arm held (the smoothing solves the arms apart); returns the
    number of such pairs."""
    total = 0
    qa = np.empty((2, 7))
    for k in range(len(X)):
        for i in range(14):
            qa[i // 7, i % 7] = X[k, i]
        m = _pair_gradients(qa, MR, Mp, sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, fvals, pairs, kind,
                            offset, groups, bounds, links, supers, gsuper, reach, out_k, out_d, out_g, least)
        total += m
        for p in range(m):
            for a in range(2):
                c0 = reach - out_d[p]
                for i in range(7):
                    c0 += out_g[p, 7 * a + i] * X[k, 7 * a + i]
                for i in range(7):
                    gi = out_g[p, 7 * a + i]
                    if gi == 0.0:
                        continue
                    gc[k, a, i] += weight * gi * c0
                    for j in range(7):
                        Mc[k, a, i, j] += weight * gi * out_g[p, 7 * a + j]
    return total


@numba.njit(cache=True, nogil=True)
def _solve_clip(bones, lengths, posture, wp, ws, damping, MR, Mp, lower, upper, max_step, freeze, step_tol,
                iters, first_iters, sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, fvals, pairs, kind,
                offset, groups, bounds, links, supers, gsuper, reach, weight, out_k, out_d, out_g, least, Q):
    """:meth:`BoneIK.solve` of every frame of ``bones`` (T, 2, 2, 3) into ``Q`` (T, 14), as the per-frame calls
    make it: frame 0 from ``posture`` (2, 7) with ``first_iters`` and no smoothness term, each later frame
    warm-started from the one before (``iters``, smoothness weight ``ws``); the same arithmetic in the same
    order, in one call (a call of :func:`_solve_clear` from Python took ~25 us of its ~100 us in argument
    passing and set-up)."""
    targets = np.empty((2, 6))
    pull = np.empty((2, 7))
    qa = np.empty((2, 7))
    for k in range(len(bones)):
        if k == 0:
            for a in range(2):
                for i in range(7):
                    qa[a, i] = posture[a, i]
            n_it, s = first_iters, 0.0
        else:
            for a in range(2):
                for i in range(7):
                    qa[a, i] = min(max(Q[k - 1, 7 * a + i], lower[a, i]), upper[a, i])
            n_it, s = iters, ws
        for a in range(2):
            for x in range(3):
                targets[a, x] = lengths[0] * bones[k, a, 0, x]
                targets[a, 3 + x] = lengths[1] * bones[k, a, 1, x]
        lam = damping**2 + wp + s
        for a in range(2):
            for i in range(7):
                pull[a, i] = wp * posture[a, i] + s * qa[a, i]
        _solve_clear(qa, MR, Mp, targets, pull, wp + s, lam, lower, upper, max_step, freeze, step_tol, n_it,
                     sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, fvals, pairs, kind, offset, groups,
                     bounds, links, supers, gsuper, reach, weight, out_k, out_d, out_g, least)
        for a in range(2):
            for i in range(7):
                Q[k, 7 * a + i] = qa[a, i]

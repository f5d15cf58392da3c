"""The compiled loops of :class:`~baxter_sim.spheres.SphereModel` (numba, cached on disk per CPU): the arms' joint
frames, the signed distance fields' values, and the sphere pairs' distances and gradients for the collision term
of the IK and the smoothing (:mod:`baxter_sim.ik_kernels`). Units m, rad.
"""

from __future__ import annotations

import numba
import numpy as np

from .spherefit import FIELD_ERROR


@numba.njit(cache=True, nogil=True)
def _arm_frames(qa, MR, Mp, o, z, R):
    """World origins ``o`` (2, 7, 3), axes ``z`` (2, 7, 3) and rotations ``R`` (2, 7, 3, 3) of the 7
    joints of both arms at ``qa`` (2, 7) rad, from Pinocchio's joint placements ``MR`` (2, 7, 3, 3),
    ``Mp`` (2, 7, 3) (a serial chain of revolute-z joints from the world, as in
    :func:`baxter_sim.ik_kernels._arm_kinematics`)."""
    Rp = np.empty((3, 3))
    Rm = np.empty((3, 3))
    for a in range(2):
        for i in range(3):
            for j in range(3):
                Rp[i, j] = 1.0 if i == j else 0.0
        px, py, pz = 0.0, 0.0, 0.0
        for k in range(7):
            M, t = MR[a, k], Mp[a, k]
            px, py, pz = (px + Rp[0, 0] * t[0] + Rp[0, 1] * t[1] + Rp[0, 2] * t[2],
                          py + Rp[1, 0] * t[0] + Rp[1, 1] * t[1] + Rp[1, 2] * t[2],
                          pz + Rp[2, 0] * t[0] + Rp[2, 1] * t[1] + Rp[2, 2] * t[2])
            for i in range(3):
                for j in range(3):
                    Rm[i, j] = Rp[i, 0] * M[0, j] + Rp[i, 1] * M[1, j] + Rp[i, 2] * M[2, j]
            c, s = np.cos(qa[a, k]), np.sin(qa[a, k])
            for i in range(3):
                Rp[i, 0] = c * Rm[i, 0] + s * Rm[i, 1]
                Rp[i, 1] = -s * Rm[i, 0] + c * Rm[i, 1]
                Rp[i, 2] = Rm[i, 2]
                z[a, k, i] = Rm[i, 2]
                for j in range(3):
                    R[a, k, i, j] = Rp[i, j]
            o[a, k, 0], o[a, k, 1], o[a, k, 2] = px, py, pz


@numba.njit(cache=True, nogil=True, inline="always")
def _place(rows, i, o, R, out):
    """World centre ``out[i]`` of sphere ``rows[i]`` (arm, joint, centre in that joint's frame, ...) from the joints'
    world origins ``o`` and rotations ``R`` (:func:`_arm_frames`)."""
    a, k = int(rows[i, 0]), int(rows[i, 1])
    for x in range(3):
        out[i, x] = o[a, k, x] + R[a, k, x, 0] * rows[i, 2] + R[a, k, x, 1] * rows[i, 3] + R[a, k, x, 2] * rows[i, 4]


@numba.njit(cache=True, nogil=True, inline="always")
def _field_value(c, ci, fRs, fts, origins, hs, shapes, vals, offs, f, grad):
    """Trilinear value of distance field ``f`` (values ``vals[offs[f]:]``) at world point ``c[ci]``;
    writes its world gradient ``grad`` (3,). The field's frame: world point = fR x + ft. Outside the
    grid: the nearest cell's value (``FIELD_PAD``, the grid reaching that far beyond the mesh) plus the
    largest distance beyond the grid along an axis, which is at most the distance to the mesh."""
    h = hs[f]
    p0, p1, p2 = c[ci, 0] - fts[f, 0], c[ci, 1] - fts[f, 1], c[ci, 2] - fts[f, 2]
    out = 0.0
    axis, sign = -1, 0.0  # the axis (and side) of the largest distance beyond the grid
    clamped = np.zeros(3)
    u0 = u1 = u2 = 0.0
    for i in range(3):
        u = (fRs[f, 0, i] * p0 + fRs[f, 1, i] * p1 + fRs[f, 2, i] * p2 - origins[f, i]) / h
        top = shapes[f, i] - 1.0
        if u < 0.0 or u > top:
            beyond = -u * h if u < 0.0 else (u - top) * h
            clamped[i] = 1.0
            if beyond > out:
                out, axis, sign = beyond, i, (-1.0 if u < 0.0 else 1.0)
            u = 0.0 if u < 0.0 else top
        if i == 0:
            u0 = u
        elif i == 1:
            u1 = u
        else:
            u2 = u
    i0, i1, i2 = min(int(u0), shapes[f, 0] - 2), min(int(u1), shapes[f, 1] - 2), min(int(u2), shapes[f, 2] - 2)
    f0, f1, f2 = u0 - i0, u1 - i1, u2 - i2
    nz = shapes[f, 2]
    nyz = shapes[f, 1] * nz
    b = offs[f] + i0 * nyz + i1 * nz + i2
    # float64 arithmetic on the float32 values (float32 with float32 would round in float32)
    c000, c001, c010, c011 = float(vals[b]), float(vals[b + 1]), float(vals[b + nz]), float(vals[b + nz + 1])
    c100, c101 = float(vals[b + nyz]), float(vals[b + nyz + 1])
    c110, c111 = float(vals[b + nyz + nz]), float(vals[b + nyz + nz + 1])
    c00, c01 = c000 + f2 * (c001 - c000), c010 + f2 * (c011 - c010)
    c10, c11 = c100 + f2 * (c101 - c100), c110 + f2 * (c111 - c110)
    c0, c1 = c00 + f1 * (c01 - c00), c10 + f1 * (c11 - c10)
    v = c0 + f0 * (c1 - c0)
    g0 = (c1 - c0) / h
    g1 = ((1 - f0) * (c01 - c00) + f0 * (c11 - c10)) / h
    d0 = (c001 - c000) + f1 * ((c011 - c010) - (c001 - c000))
    d1 = (c101 - c100) + f1 * ((c111 - c110) - (c101 - c100))
    g2 = (d0 + f0 * (d1 - d0)) / h
    if axis >= 0:  # outside: the value grows with the largest distance beyond the grid only
        g0, g1, g2 = g0 * (1.0 - clamped[0]), g1 * (1.0 - clamped[1]), g2 * (1.0 - clamped[2])
        if axis == 0:
            g0 = sign
        elif axis == 1:
            g1 = sign
        else:
            g2 = sign
    for i in range(3):
        grad[i] = fRs[f, i, 0] * g0 + fRs[f, i, 1] * g1 + fRs[f, i, 2] * g2
    return v + out


@numba.njit(cache=True, nogil=True, inline="always")
def _field_floor(c, ci, fRs, fts, origins, hs, shapes, vals, offs, f):
    """A cheap floor (m) under :func:`_field_value` at world point ``c[ci]``: the nearest grid point's value less
    the grid cell's diagonal (the interpolation lies between its corners' values, which are within a diagonal of
    the nearest and, away from the surface, of one sign); outside the grid, as :func:`_field_value` has it, less
    the same. For skipping far pairs only, where it is above 0 (then the cell's corners are all outside the mesh,
    and the field there is the distance to the surface samples, which is 1-Lipschitz)."""
    h = hs[f]
    p0, p1, p2 = c[ci, 0] - fts[f, 0], c[ci, 1] - fts[f, 1], c[ci, 2] - fts[f, 2]
    beyond = 0.0
    idx = offs[f]
    stride = shapes[f, 1] * shapes[f, 2]
    for i in range(3):
        u = (fRs[f, 0, i] * p0 + fRs[f, 1, i] * p1 + fRs[f, 2, i] * p2 - origins[f, i]) / h
        top = shapes[f, i] - 1.0
        if u < 0.0:
            beyond = max(beyond, -u * h)
            u = 0.0
        elif u > top:
            beyond = max(beyond, (u - top) * h)
            u = top
        idx += int(u + 0.5) * stride
        stride = shapes[f, 2] if i == 0 else 1
    return float(vals[idx]) + beyond - 1.7320508075688772 * h


@numba.njit(cache=True, nogil=True)
def _pair_gradients(qa, MR, Mp, sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, fvals,
                    pairs, kind, offset, groups, bounds, links, supers, gsuper, limit, out_k, out_d, out_g, lower):
    """Distances (m) and gradients (m/rad, w.r.t. the 14 arm joints) of the sphere pairs at ``qa``
    (2, 7) rad whose distance is below ``limit``: their count n; ``out_k[:n]`` the pair indices,
    ``out_d[:n]`` the distances, ``out_g[:n]`` (n, 14) the gradients.

    Arm spheres: arm ``sa``, joint ``sj`` (0..6), centre ``sc`` (in that joint's frame), radius
    ``sr``; body spheres: world centre ``bc``, radius ``br``; fields: rotation ``fR``, translation
    ``ft``, grid origin ``forg``, spacing ``fh``, shape ``fshape``, values ``fvals[foff[f]:]``.
    Pair p = (``pairs[p, 0]`` an arm sphere, ``pairs[p, 1]``) of ``kind[p]``: 0 another arm's sphere,
    1 a body sphere, 2 a field; its distance less ``offset[p]``. Broad phase: the pairs of object
    pair g are ``groups[g, 0]:groups[g, 1]``; where ``groups[g, 2]`` >= 0 it is skipped when the
    bounding spheres of the arm spheres ``bounds[g, 0]``, ``bounds[g, 1]`` (sphere index ranges of the
    two objects, the second a body sphere range for kind 1) are ``limit`` apart; before that, the groups of
    ``supers[gsuper[g]]`` (the links' bounding spheres: see :func:`baxter_sim.certify._uncertain_pairs`) are skipped together when
    their links are. ``lower[0]``: a lower bound (m) on every pair's distance."""
    o = np.empty((2, 7, 3))
    z = np.empty((2, 7, 3))
    R = np.empty((2, 7, 3, 3))
    _arm_frames(qa, MR, Mp, o, z, R)
    ns = len(sr)
    c = np.empty((ns, 3))
    for i in range(ns):
        a, k = sa[i], sj[i]
        for x in range(3):
            c[i, x] = o[a, k, x] + R[a, k, x, 0] * sc[i, 0] + R[a, k, x, 1] * sc[i, 1] + R[a, k, x, 2] * sc[i, 2]
    n = 0
    nv = np.empty(3)
    least = np.inf
    # the arm objects' bounding spheres (bounds: arm, joint, centre in its frame, radius)
    bw = np.empty((len(bounds), 3))
    for i in range(len(bounds)):
        _place(bounds, i, o, R, bw)
    lw = np.empty((len(links), 3))
    for i in range(len(links)):
        _place(links, i, o, R, lw)
    sgap = np.full(len(supers), np.nan)  # the link-level gaps, computed when first needed
    for g in range(len(groups)):
        u = gsuper[g]
        if np.isnan(sgap[u]):
            smode, LA, LB = supers[u, 2], supers[u, 3], supers[u, 4]
            if smode == 2:
                floor = _field_floor(lw, LA, fR, ft, forg, fh, fshape, fvals, foff, LB)
                sgap[u] = floor - links[LA, 5] - FIELD_ERROR if floor > 0.0 else -np.inf
            else:
                if smode == 0:
                    dx, dy, dz, rb = lw[LA, 0] - lw[LB, 0], lw[LA, 1] - lw[LB, 1], lw[LA, 2] - lw[LB, 2], links[LB, 5]
                else:
                    dx, dy, dz, rb = lw[LA, 0] - bc[LB, 0], lw[LA, 1] - bc[LB, 1], lw[LA, 2] - bc[LB, 2], br[LB]
                sgap[u] = np.sqrt(dx * dx + dy * dy + dz * dz) - links[LA, 5] - rb
        if sgap[u] >= limit:
            least = min(least, sgap[u])
            continue
        mode, A, B = groups[g, 2], groups[g, 3], groups[g, 4]
        if mode == 2:
            gap = _field_floor(bw, A, fR, ft, forg, fh, fshape, fvals, foff, B)
            gap = gap - bounds[A, 5] - FIELD_ERROR if gap > 0.0 else -np.inf
            if gap < limit:
                gap = _field_value(bw, A, fR, ft, forg, fh, fshape, fvals, foff, B, nv) - bounds[A, 5] - FIELD_ERROR
        else:
            if mode == 0:
                dx, dy, dz, rb = bw[A, 0] - bw[B, 0], bw[A, 1] - bw[B, 1], bw[A, 2] - bw[B, 2], bounds[B, 5]
            else:
                dx, dy, dz, rb = bw[A, 0] - bc[B, 0], bw[A, 1] - bc[B, 1], bw[A, 2] - bc[B, 2], br[B]
            gap = np.sqrt(dx * dx + dy * dy + dz * dz) - bounds[A, 5] - rb
        if gap >= limit:
            least = min(least, gap)
            continue
        for p in range(groups[g, 0], groups[g, 1]):
            i, j = pairs[p, 0], pairs[p, 1]
            if kind[p] == 2:
                floor = _field_floor(c, i, fR, ft, forg, fh, fshape, fvals, foff, j)
                if floor > 0.0 and floor - sr[i] - offset[p] >= limit:  # far: the floor is below the value
                    least = min(least, floor - sr[i] - offset[p])
                    continue
                d = _field_value(c, i, fR, ft, forg, fh, fshape, fvals, foff, j, nv) - sr[i] - offset[p]
            else:
                if kind[p] == 0:
                    dx, dy, dz, rj = c[i, 0] - c[j, 0], c[i, 1] - c[j, 1], c[i, 2] - c[j, 2], sr[j]
                else:
                    dx, dy, dz, rj = c[i, 0] - bc[j, 0], c[i, 1] - bc[j, 1], c[i, 2] - bc[j, 2], br[j]
                dist = np.sqrt(dx * dx + dy * dy + dz * dz)
                d = dist - sr[i] - rj - offset[p]
                if d < limit:
                    if dist > 1e-12:
                        nv[0], nv[1], nv[2] = dx / dist, dy / dist, dz / dist
                    else:
                        nv[0], nv[1], nv[2] = 0.0, 0.0, 0.0
            least = min(least, d)
            if d >= limit:
                continue
            out_k[n] = p
            out_d[n] = d
            for q in range(14):
                out_g[n, q] = 0.0
            # sphere s (arm a, joint k) moves with z_m x (c - o_m), m <= k: d(dist)/dq_m = n . (z_m x (c - o_m))
            for side in range(2 if kind[p] == 0 else 1):
                s = i if side == 0 else j
                sgn = 1.0 if side == 0 else -1.0
                a = sa[s]
                for m in range(sj[s] + 1):
                    rx, ry, rz = c[s, 0] - o[a, m, 0], c[s, 1] - o[a, m, 1], c[s, 2] - o[a, m, 2]
                    vx = z[a, m, 1] * rz - z[a, m, 2] * ry
                    vy = z[a, m, 2] * rx - z[a, m, 0] * rz
                    vz = z[a, m, 0] * ry - z[a, m, 1] * rx
                    out_g[n, 7 * a + m] += sgn * (nv[0] * vx + nv[1] * vy + nv[2] * vz)
            n += 1
    lower[0] = least
    return n

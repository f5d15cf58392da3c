"""Baxter's arms as spheres and its body as spheres and distance fields: self-collision distances
and their gradients w.r.t. the joint angles, for a collision term inside the IK (as cuRobo does:
the robot as spheres, collision as a cost in the IK and the trajectory optimisation, the exact
geometry verifying at the end: :mod:`baxter_sim.collision`).

The geometry (:class:`SphereModel`, built from the URDF's collision objects):

* every arm object (cylinders and boxes, moved by an arm joint) is covered exactly by equal
  spheres centred on its longest axis (:func:`~baxter_sim.spherefit.along_axis`), each sphere covering its slice of
  the object, its radius at most ``ARM_BULGE`` above the object's cross-section;
* the head and sonar objects are spheres already (static: head_pan is not commanded);
* the torso and pedestal meshes (static) are signed distance fields on a grid
  (:func:`~baxter_sim.spherefit.distance_field`: distances to dense surface samples, inside by flood fill from the
  grid's border), trilinearly interpolated; fitting spheres to them instead took ~450 each for
  a 2 cm bulge, where a field costs one lookup per arm sphere.

Pairs are exactly :class:`~baxter_sim.collision.SelfCollision`'s object pairs, each expanded to
its sphere pairs (arm sphere to arm sphere, to a body sphere, to a field). A pair's distance
is ``|c_a - c_b| - r_a - r_b`` or ``phi(c_a) - r_a`` (m) minus the pair's ``offset``: the
field's error bound :data:`FIELD_ERROR`, so that the distance is at most the mesh distance
(``test_spheres.py`` holds this against coal on random and dataset configurations).

Kinematics: the sphere centres and their Jacobians come from the same compiled kinematics as
:class:`~baxter_sim.ik.BoneIK` (its joint placements; a point p on joint k moves with
z_j x (p - o_j) on each joint j up to k), in :func:`_arm_frames` and :func:`_pair_gradients`.
"""

from __future__ import annotations

import numba
import numpy as np
import pinocchio as pin

from .robot import ARMS, arm_joint_names
from .spherefit import ARM_BULGE, FIELD_ERROR, along_axis, distance_bound, distance_field


def arm_chains(model) -> tuple[np.ndarray, np.ndarray]:
    """(rotations (2, 7, 3, 3), translations (2, 7, 3)) of the joint placements of both arms' joints s0 .. w2
    in Pinocchio's ``model``: the compiled kinematics' input (each arm a serial chain of revolute-z joints from
    the world; RuntimeError where the model is not)."""
    MR, Mp = np.empty((2, 7, 3, 3)), np.empty((2, 7, 3))
    for a, side in enumerate(ARMS):
        parent = 0
        for k, name in enumerate(arm_joint_names(side)):
            jid = model.getJointId(name)
            if model.parents[jid] != parent or model.joints[jid].shortname() != "JointModelRZ":
                raise RuntimeError(f"{name}: the compiled arm kinematics needs a serial chain of revolute-z "
                                   f"joints from the world, got {model.joints[jid].shortname()} under "
                                   f"{model.names[model.parents[jid]]}")
            MR[a, k] = model.jointPlacements[jid].rotation
            Mp[a, k] = model.jointPlacements[jid].translation
            parent = jid
    return MR, Mp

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
    ``supers[gsuper[g]]`` (the links' bounding spheres: see :func:`_uncertain_pairs`) are skipped together when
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
    nb = len(bounds)
    bw = np.empty((nb, 3))
    for i in range(nb):
        a, k = int(bounds[i, 0]), int(bounds[i, 1])
        for x in range(3):
            bw[i, x] = o[a, k, x] + R[a, k, x, 0] * bounds[i, 2] + R[a, k, x, 1] * bounds[i, 3] + R[a, k, x, 2] * bounds[i, 4]
    nl = len(links)
    lw = np.empty((nl, 3))
    for i in range(nl):
        a, k = int(links[i, 0]), int(links[i, 1])
        for x in range(3):
            lw[i, x] = o[a, k, x] + R[a, k, x, 0] * links[i, 2] + R[a, k, x, 1] * links[i, 3] + R[a, k, x, 2] * links[i, 4]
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


@numba.njit(cache=True, nogil=True, inline="always")
def _bound_value(x, fRs, fts, origins, hs, shapes, low, offs, gaps, f, enough):
    """A lower bound (m) on the distance from world point ``x`` (3,) to the triangles of field ``f``'s mesh, from
    :func:`~baxter_sim.spherefit.distance_bound`'s values ``low[offs[f]:]`` on the field's grid: the nearest grid
    point's value less the distance to it where that exceeds ``enough`` (m), else the best of the cell's 8 corners';
    outside the grid's box the larger of the mesh's gap to the box and the distance to the box."""
    h = hs[f]
    p0, p1, p2 = x[0] - fts[f, 0], x[1] - fts[f, 1], x[2] - fts[f, 2]
    l0 = fRs[f, 0, 0] * p0 + fRs[f, 1, 0] * p1 + fRs[f, 2, 0] * p2 - origins[f, 0]
    l1 = fRs[f, 0, 1] * p0 + fRs[f, 1, 1] * p1 + fRs[f, 2, 1] * p2 - origins[f, 1]
    l2 = fRs[f, 0, 2] * p0 + fRs[f, 1, 2] * p1 + fRs[f, 2, 2] * p2 - origins[f, 2]
    t0, t1, t2 = (shapes[f, 0] - 1) * h, (shapes[f, 1] - 1) * h, (shapes[f, 2] - 1) * h
    e0 = max(0.0, -l0, l0 - t0)
    e1 = max(0.0, -l1, l1 - t1)
    e2 = max(0.0, -l2, l2 - t2)
    if e0 > 0.0 or e1 > 0.0 or e2 > 0.0:
        return max(gaps[f], np.sqrt(e0 * e0 + e1 * e1 + e2 * e2))
    i0 = min(int(l0 / h), shapes[f, 0] - 2)
    i1 = min(int(l1 / h), shapes[f, 1] - 2)
    i2 = min(int(l2 / h), shapes[f, 2] - 2)
    nz = shapes[f, 2]
    nyz = shapes[f, 1] * nz
    a, b, c = int(l0 / h - i0 + 0.5), int(l1 / h - i1 + 0.5), int(l2 / h - i2 + 0.5)  # the nearest corner
    d0, d1, d2 = l0 - (i0 + a) * h, l1 - (i1 + b) * h, l2 - (i2 + c) * h
    best = float(low[offs[f] + (i0 + a) * nyz + (i1 + b) * nz + i2 + c]) - np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    if best > enough:
        return best
    for a in range(2):
        d0 = l0 - (i0 + a) * h
        for b in range(2):
            d1 = l1 - (i1 + b) * h
            for c in range(2):
                d2 = l2 - (i2 + c) * h
                v = float(low[offs[f] + (i0 + a) * nyz + (i1 + b) * nz + i2 + c]) - np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                if v > best:
                    best = v
    return best


@numba.njit(cache=True, nogil=True, inline="always")
def _sphere_gap(x, r, limit, fR, ft, forg, fh, fshape, flow, foff, fgap, mode, y, ry):
    """Whether a sphere at ``x`` of radius ``r`` may come within ``limit`` (m) of: (mode 0, 1) a sphere at ``y`` of
    radius ``ry``, or (mode 2) field ``int(ry)``'s mesh, by its lower bounds (:func:`_bound_value`)."""
    if mode == 2:
        return _bound_value(x, fR, ft, forg, fh, fshape, flow, foff, fgap, int(ry), limit + r) - r <= limit
    dx, dy, dz = x[0] - y[0], x[1] - y[1], x[2] - y[2]
    reach = limit + r + ry
    return dx * dx + dy * dy + dz * dz <= reach * reach


@numba.njit(cache=True, nogil=True)
def _uncertain_pairs(QA, MR, Mp, sa, sj, sc, sr, bc, br, fR, ft, forg, fh, fshape, foff, flow, fgap,
                     pairs, kind, groups, bounds, links, supers, order, limit, listing, out):
    """For each configuration ``QA[r]`` (2, 7) rad, the object pairs (indices of ``groups``) whose distance is
    not shown to exceed ``limit`` (m) by a lower bound: sphere to sphere for the arms (their spheres cover them)
    and the head and sonar (spheres), :func:`_bound_value` less the sphere's radius for the torso and pedestal
    meshes; first the links' bounding spheres (``links``: arm, joint, centre in its frame, radius; ``supers``:
    the object pairs ``order[supers[u, 0]:supers[u, 1]]`` of link ``supers[u, 3]`` against link, body sphere or
    field ``supers[u, 4]`` by mode ``supers[u, 2]``), then the objects' (``bounds``), then their spheres. With
    ``listing``: one configuration, its pairs written to ``out``, their count returned; without: ``out[r]`` = 1
    where configuration r has any such pair (the search stops at the first), 0 where none, and the count of ones
    returned. Arrays as in :func:`_pair_gradients`; ``flow``, ``fgap``: the fields' lower bounds and gaps."""
    o = np.empty((2, 7, 3))
    z = np.empty((2, 7, 3))
    R = np.empty((2, 7, 3, 3))
    nb, nl, ns = len(bounds), len(links), len(sr)
    bw = np.empty((nb, 3))
    lw = np.empty((nl, 3))
    c = np.empty((ns, 3))
    done = np.zeros(ns, dtype=np.bool_)  # sphere centres, computed when first needed
    bdone = np.zeros(nb, dtype=np.bool_)  # objects' bounding-sphere centres, likewise
    total = 0
    for r in range(len(QA)):
        _arm_frames(QA[r], MR, Mp, o, z, R)
        for i in range(nl):
            a, k = int(links[i, 0]), int(links[i, 1])
            for x in range(3):
                lw[i, x] = o[a, k, x] + R[a, k, x, 0] * links[i, 2] + R[a, k, x, 1] * links[i, 3] + R[a, k, x, 2] * links[i, 4]
        done[:] = False
        bdone[:] = False
        n = 0
        for u in range(len(supers)):
            if n and not listing:
                break
            mode, A, B = supers[u, 2], supers[u, 3], supers[u, 4]
            if mode == 0:
                near = _sphere_gap(lw[A], links[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 0, lw[B], links[B, 5])
            elif mode == 1:
                near = _sphere_gap(lw[A], links[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 1, bc[B], br[B])
            else:
                near = _sphere_gap(lw[A], links[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 2, lw[A], float(B))
            if not near:
                continue
            for gi in range(supers[u, 0], supers[u, 1]):
                g = order[gi]
                mode, A, B = groups[g, 2], groups[g, 3], groups[g, 4]
                for e in range(2 if mode == 0 else 1):
                    i = A if e == 0 else B
                    if not bdone[i]:
                        a, k = int(bounds[i, 0]), int(bounds[i, 1])
                        for x in range(3):
                            bw[i, x] = (o[a, k, x] + R[a, k, x, 0] * bounds[i, 2] + R[a, k, x, 1] * bounds[i, 3]
                                        + R[a, k, x, 2] * bounds[i, 4])
                        bdone[i] = True
                if mode == 0:
                    near = _sphere_gap(bw[A], bounds[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 0, bw[B], bounds[B, 5])
                elif mode == 1:
                    near = _sphere_gap(bw[A], bounds[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 1, bc[B], br[B])
                else:
                    near = _sphere_gap(bw[A], bounds[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 2, bw[A], float(B))
                if not near:
                    continue
                hit = False
                for p in range(groups[g, 0], groups[g, 1]):
                    i, j = pairs[p, 0], pairs[p, 1]
                    for e in range(2 if kind[p] == 0 else 1):
                        t = i if e == 0 else j
                        if not done[t]:
                            a, k = sa[t], sj[t]
                            for x in range(3):
                                c[t, x] = (o[a, k, x] + R[a, k, x, 0] * sc[t, 0] + R[a, k, x, 1] * sc[t, 1]
                                           + R[a, k, x, 2] * sc[t, 2])
                            done[t] = True
                    if kind[p] == 0:
                        hit = _sphere_gap(c[i], sr[i], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 0, c[j], sr[j])
                    elif kind[p] == 1:
                        hit = _sphere_gap(c[i], sr[i], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 1, bc[j], br[j])
                    else:
                        hit = _sphere_gap(c[i], sr[i], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 2, c[i], float(j))
                    if hit:
                        break
                if hit:
                    if listing:
                        out[n] = g
                    n += 1
                    if not listing:
                        break
        if listing:
            return n
        out[r] = 1 if n else 0
        total += out[r]
    return total


def _arm_of_joint(model, jid: int) -> tuple[int, int] | None:
    """(arm index, chain index 0..6) of the arm joint that moves joint ``jid`` (itself or its nearest
    arm ancestor), or None for the body."""
    names = {n: (a, k) for a, side in enumerate(ARMS) for k, n in enumerate(arm_joint_names(side))}
    while jid > 0:
        if model.names[jid] in names:
            return names[model.names[jid]]
        jid = model.parents[jid]
    return None


class SphereModel:
    """The spheres and fields of the objects of ``collision`` (a :class:`~baxter_sim.collision.SelfCollision`)
    and its pairs, for the kinematics arrays ``MR``, ``Mp`` (2, 7, ...) of :class:`~baxter_sim.ik.BoneIK`."""

    def __init__(self, collision, MR: np.ndarray, Mp: np.ndarray):
        self.MR, self.Mp = np.ascontiguousarray(MR), np.ascontiguousarray(Mp)
        m = collision.model
        data = m.createData()
        q0 = pin.neutral(m)
        pin.forwardKinematics(m, data, q0)
        objs = list(collision.geom_model.geometryObjects)
        used = sorted({i for p in collision.pairs for i in p})
        arm_s, body_s, fields = [], [], []  # arm: (obj, arm, joint, centre, r); body: (obj, centre, r)
        self.objects: dict[int, tuple[str, list[int]]] = {}  #: object -> (kind, indices of its spheres/fields)
        for oi in used:
            o = objs[oi]
            g = o.geometry
            kind = type(g).__name__
            chain = _arm_of_joint(m, o.parentJoint)
            if chain is not None:
                a, k = chain
                # the object's placement in its arm joint's frame (fingers: at their neutral position)
                M = o.placement
                jid = o.parentJoint
                while m.names[jid] != arm_joint_names(ARMS[a])[k]:
                    M = m.jointPlacements[jid] * M
                    jid = m.parents[jid]
                if kind == "Sphere":
                    cs, rs = np.zeros((1, 3)), np.array([float(g.radius)])
                elif kind == "Cylinder":
                    cs, rs = along_axis(np.array([0.0, 0.0, g.halfLength]), ARM_BULGE, float(g.radius))
                elif kind == "Box":
                    cs, rs = along_axis(np.asarray(g.halfSide), ARM_BULGE)
                else:
                    raise ValueError(f"{o.name}: no sphere fit for an arm object of type {kind}")
                first = len(arm_s)
                arm_s += [(oi, a, k, M.act(c), r) for c, r in zip(cs, rs)]
                self.objects[oi] = ("arm", list(range(first, len(arm_s))))
            else:
                W = data.oMi[o.parentJoint] * o.placement
                if kind == "Sphere":
                    body_s.append((oi, W.translation.copy(), float(g.radius)))
                    self.objects[oi] = ("body", [len(body_s) - 1])
                elif hasattr(g, "num_tris"):
                    origin, h, vals = distance_field(g)
                    low, gap = distance_bound(g, origin, h, vals.shape)
                    fields.append((oi, W.rotation.copy(), W.translation.copy(), origin, h, vals, low, gap))
                    self.objects[oi] = ("field", [len(fields) - 1])
                else:
                    raise ValueError(f"{o.name}: no model for a body object of type {kind}")
        self.names = [o.name for o in objs]
        self.sa = np.array([s[1] for s in arm_s], dtype=np.int64)
        self.sj = np.array([s[2] for s in arm_s], dtype=np.int64)
        self.sc = np.array([s[3] for s in arm_s])
        self.sr = np.array([s[4] for s in arm_s])
        self.bc = np.array([s[1] for s in body_s]).reshape(-1, 3)
        self.br = np.array([s[2] for s in body_s])
        self.fR = np.array([f[1] for f in fields]).reshape(-1, 3, 3)
        self.ft = np.array([f[2] for f in fields]).reshape(-1, 3)
        self.forg = np.array([f[3] for f in fields]).reshape(-1, 3)
        self.fh = np.array([f[4] for f in fields])
        self.fshape = np.array([f[5].shape for f in fields], dtype=np.int64).reshape(-1, 3)
        self.foff = np.cumsum([0] + [f[5].size for f in fields[:-1]]).astype(np.int64)
        #: the signed fields' values, float64 (the collision term's arithmetic), made at the first use of
        #: :meth:`args` (the IK's): a checker that only certifies (the bridge's) does not hold them (20 MB)
        self._fvals = None
        self._field_values = [f[5] for f in fields]
        #: distance_bound's lower bounds, float32 as stored (the certificate reads them into float64: exact)
        self.flow = np.concatenate([f[6].ravel() for f in fields]) if fields else np.zeros(1, np.float32)
        self.fgap = np.array([f[7] for f in fields])  #: m, each field's mesh inside its grid's box by this
        # the sphere pairs of every object pair; obj_pair[p]: the index of p's object pair in collision.pairs
        # each arm object's bounding sphere in its joint's frame: (arm, joint, centre, radius)
        bound_of, bounds = {}, []
        for oi, (kind_o, idx) in self.objects.items():
            if kind_o == "arm":
                cs, rs = self.sc[idx], self.sr[idx]
                mid = 0.5 * (cs.min(0) + cs.max(0))
                bound_of[oi] = len(bounds)
                bounds.append((self.sa[idx[0]], self.sj[idx[0]], *mid, float((np.linalg.norm(cs - mid, axis=1) + rs).max())))
        pairs, kind, offset, obj_pair, groups = [], [], [], [], []
        for n, (A, B) in enumerate(collision.pairs):
            (ka, ia), (kb, ib) = self.objects[A], self.objects[B]
            if ka != "arm":
                (ka, ia), (kb, ib), A, B = (kb, ib), (ka, ia), B, A
            code = {"arm": 0, "body": 1, "field": 2}[kb]
            groups.append((len(pairs), len(pairs) + len(ia) * len(ib), code, bound_of[A],
                           bound_of[B] if code == 0 else ib[0]))
            for i in ia:
                for j in ib:
                    pairs.append((i, j))
                    kind.append(code)
                    offset.append(FIELD_ERROR if code == 2 else 0.0)
                    obj_pair.append(n)
        self.groups = np.array(groups, dtype=np.int64).reshape(-1, 5)
        self.bounds = np.array(bounds, dtype=float).reshape(-1, 6)
        # the certificate's first test (_uncertain_pairs): each arm link's bounding sphere (all its objects' spheres),
        # and the object pairs grouped by (link, link / body sphere / field)
        link_of, links = {}, []
        for key in sorted({(int(b[0]), int(b[1])) for b in bounds}):
            idx = [i for i, (kind_o, ix) in self.objects.items() if kind_o == "arm" for i in ix
                   if (self.sa[i], self.sj[i]) == key]
            cs, rs = self.sc[idx], self.sr[idx]
            mid = 0.5 * (cs.min(0) + cs.max(0))
            link_of[key] = len(links)
            links.append((*key, *mid, float((np.linalg.norm(cs - mid, axis=1) + rs).max())))
        self.links = np.array(links, dtype=float).reshape(-1, 6)
        obj_link = [link_of[(int(b[0]), int(b[1]))] for b in bounds]
        partner = [(obj_link[g[3]], int(g[2]), obj_link[g[4]] if g[2] == 0 else int(g[4])) for g in groups]
        order = sorted(range(len(groups)), key=lambda g: partner[g])
        supers = []
        for g in order:
            if supers and supers[-1][5:] == [*partner[g]]:
                supers[-1][1] += 1
            else:
                start = supers[-1][1] if supers else 0
                supers.append([start, start + 1, partner[g][1], partner[g][0], partner[g][2], *partner[g]])
        self.supers = np.array([u[:5] for u in supers], dtype=np.int64).reshape(-1, 5)
        self.order = np.array(order, dtype=np.int64)
        self.gsuper = np.empty(len(groups), dtype=np.int64)  #: each object pair's entry of ``supers``
        for u, (a, b) in enumerate(self.supers[:, :2]):
            self.gsuper[self.order[a:b]] = u
        self.pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        self.kind = np.array(kind, dtype=np.int64)
        self.offset = np.array(offset)
        self.obj_pair = np.array(obj_pair, dtype=np.int64)
        self.n_object_pairs = len(collision.pairs)
        P = len(self.kind)
        self._k, self._d, self._g = np.empty(P, dtype=np.int64), np.empty(P), np.empty((P, 14))
        self._lower = np.empty(2)
        self._uncertain = np.empty(len(self.groups), dtype=np.int64)
        self._bound_args = (self.MR, self.Mp, self.sa, self.sj, self.sc, self.sr, self.bc, self.br, self.fR, self.ft,
                            self.forg, self.fh, self.fshape, self.foff, self.flow, self.fgap, self.pairs, self.kind,
                            self.groups, self.bounds, self.links, self.supers, self.order)
        self.uncertain(np.zeros(14), 0.0)  # compile or load the machine code now (the IK's: at its first use)
        self.uncertain_rows(np.zeros((1, 14)), 0.0)

    @property
    def fvals(self) -> np.ndarray:
        """The signed fields' values, concatenated (float64), made when first asked for."""
        if self._fvals is None:
            vals = self._field_values
            self._fvals = np.concatenate([v.ravel() for v in vals]).astype(np.float64) if vals else np.zeros(1)
            self._field_values = None
        return self._fvals

    def args(self) -> tuple:
        """The model's arrays in :func:`_pair_gradients`' order (from ``sa`` to ``gsuper``)."""
        return (self.sa, self.sj, self.sc, self.sr, self.bc, self.br, self.fR, self.ft, self.forg, self.fh,
                self.fshape, self.foff, self.fvals, self.pairs, self.kind, self.offset, self.groups, self.bounds,
                self.links, self.supers, self.gsuper)

    def near(self, arm_q: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pair indices, distances (m), gradients (n, 14) m/rad) of the sphere pairs closer than
        ``limit`` (m) at ``arm_q`` (14,) rad, ARM_JOINTS order."""
        qa = np.ascontiguousarray(arm_q, dtype=float).reshape(2, 7)
        n = _pair_gradients(qa, self.MR, self.Mp, *self.args(), float(limit), self._k, self._d, self._g, self._lower)
        return self._k[:n].copy(), self._d[:n].copy(), self._g[:n].copy()

    def uncertain(self, arm_q: np.ndarray, limit: float) -> np.ndarray:
        """The object pairs (indices into the collision checker's ``pairs``) at ``arm_q`` (14,) rad, ARM_JOINTS
        order, that a lower bound does not show to be more than ``limit`` (m) apart (:func:`_uncertain_pairs`):
        the others are farther than ``limit`` apart, whatever coal measures (the certificate of
        :meth:`~baxter_sim.collision.SelfCollision.in_collision`)."""
        qa = np.ascontiguousarray(arm_q, dtype=float).reshape(1, 2, 7)
        n = _uncertain_pairs(qa, *self._bound_args, float(limit), True, self._uncertain)
        return self._uncertain[:n]

    def uncertain_rows(self, arm_qs: np.ndarray, limit: float) -> np.ndarray:
        """(N,) bool: which configurations of ``arm_qs`` (N, 14) rad have a pair that :meth:`uncertain` would name."""
        qa = np.ascontiguousarray(arm_qs, dtype=float).reshape(-1, 2, 7)
        out = np.empty(len(qa), dtype=np.int64)
        _uncertain_pairs(qa, *self._bound_args, float(limit), False, out)
        return out.astype(bool)

    def object_distances(self, arm_q: np.ndarray) -> np.ndarray:
        """(n_object_pairs,) m: each object pair's distance (the least of its sphere pairs', less offsets)."""
        k, d, _ = self.near(arm_q, np.inf)
        out = np.full(self.n_object_pairs, np.inf)
        np.minimum.at(out, self.obj_pair[k], d)
        return out

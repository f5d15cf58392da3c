"""The collision certificate (numba, cached on disk per CPU): lower bounds on the distance of every checked object
pair, from the spheres that cover the arms and the exact distances to the body meshes on a grid
(:func:`~baxter_sim.spherefit.distance_bound`); a pair whose bound exceeds the margin cannot collide in coal's test.
:meth:`~baxter_sim.spheres.SphereModel.uncertain` and :meth:`~baxter_sim.collision.SelfCollision.in_collision` use
it. Units m, rad.
"""

from __future__ import annotations

import numba
import numpy as np

from .sphere_kernels import _arm_frames, _place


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


@numba.njit(cache=True, nogil=True, inline="always")
def _level_near(W, S, mode, A, B, limit, bc, br, fR, ft, forg, fh, fshape, flow, foff, fgap):
    """:func:`_sphere_gap` of bounding sphere ``A`` (world centres ``W``, radii ``S[:, 5]``) against, by ``mode``,
    bounding sphere ``B`` (0), body sphere ``B`` (1) or field ``B`` (2)."""
    if mode == 0:
        return _sphere_gap(W[A], S[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 0, W[B], S[B, 5])
    if mode == 1:
        return _sphere_gap(W[A], S[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 1, bc[B], br[B])
    return _sphere_gap(W[A], S[A, 5], limit, fR, ft, forg, fh, fshape, flow, foff, fgap, 2, W[A], float(B))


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
    returned. Arrays as in :func:`~baxter_sim.sphere_kernels._pair_gradients`; ``flow``, ``fgap``: the fields' lower bounds and gaps."""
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
            _place(links, i, o, R, lw)
        done[:] = False
        bdone[:] = False
        n = 0
        for u in range(len(supers)):
            if n and not listing:
                break
            if not _level_near(lw, links, supers[u, 2], supers[u, 3], supers[u, 4], limit, bc, br, fR, ft, forg, fh,
                               fshape, flow, foff, fgap):
                continue
            for gi in range(supers[u, 0], supers[u, 1]):
                g = order[gi]
                mode, A, B = groups[g, 2], groups[g, 3], groups[g, 4]
                for e in range(2 if mode == 0 else 1):
                    i = A if e == 0 else B
                    if not bdone[i]:
                        _place(bounds, i, o, R, bw)
                        bdone[i] = True
                if not _level_near(bw, bounds, mode, A, B, limit, bc, br, fR, ft, forg, fh, fshape, flow, foff, fgap):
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

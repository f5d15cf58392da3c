"""Fitting Baxter's collision geometry for :mod:`baxter_sim.spheres`: spheres covering the arms' cylinders
and boxes (:func:`along_axis`), surface samples of any coal geometry, and signed distance fields of the torso
and pedestal meshes (:func:`distance_field`). Units: m.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

ARM_BULGE = 0.015  #: m, how far a sphere fitted to an arm cylinder or box may reach outside it
FIELD_SPACING = 0.01  #: m, the distance fields' grid spacing
FIELD_SAMPLES = 0.003  #: m, spacing of the surface samples the fields measure distances to
FIELD_PAD = 0.15  #: m, the fields reach this far outside a mesh (farther: clamped to it)
#: m, bound on |field - mesh distance| (the samples' spacing, interpolation between grid points);
#: measured at most 4.9 mm against coal (test_spheres.py)
FIELD_ERROR = 0.006
FIELD_VERSION = 2  #: part of the fields' cache key: raise it when :func:`distance_field` computes them differently
#: m: the lower bounds of :func:`distance_bound` stop at this (a point farther from the mesh is bounded by it);
#: past it an arm sphere (radius at most 7.4 cm, test_spheres.py) is clear of every margin the checks use (at most 2 cm)
BOUND_CLAMP = 0.12
#: m taken off every lower bound: coal's distance tolerance (~1e-6 m; the float32 storage rounds down besides)
BOUND_SLACK = 1e-5
BOUND_VERSION = 1  #: part of the bounds' cache key: raise it when :func:`distance_bound` computes them differently
#: the fields of the shipped URDF's meshes, built once (``python -m baxter_sim.build_fields``): building one takes
#: 45-130 s on a 2-core CPU, which every fresh install (CI included) would otherwise pay at its first retargeting
SHIPPED_FIELDS = Path(__file__).with_name("fields")


def _mesh_arrays(g) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(g.vertices(), dtype=float)
    T = np.array([[t[0], t[1], t[2]] for t in (g.tri_indices(i) for i in range(g.num_tris))], dtype=np.int64)
    return V, T


def bvh_mesh(g, kind):
    """The triangles of coal BVH model ``g`` in a new hierarchy of class ``kind`` (e.g. ``coal.BVHModelOBB``)."""
    V, T = _mesh_arrays(g)
    mesh = kind()
    mesh.beginModel(len(T), len(V))
    mesh.addVertices(V)
    mesh.addTriangles(T)
    mesh.endModel()
    return mesh


def surface_samples(g, spacing: float, seed: int = 0) -> np.ndarray:
    """Points (N, 3) m on the surface of coal geometry ``g`` (its own frame), about ``spacing`` apart."""
    rng = np.random.default_rng(seed)
    kind = type(g).__name__
    if kind == "Sphere":
        n = max(8, int(4 * np.pi * g.radius**2 / spacing**2))
        d = rng.normal(size=(n, 3))
        return g.radius * d / np.linalg.norm(d, axis=1, keepdims=True)
    if kind == "Cylinder":
        R, H = float(g.radius), float(g.halfLength)
        na = max(8, int(np.ceil(2 * np.pi * R / spacing)))
        nz = max(2, int(np.ceil(2 * H / spacing)) + 1)
        a = np.linspace(0, 2 * np.pi, na, endpoint=False)
        z = np.linspace(-H, H, nz)
        A, Z = np.meshgrid(a, z)
        side = np.stack([R * np.cos(A).ravel(), R * np.sin(A).ravel(), Z.ravel()], axis=1)
        g1 = np.arange(-R, R + 1e-12, spacing)
        X, Y = np.meshgrid(g1, g1)
        disk = np.stack([X.ravel(), Y.ravel()], axis=1)
        disk = disk[np.hypot(disk[:, 0], disk[:, 1]) <= R]
        caps = [np.c_[disk, np.full(len(disk), s * H)] for s in (-1, 1)]
        return np.concatenate([side, *caps])
    if kind == "Box":
        h = np.asarray(g.halfSide, dtype=float)
        out = []
        for ax in range(3):
            u, v = [i for i in range(3) if i != ax]
            gu = np.linspace(-h[u], h[u], max(2, int(np.ceil(2 * h[u] / spacing)) + 1))
            gv = np.linspace(-h[v], h[v], max(2, int(np.ceil(2 * h[v] / spacing)) + 1))
            U, W = np.meshgrid(gu, gv)
            for s in (-1, 1):
                p = np.zeros((U.size, 3))
                p[:, u], p[:, v], p[:, ax] = U.ravel(), W.ravel(), s * h[ax]
                out.append(p)
        return np.concatenate(out)
    V, T = _mesh_arrays(g)
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = int(np.ceil(area.sum() / spacing**2))
    k = rng.choice(len(T), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    pts = (1 - s)[:, None] * a[k] + (s * (1 - r2))[:, None] * b[k] + (s * r2)[:, None] * c[k]
    return np.concatenate([V, pts])


def along_axis(half: np.ndarray, bulge: float, radius: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering a cylinder (``radius``, half lengths ``half`` = (0, 0, H)) or a box (half sides
    ``half``) exactly: n equal spheres centred on the longest axis, each covering its 1/n slice (its
    farthest corner), n the fewest that keeps a sphere within ``bulge`` of the slice's cross-section."""
    half = np.asarray(half, dtype=float)
    ax = int(np.argmax(half))
    cross = radius if radius is not None else float(np.linalg.norm(np.delete(half, ax)))
    slice_half = np.sqrt((cross + bulge) ** 2 - cross**2)
    n = max(1, int(np.ceil(half[ax] / slice_half)))
    h = half[ax] / n
    centres = np.zeros((n, 3))
    centres[:, ax] = -half[ax] + h * (2 * np.arange(n) + 1)
    return centres, np.full(n, np.hypot(cross, h))


def excess(S: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> float:
    """m: how far the farthest point of ``S`` lies outside the union of the spheres (0 if covered)."""
    d = np.full(len(S), np.inf)
    for c, r in zip(centres, radii):
        d = np.minimum(d, np.linalg.norm(S - c, axis=1) - r)
    return float(max(0.0, d.max()))


def _winding_number(p: np.ndarray, V: np.ndarray, T: np.ndarray) -> float:
    """The generalised winding number of the triangles (V, T) at point ``p`` (3,): 1 inside a closed mesh, 0 outside."""
    a, b, c = V[T[:, 0]] - p, V[T[:, 1]] - p, V[T[:, 2]] - p
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb + np.einsum("ij,ij->i", b, c) * la
    return float(2.0 * np.arctan2(num, den).sum() / (4 * np.pi))


def distance_field(g, spacing: float = FIELD_SPACING) -> tuple[np.ndarray, float, np.ndarray]:
    """(origin (3,) m, spacing m, values (nx, ny, nz) float32 m): the signed distance to mesh ``g`` (its own
    frame) on a grid, negative inside, clamped to +-``FIELD_PAD``; keyed by the mesh, the parameters and
    :data:`FIELD_VERSION` (:func:`field_name`). Read from the package's copy (:data:`SHIPPED_FIELDS`) or the
    cache where the key is there, else built (45-130 s on a 2-core CPU) and cached."""
    name = field_name(g, spacing)
    from t2a_model.data import default_cache_dir

    path = default_cache_dir() / name
    for p in (SHIPPED_FIELDS / name, path):
        if p.is_file():
            with np.load(p) as f:
                return f["origin"], float(f["spacing"]), f["values"]
    V, T = _mesh_arrays(g)
    S = surface_samples(g, FIELD_SAMPLES)
    lo, hi = S.min(0) - FIELD_PAD, S.max(0) + FIELD_PAD
    n = np.ceil((hi - lo) / spacing).astype(int) + 1
    G = np.stack(np.meshgrid(*[lo[k] + spacing * np.arange(n[k]) for k in range(3)], indexing="ij"), -1)
    u = np.minimum(cKDTree(S).query(G.reshape(-1, 3), distance_upper_bound=FIELD_PAD)[0], FIELD_PAD).reshape(n)
    # inside: the regions (farther than a grid step from the surface) that the grid's border does not
    # reach and whose generalised winding number (Jacobson et al. 2013; it tolerates the torso mesh's
    # holes) is above 1/2 at their deepest cell; the others are cavities open to the outside
    lab, nl = ndimage.label(u > spacing)
    faces = [lab[0], lab[-1], lab[:, 0], lab[:, -1], lab[:, :, 0], lab[:, :, -1]]
    border = set(np.unique(np.concatenate([f.ravel() for f in faces])).tolist())
    inside = np.zeros(n, dtype=bool)
    for k in range(1, nl + 1):
        if k in border:
            continue
        cells = np.flatnonzero(lab.ravel() == k)
        deepest = G.reshape(-1, 3)[cells[np.argmax(u.ravel()[cells])]]
        if abs(_winding_number(deepest, V, T)) > 0.5:
            inside.ravel()[cells] = True
    values = np.where(inside, -u, u).astype(np.float32)  # stored as float32 (2.5 MB compressed for the torso)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, origin=lo, spacing=spacing, values=values)
    tmp.replace(path)
    return lo, float(spacing), values


def _point_distances(g, P: np.ndarray) -> np.ndarray:
    """(N,) m: coal's exact distance from each point of ``P`` (N, 3) (``g``'s frame) to the triangles of mesh ``g``."""
    import coal

    if not isinstance(g, coal.BVHModelOBBRSS):  # coal measures distances to OBBRSS hierarchies only
        g = bvh_mesh(g, coal.BVHModelOBBRSS)
    point, at, mesh_at = coal.Sphere(1e-9), coal.Transform3s(), coal.Transform3s()
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    out = np.empty(len(P))
    for i, p in enumerate(P):
        at.setTranslation(p)
        res.clear()
        out[i] = coal.distance(point, at, g, mesh_at, req, res)
    return out


def distance_bound(g, origin: np.ndarray, spacing: float, shape) -> tuple[np.ndarray, float]:
    """(lower (nx, ny, nz) float32 m, gap m): for the grid of mesh ``g``'s field (``origin``, ``spacing``, ``shape``), a
    lower bound on the distance from each grid point to the mesh's triangles, and how far the mesh lies inside the
    grid's box on every side. What :class:`~baxter_sim.spheres.SphereModel`'s certificate rests on; a bound, not an
    estimate: the distance to the triangles (what coal's collision test measures a mesh by) is 1-Lipschitz, so a
    point p has at least ``lower[g] - |p - g|`` for any grid point g, and a point outside the box at least ``gap``.

    Each value is coal's exact distance where it is below :data:`BOUND_CLAMP` (a point closer than that is
    computed; the others are found to be farther by the same rule from exact values every 4th grid point), clamped
    to it, less :data:`BOUND_SLACK`. Keyed like the field (:func:`bound_name`); read from the package's copy or the
    cache, else built (10-60 s on a 2-core CPU) and cached."""
    name = bound_name(g, spacing)
    from t2a_model.data import default_cache_dir

    path = default_cache_dir() / name
    for p in (SHIPPED_FIELDS / name, path):
        if p.is_file():
            with np.load(p) as f:
                return f["lower"], float(f["gap"])
    shape = tuple(int(n) for n in shape)
    axes = [origin[k] + spacing * np.arange(shape[k]) for k in range(3)]
    stride = 4
    coarse = [np.unique(np.r_[np.arange(0, n, stride), n - 1]) for n in shape]
    C = np.stack(np.meshgrid(*[axes[k][coarse[k]] for k in range(3)], indexing="ij"), -1)
    dc = _point_distances(g, C.reshape(-1, 3)).reshape(C.shape[:3])
    # every grid point's nearest coarse point, per axis
    near = [np.abs(np.arange(n)[:, None] - coarse[k][None]).argmin(axis=1) for k, n in enumerate(shape)]
    I, J, K = np.meshgrid(*near, indexing="ij")
    G = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    lower = dc[I, J, K] - np.linalg.norm(G - C[I, J, K], axis=-1)
    todo = lower < BOUND_CLAMP
    lower[todo] = _point_distances(g, G[todo])
    lower = np.minimum(lower, BOUND_CLAMP) - BOUND_SLACK
    V, _ = _mesh_arrays(g)
    hi = origin + spacing * (np.array(shape) - 1)
    gap = float(min((V.min(0) - origin).min(), (hi - V.max(0)).min()))
    if gap <= 0:
        raise ValueError("the field's grid does not contain the mesh")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    # float32, rounded down (a bound must not grow in storage)
    low32 = lower.astype(np.float32)
    low32 = np.where(low32.astype(np.float64) > lower, np.nextafter(low32, np.float32(-1)), low32)
    np.savez_compressed(tmp, lower=low32, gap=gap)
    tmp.replace(path)
    return low32, gap


def bound_name(g, spacing: float = FIELD_SPACING) -> str:
    """The file name of mesh ``g``'s lower bounds (:func:`distance_bound`), keyed like its field."""
    V, T = _mesh_arrays(g)
    key = hashlib.sha1(V.tobytes() + T.tobytes() + repr((spacing, FIELD_SAMPLES, FIELD_PAD, FIELD_VERSION,
                                                         BOUND_CLAMP, BOUND_SLACK, BOUND_VERSION)).encode()).hexdigest()[:16]
    return f"distance_bound_{key}.npz"


def field_name(g, spacing: float = FIELD_SPACING) -> str:
    """The file name of mesh ``g``'s field: keyed by the mesh, the parameters and :data:`FIELD_VERSION`."""
    V, T = _mesh_arrays(g)
    key = hashlib.sha1(V.tobytes() + T.tobytes() + repr((spacing, FIELD_SAMPLES, FIELD_PAD, FIELD_VERSION)).encode()).hexdigest()[:16]
    return f"distance_field_{key}.npz"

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
z_j x (p - o_j) on each joint j up to k), in :mod:`baxter_sim.sphere_kernels` (compiled). The certificate of
the mesh check (lower bounds on each pair's distance) is :mod:`baxter_sim.certify`.
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin

from .certify import _uncertain_pairs
from .robot import ARMS, arm_joint_names
from .sphere_kernels import _pair_gradients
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
        #: :meth:`args` (the IK's): a checker that only certifies (the bridge's) holds only their float32 copy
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
                bound_of[oi] = len(bounds)
                bounds.append((self.sa[idx[0]], self.sj[idx[0]], *self._enclosing(idx)))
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
            link_of[key] = len(links)
            links.append((*key, *self._enclosing(idx)))
        self.links = np.array(links, dtype=float).reshape(-1, 6)
        obj_link = [link_of[(int(b[0]), int(b[1]))] for b in bounds]
        # (link, mode, other link / body sphere / field) of each object pair; supers: [start, end) of ``order``, mode,
        # link, other
        partner = [(obj_link[g[3]], int(g[2]), obj_link[g[4]] if g[2] == 0 else int(g[4])) for g in groups]
        order = sorted(range(len(groups)), key=lambda g: partner[g])
        supers, start = [], 0
        for (link, mode, other), members in itertools.groupby(order, key=lambda g: partner[g]):
            n = len(list(members))
            supers.append((start, start + n, mode, link, other))
            start += n
        self.supers = np.array(supers, dtype=np.int64).reshape(-1, 5)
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

    def _enclosing(self, idx) -> tuple[float, float, float, float]:
        """(centre (3 values), radius) of a sphere enclosing the arm spheres ``idx`` (all on one joint), in that
        joint's frame, m."""
        cs, rs = self.sc[idx], self.sr[idx]
        mid = 0.5 * (cs.min(0) + cs.max(0))
        return (*mid, float((np.linalg.norm(cs - mid, axis=1) + rs).max()))

    @property
    def fvals(self) -> np.ndarray:
        """The signed fields' values, concatenated (float64), made when first asked for."""
        if self._fvals is None:
            vals = self._field_values
            self._fvals = np.concatenate([v.ravel() for v in vals]).astype(np.float64) if vals else np.zeros(1)
            self._field_values = None
        return self._fvals

    def args(self) -> tuple:
        """The model's arrays in :func:`~baxter_sim.sphere_kernels._pair_gradients`' order (from ``sa`` to ``gsuper``)."""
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
        order, that a lower bound does not show to be more than ``limit`` (m) apart (:func:`baxter_sim.certify._uncertain_pairs`):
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

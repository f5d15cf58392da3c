"""Self-collision of Baxter's arms with the URDF collision geometry (coal, via Pinocchio).

Checked pairs (built once from the URDF's 41 collision objects):

* arm-arm: every right-arm object against every left-arm object;
* arm-body: every arm object against the torso, pedestal, head and sonar objects;

minus adjacent links (same joint, or one joint the parent of the other) and minus any
pair already within the safety margin at Pinocchio's neutral configuration (e.g. the
shoulder links against the torso they are mounted on). Collisions within one arm are
left to the joint limits.

Cost: a narrow-phase test of all ~500 pairs takes ~160 us. Pinocchio's broad-phase manager
(``pin.BroadPhaseManager_*`` over coal's collision managers: an AABB broad phase inflated by the
security margin, then the narrow phase of the surviving pairs, in C++) took 34-54 us a check on
retargeted frames (2-core EPYC): the arms hang within the torso's and pedestal's AABBs, so their
meshes (9,159 and 5,000+ triangles) reach the narrow phase. So :meth:`SelfCollision.in_collision`
first asks a certificate, :meth:`~baxter_sim.spheres.SphereModel.uncertain`: lower bounds on every
pair's distance (arm objects covered by spheres, exact distances to the body meshes on a grid, see
:func:`~baxter_sim.spherefit.distance_bound`). A pair whose bound exceeds the margin cannot collide
in coal's test; coal tests the others (96% of the retargeter's checks need none: 16-22 us a check,
and a batch of points (:meth:`SelfCollision.collisions`, the path checks) ~10 us a point).
:meth:`SelfCollision.colliding_pairs`, which names the pairs, runs a broad phase on bounding spheres
(numpy) and coal on the pairs whose spheres come within the margin; all agree with the exhaustive
test (``test_retarget.py``, ``test_spheres.py``).
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from .robot import ARM_JOINTS, Baxter, arm_joint_names
from .spherefit import bvh_mesh

DEFAULT_MARGIN = 0.01  #: m; objects closer than this count as colliding
#: coal's broad phase used by :meth:`SelfCollision.in_collision`: for Baxter's 41 objects the
#: all-pairs AABB test was fastest (18 us against 23 us for sweep-and-prune and 26 us for the
#: dynamic AABB tree per collision-free configuration, this 2-core CPU)
BROAD_PHASE = pin.BroadPhaseManager_NaiveCollisionManager


def _local_bounding_sphere(geom) -> tuple[np.ndarray, float]:
    """Centre (in the object's own frame, m) and radius (m) of a sphere enclosing ``geom``."""
    g = geom.geometry
    kind = type(g).__name__
    if kind == "Sphere":
        return np.zeros(3), float(g.radius)
    if kind == "Cylinder":
        return np.zeros(3), float(np.hypot(g.radius, g.halfLength))
    if kind == "Capsule":
        return np.zeros(3), float(g.radius + g.halfLength)
    g.computeLocalAABB()
    aabb = g.aabb_local
    lo, hi = np.array(aabb.min_), np.array(aabb.max_)
    return (lo + hi) / 2.0, float(np.linalg.norm(hi - lo) / 2.0)


def _as_obb_mesh(g):
    """The same triangle mesh as ``g`` (a coal BVH model), in an OBB hierarchy.

    Pinocchio loads meshes as OBBRSS hierarchies; for collision tests with a security
    margin the OBB hierarchy of the same triangles gives the same answers (checked in
    ``test_retarget.py``) in less time: Baxter's torso (9,159 triangles) and pedestal
    meshes made the per-frame check ~35% slower as OBBRSS on retargeted dataset frames.
    """
    return bvh_mesh(g, coal.BVHModelOBB)


class SelfCollision:
    """Arm-arm and arm-body collision checks for configurations of Pinocchio's model.

    ``obb_meshes`` (default) replaces each OBBRSS mesh of the collision model (a copy;
    the robot's stays as loaded) by the same triangles in an OBB hierarchy (see
    :func:`_as_obb_mesh`).
    """

    def __init__(self, robot: Baxter, margin: float = DEFAULT_MARGIN, obb_meshes: bool = True, certify: bool = True):
        if robot.collision_model is None:
            raise ValueError("SelfCollision needs a Baxter loaded with its collision model")
        self.model = robot.model
        self.data = robot.model.createData()
        self.geom_model = robot.collision_model.copy()  # our own pairs; the shared model stays as loaded
        if obb_meshes:
            for o in self.geom_model.geometryObjects:
                if isinstance(o.geometry, coal.BVHModelOBBRSS):
                    o.geometry = _as_obb_mesh(o.geometry)
        self.margin = float(margin)
        m, gm = self.model, self.geom_model
        side_of_joint = {}
        for side in ("right", "left"):
            chain = [m.getJointId(n) for n in arm_joint_names(side)]
            for jid in range(1, m.njoints):
                if any(c in m.supports[jid] for c in chain):
                    side_of_joint[jid] = side
        objs = list(gm.geometryObjects)
        group = [side_of_joint.get(o.parentJoint, "body") for o in objs]

        def adjacent(a, b) -> bool:
            ja, jb = objs[a].parentJoint, objs[b].parentJoint
            return ja == jb or m.parents[ja] == jb or m.parents[jb] == ja

        candidates = []
        for a in range(len(objs)):
            for b in range(a + 1, len(objs)):
                ga, gb = group[a], group[b]
                if ga == gb or adjacent(a, b):
                    continue  # same arm / both body / adjacent links
                candidates.append((a, b))
        for a, b in candidates:
            gm.addCollisionPair(pin.CollisionPair(a, b))
        self.geom_data = gm.createData()
        self._set_margin()
        # drop pairs already (nearly) touching at the neutral configuration
        q0 = pin.neutral(m)
        pin.updateGeometryPlacements(m, self.data, gm, self.geom_data, q0)
        touching = [k for k in range(len(gm.collisionPairs)) if pin.computeCollision(gm, self.geom_data, k)]
        for k in sorted(touching, reverse=True):
            gm.removeCollisionPair(gm.collisionPairs[k])
        self.geom_data = gm.createData()
        self._set_margin()
        self.pairs = [(p.first, p.second) for p in gm.collisionPairs]
        self.pair_names = [(objs[a].name, objs[b].name) for a, b in self.pairs]
        # broad phase: bounding spheres in each object's parent-joint frame
        self._centres_local = np.empty((len(objs), 3))
        self._radii = np.empty(len(objs))
        self._parent = np.array([o.parentJoint for o in objs])
        for i, o in enumerate(objs):
            c, r = _local_bounding_sphere(o)
            self._centres_local[i] = o.placement.act(c)
            self._radii[i] = r
        pa = np.array([a for a, _ in self.pairs], dtype=int)
        pb = np.array([b for _, b in self.pairs], dtype=int)
        self._pa, self._pb = pa, pb
        self._reach = self._radii[pa] + self._radii[pb] + self.margin
        self._by_margin: dict = {}
        self._manager = BROAD_PHASE(m, gm, self.geom_data)
        #: the certificate of :meth:`in_collision` (:meth:`~baxter_sim.spheres.SphereModel.uncertain`), or None
        self.spheres = None
        if certify:
            from .spheres import SphereModel, arm_chains

            arm = np.array([robot.q_index(n) for n in ARM_JOINTS])
            self._arm_q, self._other_q = arm, np.setdiff1d(np.arange(m.nq), arm)
            self._other_neutral = q0[self._other_q]
            self.spheres = SphereModel(self, *arm_chains(m))
        self.certified = 0  #: checks that :meth:`in_collision` answered from the certificate alone

    def _set_margin(self) -> None:
        for req in self.geom_data.collisionRequests:
            req.security_margin = self.margin

    def _data_for(self, margin: float | None):
        """(geometry data whose collision requests use ``margin`` (m), sphere reach per pair
        (m), broad-phase manager over that data), made once per value."""
        if margin is None or margin == self.margin:
            return self.geom_data, self._reach, self._manager
        key = float(margin)
        if key not in self._by_margin:
            gd = self.geom_model.createData()
            for req in gd.collisionRequests:
                req.security_margin = key
            self._by_margin[key] = (gd, self._radii[self._pa] + self._radii[self._pb] + key,
                                    BROAD_PHASE(self.model, self.geom_model, gd))
        return self._by_margin[key]

    # -- queries ----------------------------------------------------------------------
    def _sphere_centres(self) -> np.ndarray:
        """World centres (n_objects, 3) of the bounding spheres; needs forward kinematics done."""
        H = np.array(self.data.oMi)[self._parent]  # (n_objects, 4, 4) parent-joint placements
        return np.einsum("nij,nj->ni", H[:, :3, :3], self._centres_local) + H[:, :3, 3]

    def colliding_pairs(self, q: np.ndarray, first_only: bool = False, margin: float | None = None) -> list[tuple[str, str]]:
        """Names of the object pairs closer than the margin (m) at ``q`` (Pinocchio's q).

        ``margin`` defaults to the checker's own; the retargeter repairs with a larger
        one so that a repaired frame is not left on the boundary of the checked margin.
        """
        m, d, gm = self.model, self.data, self.geom_model
        gd, reach, _ = self._data_for(margin)
        pin.forwardKinematics(m, d, q)
        c = self._sphere_centres()
        dist = np.linalg.norm(c[self._pa] - c[self._pb], axis=1)
        near = np.flatnonzero(dist < reach)
        if near.size == 0:
            return []
        pin.updateGeometryPlacements(m, d, gm, gd)
        out = []
        for k in near:
            if pin.computeCollision(gm, gd, int(k)):
                out.append(self.pair_names[k])
                if first_only:
                    break
        return out

    def in_collision(self, q: np.ndarray, margin: float | None = None) -> bool:
        """True when any checked pair is closer than the margin (m) at ``q`` (Pinocchio's q).

        With the certificate (``certify``, and the joints other than the arms' at neutral, as the sphere model
        has them): coal tests only the pairs that the sphere model's lower bounds do not show to be farther apart
        than the margin (:meth:`~baxter_sim.spheres.SphereModel.uncertain`); a bound cannot exceed the distance
        coal measures, so the answer is coal's (``test_spheres.py`` also checks it against the exhaustive test).
        Otherwise coal's broad phase over all pairs."""
        gd, _, manager = self._data_for(margin)
        if self.spheres is not None and np.array_equal(q[self._other_q], self._other_neutral):
            near = self.spheres.uncertain(q[self._arm_q], self.margin if margin is None else margin)
            if len(near) == 0:
                self.certified += 1
                return False
            gm = self.geom_model
            pin.updateGeometryPlacements(self.model, self.data, gm, gd, q)
            return any(pin.computeCollision(gm, gd, int(k)) for k in near)
        return bool(pin.computeCollisions(self.model, self.data, manager, q, True))

    def certified_clear(self, Q: np.ndarray, margin: float | None = None) -> np.ndarray:
        """(N,) bool: the rows of ``Q`` (N, nq) that the certificate alone shows to be farther than the margin (m)
        from any collision (False: coal has to be asked, or there is no certificate)."""
        Q = np.asarray(Q, dtype=float).reshape(-1, self.model.nq)
        clear = np.zeros(len(Q), dtype=bool)
        if self.spheres is not None and len(Q):
            ok = (Q[:, self._other_q] == self._other_neutral).all(axis=1)
            clear[ok] = ~self.spheres.uncertain_rows(Q[ok][:, self._arm_q], self.margin if margin is None else margin)
            self.certified += int(clear.sum())
        return clear

    def collisions(self, Q: np.ndarray, margin: float | None = None, first: bool = False) -> np.ndarray:
        """(N,) bool: :meth:`in_collision` of each row of ``Q`` (N, nq), the certificate of all rows in one call;
        ``first``: rows after the first colliding one are left False (not checked)."""
        Q = np.asarray(Q, dtype=float).reshape(-1, self.model.nq)
        out = np.zeros(len(Q), dtype=bool)
        for i in np.flatnonzero(~self.certified_clear(Q, margin)):
            out[i] = self.in_collision(Q[i], margin)
            if first and out[i]:
                break
        return out

    def first_collision(self, q: np.ndarray, margin: float | None = None) -> list[tuple[str, str]]:
        """[] when ``q`` is collision-free, else the names of one colliding pair (the fast
        test first; the pair is named only when there is one)."""
        if not self.in_collision(q, margin):
            return []
        return self.colliding_pairs(q, first_only=True, margin=margin)

    def in_collision_exhaustive(self, q: np.ndarray, margin: float | None = None) -> bool:
        """The same test without a broad phase: coal on every pair (for checking the checker)."""
        gd = self._data_for(margin)[0]
        return bool(pin.computeCollisions(self.model, self.data, self.geom_model, gd, q, True))

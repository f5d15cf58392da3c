"""pybullet's self-contact report of the simulated Baxter: which link pairs touch now. A report
for the benches and the tests (physics ignores self-contacts, as a real Baxter's controller would
not stop); the bridge's safety check is the mesh checker of :mod:`baxter_sim.safety`.

:class:`SelfContactReport` finds the pairs that count once, on first use (a few hundred
``getClosestPoints`` over two poses), so a simulator that never asks pays nothing.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from .native import pybullet as p
from .poses import resolve_pose


@dataclass(frozen=True)
class SelfContact:
    link_a: str
    link_b: str
    distance: float  #: m, <= 0 (penetration)


class SelfContactReport:
    """Self-contacts of ``robot`` (a pybullet body on ``client``); ``joints``: its movable joints'
    pybullet indices in the order of ``limits``."""

    def __init__(self, client: int, robot: int, joints: list[int], limits):
        self._client, self._robot, self._joints, self._limits = client, robot, joints, limits
        self._pairs: set[tuple[int, int]] | None = None
        c = client
        self._link_names = {-1: p.getBodyInfo(robot, physicsClientId=c)[0].decode()}
        for j in range(p.getNumJoints(robot, physicsClientId=c)):
            self._link_names[j] = p.getJointInfo(robot, j, physicsClientId=c)[12].decode()

    @property
    def pairs(self) -> set[tuple[int, int]]:
        """Link pairs whose contact counts as a self-contact (found on first use).

        Excluded, as MoveIt's setup assistant does for its collision matrix: links joined by
        fixed joints (one rigid body); rigid bodies at most two movable joints apart in the
        kinematic tree (adjacent links, and e.g. wrist vs. upper forearm, whose convex
        collision hulls overlap in ordinary poses though the joint limits keep the real
        links apart); and pairs already touching in the all-zero and the neutral pose (the
        torso and the shoulders; the wrist and the upper forearm's cover, whose hulls
        overlap by 1.2 cm at rest).
        """
        if self._pairs is None:
            self._pairs = set(self._candidates())
        return self._pairs

    def _candidates(self) -> list[tuple[int, int]]:
        c, robot = self._client, self._robot
        nj = p.getNumJoints(robot, physicsClientId=c)
        parent = {j: p.getJointInfo(robot, j, physicsClientId=c)[16] for j in range(nj)}
        fixed = {j: p.getJointInfo(robot, j, physicsClientId=c)[2] == p.JOINT_FIXED for j in range(nj)}

        def group(link: int) -> int:  # the root link of the rigid body containing ``link``
            while link >= 0 and fixed[link]:
                link = parent[link]
            return link

        def ancestors(g: int) -> list[int]:  # g, its parent body, grandparent body, ...
            out = [g]
            while g >= 0:
                g = group(parent[g])
                out.append(g)
            return out

        def joints_apart(ga: int, gb: int) -> int:  # movable joints between two bodies
            aa, ab = ancestors(ga), ancestors(gb)
            common = next(x for x in aa if x in ab)
            return aa.index(common) + ab.index(common)

        links = [j for j in range(-1, nj) if p.getCollisionShapeData(robot, j, physicsClientId=c)]
        saved = [p.getJointState(robot, j, physicsClientId=c)[:2] for j in self._joints]
        touching_at_rest = set()
        for pose in ("zero", "neutral"):
            for j, q in zip(self._joints, resolve_pose(pose, self._limits)):
                p.resetJointState(robot, j, q, 0.0, physicsClientId=c)
            touching_at_rest |= {tuple(sorted((cp[3], cp[4]))) for cp in
                                 p.getClosestPoints(robot, robot, 0.0, physicsClientId=c)}
        for j, (q, v) in zip(self._joints, saved):
            p.resetJointState(robot, j, q, v, physicsClientId=c)
        pairs = []
        for a, b in itertools.combinations(sorted(links), 2):
            if joints_apart(group(a), group(b)) <= 2:
                continue
            if (a, b) in touching_at_rest:
                continue
            pairs.append((a, b))
        return pairs

    def now(self, margin: float = 0.0) -> list[SelfContact]:
        """Pairs of non-adjacent robot links in contact (closer than ``margin`` m) now, closest per pair.

        pybullet collides the convex hull of each link's mesh, so this over-reports: the
        pedestal's hull (its feet span 0.84 m) reaches up to the hands when the arms hang
        down, and the torso's hull meets the upper elbows.
        """
        pairs = self.pairs
        best: dict[tuple[str, str], SelfContact] = {}
        for cp in p.getClosestPoints(self._robot, self._robot, margin, physicsClientId=self._client):
            a, b = sorted((cp[3], cp[4]))
            if (a, b) in pairs:
                sc = SelfContact(self._link_names[a], self._link_names[b], float(cp[8]))
                k = (sc.link_a, sc.link_b)
                if k not in best or sc.distance < best[k].distance:
                    best[k] = sc
        return sorted(best.values(), key=lambda s: (s.link_a, s.link_b))

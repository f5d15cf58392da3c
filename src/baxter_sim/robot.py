"""Baxter from the installed example-robot-data package, loaded with Pinocchio.

Joint names, position limits (rad or m), velocity limits (rad/s or m/s) and effort
limits come from the URDF. The two arms are 7-DOF chains s0 s1 e0 e1 w0 w1 w2.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .urdf import baxter_urdf_path, package_share_dir

ARM_JOINT_SUFFIXES = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
ARMS = ("right", "left")
HEAD_JOINT = "head_pan"


def arm_joint_names(side: str) -> tuple[str, ...]:
    if side not in ARMS:
        raise ValueError(f"arm must be 'right' or 'left', got {side!r}")
    return tuple(f"{side}_{s}" for s in ARM_JOINT_SUFFIXES)


#: The 14 arm joints in the order the suite uses for trajectories: right arm, then left.
ARM_JOINTS: tuple[str, ...] = arm_joint_names("right") + arm_joint_names("left")


@dataclass(frozen=True)
class JointLimits:
    names: tuple[str, ...]
    lower: np.ndarray  #: rad or m
    upper: np.ndarray  #: rad or m
    velocity: np.ndarray  #: rad/s or m/s
    effort: np.ndarray  #: N m or N

    def index(self, name: str) -> int:
        return self.names.index(name)

    def subset(self, names) -> "JointLimits":
        idx = [self.index(n) for n in names]
        return JointLimits(tuple(names), self.lower[idx], self.upper[idx], self.velocity[idx], self.effort[idx])


class Baxter:
    """Pinocchio model, data and collision model of Baxter (fixed base at the pedestal)."""

    def __init__(self, with_collision: bool = True):
        urdf = str(baxter_urdf_path())
        if with_collision:
            # the collision meshes only: nothing here uses the visual ones, which cost 4 s to load
            self.model, self.collision_model = pin.buildModelsFromUrdf(
                urdf, package_dirs=[str(package_share_dir())], geometry_types=pin.GeometryType.COLLISION
            )
        else:
            self.model = pin.buildModelFromUrdf(urdf)
            self.collision_model = None
        self.data = self.model.createData()
        names, lo, hi, vel, eff = [], [], [], [], []
        for jid in range(1, self.model.njoints):
            j = self.model.joints[jid]
            if j.nq != 1:
                continue
            names.append(self.model.names[jid])
            lo.append(self.model.lowerPositionLimit[j.idx_q])
            hi.append(self.model.upperPositionLimit[j.idx_q])
            vel.append(self.model.velocityLimit[j.idx_v])
            eff.append(self.model.effortLimit[j.idx_v])
        #: every movable joint, URDF order (head_pan, left arm, left fingers, right arm, right fingers)
        self.limits = JointLimits(tuple(names), *(np.array(a, dtype=float) for a in (lo, hi, vel, eff)))
        self.joint_names = self.limits.names

    def q_index(self, name: str) -> int:
        """Index of joint ``name`` in Pinocchio's configuration vector q."""
        jid = self.model.getJointId(name)
        if jid >= self.model.njoints:
            raise KeyError(f"Baxter has no joint named {name!r}")
        return self.model.joints[jid].idx_q

    def neutral(self) -> np.ndarray:
        return pin.neutral(self.model)


@functools.lru_cache(maxsize=2)
def load_baxter(with_collision: bool = True) -> Baxter:
    """A shared, cached :class:`Baxter` (treat its model as read-only)."""
    return Baxter(with_collision)


@functools.lru_cache(maxsize=1)
def joint_limits() -> JointLimits:
    """The URDF limits of every movable Baxter joint (no collision meshes loaded)."""
    return load_baxter(with_collision=False).limits

"""The Text2Action pose vector and the 8-joint upper-body skeleton it encodes.

Numpy only: importing this module never imports torch, so the robot side can use it.

Frame convention (documented here once, used everywhere in the project)
------------------------------------------------------------------------
The dataset's 3-D coordinates form a right-handed frame with **x forward** (the way
the person faces), **y to the person's left** and **z up** -- the ROS convention of
REP 103. Units are the dataset's own (bone lengths about 0.6-0.9 "units"); only the
directions are physical, the lengths are the authors' fixed viewer lengths.

One frame is 24 numbers. Reshaped row by row to (8, 3):

====  =========================================================
row   meaning
====  =========================================================
0     p1: the neck position, relative (zero at frame index 1)
1     v1: unit direction neck -> head
2     v2: unit direction neck -> right shoulder   (arm "A")
3     v3: unit direction right shoulder -> right elbow
4     v4: unit direction right elbow -> right wrist
5     v5: unit direction neck -> left shoulder    (arm "B")
6     v6: unit direction left shoulder -> left elbow
7     v7: unit direction left elbow -> left wrist
====  =========================================================

Joints, in the order returned by :func:`pose_to_joints`: head, neck, right shoulder,
right elbow, right wrist, left shoulder, left elbow, left wrist.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

POSE_DIM = 24  #: values of one pose vector
NUM_FRAMES = 32  #: frames of one action (3.2 s at 10 fps)
#: most frames a pose sequence may have: 32 s at 10 frames/s (a generated action has 32); defined with the
#: pose vector, so that what only checks a sequence's size (t2a_ros.convert, in the language node, the viewer
#: and say) imports neither the retargeter nor the robot model
MAX_FRAMES = 320
NUM_JOINTS = 8
NUM_BONES = 7

JOINT_NAMES: tuple[str, ...] = (
    "head",
    "neck",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
)

#: The authors' viewer bone lengths for v1..v7.
DEFAULT_BONE_LENGTHS: tuple[float, ...] = (0.6, 0.7, 0.9, 0.9, 0.7, 0.9, 0.9)

#: For bone k (v_{k+1}): (index of the parent joint, index of the child joint)
#: in :data:`JOINT_NAMES` order.
BONES: tuple[tuple[int, int], ...] = (
    (1, 0),  # v1 neck -> head
    (1, 2),  # v2 neck -> right shoulder
    (2, 3),  # v3 right shoulder -> right elbow
    (3, 4),  # v4 right elbow -> right wrist
    (1, 5),  # v5 neck -> left shoulder
    (5, 6),  # v6 left shoulder -> left elbow
    (6, 7),  # v7 left elbow -> left wrist
)

_EPS = 1e-12


def _check_pose(poses: np.ndarray) -> np.ndarray:
    poses = np.asarray(poses)
    if poses.ndim == 0 or poses.shape[-1] != POSE_DIM:
        raise ValueError(
            f"pose vectors must have a last axis of {POSE_DIM} values, got shape {poses.shape}"
        )
    return poses


def _check_lengths(bone_lengths: Sequence[float]) -> np.ndarray:
    lengths = np.asarray(bone_lengths, dtype=np.float64)
    if lengths.shape != (NUM_BONES,):
        raise ValueError(f"bone_lengths needs {NUM_BONES} values, got {lengths.shape}")
    if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise ValueError(f"bone lengths must be finite and positive, got {lengths.tolist()}")
    return lengths


def bone_vectors(poses: np.ndarray) -> np.ndarray:
    """The seven bone directions v1..v7 of each frame, shape (..., 7, 3), as stored."""
    poses = _check_pose(poses)
    return poses.reshape(poses.shape[:-1] + (NUM_JOINTS, 3))[..., 1:, :]


def normalize_pose(poses: np.ndarray) -> np.ndarray:
    """Re-normalise the bone vectors v1..v7 to unit length; p1 is kept as is.

    A zero-length bone (impossible in the data, possible in a network output) becomes
    the unit vector it is closest to in the data's mean skeleton direction -- here
    simply +z for the head and -z for the others -- so the result is always valid.
    """
    poses = _check_pose(poses)
    dtype = poses.dtype if np.issubdtype(poses.dtype, np.floating) else np.float64
    out = np.array(poses, dtype=dtype, copy=True)
    j = out.reshape(out.shape[:-1] + (NUM_JOINTS, 3))
    v = j[..., 1:, :]
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    fallback = np.zeros((NUM_BONES, 3), dtype=dtype)
    fallback[:, 2] = -1.0
    fallback[0, 2] = 1.0
    degenerate = norm < 1e-8
    v[...] = np.where(degenerate, fallback, v / np.maximum(norm, _EPS))
    return out


def pose_to_joints(
    poses: np.ndarray, bone_lengths: Sequence[float] = DEFAULT_BONE_LENGTHS
) -> np.ndarray:
    """Rebuild the 8 joint positions from pose vectors.

    ``poses`` is (24,), (T, 24) or (N, T, 24) (any leading shape); the result is
    (..., 8, 3) in :data:`JOINT_NAMES` order. Bone vectors are re-normalised first.
    """
    lengths = _check_lengths(bone_lengths)
    p = normalize_pose(poses).astype(np.float64)
    rows = p.reshape(p.shape[:-1] + (NUM_JOINTS, 3))
    joints = np.empty_like(rows)
    joints[..., 1, :] = rows[..., 0, :]  # neck = p1
    for k, (parent, child) in enumerate(BONES):
        joints[..., child, :] = joints[..., parent, :] + lengths[k] * rows[..., k + 1, :]
    return joints


def joints_to_pose(joints: np.ndarray) -> np.ndarray:
    """The inverse of :func:`pose_to_joints`: (..., 8, 3) joints to (..., 24) pose vectors.

    Bone lengths are discarded (only unit directions are kept), so any skeleton with
    the same directions maps to the same pose.
    """
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim < 2 or joints.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (..., {NUM_JOINTS}, 3), got {joints.shape}")
    rows = np.empty_like(joints)
    rows[..., 0, :] = joints[..., 1, :]
    for k, (parent, child) in enumerate(BONES):
        d = joints[..., child, :] - joints[..., parent, :]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        if np.any(n < 1e-12):
            raise ValueError(f"bone {JOINT_NAMES[parent]}->{JOINT_NAMES[child]} has zero length")
        rows[..., k + 1, :] = d / n
    return rows.reshape(joints.shape[:-2] + (POSE_DIM,))


def motion_energy(poses: np.ndarray) -> float:
    """Mean frame-to-frame change of the bone vectors (L2 over the 21 bone values).

    ``poses`` is (T, 24) or (N, T, 24). This is the "dynamics" figure the model card
    compares between real data, the GAN and the likelihood baseline.
    """
    poses = _check_pose(poses)
    if poses.ndim < 2 or poses.shape[-2] < 2:
        raise ValueError("motion_energy needs at least two frames")
    v = bone_vectors(poses).reshape(poses.shape[:-1] + (NUM_BONES * 3,))
    d = np.diff(v, axis=-2)
    return float(np.linalg.norm(d, axis=-1).mean())

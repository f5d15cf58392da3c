"""Quality figures for generated actions (numpy only).

* :func:`sample_diversity`: mean pairwise L2 distance between samples of one sentence
  drawn under different z (flattened 32x24 actions), averaged over sentences.
* :func:`within_group_distance`: the same figure for real clips sharing one caption
  group -- the yardstick for diversity (9.72 on the authors' data).
* :func:`motion_energy`: mean frame-to-frame change of the bone vectors.
"""

from __future__ import annotations

import numpy as np

from .pose import JOINT_NAMES, pose_to_joints
from .pose import motion_energy as _motion_energy

_J = {name: i for i, name in enumerate(JOINT_NAMES)}


def _mean_pairwise(x: np.ndarray) -> tuple[float, int]:
    """Sum and count of pairwise L2 distances between the rows of x (K, D)."""
    k = len(x)
    if k < 2:
        return 0.0, 0
    sq = (x ** 2).sum(1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2 * x @ x.T, 0.0)
    iu = np.triu_indices(k, 1)
    return float(np.sqrt(d2[iu]).sum()), len(iu[0])


def sample_diversity(samples: np.ndarray) -> float:
    """samples (S, K, T, 24): K samples of each of S sentences -> mean pairwise distance."""
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 4 or samples.shape[1] < 2:
        raise ValueError(f"need (sentences, >=2 samples, T, 24), got {samples.shape}")
    flat = samples.reshape(samples.shape[0], samples.shape[1], -1)
    tot = cnt = 0
    for s in flat:
        a, b = _mean_pairwise(s)
        tot, cnt = tot + a, cnt + b
    return tot / cnt


def within_group_distance(clips) -> float:
    """Mean pairwise distance between real clips of one caption group, over all such pairs."""
    groups: dict[int, list[np.ndarray]] = {}
    for c in clips:
        groups.setdefault(c.group, []).append(np.asarray(c.action, np.float64).ravel())
    tot = cnt = 0
    for acts in groups.values():
        a, b = _mean_pairwise(np.stack(acts))
        tot, cnt = tot + a, cnt + b
    if not cnt:
        raise ValueError("no caption group has two clips")
    return tot / cnt


def motion_energy(actions: np.ndarray) -> float:
    """Mean frame-to-frame change of the bone vectors of (N, T, 24) actions."""
    return _motion_energy(np.asarray(actions))


def _joints(actions: np.ndarray) -> np.ndarray:
    return pose_to_joints(np.asarray(actions, np.float64))


def hand_to_head(actions: np.ndarray) -> np.ndarray:
    """(N,) closest approach of either wrist to the head over each (T, 24) action, in the
    authors' viewer's bone-length units (upper arm 0.9): drinking and eating bring it down."""
    j = _joints(actions)
    head = j[..., _J["head"], :]
    d = np.minimum(np.linalg.norm(j[..., _J["right_wrist"], :] - head, axis=-1),
                   np.linalg.norm(j[..., _J["left_wrist"], :] - head, axis=-1))
    return d.min(-1)


def hand_raise(actions: np.ndarray) -> np.ndarray:
    """(N,) highest height of either wrist above its own shoulder over each action (same units):
    positive when a hand is raised above the shoulder, as in waving."""
    j = _joints(actions)[..., 2]  # heights (z up)
    up = np.maximum(j[..., _J["right_wrist"]] - j[..., _J["right_shoulder"]],
                    j[..., _J["left_wrist"]] - j[..., _J["left_shoulder"]])
    return up.max(-1)

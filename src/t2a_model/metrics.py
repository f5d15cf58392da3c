"""Every figure computed on actions or on their features, used by the evaluation (:mod:`t2a_model.evaluate`),
the matcher's validation (:mod:`t2a_model.matching`) and training (numpy and scipy only).

Raw actions:

* :func:`sample_diversity`: mean pairwise L2 distance between samples of one sentence
  drawn under different z (flattened 32x24 actions), averaged over sentences.
* :func:`within_group_distance`: the same figure for real clips sharing one caption
  group -- the yardstick for diversity (:data:`REAL_WITHIN_GROUP_DISTANCE` on the authors' data).
* :func:`sentence_spread`: each sentence's samples' mean pairwise distance (the same figure per sentence);
  :func:`novelty`: RMS distance of an action to its nearest training clip (0: a copy).
* :func:`motion_energy`: mean frame-to-frame change of the bone vectors; :func:`asymmetry`,
  :func:`hand_to_head`, :func:`hand_raise`.

Motion and text features (Guo et al. 2022): :func:`frechet_distance`, :func:`r_precision` with the
candidates of :func:`draw_distractors`, :func:`diversity`, :func:`multimodality`; the captions of a
split and their caption groups (:func:`sentence_groups`, :func:`real_pairs`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .pose import JOINT_NAMES, bone_vectors, pose_to_joints
from .pose import motion_energy as _motion_energy

_J = {name: i for i, name in enumerate(JOINT_NAMES)}
NUM_CANDIDATES = 32  #: R-precision: the true caption and 31 others (Guo et al.)
DIVERSITY_FRACTION = 0.30  #: the diversity target: at least this fraction of real clips' within-group distance
#: :func:`within_group_distance` of all 2,337 clips of the authors' data (its README): for checks that
#: run without the data; with the data, compute it.
REAL_WITHIN_GROUP_DISTANCE = 9.72


def mean_pairwise(x: np.ndarray) -> tuple[float, int]:
    """Sum and count of pairwise L2 distances between the rows of x (K, D)."""
    k = len(x)
    if k < 2:
        return 0.0, 0
    sq = (x ** 2).sum(1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2 * x @ x.T, 0.0)
    iu = np.triu_indices(k, 1)
    return float(np.sqrt(d2[iu]).sum()), len(iu[0])


def sample_diversity(samples: np.ndarray) -> float:
    """samples (S, K, T, 24): K samples of each of S sentences -> mean pairwise distance (every sentence
    has as many pairs, so this is the mean of :func:`sentence_spread`)."""
    return float(sentence_spread(samples).mean())


def within_group_distance(clips) -> float:
    """Mean pairwise distance between real clips of one caption group, over all such pairs."""
    groups: dict[int, list[np.ndarray]] = {}
    for c in clips:
        groups.setdefault(c.group, []).append(np.asarray(c.action, np.float64).ravel())
    tot = cnt = 0
    for acts in groups.values():
        a, b = mean_pairwise(np.stack(acts))
        tot, cnt = tot + a, cnt + b
    if not cnt:
        raise ValueError("no caption group has two clips")
    return tot / cnt


def sentence_spread(samples: np.ndarray) -> np.ndarray:
    """samples (S, K, T, 24) -> (S,) mean pairwise distance of each sentence's K samples (the per-sentence
    spread; compare with :func:`within_group_distance` of real clips)."""
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 4 or samples.shape[1] < 2:
        raise ValueError(f"need (sentences, >=2 samples, T, 24), got {samples.shape}")
    flat = samples.reshape(samples.shape[0], samples.shape[1], -1)
    return np.array([tot / cnt for tot, cnt in map(mean_pairwise, flat)])


def novelty(actions: np.ndarray, training: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """(N,) RMS distance (per value of the 32 x 24 action) of each of ``actions`` (N, T, 24) to its nearest
    training clip of ``training`` (M, T, 24): 0 for a copy of a training clip. What stops a model from
    returning its exemplar unchanged; real held-out clips give the scale."""
    a = np.asarray(actions, np.float64).reshape(len(actions), -1)
    b = np.asarray(training, np.float64).reshape(len(training), -1)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"actions {np.shape(actions)} and training clips {np.shape(training)} differ in shape")
    bb = (b ** 2).sum(1)
    out = np.empty(len(a))
    for i in range(0, len(a), chunk):
        x = a[i:i + chunk]
        d2 = (x ** 2).sum(1)[:, None] + bb[None, :] - 2 * x @ b.T
        out[i:i + chunk] = np.sqrt(np.maximum(d2.min(1), 0.0) / a.shape[1])
    return out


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


# -- the paper's own claims --------------------------------------------------------------
def asymmetry(actions: np.ndarray) -> float:
    """Mean over frames of || right-arm bones - mirrored left-arm bones || (v2..v4 vs v5..v7)."""
    v = bone_vectors(np.asarray(actions, np.float64))
    right, left = v[..., 1:4, :], v[..., 4:7, :] * np.array([1.0, -1.0, 1.0])
    return float(np.linalg.norm(right - left, axis=-1).mean())


# -- Guo et al. 2022 metrics on feature vectors -----------------------------------------------
def _features(x, name: str, min_rows: int = 1) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or len(x) < min_rows:
        raise ValueError(f"{name} must be (N >= {min_rows}, D) features, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or inf")
    return x


def frechet_distance(a: np.ndarray, b: np.ndarray, eps: float = 1e-6) -> float:
    """||mu_a - mu_b||^2 + tr(S_a + S_b - 2 (S_a S_b)^(1/2)) of two (N, D) feature sets.

    The matrix square root is scipy.linalg.sqrtm; if it is not finite (singular product) it is
    retaken with eps added to both diagonals, and a negligible imaginary part is dropped.
    """
    import scipy.linalg

    a, b = _features(a, "a", 2), _features(b, "b", 2)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"feature sizes differ: {a.shape[1]} and {b.shape[1]}")
    mu1, mu2 = a.mean(0), b.mean(0)
    s1, s2 = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))
    covmean = scipy.linalg.sqrtm(s1 @ s2)
    if not np.all(np.isfinite(covmean)):
        off = np.eye(len(s1)) * eps
        covmean = scipy.linalg.sqrtm((s1 + off) @ (s2 + off))
    if np.iscomplexobj(covmean):
        imag = np.abs(np.diagonal(covmean).imag).max()
        if imag > 1e-3 * max(1.0, np.abs(np.trace(covmean))):
            raise ValueError(f"sqrtm of the covariance product has a large imaginary part ({imag:.3g})")
        covmean = covmean.real
    d = mu1 - mu2
    return float(max(d @ d + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean), 0.0))


def r_precision(motion: np.ndarray, texts: np.ndarray, true_index: np.ndarray, distractors: np.ndarray,
                top_k: int = 3, seed: int = 0, item_groups: np.ndarray | None = None, bootstrap: int = 200) -> dict:
    """R-precision top-1..top_k and matching distance.

    ``motion`` (N, D): one feature per motion; ``texts`` (S, D): caption features;
    ``true_index`` (N,): each motion's caption; ``distractors`` (N, C-1): the other candidate
    captions. A motion's rank is the number of candidates closer than its caption; candidates
    exactly as close (identical caption features) are ranked in random order (``seed``).
    With ``item_groups`` (N,), the caption group of each motion, ``r_precision_top<k>_std`` is
    the standard deviation over ``bootstrap`` resamplings of the caption groups (the unit that
    varies: a split has only ~15 of them).
    """
    motion, texts = _features(motion, "motion"), _features(texts, "texts")
    true_index, distractors = np.asarray(true_index, np.int64), np.asarray(distractors, np.int64)
    if true_index.shape != (len(motion),) or distractors.ndim != 2 or len(distractors) != len(motion):
        raise ValueError(f"true_index {true_index.shape} and distractors {distractors.shape} must have "
                         f"one row per motion ({len(motion)})")
    if np.any(distractors == true_index[:, None]):
        raise ValueError("a motion's own caption is among its distractors")
    d_true = np.linalg.norm(motion - texts[true_index], axis=1)
    d_other = np.linalg.norm(motion[:, None, :] - texts[distractors], axis=2)
    closer = (d_other < d_true[:, None] - 1e-12).sum(1)
    ties = (np.abs(d_other - d_true[:, None]) <= 1e-12).sum(1)
    rank = closer + np.floor(np.random.default_rng(seed).random(len(d_true)) * (ties + 1)).astype(np.int64)
    out = {f"r_precision_top{k}": float((rank < k).mean()) for k in range(1, top_k + 1)}
    out["matching_distance"] = float(d_true.mean())
    if item_groups is not None:
        item_groups = np.asarray(item_groups)
        if item_groups.shape != (len(motion),):
            raise ValueError(f"item_groups must have one entry per motion, got {item_groups.shape}")
        names, g = np.unique(item_groups, return_inverse=True)
        rng = np.random.default_rng(seed + 1)
        count = np.bincount(g, minlength=len(names)).astype(np.float64)
        for k in range(1, top_k + 1):
            hits = np.bincount(g, weights=(rank < k).astype(np.float64), minlength=len(names))
            draws = rng.integers(len(names), size=(bootstrap, len(names)))
            out[f"r_precision_top{k}_std"] = float(np.std(hits[draws].sum(1) / count[draws].sum(1)))
    return out


def diversity(features: np.ndarray, pairs: int = 300, seed: int = 0) -> float:
    """Mean distance between ``pairs`` random pairs of distinct rows (Guo et al.'s S_d = 300)."""
    f = _features(features, "features", 2)
    rng = np.random.default_rng(seed)
    i = rng.integers(len(f), size=pairs)
    j = (i + rng.integers(1, len(f), size=pairs)) % len(f)  # j != i
    return float(np.linalg.norm(f[i] - f[j], axis=1).mean())


def multimodality(groups: Sequence[np.ndarray]) -> float:
    """Mean pairwise distance among the features of one caption, averaged over captions with >= 2."""
    means = []
    for g in groups:
        g = _features(g, "group")
        s, n = mean_pairwise(g)
        if n:
            means.append(s / n)
    if not means:
        raise ValueError("multimodality needs at least one caption with two or more motions")
    return float(np.mean(means))


# -- captions and candidates for R-precision ----------------------------------------------
def sentence_groups(clips) -> tuple[list[str], list[frozenset]]:
    """The distinct captions of some clips (sorted) and, for each, the caption groups it occurs in."""
    groups: dict[str, set] = {}
    for c in clips:
        for s in c.captions:
            groups.setdefault(s, set()).add(c.group)
    sentences = sorted(groups)
    return sentences, [frozenset(groups[s]) for s in sentences]


def draw_distractors(true_index: np.ndarray, groups: Sequence[frozenset], rng: np.random.Generator,
                     n: int = NUM_CANDIDATES - 1) -> np.ndarray:
    """For each true sentence index, n other sentence indices that share no caption group with it."""
    true_index = np.asarray(true_index, np.int64)
    eligible: dict[int, np.ndarray] = {}
    out = np.empty((len(true_index), n), np.int64)
    for row, s in enumerate(true_index):
        if s not in eligible:
            eligible[s] = np.array([j for j, g in enumerate(groups) if not (g & groups[s])], np.int64)
            if len(eligible[s]) < n:
                raise ValueError(f"only {len(eligible[s])} captions outside the groups of sentence {s}; "
                                 f"R-precision needs {n} distractors (a split with more caption groups)")
        out[row] = rng.choice(eligible[s], n, replace=False)
    return out


def real_pairs(clips, sentences: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(clip index, sentence index) of every caption line of the clips."""
    index = {s: i for i, s in enumerate(sentences)}
    p = np.array([(ci, index[s]) for ci, c in enumerate(clips) for s in c.captions], np.int64)
    return p[:, 0], p[:, 1]

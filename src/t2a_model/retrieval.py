"""Retrieval for the retrieval-augmented G: real training clips of the training captions most like a sentence.

The similarity is the caption lookup's (:class:`t2a_model.nearest.NearestCaptions`: TF-IDF cosine plus
the cosine of IDF-weighted GloVe means), and for a model with ``state_weight`` > 0 (:meth:`ExemplarBank.use_states`)
that weight times the cosine of E's mean sentence states (centred on the training captions' mean): E was
trained to turn sentences into actions, so captions of like motions get like states where their words
differ ("a man drinks coffee" and "a woman sips tea"). For a sentence, :meth:`ExemplarBank.candidates` walks down the
captions by similarity and collects their clips, ``candidates`` of them; each sample then gets ``k`` of
those (:meth:`ExemplarBank.draw`): the first, which G edits, differs between the samples of a sentence
while there are candidates left, as the lookup's draws do.

Training must practise what sampling meets: a held-out sentence comes from a caption group that is not
in the training split, so a training sentence never retrieves clips of a caption group it describes
(``exclude_groups``); otherwise G would learn to copy the clip it is asked to reproduce.

The bank is the training split of the authors' dataset, read from ``$T2A_DATA`` like the lookup's: the
clips are the authors' data, which this repository does not ship.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from .nearest import NearestCaptions

CANDIDATES = 10  #: clips of the most similar captions a sample's exemplars are drawn from


def mean_states(encoder, embedding, sentences: Sequence[str], batch: int = 256) -> np.ndarray:
    """(len(sentences), n): the mean over its words of E's states for each sentence, the sentence state of
    :meth:`ExemplarBank.use_states`. ``encoder`` maps word vectors (B, L, n_e) float32 to states (B, L, n)
    (E in torch or its NumPy twin, so that training and sampling compute the same states); ``embedding``
    is the model's word vectors. A sentence without a known word gets zeros."""
    from .request import pad_batch

    vecs = [embedding.embed(s)[0] for s in sentences]
    order = np.argsort([len(v) for v in vecs], kind="stable")  # batches of like lengths: little padding
    out = None
    for i in range(0, len(order), batch):
        idx = order[i:i + batch]
        e, mask = pad_batch([vecs[j] for j in idx], embedding.dim)
        m = masked_mean(encoder(e), mask)
        if out is None:
            out = np.empty((len(sentences), m.shape[1]))
        out[idx] = m
    return out if out is not None else np.zeros((0, 0))


def masked_mean(h: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(B, n): E's states h (B, L, n) averaged over each sentence's words (``mask`` (B, L)); zeros for none."""
    m = mask[..., None].astype(np.float64)
    return (np.asarray(h, np.float64) * m).sum(1) / np.maximum(m.sum(1), 1)


class ExemplarBank:
    """The training clips and the caption similarity that retrieves them (see the module docstring)."""

    def __init__(self, clips, candidates: int = CANDIDATES):
        if not (isinstance(candidates, int) and candidates >= 1):
            raise ValueError(f"candidates must be a positive integer, got {candidates!r}")
        self.lookup = NearestCaptions(clips, k=candidates)
        self.n_candidates = candidates
        self.actions = self.lookup.actions  # (N, T, 24) float32
        self.groups = np.array([c.group for c in clips])
        # the caption groups each caption describes (a caption can occur in more than one)
        self._groups_of = [set(self.groups[c].tolist()) for c in self.lookup.clips_of]
        self._caption_index = {s: i for i, s in enumerate(self.lookup.sentences)}
        self._states = None  # (encode, weight, mean state, centred unit caption states), see use_states

    def use_states(self, encode, weight: float) -> None:
        """Add ``weight`` times the cosine of sentence states to the similarity: ``encode`` maps a list of
        sentences to their (N, n) states (the mean of E's states over the words); states are centred on the
        mean of the training captions' and compared by cosine. ``weight`` 0 removes the term."""
        weight = float(weight)
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"state weight must be a finite number >= 0, got {weight!r}")
        if not weight:
            self._states = None
            return
        C = np.asarray(encode(self.lookup.sentences), np.float64)
        mean = C.mean(0)
        C = C - mean
        C /= np.maximum(np.linalg.norm(C, axis=1, keepdims=True), 1e-12)
        self._states = (encode, weight, mean, C)

    def similarity(self, sentence: str, state: np.ndarray | None = None) -> np.ndarray:
        """(number of training captions,) the retrieval's similarity of ``sentence`` to each caption;
        ``state``: the sentence's state where the caller has it (else it is encoded)."""
        sim = self.lookup.similarity(sentence)
        if self._states is not None:
            encode, weight, mean, C = self._states
            v = np.asarray(encode([sentence])[0] if state is None else state, np.float64) - mean
            sim = sim + weight * (C @ (v / max(np.linalg.norm(v), 1e-12)))
        return sim

    @classmethod
    def from_dataset(cls, data=None, split_seed: int = 0, **kw) -> "ExemplarBank":
        """The training split of the dataset at ``data`` (default ``$T2A_DATA``), split with ``split_seed``."""
        from .data import load_dataset

        return cls(load_dataset(data, seed=split_seed).split("train"), **kw)

    def groups_described(self, sentence: str) -> set[int]:
        """The caption groups of the bank whose captions include ``sentence`` exactly (empty for a new one)."""
        i = self._caption_index.get(sentence)
        return set() if i is None else set(self._groups_of[i])

    def candidates(self, sentence: str, exclude_groups: Iterable[int] = (), state: np.ndarray | None = None) -> np.ndarray:
        """Clip indices (``candidates`` of them, best first) of the captions most similar to ``sentence``
        (its ``state`` as in :meth:`similarity`), leaving out the clips of ``exclude_groups``."""
        skip = sorted(set(exclude_groups))
        out = self.lookup.candidates(sentence, np.flatnonzero(np.isin(self.groups, skip)).tolist() if skip else (),
                                     similarity=self.similarity(sentence, state))
        if not len(out):
            raise ValueError(f"no clip left to retrieve for {sentence!r} outside caption groups {skip}")
        return out

    def training_candidates(self, sentences: Sequence[str]) -> np.ndarray:
        """(len(sentences), candidates) for sentences of the bank's own captions, each without the caption
        groups it describes (padded by repeating the last candidate where fewer are left)."""
        rows = []
        for s in sentences:
            c = self.candidates(s, self.groups_described(s))
            rows.append(np.pad(c, (0, self.n_candidates - len(c)), mode="edge"))
        return np.stack(rows)

    @staticmethod
    def draw(candidates: np.ndarray, num_samples: int, k: int, rng: np.random.Generator) -> np.ndarray:
        """(num_samples, k) indices into the bank from one sentence's ``candidates`` (R,): sample j's first
        exemplar is the j-th of a random order of the candidates (so a sentence's samples start from
        distinct clips while there are enough), its other k - 1 random distinct others."""
        R = len(candidates)
        if R < 1 or k < 1:
            raise ValueError(f"need at least one candidate and k >= 1, got {R} and {k}")
        order = rng.permutation(R)
        first = order[np.arange(num_samples) % R]
        out = np.empty((num_samples, k), np.int64)
        for j in range(num_samples):
            rest = np.delete(np.arange(R), first[j])
            extra = rng.choice(rest, size=k - 1, replace=len(rest) < k - 1) if k > 1 and len(rest) else \
                np.full(k - 1, first[j])
            out[j] = np.concatenate([[first[j]], extra])
        return candidates[out]

    def exemplars(self, sentence: str, num_samples: int, k: int, rng: np.random.Generator,
                  exclude_groups: Iterable[int] = (), state: np.ndarray | None = None) -> np.ndarray:
        """(num_samples, k, T, 24) float32 exemplar clips for ``num_samples`` samples of a sentence."""
        return self.actions[self.draw(self.candidates(sentence, exclude_groups, state), num_samples, k, rng)]

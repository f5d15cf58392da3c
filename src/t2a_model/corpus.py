"""One split as training reads it: the (action, sentence) pairs of Algorithm 1's minibatches, as tensors.

A clip's action x is one (T_o, 24) tensor; a sentence c is its word vectors, padded to the longest
sentence of a batch with a mask. A pair is (clip index, sentence index); a clip has one pair for each
of its captions.
"""

from __future__ import annotations

import numpy as np
import torch

from .request import pad_batch


class Corpus:
    """The split's sentences as padded embedding tensors and its clips as one action tensor."""

    def __init__(self, clips, emb, device, max_words: int):
        sentences = sorted({s for c in clips for s in c.captions})
        self.sentences = sentences
        index = {s: i for i, s in enumerate(sentences)}
        embs = [emb.embed(s)[0][:max_words] for s in sentences]
        keep = [len(e) > 0 for e in embs]
        self.e = torch.from_numpy(pad_batch(embs, emb.dim)[0]).to(device)
        self.lengths = torch.tensor([len(e) for e in embs], device=device)
        self.actions = torch.from_numpy(np.stack([c.action for c in clips])).to(device)
        self.groups = torch.tensor([c.group for c in clips], device=device)
        self.captions = [[index[s] for s in c.captions if keep[index[s]]] for c in clips]
        self.pairs = np.array([(ci, si) for ci, caps in enumerate(self.captions) for si in caps], dtype=np.int64)

    def epoch_pairs(self, mode: str, rng: np.random.Generator) -> np.ndarray:
        """'all': every (clip, caption) pair; 'clip': one random caption per clip."""
        if mode == "all":
            pairs = self.pairs
        else:
            pairs = np.array([(ci, caps[rng.integers(len(caps))]) for ci, caps in enumerate(self.captions) if caps])
        return pairs[rng.permutation(len(pairs))]

    def sentence_batch(self, si):
        """The word vectors (S, L, n_e) of the sentences ``si`` and their mask (S, L)."""
        si = torch.as_tensor(si, device=self.e.device)
        lengths = self.lengths[si]
        L = int(lengths.max())
        return self.e[si, :L], torch.arange(L, device=self.e.device)[None, :] < lengths[:, None]

    def batch(self, pairs: np.ndarray):
        """The minibatch of ``pairs``: actions x (B, T, 24), word vectors and mask of their sentences c."""
        ci = torch.as_tensor(pairs[:, 0], device=self.actions.device)
        e, mask = self.sentence_batch(pairs[:, 1])
        return self.actions[ci], e, mask

    def attach_bank(self, bank, training: bool) -> None:
        """Exemplar candidates for each sentence from ``bank`` (a :class:`t2a_model.retrieval.ExemplarBank`
        of the training clips): for the training split without the caption groups a sentence describes."""
        self.bank = bank
        self.bank_actions = torch.from_numpy(bank.actions).to(self.actions.device)
        self.candidates = (bank.training_candidates(self.sentences) if training
                           else np.stack([bank.candidates(s) for s in self.sentences]))

    def exemplars(self, si: np.ndarray, per: int, k: int, rng: np.random.Generator) -> torch.Tensor:
        """(len(si) * per, k, T, 24): ``per`` samples' exemplars for each sentence index of ``si``."""
        idx = np.concatenate([self.bank.draw(self.candidates[s], per, k, rng) for s in si])
        return self.bank_actions[torch.as_tensor(idx, device=self.bank_actions.device)]


def batches(pairs, bs):
    """``pairs`` in consecutive minibatches of ``bs`` (the last one may be shorter)."""
    for i in range(0, len(pairs), bs):
        yield pairs[i:i + bs]

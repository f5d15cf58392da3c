"""The ``nearest`` model: the training clips of the training captions most like the sentence.

A yardstick for the GAN (a lookup table with no generative model), and an option wherever a
model name is accepted (``Text2Action.load("nearest")``, ``--model nearest``). It follows the
:class:`t2a_model.sample.Text2Action` contract: ``generate(sentence, num_samples, seed)``
returns (num_samples, 32, 24) actions, each one a real training clip.

Similarity of a sentence to a training caption (chosen on the val split, models/MODEL_CARD.md):
TF-IDF cosine over tokens (gensim's ``TfidfModel``, ``smartirs='ntc'``: raw term counts,
idf log2(N / df), unit length) plus ``glove_weight`` times
the cosine of the IDF-weighted mean GloVe vectors, so that a sentence whose words never occur
in a caption ("a robot juggles flaming torches") still finds captions of related meaning. The
``k`` clips of the best captions (walking down the ranking) are the candidates; the samples
are drawn from them without replacement (with replacement only past ``k``), reproducibly for a
seed.

It reads the training split from the dataset (``$T2A_DATA``): the clips are the authors' data,
which this repository does not ship.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .data import load_dataset, tokenize
from .embedding import PretrainedEmbedding
from .pose import NUM_FRAMES, POSE_DIM, normalize_pose
from .request import Generation, check_encoding, check_request, check_sentence, unfamiliar_words

K_CLIPS = 20  #: candidate clips per sentence
GLOVE_WEIGHT = 1.0  #: weight of the GloVe cosine beside the TF-IDF cosine


@dataclass
class NearestConfig:
    """The attributes of :class:`t2a_model.model.T2AConfig` that callers read."""

    T_o: int = NUM_FRAMES
    n_x: int = POSE_DIM
    max_words: int = 40
    n_e: int = 50


class NearestCaptions:
    """Real training clips of the most similar training captions (see the module docstring)."""

    kind = "nearest"

    def __init__(self, clips, k: int = K_CLIPS, glove_weight: float = GLOVE_WEIGHT, path: str | Path = "nearest"):
        from gensim.corpora import Dictionary
        from gensim.models import TfidfModel

        if not clips:
            raise ValueError("the nearest model needs at least one training clip")
        if not (isinstance(k, int) and k >= 1):
            raise ValueError(f"k must be a positive integer, got {k!r}")
        self.k, self.glove_weight, self.path = k, float(glove_weight), Path(path)
        self.cfg = NearestConfig()
        self.actions = np.stack([c.action for c in clips]).astype(np.float32)
        clips_of: dict[str, list[int]] = {}
        for i, c in enumerate(clips):
            for s in c.captions:
                clips_of.setdefault(s, []).append(i)
        self.sentences = sorted(clips_of)
        self.clips_of = [clips_of[s] for s in self.sentences]
        self.embedding = PretrainedEmbedding.for_corpus(self.sentences)
        docs = [tokenize(s) for s in self.sentences]
        self.dictionary = Dictionary(docs)
        self.tfidf = TfidfModel(dictionary=self.dictionary, smartirs="ntc")  # tf, idf, cosine-normalised
        # by term: a sentence has a handful of terms, so its TF-IDF scores are a product over those columns
        # alone (the dense product over all 1,680 terms was a third of a retrieval's time)
        self._tfidf_cols = np.ascontiguousarray(self._tfidf_matrix(docs).T)
        self._idf = {w: float(self.tfidf.idfs.get(i, 0.0)) for w, i in self.dictionary.token2id.items()}
        self._max_idf = max(self._idf.values())
        self._glove_rows = np.stack([self._glove_vector(d) for d in docs])

    @classmethod
    def from_dataset(cls, data: str | Path | None = None, split: str = "train", **kw) -> "NearestCaptions":
        ds = load_dataset(data)
        return cls(ds.split(split), path=f"nearest ({ds.root}, {split} split)", **kw)

    # -- similarity --------------------------------------------------------------------------
    def _tfidf_matrix(self, docs: Sequence[list[str]]) -> np.ndarray:
        from gensim.matutils import corpus2dense

        bows = [self.tfidf[self.dictionary.doc2bow(d)] for d in docs]
        return corpus2dense(bows, num_terms=len(self.dictionary), num_docs=len(docs)).T.astype(np.float32)

    def _glove_vector(self, tokens: list[str]) -> np.ndarray:
        """IDF-weighted mean of the tokens' GloVe vectors, unit length (zeros without a known word);
        a word in no caption weighs as the rarest caption word."""
        vs, ws = [], []
        for w in tokens:
            v = self.embedding.word_vector(w)
            if v is not None:
                vs.append(v)
                ws.append(self._idf.get(w, self._max_idf))
        if not vs:
            return np.zeros(self.embedding.dim, np.float32)
        m = np.average(np.stack(vs), axis=0, weights=np.asarray(ws) + 1e-6)
        return (m / max(np.linalg.norm(m), 1e-12)).astype(np.float32)

    def similarity(self, sentence: str) -> np.ndarray:
        """(number of training captions,) similarity of the sentence to each training caption."""
        tokens = tokenize(sentence)
        q = self._tfidf_matrix([tokens])[0]
        terms = np.flatnonzero(q)
        tfidf = q[terms] @ self._tfidf_cols[terms]
        return tfidf + self.glove_weight * (self._glove_rows @ self._glove_vector(tokens))

    def candidates(self, sentence: str, exclude: Iterable[int] = (), similarity: np.ndarray | None = None) -> np.ndarray:
        """Indices of the ``k`` clips of the most similar captions, best first, leaving out the clip indices
        ``exclude`` (t2a_model.retrieval leaves out a training sentence's own caption groups); ``similarity``
        (one value per training caption) in place of :meth:`similarity`'s."""
        order = np.argsort(-(self.similarity(sentence) if similarity is None else similarity), kind="stable")
        seen = set(exclude)
        out: list[int] = []
        for si in order:
            for c in self.clips_of[si]:
                if c not in seen:
                    seen.add(c)
                    out.append(c)
            if len(out) >= self.k:
                break
        return np.array(out[:self.k], dtype=np.int64)

    # -- the Text2Action contract ----------------------------------------------------------------
    def encode(self, sentence: str):
        """The GloVe vectors, tokens and unknown tokens; ValueError for unusable sentences (as the GAN)."""

        s = check_sentence(sentence)
        e, tokens, oov = self.embedding.embed(s)
        check_encoding(s, e, tokens, oov, self.cfg.max_words)
        return e, tokens, oov

    def generate_with_info(self, sentence, num_samples: int = 1, seed: int | None = None):

        sentences, single = check_request(sentence, num_samples)
        encoded = [self.encode(s) for s in sentences]
        rng = np.random.default_rng(seed)
        out = np.empty((len(sentences), num_samples, self.cfg.T_o, self.cfg.n_x), np.float32)
        for i, s in enumerate(sentences):
            cand = self.candidates(s)
            pick = rng.permutation(len(cand))[:num_samples]
            if num_samples > len(cand):
                pick = np.concatenate([pick, rng.integers(len(cand), size=num_samples - len(cand))])
            out[i] = self.actions[cand[pick]]
        out = normalize_pose(out).astype(np.float32)
        return Generation(out[0] if single else out, [t for _, t, _ in encoded], [o for _, _, o in encoded],
                          [unfamiliar_words(t, self.dictionary.token2id) for _, t, _ in encoded])

    def generate(self, sentence, num_samples: int = 1, seed: int | None = None) -> np.ndarray:
        return self.generate_with_info(sentence, num_samples, seed).actions

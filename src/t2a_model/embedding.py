"""Word embeddings e_t = V w_t (paper Sec. III-A), pretrained on the dataset's own captions.

V is trained with gensim's FastText (a word2vec skip-gram model with sub-word n-grams)
on the **training split's** captions, and stored as plain arrays (safetensors + JSON), so
loading it runs no pickled code.

Out-of-vocabulary policy: a word not seen in training is embedded from its character
n-grams (3 to 6 characters, FastText's hashing), exactly as gensim does; such words are
reported to the caller as ``oov``. A sentence is refused only when it has no word at all
after tokenisation (see :func:`t2a_model.data.tokenize`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from .data import tokenize

EMBED_DIM = 64  #: n_e, our choice (the paper does not state it)
MIN_N, MAX_N = 3, 6
BUCKETS = 4000


@dataclass
class WordEmbedding:
    words: list[str]
    vectors: np.ndarray  #: (V, n_e) float32, in-vocabulary word vectors
    ngrams: np.ndarray  #: (BUCKETS, n_e) float32, sub-word n-gram vectors
    min_n: int = MIN_N
    max_n: int = MAX_N

    def __post_init__(self):
        self.index = {w: i for i, w in enumerate(self.words)}

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])

    def word_vector(self, word: str) -> np.ndarray | None:
        """The vector of one token; sub-word n-grams for unseen words; None if impossible."""
        i = self.index.get(word)
        if i is not None:
            return self.vectors[i]
        from gensim.models.fasttext import ft_ngram_hashes

        hashes = ft_ngram_hashes(word, self.min_n, self.max_n, self.ngrams.shape[0])
        if not hashes:
            return None
        return self.ngrams[hashes].mean(axis=0)

    def embed(self, sentence: str) -> tuple[np.ndarray, list[str], list[str]]:
        """(T_i, n_e) embeddings of a sentence, its tokens, and the tokens that were OOV."""
        tokens = tokenize(sentence)
        vecs, oov = [], []
        for w in tokens:
            if w not in self.index:
                oov.append(w)
            v = self.word_vector(w)
            if v is not None:
                vecs.append(v)
        arr = np.stack(vecs).astype(np.float32) if vecs else np.zeros((0, self.dim), np.float32)
        return arr, tokens, oov

    # -- persistence --------------------------------------------------------------
    def tensors(self) -> dict[str, np.ndarray]:
        return {"embedding.vectors": self.vectors.astype(np.float32), "embedding.ngrams": self.ngrams.astype(np.float32)}

    def meta(self) -> dict:
        return {"words": self.words, "min_n": self.min_n, "max_n": self.max_n, "dim": self.dim}

    @classmethod
    def from_tensors(cls, tensors: dict, meta: dict) -> "WordEmbedding":
        return cls(list(meta["words"]), np.asarray(tensors["embedding.vectors"], np.float32),
                   np.asarray(tensors["embedding.ngrams"], np.float32), int(meta["min_n"]), int(meta["max_n"]))


def train_embedding(sentences: Iterable[str], dim: int = EMBED_DIM, seed: int = 0, epochs: int = 30) -> WordEmbedding:
    """Train V with gensim FastText on tokenised sentences (deterministic: one worker, fixed seed)."""
    from gensim.models import FastText

    corpus = [tokenize(s) for s in sentences]
    corpus = [c for c in corpus if c]
    if not corpus:
        raise ValueError("cannot train word embeddings on an empty corpus")
    ft = FastText(vector_size=dim, window=5, min_count=1, sg=1, min_n=MIN_N, max_n=MAX_N,
                  bucket=BUCKETS, seed=seed, workers=1, epochs=epochs)
    ft.build_vocab(corpus_iterable=corpus)
    ft.train(corpus_iterable=corpus, total_examples=len(corpus), epochs=epochs)
    kv = ft.wv
    # Scale so that in-vocabulary words have unit length on average: the reconstruction
    # term a2/T_i sum ||e_t - e'_t||^2 of L_a then weighs like the action term (raw
    # FastText vectors made it ~7x larger and stage 1 learnt only the mean action).
    scale = 1.0 / float(np.linalg.norm(kv.vectors, axis=1).mean())
    return WordEmbedding(list(kv.index_to_key), np.asarray(kv.vectors * scale, np.float32),
                         np.asarray(kv.vectors_ngrams * scale, np.float32))

"""What every text-to-action model (:mod:`t2a_model.sample`, :mod:`t2a_model.nearest`) checks in a
request and returns: sentences and sample counts validated with a reason, embedded sentences padded
into a batch, the :class:`Generation` result."""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

MAX_CHARS = 1000  #: longest accepted sentence, in characters
MAX_SAMPLES = 1024  #: most samples in one request


def check_sentence(sentence) -> str:
    """The sentence with white space folded; ValueError naming the problem otherwise."""
    if not isinstance(sentence, str):
        raise ValueError(f"sentence must be a string, got {type(sentence).__name__}")
    if len(sentence) > MAX_CHARS:
        raise ValueError(f"sentence is {len(sentence)} characters long; the limit is {MAX_CHARS}")
    bad = sorted({f"U+{ord(ch):04X}" for ch in sentence
                  if unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Co") and ch not in "\t\n\r"})
    if bad:
        raise ValueError(f"sentence contains control characters ({', '.join(bad[:5])})")
    folded = " ".join(sentence.split())
    if not folded:
        raise ValueError("sentence is empty or blank")
    return folded


def check_encoding(sentence: str, e: np.ndarray, tokens: list[str], oov: list[str], max_words: int) -> None:
    """ValueError naming the problem when an embedded sentence cannot be used."""
    if len(tokens) > max_words:
        raise ValueError(f"sentence has {len(tokens)} words; the limit is {max_words}")
    if not tokens:
        raise ValueError(f"sentence {sentence!r} has no English word (letters or digits)")
    if len(e) == 0:
        raise ValueError(f"sentence {sentence!r} has no known word: {', '.join(repr(w) for w in oov[:8])} "
                         f"{'is' if len(oov) == 1 else 'are'} in no vocabulary")


def check_request(sentence, num_samples) -> tuple[list, bool]:
    """(the sentences, whether one string was given); ValueError for a bad request."""
    single = isinstance(sentence, str)
    if not single and not isinstance(sentence, (list, tuple)):
        raise ValueError(f"sentence must be a string or a list of strings, got {type(sentence).__name__}")
    sentences = [sentence] if single else list(sentence)
    if not sentences:
        raise ValueError("no sentences given")
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)) or not 1 <= num_samples <= MAX_SAMPLES:
        raise ValueError(f"num_samples must be an integer from 1 to {MAX_SAMPLES}, got {num_samples!r}")
    return sentences, single


def pad_batch(embedded: Sequence[np.ndarray], dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Sentences' (T_i, dim) word vectors as one zero-padded (B, max T_i, dim) batch and its (B, max T_i) mask."""
    L = max([len(x) for x in embedded] + [1])
    e = np.zeros((len(embedded), L, dim), np.float32)
    mask = np.zeros((len(embedded), L), bool)
    for i, x in enumerate(embedded):
        e[i, :len(x)] = x
        mask[i, :len(x)] = True
    return e, mask


@dataclass
class Generation:
    """What :meth:`Text2Action.generate_with_info` returns."""

    actions: np.ndarray  #: (num_samples, 32, 24) or (len, num_samples, 32, 24) float32
    tokens: list[list[str]] = field(default_factory=list)
    oov: list[list[str]] = field(default_factory=list)  #: words in no vocabulary, left out of the sentence
    #: words in none of the model's training captions (known to GloVe or not); empty where the model does not
    #: know its captions' words (a folder exported without vocabulary.txt)
    unfamiliar: list[list[str]] = field(default_factory=list)


def unfamiliar_words(tokens: Sequence[str], vocabulary) -> list[str]:
    """The tokens that are in none of the training captions (``vocabulary``; None: unknown, so none)."""
    return [] if vocabulary is None else [w for w in tokens if w not in vocabulary]


def mostly_unfamiliar(tokens: Sequence[str], unfamiliar: Sequence[str]) -> bool:
    """More than half of a sentence's words are in none of the training captions: the models were trained
    on English captions, and a sentence in another language (which GloVe may well know the words of) gets
    an action that does not follow it."""
    return len(tokens) > 0 and 2 * len(unfamiliar) > len(tokens)

"""Sampling API: ``Text2Action.load().generate("a woman drinks a coffee")``.

The shipped models live in the repository's ``models/`` folder (or ``$T2A_MODELS``):

* ``t2a_retrieval``: the retrieval-augmented GAN, the default where the dataset is found (it edits
  training clips of similar sentences, read from ``$T2A_DATA``); without the dataset the default is
  the paper's GAN, and the loaded model's :attr:`Text2Action.fallback` says why;
* ``t2a_gan``: the Text2Action GAN (stage 2) as the paper builds it;
* ``t2a_baseline``: the stage-1 text-to-action network trained on likelihood alone
  (the Plappert et al.-style sequence-to-sequence baseline the paper compares with); it
  ignores z, so all its samples of one sentence are the same.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .blas import one_blas_thread
from .checkpoint import ModelFileError, load_model_dir, load_vocabulary
from .fastgen import FastEncoder, FastGenerator
from .model import sample_z
from .names import DEFAULT_MODEL
from .request import Generation, check_encoding, check_request, check_sentence, pad_batch, unfamiliar_words
from .pose import normalize_pose

#: Up to this many sequences (sentences x samples) at once, sampling on a CPU runs the NumPy encoder and
#: decoder (t2a_model.fastgen); above it, the PyTorch modules. The NumPy path was the faster one at every
#: size measured (1 thread, generate() median, machine shared): 1 sample 2.9 ms against 7.0 ms, 16 samples of
#: one sentence 8.1 against 20.3 ms, 5 sentences x 8 samples 26.5 against 44.5 ms, 1024 samples 0.39 against 0.88 s.
FAST_MAX_BATCH = 1024
MODEL_NAMES = {"gan": "t2a_gan", "baseline": "t2a_baseline", "retrieval": "t2a_retrieval"}
NEAREST = "nearest"  #: the caption lookup of t2a_model.nearest (reads the training split from $T2A_DATA)


def models_dir() -> Path:
    """``$T2A_MODELS`` if set, else the repository's ``models/`` folder, else (an installed copy:
    colcon, or pip without -e) ``<prefix>/share/t2a_baxter/models`` beside ``<prefix>/lib/python3.X``."""
    env = os.environ.get("T2A_MODELS")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    repo = here.parents[2] / "models"
    installed = here.parents[4] / "share" / "t2a_baxter" / "models" if len(here.parents) > 4 else repo
    return installed if not repo.is_dir() and installed.is_dir() else repo


class DatasetNeeded(ValueError):
    """The retrieval-augmented model cannot read its exemplars: the dataset is not there."""


class Text2Action:
    """A loaded text-to-action model (GAN, retrieval-augmented GAN or baseline) ready to sample."""

    #: why this model stands in for the default one (:data:`~t2a_model.names.DEFAULT_MODEL`), or None
    fallback: str | None = None

    def __init__(self, path: Path, device: str = "cpu", data=None):
        self.path = Path(path)
        self.device = torch.device(device)
        self.cfg, self.E, self.G, self.embedding, self.meta = load_model_dir(self.path, self.device)
        self.kind = self.meta.get("kind", "gan")
        self.vocabulary = load_vocabulary(self.path)  #: the training captions' words (None: not saved)
        self._fast = (FastEncoder(self.E), FastGenerator(self.G)) if self.device.type == "cpu" else None
        #: the retrieval-augmented G's exemplars: the training split of $T2A_DATA (t2a_model.retrieval)
        self.bank = None
        if self.cfg.k_exemplars:
            from .data import DatasetError
            from .retrieval import ExemplarBank

            try:
                self.bank = ExemplarBank.from_dataset(data, split_seed=int(self.meta.get("provenance", {}).get("split_seed", 0)),
                                                      candidates=int(self.cfg.candidates))
            except DatasetError as exc:
                raise DatasetNeeded(f"the retrieval-augmented model {self.path} edits training clips of similar "
                                    f"sentences, read from the dataset ($T2A_DATA): {exc}") from None
            if self.cfg.state_weight:
                self.bank.use_states(self.sentence_states, self.cfg.state_weight)

    @one_blas_thread()
    def sentence_states(self, sentences: Sequence[str]) -> np.ndarray:
        """(len(sentences), n): E's states averaged over each sentence's words (the retrieval's sentence
        state, :func:`t2a_model.retrieval.mean_states`), with one BLAS thread (:mod:`t2a_model.blas`)."""
        from .retrieval import mean_states

        if self._fast is not None:
            encoder = self._fast[0]
        else:
            def encoder(e):
                with torch.inference_mode():
                    return self.E(torch.from_numpy(e).to(self.device)).float().cpu().numpy()
        return mean_states(encoder, self.embedding, list(sentences))

    @classmethod
    def load(cls, path: str | os.PathLike | None = None, device: str = "cpu", data=None) -> "Text2Action":
        """``None`` or ``"default"``: the retrieval-augmented GAN where its dataset is found, else the
        shipped GAN (its :attr:`fallback` says why); ``"gan"``: the shipped GAN; ``"baseline"``: the shipped
        baseline; ``"retrieval"``: the retrieval-augmented GAN; ``"nearest"``: the caption lookup
        (:class:`t2a_model.nearest.NearestCaptions`); else a folder. The lookup and the retrieval-augmented
        model read the training clips from ``data`` (default ``$T2A_DATA``)."""
        if path is None or path == DEFAULT_MODEL:
            try:
                return cls.load("retrieval", device, data)
            except (DatasetNeeded, ModelFileError) as exc:
                model = cls.load("gan", device, data)
                model.fallback = f"the paper's GAN, not the default retrieval-augmented GAN: {exc}"
                return model
        if path == NEAREST:
            from .nearest import NearestCaptions

            return NearestCaptions.from_dataset(data)
        if isinstance(path, str) and path in MODEL_NAMES:
            path = models_dir() / MODEL_NAMES[path]
        return cls(Path(path), device, data)

    def encode(self, sentence: str) -> tuple[np.ndarray, list[str], list[str]]:
        """Embeddings (T_i, n_e), tokens and OOV tokens; ValueError for unusable sentences."""
        s = check_sentence(sentence)
        e, tokens, oov = self.embedding.embed(s)
        check_encoding(s, e, tokens, oov, self.cfg.max_words)
        return e, tokens, oov

    @torch.inference_mode()
    @one_blas_thread()  # NumPy's small matrices: one BLAS thread (t2a_model.blas), the caller's restored after
    def generate_with_info(self, sentence: str | Sequence[str], num_samples: int = 1, seed: int | None = None) -> Generation:
        sentences, single = check_request(sentence, num_samples)
        encoded = [self.encode(s) for s in sentences]
        e, mask = pad_batch([ei for ei, _, _ in encoded], self.cfg.n_e)
        if self.kind == "baseline":
            z = None  # the likelihood baseline was trained, and is used, with z = 0
        else:
            gen = None if seed is None else torch.Generator().manual_seed(int(seed))
            z = sample_z(len(sentences) * num_samples, self.cfg, gen)
        fast = self._fast is not None and len(sentences) * num_samples <= FAST_MAX_BATCH
        h = self._fast[0](e) if fast else None  # the encoder once per sentence, its states shared by the samples
        ex = None
        if self.bank is not None:  # exemplars drawn after z, from their own stream of the seed
            rng = np.random.default_rng(None if seed is None else (int(seed), 1))
            states = None
            if self.cfg.state_weight:  # the retrieval's sentence states, from the states just computed if any
                from .retrieval import masked_mean

                states = self.sentence_states(sentences) if h is None else masked_mean(h, mask)
            ex = np.concatenate([self.bank.exemplars(s, num_samples, self.cfg.k_exemplars, rng,
                                                     state=None if states is None else states[i])
                                 for i, s in enumerate(sentences)])
        if fast:
            x = self._fast[1](h, mask, None if z is None else z.numpy(), reps=num_samples, exemplars=ex)
        else:
            e_t = torch.from_numpy(e).to(self.device).repeat_interleave(num_samples, 0)
            m_t = torch.from_numpy(mask).to(self.device).repeat_interleave(num_samples, 0)
            x = self.G(self.E(e_t), m_t, None if z is None else z.to(self.device),
                       None if ex is None else torch.from_numpy(ex).to(self.device)).float().cpu().numpy()
        actions = normalize_pose(x).astype(np.float32)
        actions = actions.reshape(len(sentences), num_samples, self.cfg.T_o, self.cfg.n_x)
        return Generation(actions[0] if single else actions, [t for _, t, _ in encoded], [o for _, _, o in encoded],
                          [unfamiliar_words(t, self.vocabulary) for _, t, _ in encoded])

    def generate(self, sentence: str | Sequence[str], num_samples: int = 1, seed: int | None = None) -> np.ndarray:
        """(num_samples, 32, 24) float32 actions for a sentence; (len, num_samples, 32, 24) for a list.

        Bone vectors are unit length; the same seed gives the same z and so the same actions
        (bit for bit with one torch thread; to about 1e-6 where threaded BLAS sums vary).
        """
        return self.generate_with_info(sentence, num_samples, seed).actions

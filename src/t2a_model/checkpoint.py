"""Shipped model folders: weights in safetensors, everything else in JSON. No pickle.

A model folder (``models/t2a_gan`` or ``models/t2a_baseline``) holds:

* ``model.safetensors``: E and G weights (``E.*``, ``G.*``, including ``G.x0``) and the
  word embeddings (``embedding.*``), stored as float16 to keep the folder small;
* ``config.json``: the :class:`~t2a_model.model.T2AConfig`, the vocabulary, the kind
  (``gan`` or ``baseline``) and training provenance.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from .embedding import embedding_from_meta
from .model import T2AConfig, TextEncoder, Generator

WEIGHTS = "model.safetensors"
VOCABULARY = "vocabulary.txt"  #: the training captions' words (see save_model_dir)
CONFIG = "config.json"


class ModelFileError(RuntimeError):
    """A model folder is missing, incomplete or corrupt."""


def save_model_dir(path, cfg: T2AConfig, E: TextEncoder, G: Generator, emb,
                   kind: str, provenance: dict | None = None, dtype=torch.float16, vocabulary=None) -> Path:
    """Weights, config and (``vocabulary``: :func:`t2a_model.data.caption_vocabulary` of the training
    split) the words of the training captions, one per line in ``vocabulary.txt``."""
    from safetensors.torch import save_file

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    tensors = {f"E.{k}": v.detach().to("cpu", dtype).contiguous() for k, v in E.state_dict().items()}
    tensors.update({f"G.{k}": v.detach().to("cpu", dtype).contiguous() for k, v in G.state_dict().items()})
    tensors.update({k: torch.from_numpy(v).to(dtype).contiguous() for k, v in emb.tensors().items()})
    save_file(tensors, str(path / WEIGHTS))
    meta = {"kind": kind, "config": cfg.to_dict(), "embedding": emb.meta(), "provenance": provenance or {}}
    (path / CONFIG).write_text(json.dumps(meta, indent=1))
    if vocabulary is not None:
        (path / VOCABULARY).write_text("".join(f"{w}\n" for w in sorted(vocabulary)))
    return path


def load_vocabulary(path) -> frozenset[str] | None:
    """The training captions' words saved beside a model (``vocabulary.txt``), or None for a folder
    without that file (a model exported before it existed)."""
    f = Path(path) / VOCABULARY
    return frozenset(f.read_text().split()) if f.is_file() else None


def load_model_dir(path, device="cpu"):
    """(cfg, E, G, embedding, meta) from a model folder, in eval mode, float32."""
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_dir():
        raise ModelFileError(f"model folder {path} does not exist")
    for name in (WEIGHTS, CONFIG):
        if not (path / name).is_file():
            raise ModelFileError(f"model folder {path} has no {name}")
    try:
        meta = json.loads((path / CONFIG).read_text())
        cfg = T2AConfig.from_dict(meta["config"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ModelFileError(f"{path / CONFIG} is not a valid model config: {exc}") from None
    try:
        tensors = load_file(str(path / WEIGHTS))
    except Exception as exc:  # safetensors raises its own error types for corrupt files
        raise ModelFileError(f"{path / WEIGHTS} is not a readable safetensors file: {exc}") from None
    E, G = TextEncoder(cfg), Generator(cfg)
    try:
        E.load_state_dict({k[2:]: v.float() for k, v in tensors.items() if k.startswith("E.")})
        G.load_state_dict({k[2:]: v.float() for k, v in tensors.items() if k.startswith("G.")})
        emb = embedding_from_meta({k: v.float().numpy() for k, v in tensors.items() if k.startswith("embedding.")},
                                  meta["embedding"])
    except (RuntimeError, KeyError, ValueError) as exc:
        raise ModelFileError(f"{path / WEIGHTS} does not match its config: {exc}") from None
    E.to(device).eval()
    G.to(device).eval()
    return cfg, E, G, emb, meta

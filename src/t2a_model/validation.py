"""Validation during training and the choice of the checkpoint to keep (the best on the val split).

Stage 1 is judged by L_a on val. Stage 2 by the evaluator's own figures of G on val (FID, R-precision
top-3, motion energy, per-sentence spread and novelty, with the matcher; :mod:`t2a_model.evaluate`), or
without a matcher by motion energy and diversity; :func:`stage2_score` turns them into one number.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from . import metrics
from .corpus import Corpus, batches
from .model import Autoencoder, autoencoder_loss, discriminator_loss, generator_loss, sample_z
from .request import pad_batch


@torch.no_grad()
def validate_stage1(ae: Autoencoder, corpus: Corpus, bs: int = 256) -> tuple[float, float, float]:
    """(L_a, its action term, its text term) on every pair of ``corpus``."""
    ae.eval()
    tot = np.zeros(3)
    n = 0
    for b in batches(corpus.pairs, bs):
        x, e, mask = corpus.batch(b)
        xh, eh = ae(e, mask)
        L, lx, le = autoencoder_loss(x, xh, e, eh, mask)
        tot += np.array([L.item(), lx.item(), le.item()]) * len(b)
        n += len(b)
    ae.train()
    return tuple(float(v) for v in tot / n)


class _InTraining:
    """E and G of a run with the ``generate`` contract of :class:`t2a_model.sample.Text2Action`,
    so that validation runs the evaluator's own code (:func:`t2a_model.evaluate.evaluate_split`)."""

    def __init__(self, E, G, emb, bank=None):
        self.E, self.G, self.emb, self.bank = E, G, emb, bank

    @torch.no_grad()
    def generate(self, sentences, num_samples: int = 1, seed: int | None = None) -> np.ndarray:
        from .pose import normalize_pose

        e, mask = pad_batch([self.emb.embed(s)[0][:self.G.cfg.max_words] for s in sentences], self.emb.dim)
        dev = self.G.x0.device
        e = torch.from_numpy(e).to(dev).repeat_interleave(num_samples, 0)
        mask = torch.from_numpy(mask).to(dev).repeat_interleave(num_samples, 0)
        gen = None if seed is None else torch.Generator().manual_seed(int(seed))
        z = sample_z(len(e), self.G.cfg, gen, dev)
        ex = None
        if self.G.cfg.k_exemplars:
            rng = np.random.default_rng(seed)
            ex = torch.from_numpy(np.concatenate([self.bank.exemplars(s, num_samples, self.G.cfg.k_exemplars, rng)
                                                  for s in sentences])).to(dev)
        x = normalize_pose(self.G(self.E(e), mask, z, ex).float().cpu().numpy())
        return x.reshape(len(sentences), num_samples, *x.shape[1:]).astype(np.float32)


@torch.no_grad()
def validate_stage2(E, G, D, corpus: Corpus, seed: int, emb=None, ds=None, matcher=None,
                    num_samples: int = 4, max_sentences: int = 96) -> dict:
    """Val D/G losses and raw-action figures; with a matcher, the evaluator's FID, R-precision
    top-3 and multimodality of G on the val split (``num_samples`` per caption)."""
    G.eval()
    D.eval()
    gen = torch.Generator(device="cpu").manual_seed(seed)
    pairs = corpus.pairs[np.random.default_rng(seed).permutation(len(corpus.pairs))[:512]]
    x, e, mask = corpus.batch(pairs)
    h = E(e)
    z = sample_z(len(pairs), G.cfg, gen, x.device)
    k = G.cfg.k_exemplars
    rng = np.random.default_rng(seed + 2)
    fake = G(h, mask, z, corpus.exemplars(pairs[:, 1], 1, k, rng) if k else None)
    d_loss = discriminator_loss(D(x, h, mask), D(fake, h, mask)).item()
    g_loss = generator_loss(D(fake, h, mask)).item()
    si = np.random.default_rng(seed + 1).permutation(len(corpus.sentences))[:max_sentences]
    e, mask = corpus.sentence_batch(np.repeat(si, num_samples))
    z = sample_z(len(si) * num_samples, G.cfg, gen, e.device)
    ex = corpus.exemplars(si, num_samples, k, rng) if k else None
    samples = G(E(e), mask, z, ex).cpu().numpy().reshape(len(si), num_samples, G.cfg.T_o, -1)
    real = corpus.actions.cpu().numpy()
    out = {
        "val_d_loss": float(d_loss), "val_g_loss": float(g_loss),
        "val_diversity": float(metrics.sample_diversity(samples)),
        "val_energy_ratio": float(metrics.motion_energy(samples.reshape(-1, *samples.shape[2:])) / metrics.motion_energy(real)),
    }
    if matcher is not None:
        from .evaluate import evaluate_split

        r = evaluate_split(ds, "val", matcher, {"gan": _InTraining(E, G, emb, getattr(corpus, "bank", None))},
                           samples=num_samples, seed=seed, fid_repeats=4)["gan"]
        out.update(val_fid=r["fid"], val_top3=r["r_precision_top3"], val_multimodality=r["multimodality"],
                   val_energy_ratio=r["motion_energy_ratio"], val_spread=r["spread_ratio"],
                   val_novelty=r["novelty_ratio"])
    G.train()
    D.train()
    return out


def stage2_score(v: dict, real_group_distance: float, exemplars: bool = False) -> float:
    """Model selection on val (lower is better).

    With the matcher's figures: FID minus twice R-precision top-3 (the two targets), plus
    |log energy ratio| (motion energy close to the data's). Without them: energy close to the
    data's and diversity of at least 30% of the within-group distance of real clips."""
    energy = abs(math.log(max(v["val_energy_ratio"], 1e-6)))
    if "val_fid" in v:
        # a retrieval-augmented G is also held to the targets a lookup cannot meet: samples that are not copies
        # of training clips (novelty >= 0.5 x the real held-out clips') and that vary (spread >= 0.7 x real)
        short = 2.0 * (max(0.0, 0.5 - v["val_novelty"]) + max(0.0, 0.7 - v["val_spread"])) if exemplars else 0.0
        return v["val_fid"] - 2.0 * v["val_top3"] + energy + short
    return energy + max(0.0, 1.0 - v["val_diversity"] / (metrics.DIVERSITY_FRACTION * real_group_distance))

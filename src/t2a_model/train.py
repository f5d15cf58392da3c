"""Training the Text2Action GAN in two stages (paper Sec. III-C, Fig. 8, Algorithm 1).

    python -m t2a_model.train --data DIR                     # the paper's schedule (GPU: --device cuda)
    python -m t2a_model.train --data DIR --schedule cpu      # the schedule that fits a 2-core CPU
    python -m t2a_model.train --data DIR --stage 2 --resume  # carry on after a stop

Stage 1 trains the autoencoder (E, the G-shaped text-to-action decoder fed z = 0, and the
action-to-text decoder) on L_a; its best validation checkpoint is exported as the
likelihood baseline. Stage 2 freezes E, initialises G from the stage-1 decoder and trains
D and G alternately on Eq. 1 with G's non-saturating loss, plus (``cpu`` schedule) two
terms that make G follow the sentence (see :func:`stage2_step` and models/MODEL_CARD.md):
D is matching-aware (a real action under another caption group's sentence is "fake",
Reed et al. 2016), and G has a best-of-K reconstruction term.

Everything a run writes goes to ``--run-dir``: ``stage1.pt`` / ``stage2.pt`` (resumable
checkpoints, written every ``--checkpoint-every`` epochs), ``losses.csv``, ``losses.png``,
``embedding.json``. ``--export DIR`` writes the shipped model folders
``DIR/t2a_baseline`` and ``DIR/t2a_gan``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .checkpoint import save_model_dir
from .data import load_dataset, mean_first_pose
from .embedding import PretrainedEmbedding
from .request import pad_batch
from .model import (sample_z, Autoencoder, Discriminator, Generator, T2AConfig, autoencoder_loss,
                    discriminator_loss, generator_loss, matching_loss)
from . import metrics, precision

log = logging.getLogger("t2a_model.train")

#: The paper's hyper-parameters, and the measured CPU schedule (see models/MODEL_CARD.md).
#: rec: weight of G's best-of-K reconstruction term (0: the paper's G loss); adv: weight of G's adversarial
#: term; k: samples per pair; match / match_g: weights of D's and G's matching terms (0: the paper's D and G).
#: The options that every schedule left off (cls, chamfer rec, ema, fm, lr_e, spread) last existed at 0705fbd.
SCHEDULES = {
    "paper": dict(epochs1=250, epochs2=400, batch=32, lr1=5e-5, lr_d=2e-6, lr_g=2e-6, pairs="all", beta1_2=0.9,
                  amp="fp32", z_rho=0.0, rec=0.0, adv=1.0, k=1, match=0.0, match_g=0.0,
                  k_exemplars=0, compose=False, novelty=0.0, novelty_min=0.1, novelty_max=float("inf"), resid=0.0, resid_max=0.0),
    # ~1/100 of the paper's optimiser steps, so larger learning rates; D faster than G (two time-scale updates).
    "cpu": dict(epochs1=30, epochs2=130, batch=64, lr1=1e-3, lr_d=1e-3, lr_g=1e-3, pairs="clip", beta1_2=0.5,
                amp="auto", z_rho=0.9, rec=0.1, adv=1.0, k=4, match=1.0, match_g=1.0,
                k_exemplars=0, compose=False, novelty=0.0, novelty_min=0.1, novelty_max=float("inf"),
                resid=0.0, resid_max=0.0,
                # from stage-2 epoch 40 on: a stronger pull to the data, a weaker matching term and a slower G
                # (with the first settings alone motion energy overshot the data's: 1.3 x at epoch 35, 2.2 x at 40)
                settle=(dict(start=40, rec=0.5, match_g=0.5, lr_g=3e-4), dict(start=100, lr_g=1e-4))),
}
#: the retrieval-augmented G (t2a_model.retrieval, models/MODEL_CARD.md): the cpu schedule's stage 1, then a G that
#: composes k retrieved exemplar clips (blend and re-timing, model.ExemplarPlan) and edits the result, from stage
#: 1's decoder with its edit layers zero (it starts as a blend of real clips); the novelty band holds the sample's
#: distance from its first exemplar, ``resid_max`` caps the free per-frame edit on top of the composition
SCHEDULES["retrieval"] = dict(SCHEDULES["cpu"], epochs2=10, k_exemplars=3, compose=True, lr_g=3e-4, rec=0.0,
                              match_g=0.3, novelty=1.0, novelty_min=0.09, novelty_max=0.13, resid=1.0, resid_max=0.03,
                              settle=())
#: d_wrong (D's score of real actions under mismatched sentences) stays a column of NaN: the option that
#: filled it (cls) was removed after 0705fbd
CSV_FIELDS = ["stage", "epoch", "wall_s", "loss", "loss_x", "loss_e", "val_loss", "val_loss_x", "val_loss_e",
              "d_loss", "g_loss", "rec_loss", "d_real", "d_fake", "d_wrong", "match_g", "match_d", "val_d_loss", "val_g_loss",
              "val_diversity", "val_energy_ratio", "val_fid", "val_top3", "val_multimodality", "val_spread", "val_novelty",
              "novelty_loss", "val_score"]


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
        si = torch.as_tensor(si, device=self.e.device)
        lengths = self.lengths[si]
        L = int(lengths.max())
        return self.e[si, :L], torch.arange(L, device=self.e.device)[None, :] < lengths[:, None]

    def batch(self, pairs: np.ndarray):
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


def _batches(pairs, bs):
    for i in range(0, len(pairs), bs):
        yield pairs[i:i + bs]


class LossLog:
    def __init__(self, path: Path, resume: bool):
        self.path = path
        if not (resume and path.is_file()):
            with open(path, "w", newline="") as f:
                csv.DictWriter(f, CSV_FIELDS).writeheader()

    def write(self, row: dict):
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, CSV_FIELDS).writerow({k: row.get(k, "") for k in CSV_FIELDS})


def plot_losses(csv_path: Path, png_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(csv_path)))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    panels = (("1", axes[0], ("loss", "val_loss", "loss_x", "val_loss_x"), "stage 1: L_a"),
              ("2", axes[1], ("d_loss", "g_loss", "rec_loss", "val_d_loss"), "stage 2: D and G"),
              ("2", axes[2], ("val_fid", "val_top3", "val_energy_ratio"), "stage 2: validation (matcher)"))
    for stage, ax, keys, title in panels:
        rs = [r for r in rows if r["stage"] == stage]
        for k in keys:
            pts = [(int(r["epoch"]), float(r[k])) for r in rs if r.get(k)]
            if pts:
                ax.plot(*zip(*pts), label=k, marker="." if k.startswith("val") else None)
        ax.set_title(title)
        ax.set_xlabel("epoch")
        ax.legend()
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    fig.tight_layout()
    fig.savefig(png_path, dpi=90)
    plt.close(fig)


# -- checkpoints -------------------------------------------------------------------------------
def save_checkpoint(path: Path, epoch: int, best: float, **state) -> None:
    """Atomically write modules' and optimisers' state dicts (and plain values) to ``path``."""
    obj = {"epoch": epoch, "best": best,
           **{k: v.state_dict() if hasattr(v, "state_dict") else v for k, v in state.items()}}
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, device, **state) -> tuple[int, float, dict]:
    """Restore the named modules/optimisers from ``path`` (one given as None is skipped);
    returns (epoch, best, the whole checkpoint)."""
    ck = _load(path, device)
    for k, v in state.items():
        if v is not None:
            v.load_state_dict(ck[k])
    return int(ck["epoch"]), float(ck["best"]), ck


def _load(path: Path, device) -> dict:
    return torch.load(path, map_location=device, weights_only=True)


# -- validation --------------------------------------------------------------------------------
@torch.no_grad()
def validate_stage1(ae: Autoencoder, corpus: Corpus, bs: int = 256) -> tuple[float, float, float]:
    ae.eval()
    tot = np.zeros(3)
    n = 0
    for b in _batches(corpus.pairs, bs):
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


# -- the two stages ----------------------------------------------------------------------------
def stage1_epoch(ae, opt, corpus: Corpus, sched: dict, rng, amp) -> np.ndarray:
    """One epoch of L_a (Fig. 8); returns the mean (L_a, action term, text term)."""
    tot, n = np.zeros(3), 0
    for b in _batches(corpus.epoch_pairs(sched["pairs"], rng), sched["batch"]):
        x, e, mask = corpus.batch(b)
        with amp():
            xh, eh = ae(e, mask)
        L, lx, le = autoencoder_loss(x, xh.float(), e, eh.float(), mask)
        opt.zero_grad(set_to_none=True)
        L.backward()
        torch.nn.utils.clip_grad_norm_(ae.parameters(), 1.0)
        opt.step()
        tot += np.array([L.item(), lx.item(), le.item()]) * len(b)
        n += len(b)
    return tot / n


def novelty_loss(fake: torch.Tensor, base: torch.Tensor, minimum: float, maximum: float = float("inf")) -> torch.Tensor:
    """How far each sample's edit of its exemplar (RMS per pose value) falls outside [minimum, maximum]:
    mean of relu(minimum - rms) + relu(rms - maximum). A retrieval-augmented G must not return its exemplar
    unchanged (the lookup's novelty is 0; real held-out clips are 0.16 from their nearest training clip), and
    an edit past ``maximum`` leaves the real motion it starts from (a first run without it drifted to larger
    edits and lost realism: models/MODEL_CARD.md)."""
    rms = ((fake - base) ** 2).mean((1, 2)).clamp_min(1e-12).sqrt()
    return (F.relu(minimum - rms) + F.relu(rms - maximum)).mean()


def stage2_step(E, G, D, opt_d, opt_g, corpus: Corpus, b: np.ndarray, sched: dict, amp, rng) -> np.ndarray:
    """One D step and one G step of Algorithm 1 on the pairs ``b``.

    D: real actions under their sentence are real; G's actions are fake. G: ``adv`` times the
    non-saturating loss, plus ``rec`` times the best-of-``k`` reconstruction error (of k samples under
    different z, only the one closest to the real clip is pulled to it: it fits the data without making
    G ignore z). With ``match`` > 0, D's contrastive head (:meth:`Discriminator.match`) learns on real
    pairs which sentence of the batch each action belongs to, and G gets ``match_g`` times the
    same loss on its samples: every sample of a sentence must be told apart from the batch's other
    sentences' actions. Returns (D loss, G loss, reconstruction, D(x), D(G(z)), NaN (the removed
    mismatched-sentence figure), G's matching loss, D's matching loss, novelty loss).
    """
    B, K = len(b), int(sched["k"])
    x, e, mask = corpus.batch(b)
    dev = x.device
    with torch.no_grad():
        h = E(e)  # E as stage 1 left it: D and G read its states as constants
    hk, mk = h.repeat_interleave(K, 0), mask.repeat_interleave(K, 0)
    z = sample_z(B * K, G.cfg, device=x.device)
    ex = corpus.exemplars(b[:, 1], K, G.cfg.k_exemplars, rng) if G.cfg.k_exemplars else None  # (B K, k, T, 24)
    with amp():
        fake = G(hk, mk, z, ex)  # (B K, T, 24)
        # D step: maximise log D(x, c) + log(1 - D(G(z, c), c)) (Eq. 1)
        real_logit = D(x, h, mask).float()
        fake_logit = D(fake[::K].detach(), h, mask).float()
    ld = discriminator_loss(real_logit, fake_logit)
    grp = corpus.groups[torch.as_tensor(b[:, 0], device=dev)]
    own = torch.arange(B, device=dev)
    lm = torch.zeros(())
    if sched.get("match", 0.0):
        with amp():
            xv, tv = D.match(x, h, mask)
        lm = matching_loss(xv.float(), tv.float(), own, grp, grp)
        ld = ld + sched["match"] * lm
    opt_d.zero_grad(set_to_none=True)
    ld.backward()
    opt_d.step()
    # G step: maximise log D(G(z, c), c), and fit the data with the best of k samples
    with amp():
        fake_logit_g = D(fake, hk, mk).float()
    lg = generator_loss(fake_logit_g)
    fk = fake.float().view(B, K, *x.shape[1:])
    err = ((fk - x[:, None]) ** 2).sum(-1).mean(-1)  # (B, K)
    rec = err.min(1).values.mean()
    loss = sched["adv"] * lg + sched["rec"] * rec
    lmg = torch.zeros(())
    if sched.get("match", 0.0):
        with amp():
            fv, tv = D.match(fake, h, mask)
        lmg = matching_loss(fv.float(), tv.float().detach(), own.repeat_interleave(K), grp.repeat_interleave(K), grp)
        loss = loss + sched["match_g"] * lmg
    lnov = torch.zeros(())
    if ex is not None and sched.get("novelty", 0.0):  # an edit smaller than novelty_min returns the exemplar
        lnov = novelty_loss(fake.float(), ex[:, 0], sched["novelty_min"], sched.get("novelty_max", float("inf")))
        loss = loss + sched["novelty"] * lnov
    if ex is not None and G.cfg.compose and sched.get("resid", 0.0):  # the free edit on top of the composition
        with amp():
            base = G.base(hk, mk, z, ex)
        lres = novelty_loss(fake.float(), base.float(), 0.0, sched["resid_max"])
        lnov = lnov + lres  # logged with the novelty band (both hold the edit's size)
        loss = loss + sched["resid"] * lres
    opt_g.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(G.parameters(), 1.0)
    opt_g.step()
    return np.array([ld.item(), lg.item(), rec.item(), torch.sigmoid(real_logit).mean().item(),
                     torch.sigmoid(fake_logit).mean().item(), float("nan"), lmg.item(), lm.item(), lnov.item()])


# -- the command line --------------------------------------------------------------------------
def parse_args(argv=None):
    ap = argparse.ArgumentParser(prog="python -m t2a_model.train", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--data", help="dataset folder (default: $T2A_DATA)")
    ap.add_argument("--run-dir", default="runs/t2a", help="checkpoints, logs and plots (default runs/t2a)")
    ap.add_argument("--stage", choices=("1", "2", "all"), default="all")
    ap.add_argument("--schedule", choices=tuple(SCHEDULES), default="paper",
                    help="hyper-parameter preset; single flags below override it (default: paper)")
    ap.add_argument("--epochs1", type=int)
    ap.add_argument("--epochs2", type=int)
    ap.add_argument("--batch", type=int)
    ap.add_argument("--lr1", type=float, help="stage-1 Adam learning rate")
    ap.add_argument("--lr2", type=float, help="stage-2 Adam learning rate for both D and G")
    ap.add_argument("--lr-d", dest="lr_d", type=float, help="stage-2 Adam learning rate for D")
    ap.add_argument("--lr-g", dest="lr_g", type=float, help="stage-2 Adam learning rate for G")
    ap.add_argument("--pairs", choices=("all", "clip"), help="an epoch is every pair, or one caption per clip")
    ap.add_argument("--amp", choices=(*precision.CHOICES, *precision.ALIASES),
                    help="precision of the forward passes: bf16 autocast, fp32, or auto: bf16 where a probe "
                    "shows it works on this machine, else fp32 (t2a_model.precision; 'none' = fp32)")
    ap.add_argument("--z-rho", dest="z_rho", type=float, help="frame-to-frame correlation of z (0: i.i.d., the paper; 1: one z per sample)")
    ap.add_argument("--rec", type=float, help="weight of G's best-of-k reconstruction term (0: the paper's G loss)")
    ap.add_argument("--adv", type=float, help="weight of G's adversarial term")
    ap.add_argument("--k", type=int, help="samples per pair for the best-of-k term")
    ap.add_argument("--match", type=float, help="weight of D's contrastive matching term (0: none)")
    ap.add_argument("--match-g", dest="match_g", type=float, help="weight of G's contrastive matching term")
    ap.add_argument("--matcher", default="", help="matcher folder for validation (default: models/t2a_matcher; "
                    "'none': select by motion energy and diversity only)")
    ap.add_argument("--device", default="cpu", help="cpu or cuda")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch default)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--checkpoint-every", type=int, default=5, help="epochs between checkpoints and validation")
    ap.add_argument("--resume", action="store_true", help="continue from the run dir's checkpoints")
    ap.add_argument("--export", help="write t2a_baseline/ and t2a_gan/ model folders here when done")
    ap.add_argument("--tiny", action="store_true", help="a tiny network (tests and smoke runs)")
    ap.add_argument("--max-clips", type=int, default=0, help="use only this many training clips (smoke runs)")
    return ap.parse_args(argv)


def resolve_schedule(args) -> dict:
    """The preset named by ``--schedule`` with the single flags that override it; ValueError if invalid."""
    sched = dict(SCHEDULES[args.schedule])
    if args.lr2 is not None:
        sched["lr_d"] = sched["lr_g"] = args.lr2
    for k in ("epochs1", "epochs2", "batch", "lr1", "lr_d", "lr_g", "pairs", "amp", "z_rho", "rec", "adv", "k",
              "match", "match_g"):
        if getattr(args, k) is not None:
            sched[k] = getattr(args, k)
    if not 0.0 <= sched["z_rho"] <= 1.0:
        raise ValueError(f"--z-rho must be in [0, 1], got {sched['z_rho']}")
    if sched["k"] < 1 or sched["batch"] < 2:
        raise ValueError(f"--k must be at least 1 and --batch at least 2, got {sched['k']} and {sched['batch']}")
    for k in ("rec", "adv", "match", "match_g"):
        if not (sched[k] >= 0 and math.isfinite(sched[k])):
            raise ValueError(f"--{k} must be a finite weight >= 0, got {sched[k]}")
    return sched


def run_stage1(ae, train: Corpus, val: Corpus, sched: dict, args, run: Path, amp, losses: LossLog, t_start) -> float:
    """Stage 1 (Fig. 8): the autoencoder on L_a; keeps the best validation L_a in stage1_best.pt."""
    from tqdm import tqdm

    opt = torch.optim.Adam(ae.parameters(), lr=sched["lr1"])
    s1, s1_best = run / "stage1.pt", run / "stage1_best.pt"
    start, best = 0, float("inf")
    if args.resume and s1.is_file():
        start, best, _ = load_checkpoint(s1, ae.G.x0.device, model=ae, opt=opt)
        log.info("stage 1: resumed at epoch %d", start)
    bar = tqdm(range(start, sched["epochs1"]), desc="stage 1", initial=start, total=sched["epochs1"], mininterval=5)
    for epoch in bar:
        torch.manual_seed(args.seed * 100003 + epoch)
        tot = stage1_epoch(ae, opt, train, sched, np.random.default_rng((args.seed, 1, epoch)), amp)
        row = {"stage": 1, "epoch": epoch + 1, "wall_s": round(time.perf_counter() - t_start, 1),
               "loss": tot[0], "loss_x": tot[1], "loss_e": tot[2]}
        if (epoch + 1) % args.checkpoint_every == 0 or epoch + 1 == sched["epochs1"]:
            vl = validate_stage1(ae, val)
            row.update(val_loss=vl[0], val_loss_x=vl[1], val_loss_e=vl[2])
            if vl[0] < best:
                best = vl[0]
                save_checkpoint(s1_best, epoch + 1, best, model=ae, val_loss=vl[0])
            save_checkpoint(s1, epoch + 1, best, model=ae, opt=opt)
            bar.set_postfix(loss=f"{tot[0]:.3f}", val=f"{vl[0]:.3f}")
        losses.write(row)
        if "val_loss" in row:
            plot_losses(losses.path, run / "losses.png")
    return best


def epoch_settings(sched: dict, epoch: int) -> dict:
    """The stage-2 settings of one epoch (0-based): the schedule's, updated by each of its
    ``settle`` phases whose ``start`` epoch has been reached, in order."""
    out = dict(sched)
    for phase in sched.get("settle") or ():
        if epoch >= phase["start"]:
            out.update({k: v for k, v in phase.items() if k != "start"})
    return out


def stage2_generator(ae: Autoencoder, sched: dict) -> Generator:
    """Stage 2's G: the stage-1 decoder itself (its weights shared), or for ``k_exemplars`` > 0 a
    retrieval-augmented G started from them with its edit layers zero (:meth:`Generator.make_residual`)."""
    k = int(sched.get("k_exemplars") or 0)
    if not k:
        return ae.G
    G = Generator(dataclasses.replace(ae.cfg, k_exemplars=k, compose=bool(sched.get("compose")))).to(ae.G.x0.device)
    missing, unexpected = G.load_state_dict(ae.G.state_dict(), strict=False)
    assert all(m == "W_r.weight" or m.startswith("plan.") for m in missing) and not unexpected, (missing, unexpected)
    G.make_residual()
    return G


def run_stage2(ae, train: Corpus, val: Corpus, sched: dict, args, run: Path, amp, losses: LossLog, t_start,
               validation: dict, real_group_distance: float) -> float:
    """Stage 2 (Algorithm 1): E frozen, G from stage 1's decoder, D new; keeps the best on val."""
    from tqdm import tqdm

    device = ae.G.x0.device
    E, G, D = ae.E, stage2_generator(ae, sched), Discriminator(ae.cfg).to(device)
    betas = (sched["beta1_2"], 0.999)
    opt_d = torch.optim.Adam(D.parameters(), lr=sched["lr_d"], betas=betas)
    opt_g = torch.optim.Adam(G.parameters(), lr=sched["lr_g"], betas=betas)
    E.requires_grad_(False)
    E.eval()
    s2, s2_best = run / "stage2.pt", run / "stage2_best.pt"
    start, best = 0, float("inf")
    if args.resume and s2.is_file():
        start, best, ck = load_checkpoint(s2, device, G=G, D=D, opt_d=opt_d, opt_g=opt_g)
        log.info("stage 2: resumed at epoch %d", start)
        if {"G_ema", "E"} & set(ck):
            log.warning("stage 2: the checkpoint's G average / stage-2 E are not used (--ema and --lr-e were "
                        "removed after 0705fbd)")
    bar = tqdm(range(start, sched["epochs2"]), desc="stage 2", initial=start, total=sched["epochs2"], mininterval=5)
    for epoch in bar:
        step_sched = epoch_settings(sched, epoch)
        for group in opt_g.param_groups:
            group["lr"] = step_sched["lr_g"]
        for group in opt_d.param_groups:
            group["lr"] = step_sched["lr_d"]
        rng = np.random.default_rng((args.seed, 2, epoch))
        torch.manual_seed(args.seed * 100003 + 7919 + epoch)
        tot, n = np.zeros(9), 0
        for b in _batches(train.epoch_pairs(sched["pairs"], rng), sched["batch"]):
            if len(b) < 2:
                continue
            tot += stage2_step(E, G, D, opt_d, opt_g, train, b, step_sched, amp, rng) * len(b)
            n += len(b)
        tot /= n
        row = {"stage": 2, "epoch": epoch + 1, "wall_s": round(time.perf_counter() - t_start, 1),
               "d_loss": tot[0], "g_loss": tot[1], "rec_loss": tot[2], "d_real": tot[3], "d_fake": tot[4],
               "d_wrong": tot[5], "match_g": tot[6], "match_d": tot[7], "novelty_loss": tot[8]}
        if (epoch + 1) % args.checkpoint_every == 0 or epoch + 1 == sched["epochs2"]:
            v = validate_stage2(E, G, D, val, seed=args.seed, **validation)
            score = float(stage2_score(v, real_group_distance, bool(G.cfg.k_exemplars)))
            row.update(v, val_score=score)
            if score < best:
                best = score
                save_checkpoint(s2_best, epoch + 1, best, G=G, score=score, **v)
            save_checkpoint(s2, epoch + 1, best, G=G, D=D, opt_d=opt_d, opt_g=opt_g)
            bar.set_postfix(d=f"{tot[0]:.3f}", rec=f"{tot[2]:.3f}", fid=f"{v.get('val_fid', float('nan')):.3f}",
                            top3=f"{v.get('val_top3', float('nan')):.3f}", energy=f"{v['val_energy_ratio']:.2f}")
            log.info("stage 2 epoch %d: %s", epoch + 1, json.dumps({k: round(float(x), 4) for k, x in row.items()}))
        losses.write(row)
        if "val_score" in row:
            plot_losses(losses.path, run / "losses.png")
    return best


def _embedding(run: Path, train_clips, resume: bool) -> PretrainedEmbedding:
    """GloVe, centred and scaled on the training captions (saved in the run dir, reused on --resume)."""
    path = run / "embedding.json"
    if resume and path.is_file():
        d = json.loads(path.read_text())
        return PretrainedEmbedding(d["scale"], np.asarray(d["mean"], np.float32), d["source"])
    emb = PretrainedEmbedding.for_corpus([s for c in train_clips for s in c.captions])
    path.write_text(json.dumps({**emb.meta(), "mean": emb.mean.tolist()}))
    return emb


def _matcher(arg: str):
    if arg == "none":
        return None
    from .matching import Matcher
    from .sample import models_dir

    path = Path(arg) if arg else models_dir() / "t2a_matcher"
    if not path.is_dir():
        log.warning("no matcher at %s: stage 2 is selected by motion energy and diversity only", path)
        return None
    return Matcher.load(path)


def _device(args) -> torch.device:
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError("--device cuda requested but torch sees no CUDA device")
    if args.threads:
        torch.set_num_threads(args.threads)
    return torch.device(args.device)


def _setup(args, sched: dict, ds, run: Path, device) -> tuple[Autoencoder, PretrainedEmbedding, Corpus, Corpus, dict]:
    """The network (x_0 from the training clips), the word vectors, the two corpora and the run's info."""
    train_clips, val_clips = ds.split("train"), ds.split("val")
    if args.max_clips:
        train_clips = train_clips[:args.max_clips]
        val_clips = val_clips[:max(4, args.max_clips // 10)]
    emb = _embedding(run, train_clips, args.resume)
    cfg = T2AConfig(n_e=emb.dim, n=32, n_x_proj=32, n_e_proj=16) if args.tiny else T2AConfig(n_e=emb.dim)
    cfg.z_rho = float(sched["z_rho"])
    train, val = Corpus(train_clips, emb, device, cfg.max_words), Corpus(val_clips, emb, device, cfg.max_words)
    if sched.get("k_exemplars"):
        from .retrieval import ExemplarBank

        bank = ExemplarBank(train_clips)
        train.attach_bank(bank, training=True)
        val.attach_bank(bank, training=False)
    info = {"schedule": args.schedule, **sched, "seed": args.seed, "split_seed": args.split_seed,
            "embedding": emb.source, "train_clips": len(train_clips), "train_pairs": int(len(train.pairs)),
            "val_pairs": int(len(val.pairs)), "device": str(device), "torch_threads": torch.get_num_threads(),
            "machine": platform.machine(), "cpu": precision.cpu_name(),
            "real_within_group_distance": metrics.within_group_distance(ds.split("train"))}
    ae = Autoencoder(cfg).to(device)
    ae.G.x0.copy_(torch.from_numpy(mean_first_pose(train_clips)))
    return ae, emb, train, val, info


def main(argv=None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        sched = resolve_schedule(args)
        device = _device(args)
        prec = precision.resolve(sched["amp"], device.type)
        ds = load_dataset(args.data, seed=args.split_seed)
    except ValueError as exc:  # DatasetError is one
        print(f"error: {exc}", file=sys.stderr)
        return 2
    log.info("precision: %s", prec.reason)
    amp = lambda: prec.autocast(device.type)  # noqa: E731
    torch.manual_seed(args.seed)
    run = Path(args.run_dir)
    run.mkdir(parents=True, exist_ok=True)
    ae, emb, train, val, info = _setup(args, sched, ds, run, device)
    info.update(precision=prec.name, precision_reason=prec.reason)
    log.info("training with %s", json.dumps(info))
    losses = LossLog(run / "losses.csv", args.resume)
    t_start = time.perf_counter()
    if args.stage in ("1", "all"):
        info["stage1_best_val_loss"] = run_stage1(ae, train, val, sched, args, run, amp, losses, t_start)
    if args.stage in ("2", "all"):
        s1_best = run / "stage1_best.pt"
        if not s1_best.is_file():
            print(f"error: stage 2 needs stage 1's {s1_best}; run --stage 1 first", file=sys.stderr)
            return 2
        ae.load_state_dict(_load(s1_best, device)["model"])
        validation = {"emb": emb, "ds": ds, "matcher": _matcher(args.matcher) if not args.tiny or args.matcher else None}
        info["stage2_best_score"] = run_stage2(ae, train, val, sched, args, run, amp, losses, t_start, validation,
                                               info["real_within_group_distance"])
    info["wall_s_this_invocation"] = round(time.perf_counter() - t_start, 1)
    (run / f"train_info_stage{args.stage}.json").write_text(json.dumps(info, indent=1))
    if args.export:
        export(run, Path(args.export), ae.cfg, emb, info, device)
    return 0


def export(run: Path, out: Path, cfg: T2AConfig, emb, info: dict, device="cpu") -> None:
    """Write ``out/t2a_baseline`` (stage 1's best) and ``out/t2a_gan`` (stage 2's best)."""
    ae = Autoencoder(cfg).to(device)
    s1_best = run / "stage1_best.pt"
    k = int(info.get("k_exemplars") or 0)
    if k:  # the retrieval-augmented G alone (its stage 1 is the cpu schedule's)
        s2_best = run / "stage2_best.pt"
        if s1_best.is_file() and s2_best.is_file():
            ck, ck2 = _load(s1_best, device), _load(s2_best, device)
            ae.load_state_dict(ck["model"])
            G = Generator(dataclasses.replace(cfg, k_exemplars=k, compose=bool(info.get("compose")))).to(device)
            G.load_state_dict(ck2["G"])
            save_model_dir(out / "t2a_retrieval", G.cfg, ae.E, G, emb, "retrieval",
                           {**info, "stage1_epoch": ck["epoch"], "stage2_epoch": ck2["epoch"],
                            **{k_: ck2[k_] for k_ in ck2 if k_.startswith("val_") or k_ == "score"}})
            log.info("exported %s", out / "t2a_retrieval")
        return
    if s1_best.is_file():
        ck = _load(s1_best, device)
        ae.load_state_dict(ck["model"])
        save_model_dir(out / "t2a_baseline", cfg, ae.E, ae.G, emb, "baseline",
                       {**info, "stage1_epoch": ck["epoch"], "stage1_val_loss": ck["val_loss"]})
        log.info("exported %s", out / "t2a_baseline")
        s2_best = run / "stage2_best.pt"
        if s2_best.is_file():
            ck2 = _load(s2_best, device)
            ae.G.load_state_dict(ck2["G"])
            if "E" in ck2:  # a run that fine-tuned E in stage 2 (--lr-e, removed after 0705fbd)
                ae.E.load_state_dict(ck2["E"])
            save_model_dir(out / "t2a_gan", cfg, ae.E, ae.G, emb, "gan",
                           {**info, "stage1_epoch": ck["epoch"], "stage2_epoch": ck2["epoch"],
                            **{k: ck2[k] for k in ck2 if k.startswith("val_") or k == "score"}})
            log.info("exported %s", out / "t2a_gan")


if __name__ == "__main__":
    sys.exit(main())

"""What a training run writes: the run dir's losses and checkpoints, and the exported model folders.

``--run-dir``: ``losses.csv`` (a row an epoch, columns :data:`CSV_FIELDS`), ``losses.png``, ``stage1.pt`` /
``stage2.pt`` (resumable: modules and optimisers) and ``stage1_best.pt`` / ``stage2_best.pt`` (the best on
val). ``--export DIR``: ``DIR/t2a_baseline`` and ``DIR/t2a_gan``, or ``DIR/t2a_retrieval``.
"""

from __future__ import annotations

import csv
import logging
import os
from pathlib import Path

import torch

from .checkpoint import save_model_dir
from .model import Autoencoder, Generator, T2AConfig, retrieval_config

log = logging.getLogger("t2a_model.train")

#: ``d_wrong`` (D's score of real actions under mismatched sentences) stays a column of NaN: the option
#: that filled it (``--cls``) was removed after 0705fbd
CSV_FIELDS = ["stage", "epoch", "wall_s", "loss", "loss_x", "loss_e", "val_loss", "val_loss_x", "val_loss_e",
              "d_loss", "g_loss", "rec_loss", "d_real", "d_fake", "d_wrong", "match_g", "match_d", "val_d_loss", "val_g_loss",
              "val_diversity", "val_energy_ratio", "val_fid", "val_top3", "val_multimodality", "val_spread", "val_novelty",
              "novelty_loss", "val_score"]


class LossLog:
    """``losses.csv``: a row an epoch, appended (kept on ``--resume``)."""

    def __init__(self, path: Path, resume: bool):
        self.path = path
        if not (resume and path.is_file()):
            with open(path, "w", newline="") as f:
                csv.DictWriter(f, CSV_FIELDS).writeheader()

    def write(self, row: dict):
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, CSV_FIELDS).writerow({k: row.get(k, "") for k in CSV_FIELDS})


def plot_losses(csv_path: Path, png_path: Path) -> None:
    """``losses.png``: stage 1's L_a, stage 2's D and G losses, stage 2's validation figures."""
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
    ck = load(path, device)
    for k, v in state.items():
        if v is not None:
            v.load_state_dict(ck[k])
    return int(ck["epoch"]), float(ck["best"]), ck


def load(path: Path, device) -> dict:
    """A checkpoint as written by :func:`save_checkpoint` (tensors and plain values only)."""
    return torch.load(path, map_location=device, weights_only=True)


def export(run: Path, out: Path, cfg: T2AConfig, emb, info: dict, device="cpu", vocabulary=None) -> None:
    """Write ``out/t2a_baseline`` (stage 1's best) and ``out/t2a_gan`` (stage 2's best), or for a
    retrieval-augmented G (``k_exemplars`` > 0) ``out/t2a_retrieval`` alone; ``vocabulary``: the training
    captions' words, saved beside each model (:func:`t2a_model.checkpoint.save_model_dir`)."""
    ae = Autoencoder(cfg).to(device)
    s1_best, s2_best = run / "stage1_best.pt", run / "stage2_best.pt"
    k = int(info.get("k_exemplars") or 0)
    if k:  # the retrieval-augmented G alone (its stage 1 is the cpu schedule's)
        if s1_best.is_file() and s2_best.is_file():
            ck, ck2 = load(s1_best, device), load(s2_best, device)
            ae.load_state_dict(ck["model"])
            G = Generator(retrieval_config(cfg, info)).to(device)
            G.load_state_dict(ck2["G"])
            save_model_dir(out / "t2a_retrieval", G.cfg, ae.E, G, emb, "retrieval",
                           {**info, "stage1_epoch": ck["epoch"], "stage2_epoch": ck2["epoch"], **_val_figures(ck2)},
                           vocabulary=vocabulary)
            log.info("exported %s", out / "t2a_retrieval")
        return
    if s1_best.is_file():
        ck = load(s1_best, device)
        ae.load_state_dict(ck["model"])
        save_model_dir(out / "t2a_baseline", cfg, ae.E, ae.G, emb, "baseline",
                       {**info, "stage1_epoch": ck["epoch"], "stage1_val_loss": ck["val_loss"]}, vocabulary=vocabulary)
        log.info("exported %s", out / "t2a_baseline")
        if s2_best.is_file():
            ck2 = load(s2_best, device)
            ae.G.load_state_dict(ck2["G"])
            if "E" in ck2:  # a run that fine-tuned E in stage 2 (--lr-e, removed after 0705fbd)
                ae.E.load_state_dict(ck2["E"])
            save_model_dir(out / "t2a_gan", cfg, ae.E, ae.G, emb, "gan",
                           {**info, "stage1_epoch": ck["epoch"], "stage2_epoch": ck2["epoch"], **_val_figures(ck2)},
                           vocabulary=vocabulary)
            log.info("exported %s", out / "t2a_gan")


def _val_figures(ck: dict) -> dict:
    """A stage-2 best checkpoint's validation figures and its score, for the model folder's meta."""
    return {k: ck[k] for k in ck if k.startswith("val_") or k == "score"}

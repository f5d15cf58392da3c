"""Training the Text2Action GAN in two stages (paper Sec. III-C, Fig. 8, Algorithm 1): the command line.

    python -m t2a_model.train --data DIR                     # the paper's schedule (GPU: --device cuda)
    python -m t2a_model.train --data DIR --schedule cpu      # the schedule that fits a 2-core CPU
    python -m t2a_model.train --data DIR --stage 2 --resume  # carry on after a stop

Stage 1 trains the autoencoder (E, the G-shaped text-to-action decoder fed z = 0, and the
action-to-text decoder) on L_a; its best validation checkpoint is exported as the
likelihood baseline. Stage 2 freezes E, initialises G from the stage-1 decoder and trains
D and G alternately on Eq. 1 with G's non-saturating loss (Algorithm 1), plus (``cpu``
schedule) two terms that make G follow the sentence (see :func:`t2a_model.stages.stage2_step`
and models/MODEL_CARD.md): D has a contrastive matching head, and G has a best-of-K
reconstruction term. ``--schedule retrieval`` trains the retrieval-augmented G instead.

Everything a run writes goes to ``--run-dir``: ``stage1.pt`` / ``stage2.pt`` (resumable
checkpoints, written every ``--checkpoint-every`` epochs), ``losses.csv``, ``losses.png``,
``embedding.json``. ``--export DIR`` writes the shipped model folders
``DIR/t2a_baseline`` and ``DIR/t2a_gan`` (``DIR/t2a_retrieval`` for the retrieval schedule).

This module holds the schedules and the command line; the stages are :mod:`t2a_model.stages`, their
loss terms :mod:`t2a_model.losses`, what a run writes :mod:`t2a_model.rundir`.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from . import metrics, precision
from .corpus import Corpus
from .data import load_dataset, mean_first_pose, sentence_vocabulary
from .embedding import PretrainedEmbedding
from .model import Autoencoder, T2AConfig, retrieval_config
from .rundir import LossLog, export, load
from .stages import run_stage1, run_stage2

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
#: and exemplars retrieved by E's sentence states as well (``state_weight``), the blend's motion kept
#: (``blend_gain``), a wider re-timing (``warp_speed``, ``warp_offset``) and a tighter cap on the free edit:
#: the free edit costs realism, re-timing does not (models/MODEL_CARD.md); and the best-of-k pull toward
#: the pair's own clip (``rec``: exemplars of other caption groups, so G learns which blend, re-timing and
#: edit bring them toward a motion it was not shown) with 20 candidates
SCHEDULES["retrieval"] = dict(SCHEDULES["cpu"], epochs2=4, k_exemplars=3, compose=True, lr_g=3e-4, rec=0.2,
                              match_g=0.3, novelty=1.0, novelty_min=0.09, novelty_max=0.13, resid=1.0, resid_max=0.015,
                              state_weight=0.5, blend_gain=0.5, warp_speed=1.33, warp_offset=6.0, candidates=20,
                              settle=())


def parse_args(argv=None):
    """The command line's options (a schedule's single settings default to None: the schedule's)."""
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
    """The matcher that validation scores G with (``--matcher``), or None."""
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
    """``--device`` (and ``--threads``); ValueError for a CUDA device torch does not see."""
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

        bank = ExemplarBank(train_clips, candidates=retrieval_config(cfg, sched).candidates)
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


def _use_states(ae, emb, train: Corpus, val: Corpus, weight: float) -> None:
    """The bank's similarity gains E's sentence states (t2a_model.retrieval), and the corpora their candidates
    from it; E is stage 1's, frozen in stage 2, and the exported model retrieves with the same states."""
    from .retrieval import mean_states

    device = ae.G.x0.device

    @torch.no_grad()
    def encoder(e):
        return ae.E.eval()(torch.from_numpy(e).to(device)).float().cpu().numpy()

    train.bank.use_states(lambda ss: mean_states(encoder, emb, ss), weight)
    train.attach_bank(train.bank, training=True)
    val.attach_bank(train.bank, training=False)


def main(argv=None) -> int:
    """``python -m t2a_model.train``: stage 1, stage 2 or both, then ``train_info_stage*.json`` and the export;
    returns the exit status (2: an invalid option, no dataset, or stage 2 without stage 1's checkpoint)."""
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
    loss_log = LossLog(run / "losses.csv", args.resume)
    t_start = time.perf_counter()
    if args.stage in ("1", "all"):
        info["stage1_best_val_loss"] = run_stage1(ae, train, val, sched, args, run, amp, loss_log, t_start)
    if args.stage in ("2", "all"):
        s1_best = run / "stage1_best.pt"
        if not s1_best.is_file():
            print(f"error: stage 2 needs stage 1's {s1_best}; run --stage 1 first", file=sys.stderr)
            return 2
        ae.load_state_dict(load(s1_best, device)["model"])
        if sched.get("state_weight"):  # retrieval by stage 1's (frozen) E as well: candidates anew
            _use_states(ae, emb, train, val, float(sched["state_weight"]))
        validation = {"emb": emb, "ds": ds, "matcher": _matcher(args.matcher) if not args.tiny or args.matcher else None}
        info["stage2_best_score"] = run_stage2(ae, train, val, sched, args, run, amp, loss_log, t_start, validation,
                                               info["real_within_group_distance"])
    info["wall_s_this_invocation"] = round(time.perf_counter() - t_start, 1)
    (run / f"train_info_stage{args.stage}.json").write_text(json.dumps(info, indent=1))
    if args.export:
        export(run, Path(args.export), ae.cfg, emb, info, device, vocabulary=sentence_vocabulary(train.sentences))
    return 0


if __name__ == "__main__":
    sys.exit(main())

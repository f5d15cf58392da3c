"""The two training stages of Text2Action (paper Sec. III-C, Fig. 8) and Algorithm 1.

Stage 1 trains the autoencoder (E, the G-shaped text-to-action decoder fed z = 0, and the
action-to-text decoder) on L_a; its best validation checkpoint is the likelihood baseline.
Stage 2 freezes E, initialises G from the stage-1 decoder and trains D and G alternately
(Algorithm 1) on Eq. 1 with G's non-saturating loss, plus the terms that the ``cpu`` and
``retrieval`` schedules weight (:mod:`t2a_model.losses`, models/MODEL_CARD.md).

The settings (``sched``) are a schedule of :data:`t2a_model.train.SCHEDULES`; the command line that
runs the stages is :mod:`t2a_model.train`.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np
import torch

from . import losses
from .corpus import Corpus, batches
from .model import (Autoencoder, Discriminator, Generator, autoencoder_loss, discriminator_loss, generator_loss,
                    retrieval_config, sample_z)
from .rundir import LossLog, load_checkpoint, plot_losses, save_checkpoint
from .validation import stage2_score, validate_stage1, validate_stage2

log = logging.getLogger("t2a_model.train")


def _descend(opt, loss: torch.Tensor, clip=None) -> None:
    """One optimiser step on ``loss`` (gradient norm of the parameters ``clip`` clipped to 1)."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip is not None:
        torch.nn.utils.clip_grad_norm_(clip, 1.0)
    opt.step()


# -- stage 1 -----------------------------------------------------------------------------------
def stage1_epoch(ae, opt, corpus: Corpus, sched: dict, rng, amp) -> np.ndarray:
    """One epoch of L_a (Fig. 8); returns the mean (L_a, action term, text term)."""
    tot, n = np.zeros(3), 0
    for b in batches(corpus.epoch_pairs(sched["pairs"], rng), sched["batch"]):
        x, e, mask = corpus.batch(b)
        with amp():
            xh, eh = ae(e, mask)
        L, lx, le = autoencoder_loss(x, xh.float(), e, eh.float(), mask)
        _descend(opt, L, ae.parameters())
        tot += np.array([L.item(), lx.item(), le.item()]) * len(b)
        n += len(b)
    return tot / n


def run_stage1(ae, train: Corpus, val: Corpus, sched: dict, args, run: Path, amp, log_rows: LossLog, t_start) -> float:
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
        log_rows.write(row)
        if "val_loss" in row:
            plot_losses(log_rows.path, run / "losses.png")
    return best


# -- stage 2: Algorithm 1 ----------------------------------------------------------------------
def stage2_step(E, G, D, opt_d, opt_g, corpus: Corpus, b: np.ndarray, sched: dict, amp, rng) -> dict:
    """One iteration of Algorithm 1 on the minibatch of pairs ``b``: a D step, then a G step.

    G draws K = ``k`` samples of each pair's sentence c under different z (a retrieval-augmented G
    edits ``k_exemplars`` retrieved clips too). D step: ascend log D(x, c) + log(1 - D(G(z, c), c))
    (Eq. 1), plus ``match`` times its matching loss on the real pairs. G step: ``adv`` times the
    non-saturating loss -log D(G(z, c), c), ``rec`` times the best-of-K reconstruction, ``match_g``
    times the matching loss on its samples, and for the retrieval-augmented G ``novelty`` times the
    novelty band and ``resid`` times the cap on its free edit. Returns the losses and D's mean
    outputs, named as the columns of losses.csv.
    """
    B, K = len(b), int(sched["k"])
    x, e, mask = corpus.batch(b)
    with torch.no_grad():
        h = E(e)  # E as stage 1 left it: D and G read its states as constants
    groups = corpus.groups[torch.as_tensor(b[:, 0], device=x.device)]
    hk, mk = h.repeat_interleave(K, 0), mask.repeat_interleave(K, 0)
    z = sample_z(B * K, G.cfg, device=x.device)
    ex = corpus.exemplars(b[:, 1], K, G.cfg.k_exemplars, rng) if G.cfg.k_exemplars else None  # (B K, k, T, 24)
    with amp():
        fake = G(hk, mk, z, ex)  # (B K, T, 24)
        # D step: real actions under their sentence are real, G's (its first sample of each pair) fake
        real_logit = D(x, h, mask).float()
        fake_logit = D(fake[::K].detach(), h, mask).float()
    ld = discriminator_loss(real_logit, fake_logit)
    lm = torch.zeros(())
    if sched["match"]:
        lm = losses.d_matching(D, x, h, mask, groups, amp)
        ld = ld + sched["match"] * lm
    _descend(opt_d, ld)

    # G step: fool the updated D with all K samples, and follow the data and the sentence
    with amp():
        fake_logit_g = D(fake, hk, mk).float()
    lg = generator_loss(fake_logit_g)
    rec = losses.best_of_k(fake.float().view(B, K, *x.shape[1:]), x)
    loss = sched["adv"] * lg + sched["rec"] * rec
    lmg = lnov = torch.zeros(())
    if sched["match"]:
        lmg = losses.g_matching(D, fake, h, mask, groups, amp)
        loss = loss + sched["match_g"] * lmg
    if ex is not None and sched["novelty"]:  # an edit smaller than novelty_min returns the exemplar
        lnov = losses.edit_band(fake.float(), ex[:, 0], sched["novelty_min"], sched["novelty_max"])
        loss = loss + sched["novelty"] * lnov
    if ex is not None and G.cfg.compose and sched["resid"]:  # the free edit on top of the composition
        lres = losses.composed_edit_cap(G, fake, hk, mk, z, ex, sched["resid_max"], amp)
        lnov = lnov + lres  # logged with the novelty band (both hold the edit's size)
        loss = loss + sched["resid"] * lres
    _descend(opt_g, loss, G.parameters())
    return {"d_loss": ld.item(), "g_loss": lg.item(), "rec_loss": rec.item(),
            "d_real": torch.sigmoid(real_logit).mean().item(), "d_fake": torch.sigmoid(fake_logit).mean().item(),
            "match_g": lmg.item(), "match_d": lm.item(), "novelty_loss": lnov.item()}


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
    G = Generator(retrieval_config(ae.cfg, sched)).to(ae.G.x0.device)
    missing, unexpected = G.load_state_dict(ae.G.state_dict(), strict=False)
    assert all(m == "W_r.weight" or m.startswith("plan.") for m in missing) and not unexpected, (missing, unexpected)
    G.make_residual()
    return G


def run_stage2(ae, train: Corpus, val: Corpus, sched: dict, args, run: Path, amp, log_rows: LossLog, t_start,
               validation: dict, real_group_distance: float) -> float:
    """Stage 2 (Algorithm 1): E frozen, G from stage 1's decoder, D new; keeps the best on val."""
    from tqdm import tqdm

    device = ae.G.x0.device
    E, G, D = ae.E, stage2_generator(ae, sched), Discriminator(ae.cfg).to(device)
    E.requires_grad_(False)
    E.eval()
    betas = (sched["beta1_2"], 0.999)
    opt_d = torch.optim.Adam(D.parameters(), lr=sched["lr_d"], betas=betas)
    opt_g = torch.optim.Adam(G.parameters(), lr=sched["lr_g"], betas=betas)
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
        tot, n = {}, 0
        for b in batches(train.epoch_pairs(sched["pairs"], rng), sched["batch"]):
            if len(b) < 2:
                continue
            step = stage2_step(E, G, D, opt_d, opt_g, train, b, step_sched, amp, rng)
            tot = {k: tot.get(k, 0.0) + v * len(b) for k, v in step.items()}
            n += len(b)
        row = {"stage": 2, "epoch": epoch + 1, "wall_s": round(time.perf_counter() - t_start, 1),
               **{k: v / n for k, v in tot.items()}, "d_wrong": float("nan")}
        if (epoch + 1) % args.checkpoint_every == 0 or epoch + 1 == sched["epochs2"]:
            v = validate_stage2(E, G, D, val, seed=args.seed, **validation)
            score = float(stage2_score(v, real_group_distance, bool(G.cfg.k_exemplars)))
            row.update(v, val_score=score)
            if score < best:
                best = score
                save_checkpoint(s2_best, epoch + 1, best, G=G, score=score, **v)
            save_checkpoint(s2, epoch + 1, best, G=G, D=D, opt_d=opt_d, opt_g=opt_g)
            bar.set_postfix(d=f"{row.get('d_loss', float('nan')):.3f}", rec=f"{row.get('rec_loss', float('nan')):.3f}",
                            fid=f"{v.get('val_fid', float('nan')):.3f}", top3=f"{v.get('val_top3', float('nan')):.3f}",
                            energy=f"{v['val_energy_ratio']:.2f}")
            log.info("stage 2 epoch %d: %s", epoch + 1, json.dumps({k: round(float(x), 4) for k, x in row.items()}))
        log_rows.write(row)
        if "val_score" in row:
            plot_losses(log_rows.path, run / "losses.png")
    return best

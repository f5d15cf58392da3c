"""Training the Text2Action GAN in two stages (paper Sec. III-C, Fig. 8, Algorithm 1).

    python -m t2a_model.train --data DIR                     # the paper's schedule (GPU: --device cuda)
    python -m t2a_model.train --data DIR --schedule cpu      # the schedule that fits a 2-core CPU
    python -m t2a_model.train --data DIR --stage 2 --resume  # carry on after a stop

Stage 1 trains the autoencoder (E, the G-shaped text-to-action decoder fed z = 0, and the
action-to-text decoder) on L_a; its best validation checkpoint is exported as the
likelihood baseline. Stage 2 freezes E, initialises G from the stage-1 decoder and trains
D and G alternately on Eq. 1 with G's non-saturating loss.

Everything a run writes goes to ``--run-dir``: ``stage1.pt`` / ``stage2.pt`` (resumable
checkpoints, written every ``--checkpoint-every`` epochs), ``losses.csv``, ``losses.png``,
``embedding.safetensors``. ``--export DIR`` writes the shipped model folders
``DIR/t2a_baseline`` and ``DIR/t2a_gan``.
"""

from __future__ import annotations

import argparse
import csv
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

from .checkpoint import save_model_dir
from .data import DatasetError, load_dataset
from .embedding import WordEmbedding, train_embedding
from .model import (sample_z, Autoencoder, Discriminator, T2AConfig, autoencoder_loss,
                    discriminator_loss, generator_loss)
from . import metrics

log = logging.getLogger("t2a_model.train")

#: The paper's hyper-parameters, and the measured CPU schedule (see models/MODEL_CARD.md).
SCHEDULES = {
    "paper": dict(epochs1=250, epochs2=400, batch=32, lr1=5e-5, lr_d=2e-6, lr_g=2e-6, pairs="all", beta1_2=0.9,
                  amp="none", z_rho=0.0),
    # ~1/10 of the paper's steps, so larger learning rates; D 5x faster than G (two time-scale
    # updates): at 1e-4 D stayed at chance for 15 epochs and G never got a useful signal.
    "cpu": dict(epochs1=30, epochs2=50, batch=64, lr1=1e-3, lr_d=1e-3, lr_g=2e-4, pairs="clip", beta1_2=0.5,
                amp="bf16", z_rho=0.9),
}
CSV_FIELDS = ["stage", "epoch", "wall_s", "loss", "loss_x", "loss_e", "val_loss", "val_loss_x", "val_loss_e",
              "d_loss", "g_loss", "d_real", "d_fake", "val_d_loss", "val_g_loss", "val_diversity", "val_energy_ratio"]


class Corpus:
    """The split's sentences as padded embedding tensors and its clips as one action tensor."""

    def __init__(self, clips, emb: WordEmbedding, device, max_words: int):
        sentences = sorted({s for c in clips for s in c.captions})
        self.sentences = sentences
        index = {s: i for i, s in enumerate(sentences)}
        embs = [emb.embed(s)[0][:max_words] for s in sentences]
        keep = [len(e) > 0 for e in embs]
        L = max(len(e) for e in embs)
        E = np.zeros((len(sentences), L, emb.dim), np.float32)
        for i, e in enumerate(embs):
            E[i, :len(e)] = e
        self.e = torch.from_numpy(E).to(device)
        self.lengths = torch.tensor([len(e) for e in embs], device=device)
        self.actions = torch.from_numpy(np.stack([c.action for c in clips])).to(device)
        self.captions = [[index[s] for s in c.captions if keep[index[s]]] for c in clips]
        self.pairs = np.array([(ci, si) for ci, caps in enumerate(self.captions) for si in caps], dtype=np.int64)

    def epoch_pairs(self, mode: str, rng: np.random.Generator) -> np.ndarray:
        """'all': every (clip, caption) pair; 'clip': one random caption per clip."""
        if mode == "all":
            pairs = self.pairs
        else:
            pairs = np.array([(ci, caps[rng.integers(len(caps))]) for ci, caps in enumerate(self.captions) if caps])
        return pairs[rng.permutation(len(pairs))]

    def batch(self, pairs: np.ndarray):
        ci = torch.as_tensor(pairs[:, 0], device=self.actions.device)
        si = torch.as_tensor(pairs[:, 1], device=self.actions.device)
        lengths = self.lengths[si]
        L = int(lengths.max())
        e = self.e[si, :L]
        mask = torch.arange(L, device=e.device)[None, :] < lengths[:, None]
        return self.actions[ci], e, mask

    def sentence_batch(self, si: np.ndarray):
        si = torch.as_tensor(si, device=self.e.device)
        lengths = self.lengths[si]
        L = int(lengths.max())
        return self.e[si, :L], torch.arange(L, device=self.e.device)[None, :] < lengths[:, None]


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
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for stage, ax, keys, title in (("1", axes[0], ("loss", "val_loss", "loss_x", "val_loss_x"), "stage 1: L_a"),
                                   ("2", axes[1], ("d_loss", "g_loss", "val_d_loss", "val_g_loss"), "stage 2: D and G")):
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


def _save(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _load(path: Path, device) -> dict:
    return torch.load(path, map_location=device, weights_only=True)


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


@torch.no_grad()
def validate_stage2(E, G, D, corpus: Corpus, seed: int, num_samples: int = 4, max_sentences: int = 96) -> dict:
    """Val D/G losses, and the quality figures of the model card on the val split."""
    G.eval(), D.eval()
    gen = torch.Generator(device="cpu").manual_seed(seed)
    pairs = corpus.pairs[np.random.default_rng(seed).permutation(len(corpus.pairs))[:512]]
    x, e, mask = corpus.batch(pairs)
    h = E(e)
    z = sample_z(len(pairs), G.cfg, gen, x.device)
    fake = G(h, mask, z)
    d_loss = discriminator_loss(D(x, h, mask), D(fake, h, mask)).item()
    g_loss = generator_loss(D(fake, h, mask)).item()
    si = np.random.default_rng(seed + 1).permutation(len(corpus.sentences))[:max_sentences]
    e, mask = corpus.sentence_batch(np.repeat(si, num_samples))
    z = sample_z(len(si) * num_samples, G.cfg, gen, e.device)
    samples = G(E(e), mask, z).cpu().numpy().reshape(len(si), num_samples, G.cfg.T_o, -1)
    real = corpus.actions.cpu().numpy()
    out = {
        "val_d_loss": float(d_loss), "val_g_loss": float(g_loss),
        "val_diversity": float(metrics.sample_diversity(samples)),
        "val_energy_ratio": float(metrics.motion_energy(samples.reshape(-1, *samples.shape[2:])) / metrics.motion_energy(real)),
    }
    G.train(), D.train()
    return out


def stage2_score(v: dict, real_group_distance: float) -> float:
    """Model selection on val (lower is better): motion energy close to the data's, and
    diversity of at least 30% of the within-group distance of real clips."""
    return abs(math.log(max(v["val_energy_ratio"], 1e-6))) + max(0.0, 1.0 - v["val_diversity"] / (0.3 * real_group_distance))


def main(argv=None) -> int:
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
    ap.add_argument("--amp", choices=("none", "bf16"), help="bfloat16 autocast for the forward passes")
    ap.add_argument("--z-rho", dest="z_rho", type=float, help="frame-to-frame correlation of z (0: i.i.d., the paper)")
    ap.add_argument("--device", default="cpu", help="cpu or cuda")
    ap.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch default)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--checkpoint-every", type=int, default=5, help="epochs between checkpoints and validation")
    ap.add_argument("--resume", action="store_true", help="continue from the run dir's checkpoints")
    ap.add_argument("--export", help="write t2a_baseline/ and t2a_gan/ model folders here when done")
    ap.add_argument("--tiny", action="store_true", help="a tiny network (tests and smoke runs)")
    ap.add_argument("--max-clips", type=int, default=0, help="use only this many training clips (smoke runs)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    sched = dict(SCHEDULES[args.schedule])
    if args.lr2 is not None:
        sched["lr_d"] = sched["lr_g"] = args.lr2
    for k in ("epochs1", "epochs2", "batch", "lr1", "lr_d", "lr_g", "pairs", "amp", "z_rho"):
        if getattr(args, k) is not None:
            sched[k] = getattr(args, k)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("error: --device cuda requested but torch sees no CUDA device", file=sys.stderr)
        return 2
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    amp = lambda: torch.autocast(device.type, dtype=torch.bfloat16, enabled=sched["amp"] == "bf16")  # noqa: E731
    torch.manual_seed(args.seed)
    run = Path(args.run_dir)
    run.mkdir(parents=True, exist_ok=True)

    try:
        ds = load_dataset(args.data, seed=args.split_seed)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    train_clips, val_clips = ds.split("train"), ds.split("val")
    if args.max_clips:
        train_clips = train_clips[:args.max_clips]
        val_clips = val_clips[:max(4, args.max_clips // 10)]
    cfg = T2AConfig(n=32, n_x_proj=32, n_e_proj=16, n_e=16) if args.tiny else T2AConfig()
    cfg.z_rho = float(sched["z_rho"])
    if not 0.0 <= cfg.z_rho < 1.0:
        print(f"error: --z-rho must be in [0, 1), got {cfg.z_rho}", file=sys.stderr)
        return 2

    emb_path = run / "embedding.safetensors"
    if args.resume and emb_path.is_file():
        from safetensors.numpy import load_file

        emb = WordEmbedding.from_tensors(load_file(str(emb_path)), json.loads((run / "embedding.json").read_text()))
    else:
        emb = train_embedding([s for c in train_clips for s in c.captions], dim=cfg.n_e, seed=args.seed)
        from safetensors.numpy import save_file

        save_file(emb.tensors(), str(emb_path))
        (run / "embedding.json").write_text(json.dumps(emb.meta()))
    train, val = Corpus(train_clips, emb, device, cfg.max_words), Corpus(val_clips, emb, device, cfg.max_words)
    x0 = torch.from_numpy(np.stack([c.action for c in train_clips])[:, 0].mean(0)).to(device)
    real_group_distance = metrics.within_group_distance(ds.split("train"))
    info = {"schedule": args.schedule, **sched, "seed": args.seed, "split_seed": args.split_seed,
            "train_clips": len(train_clips), "train_pairs": int(len(train.pairs)), "val_pairs": int(len(val.pairs)),
            "device": str(device), "torch_threads": torch.get_num_threads(), "machine": platform.processor() or platform.machine(),
            "real_within_group_distance": real_group_distance}
    log.info("training with %s", json.dumps(info))
    losses = LossLog(run / "losses.csv", args.resume)
    t_start = time.perf_counter()

    # ---------------- stage 1: the autoencoder on L_a (Fig. 8) ----------------
    ae = Autoencoder(cfg).to(device)
    ae.G.x0.copy_(x0)
    s1 = run / "stage1.pt"
    s1_best = run / "stage1_best.pt"
    if args.stage in ("1", "all"):
        opt = torch.optim.Adam(ae.parameters(), lr=sched["lr1"])
        start, best = 0, float("inf")
        if args.resume and s1.is_file():
            ck = _load(s1, device)
            ae.load_state_dict(ck["model"]), opt.load_state_dict(ck["opt"])
            start, best = ck["epoch"], ck["best"]
            log.info("stage 1: resumed at epoch %d", start)
        from tqdm import tqdm

        bar = tqdm(range(start, sched["epochs1"]), desc="stage 1", initial=start, total=sched["epochs1"], mininterval=5)
        for epoch in bar:
            rng = np.random.default_rng((args.seed, 1, epoch))
            torch.manual_seed(args.seed * 100003 + epoch)
            tot, n = np.zeros(3), 0
            for b in _batches(train.epoch_pairs(sched["pairs"], rng), sched["batch"]):
                x, e, mask = train.batch(b)
                with amp():
                    xh, eh = ae(e, mask)
                L, lx, le = autoencoder_loss(x, xh.float(), e, eh.float(), mask)
                opt.zero_grad(set_to_none=True)
                L.backward()
                torch.nn.utils.clip_grad_norm_(ae.parameters(), 1.0)
                opt.step()
                tot += np.array([L.item(), lx.item(), le.item()]) * len(b)
                n += len(b)
            tot /= n
            row = {"stage": 1, "epoch": epoch + 1, "wall_s": round(time.perf_counter() - t_start, 1),
                   "loss": tot[0], "loss_x": tot[1], "loss_e": tot[2]}
            if (epoch + 1) % args.checkpoint_every == 0 or epoch + 1 == sched["epochs1"]:
                vl = validate_stage1(ae, val)
                row.update(val_loss=vl[0], val_loss_x=vl[1], val_loss_e=vl[2])
                if vl[0] < best:
                    best = vl[0]
                    _save(s1_best, {"model": ae.state_dict(), "epoch": epoch + 1, "val_loss": vl[0]})
                _save(s1, {"model": ae.state_dict(), "opt": opt.state_dict(), "epoch": epoch + 1, "best": best})
                plot_losses(run / "losses.csv", run / "losses.png")
                bar.set_postfix(loss=f"{tot[0]:.3f}", val=f"{vl[0]:.3f}")
            losses.write(row)
        info["stage1_best_val_loss"] = best
    # ---------------- stage 2: Algorithm 1 ----------------
    if args.stage in ("2", "all"):
        if not s1_best.is_file():
            print(f"error: stage 2 needs stage 1's {s1_best}; run --stage 1 first", file=sys.stderr)
            return 2
        ae.load_state_dict(_load(s1_best, device)["model"])
        E, G, D = ae.E, ae.G, Discriminator(cfg).to(device)  # G shares the stage-1 decoder's weights
        E.requires_grad_(False)
        E.eval()
        betas = (sched["beta1_2"], 0.999)
        opt_d = torch.optim.Adam(D.parameters(), lr=sched["lr_d"], betas=betas)
        opt_g = torch.optim.Adam(G.parameters(), lr=sched["lr_g"], betas=betas)
        s2, s2_best = run / "stage2.pt", run / "stage2_best.pt"
        start, best = 0, float("inf")
        if args.resume and s2.is_file():
            ck = _load(s2, device)
            G.load_state_dict(ck["G"]), D.load_state_dict(ck["D"])
            opt_d.load_state_dict(ck["opt_d"]), opt_g.load_state_dict(ck["opt_g"])
            start, best = ck["epoch"], ck["best"]
            log.info("stage 2: resumed at epoch %d", start)
        from tqdm import tqdm

        bar = tqdm(range(start, sched["epochs2"]), desc="stage 2", initial=start, total=sched["epochs2"], mininterval=5)
        for epoch in bar:
            rng = np.random.default_rng((args.seed, 2, epoch))
            torch.manual_seed(args.seed * 100003 + 7919 + epoch)
            tot, n = np.zeros(4), 0
            for b in _batches(train.epoch_pairs(sched["pairs"], rng), sched["batch"]):
                x, e, mask = train.batch(b)
                z = sample_z(len(b), cfg, device=device)
                with amp():
                    with torch.no_grad():
                        h = E(e)
                    fake = G(h, mask, z)
                    # D step: maximise log D(x, c) + log(1 - D(G(z, c), c))  (Eq. 1)
                    real_logit, fake_logit = D(x, h, mask), D(fake.detach(), h, mask)
                real_logit, fake_logit = real_logit.float(), fake_logit.float()
                ld = discriminator_loss(real_logit, fake_logit)
                opt_d.zero_grad(set_to_none=True)
                ld.backward()
                opt_d.step()
                # G step: maximise log D(G(z, c), c)
                with amp():
                    fake_logit_g = D(fake, h, mask)
                lg = generator_loss(fake_logit_g.float())
                opt_g.zero_grad(set_to_none=True)
                lg.backward()
                torch.nn.utils.clip_grad_norm_(G.parameters(), 1.0)
                opt_g.step()
                tot += np.array([ld.item(), lg.item(), torch.sigmoid(real_logit).mean().item(),
                                 torch.sigmoid(fake_logit).mean().item()]) * len(b)
                n += len(b)
            tot /= n
            row = {"stage": 2, "epoch": epoch + 1, "wall_s": round(time.perf_counter() - t_start, 1),
                   "d_loss": tot[0], "g_loss": tot[1], "d_real": tot[2], "d_fake": tot[3]}
            if (epoch + 1) % args.checkpoint_every == 0 or epoch + 1 == sched["epochs2"]:
                v = validate_stage2(E, G, D, val, seed=args.seed)
                row.update(v)
                score = float(stage2_score(v, real_group_distance))
                if score < best:
                    best = score
                    _save(s2_best, {"G": G.state_dict(), "epoch": epoch + 1, "score": score, **v})
                _save(s2, {"G": G.state_dict(), "D": D.state_dict(), "opt_d": opt_d.state_dict(),
                           "opt_g": opt_g.state_dict(), "epoch": epoch + 1, "best": best})
                plot_losses(run / "losses.csv", run / "losses.png")
                bar.set_postfix(d=f"{tot[0]:.3f}", g=f"{tot[1]:.3f}", div=f"{v['val_diversity']:.2f}",
                                energy=f"{v['val_energy_ratio']:.2f}")
            losses.write(row)
    info["wall_s_this_invocation"] = round(time.perf_counter() - t_start, 1)
    (run / f"train_info_stage{args.stage}.json").write_text(json.dumps(info, indent=1))
    if args.export:
        export(run, Path(args.export), cfg, emb, info, device)
    return 0


def export(run: Path, out: Path, cfg: T2AConfig, emb: WordEmbedding, info: dict, device="cpu") -> None:
    """Write ``out/t2a_baseline`` (stage 1's best) and ``out/t2a_gan`` (stage 2's best)."""
    ae = Autoencoder(cfg).to(device)
    s1_best = run / "stage1_best.pt"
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
            save_model_dir(out / "t2a_gan", cfg, ae.E, ae.G, emb, "gan",
                           {**info, "stage1_epoch": ck["epoch"], "stage2_epoch": ck2["epoch"],
                            **{k: ck2[k] for k in ("val_diversity", "val_energy_ratio", "score")}})
            log.info("exported %s", out / "t2a_gan")


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark of the Text2Action model on this CPU: training throughput and generation latency.

    python bench/bench_model.py [--repeats 5] [--threads 1] [--generation-only] [--retrieval FOLDER]

Training samples/s, stage 1 (autoencoder on L_a) and stage 2 (one D step + one G step),
for the plain eager fp32 loop at the paper's batch 32 against the CPU schedule's loop
(batch 64, in the precision ``--amp auto`` picks on this CPU: bfloat16 autocast where
``t2a_model.precision`` finds that it works, else fp32), side by side in one run: median over
repeats, and the ratio. Then generation latency of the shipped GAN and (with ``$T2A_DATA`` for its
exemplars) the retrieval-augmented model, retrieval included, interleaved: one sample of one sentence, and
16 samples of one sentence (p50 and p95, and the ratio to the GAN's). Random weights and inputs of the real
sizes are used for training (speed does not depend on the data); generation uses models/t2a_gan.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from t2a_model import precision
from t2a_model.model import Autoencoder, Discriminator, T2AConfig, autoencoder_loss, discriminator_loss, generator_loss


def stage1_step(ae, opt, B, L, amp):
    e = torch.randn(B, L, ae.cfg.n_e)
    mask = torch.ones(B, L, dtype=torch.bool)
    x = torch.randn(B, ae.cfg.T_o, ae.cfg.n_x)
    with amp.autocast("cpu"):
        xh, eh = ae(e, mask)
    loss, _, _ = autoencoder_loss(x, xh.float(), e, eh.float(), mask)
    opt.zero_grad()
    loss.backward()
    opt.step()


def stage2_step(ae, D, opt_g, opt_d, B, L, amp):
    cfg = ae.cfg
    e = torch.randn(B, L, cfg.n_e)
    mask = torch.ones(B, L, dtype=torch.bool)
    x = torch.randn(B, cfg.T_o, cfg.n_x)
    z = torch.randn(B, cfg.T_o, cfg.n_z)
    with amp.autocast("cpu"):
        with torch.no_grad():
            h = ae.E(e)
        fake = ae.G(h, mask, z)
        rl, fl = D(x, h, mask), D(fake.detach(), h, mask)
    ld = discriminator_loss(rl.float(), fl.float())
    opt_d.zero_grad()
    ld.backward()
    opt_d.step()
    with amp.autocast("cpu"):
        fg = D(fake, h, mask)
    lg = generator_loss(fg.float())
    opt_g.zero_grad()
    lg.backward()
    opt_g.step()


def throughput(step, B, repeats, steps=3):
    step(B)  # warm-up
    rates = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(steps):
            step(B)
        rates.append(B * steps / (time.perf_counter() - t))
    return statistics.median(rates)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--words", type=int, default=10, help="sentence length in the training benchmark (mean is ~9)")
    ap.add_argument("--latency-runs", type=int, default=200)
    ap.add_argument("--generation-only", action="store_true", help="skip the training part")
    ap.add_argument("--retrieval", default="retrieval", help="the retrieval-augmented model: 'retrieval' (models/) or a folder")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = T2AConfig()
    ae, D = Autoencoder(cfg), Discriminator(cfg)
    opt = torch.optim.Adam(ae.parameters(), 1e-4)
    opt_g, opt_d = torch.optim.Adam(ae.G.parameters(), 1e-4), torch.optim.Adam(D.parameters(), 1e-4)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), n={cfg.n}, T_o={cfg.T_o}, {args.words} words")
    if not args.generation_only:
        train_bench(args, ae, D, opt, opt_g, opt_d)
    generation_bench(args)


def train_bench(args, ae, D, opt, opt_g, opt_d):
    fp32, picked = precision.resolve("fp32"), precision.resolve("auto")
    print(f"CPU {precision.cpu_name()}; cpu schedule precision: {picked.reason}")
    print(f"{'training':28s} {'eager fp32 b32':>16s} {'cpu sched b64 ' + picked.name:>20s} {'ratio':>7s}")
    for name, fn in (("stage 1 (samples/s)", lambda B, amp: stage1_step(ae, opt, B, args.words, amp)),
                     ("stage 2 (samples/s)", lambda B, amp: stage2_step(ae, D, opt_g, opt_d, B, args.words, amp))):
        # interleave the two configurations so machine noise hits both alike
        base, fast = [], []
        for _ in range(args.repeats):
            base.append(throughput(lambda B: fn(B, fp32), 32, 1))
            fast.append(throughput(lambda B: fn(B, picked), 64, 1))
        b, f = statistics.median(base), statistics.median(fast)
        print(f"{name:28s} {b:16.1f} {f:20.1f} {f / b:7.2f}x")


def generation_bench(args):
    """Latency of the shipped GAN and, when it is there (with $T2A_DATA for its exemplars), of the
    retrieval-augmented model, retrieval included, interleaved run by run so that noise hits both alike."""
    from t2a_model import Text2Action

    models = {}
    for name, path in (("gan", "gan"), ("retrieval", args.retrieval)):
        try:
            models[name] = Text2Action.load(path)
        except Exception as exc:  # not shipped, or no dataset for the exemplars: say so, skip it
            print(f"generation latency of {name!r}: skipped ({exc})")
    if not models:
        return
    s = "a woman drinks a coffee"
    for n in (1, 16):
        ts = {k: [] for k in models}
        for m in models.values():
            m.generate(s, n, seed=0)
        for i in range(args.latency_runs):
            for k, m in models.items():
                t = time.perf_counter()
                m.generate(s, n, seed=i)
                ts[k].append((time.perf_counter() - t) * 1000)
        p50 = {k: np.percentile(v, 50) for k, v in ts.items()}
        for k, v in ts.items():
            ratio = f", {p50[k] / p50['gan']:.2f} x the GAN's" if k != "gan" and "gan" in p50 else ""
            print(f"generation, {n:2d} sample(s) of one sentence: p50 {p50[k]:.2f} ms, p95 {np.percentile(v, 95):.2f} ms"
                  f" ({models[k].kind} model, {args.latency_runs} runs{ratio})")


if __name__ == "__main__":
    main()

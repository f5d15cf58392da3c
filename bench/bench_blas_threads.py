"""NumPy's BLAS threads on the product's small matrix work: the process's default against one thread.

    T2A_DATA=... python bench/bench_blas_threads.py [--runs 30] [--load-repeats 3] [--retarget-runs 20]

Side by side in one run, interleaved call by call so that the machine's load hits both alike: each call
once as the process is (the BLAS threads OpenBLAS starts with, and whatever limit the code under test takes
itself) and once inside ``threadpoolctl.threadpool_limits(1, "blas")`` taken by this script. Measured:
generation of 1 and 16 samples of one sentence with the shipped GAN and the retrieval-augmented model
(exemplars from ``$T2A_DATA``), ``Text2Action.load("retrieval")`` (the encoder's states of the training
captions) and the retarget of a generated action (``baxter_sim.retarget.Retargeter``, from the rest
posture). Prints medians and the ratio default / one thread, the CPU and the load average. On code that
limits BLAS itself (t2a_model.blas) the ratio should be about 1; on code that does not it shows the cost.
Only this script's own imports are used, so it runs on older commits too (PYTHONPATH=<their src>).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import time
from contextlib import nullcontext

from threadpoolctl import threadpool_info, threadpool_limits


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, subprocess.CalledProcessError, StopIteration):
        return "unknown CPU"


def blas_threads() -> str:
    return ", ".join(f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info() if i["user_api"] == "blas")


def side_by_side(name, fn, runs, unit="ms", scale=1000.0):
    """fn() timed ``runs`` times in each arm, interleaved (the arm first in a pair alternates)."""
    arms = {"default": nullcontext, "1 thread": lambda: threadpool_limits(limits=1, user_api="blas")}
    ts = {k: [] for k in arms}
    for i in range(runs):
        order = list(arms) if i % 2 == 0 else list(arms)[::-1]
        for k in order:
            with arms[k]():
                t = time.perf_counter()
                fn()
                ts[k].append((time.perf_counter() - t) * scale)
    d, o = statistics.median(ts["default"]), statistics.median(ts["1 thread"])
    print(f"{name:44s} {d:10.2f} {o:10.2f} {unit:2s} {d / o:7.2f} x", flush=True)
    return d, o


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=30, help="generation calls per arm")
    ap.add_argument("--load-repeats", type=int, default=3, help="Text2Action.load('retrieval') per arm")
    ap.add_argument("--retarget-runs", type=int, default=20)
    ap.add_argument("--sentence", default="a woman drinks a coffee")
    args = ap.parse_args()

    import torch

    from baxter_sim.retarget import Retargeter
    from t2a_model import Text2Action

    torch.set_num_threads(1)  # torch's own threads are not under test here (the model card's --threads 1)
    print(f"CPU {cpu_model()}, {os.cpu_count()} cores; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    import t2a_model

    print(f"BLAS threads at start: {blas_threads()}; code under test: {os.path.dirname(t2a_model.__file__)}")
    print(f"{'':44s} {'default':>10s} {'1 thread':>10s}    {'ratio':>7s}")
    side_by_side('Text2Action.load("retrieval")', lambda: Text2Action.load("retrieval"), args.load_repeats, "s", 1.0)
    models = {"gan": Text2Action.load("gan"), "retrieval": Text2Action.load("retrieval")}
    for n in (1, 16):
        for k, m in models.items():
            m.generate(args.sentence, n, seed=0)  # warm-up
            seeds = iter(range(10 ** 6))
            side_by_side(f"generate {n:2d} sample(s), {k}", lambda: m.generate(args.sentence, n, seed=next(seeds)),
                         args.runs)
    r = Retargeter()
    poses = models["gan"].generate(args.sentence, 1, seed=0)[0]
    r.retarget_with_info(poses, start=r.rest_posture)  # warm-up (compiled kernels)
    side_by_side("retarget a generated action (from rest)", lambda: r.retarget_with_info(poses, start=r.rest_posture),
                 args.retarget_runs)
    print(f"BLAS threads at the end: {blas_threads()}; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()

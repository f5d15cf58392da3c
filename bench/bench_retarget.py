"""Time to retarget one 32-frame clip (IK + self-collision + time scaling), in ms.

    python bench/bench_retarget.py [--data DIR] [--clips 50] [--repeats 3]

Uses real dataset clips when ``--data`` or ``T2A_DATA`` is given, else seeded random
walks. Prints p50 and p95 per repeat and the median of those over the repeats.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from baxter_sim.retarget import Retargeter


def clips(data: str | None, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    if data:
        from t2a_model.data import load_dataset

        all_clips = load_dataset(data).clips
        return [all_clips[i].action for i in rng.choice(len(all_clips), n, replace=False)]
    out = []
    for _ in range(n):
        v = rng.normal(size=(7, 3))
        seq = []
        for _ in range(32):
            v = v + rng.normal(scale=0.2, size=(7, 3))
            seq.append(np.concatenate([np.zeros(3), (v / np.linalg.norm(v, axis=1, keepdims=True)).ravel()]))
        out.append(np.array(seq))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("T2A_DATA"))
    ap.add_argument("--clips", type=int, default=50)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    rt = Retargeter()
    cs = clips(a.data, a.clips)
    rt.retarget(cs[0])  # warm-up
    p50s, p95s = [], []
    for r in range(a.repeats):
        ts = []
        for c in cs:
            t0 = time.perf_counter()
            rt.retarget(c)
            ts.append((time.perf_counter() - t0) * 1e3)
        p50s.append(np.percentile(ts, 50))
        p95s.append(np.percentile(ts, 95))
        print(f"repeat {r}: p50 {p50s[-1]:.2f} ms, p95 {p95s[-1]:.2f} ms over {len(ts)} clips")
    src = "dataset clips" if a.data else "random walks"
    print(f"retarget one 32-frame clip ({src}): median p50 {np.median(p50s):.2f} ms, median p95 {np.median(p95s):.2f} ms")


if __name__ == "__main__":
    main()

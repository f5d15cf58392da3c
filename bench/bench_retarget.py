"""Time to retarget one 32-frame clip (IK + self-collision + time scaling), in ms, and its slow-down.

    python bench/bench_retarget.py [--data DIR] [--clips 50] [--repeats 3] [--generated N]

Uses real dataset clips when ``--data`` or ``T2A_DATA`` is given, else seeded random
walks; with ``--generated N``, N samples of each of 20 sentences from the shipped GAN. Two
retargeters on the same clips, interleaved: ``per-frame`` (the retargeter
before issue 11, ``RetargetConfig.per_frame()``) and ``new`` (``RetargetConfig()``: the
whole-clip smoothing for tempo, rebalanced time scaling). Prints p50 and p95 per repeat,
the median of those over the repeats, and the slow-down p50 (duration / nominal).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from baxter_sim.retarget import RetargetConfig, Retargeter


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
    ap.add_argument("--generated", type=int, default=0,
                    help="instead of clips: N samples of each of the 20 sentences of measure_retarget_dataset.py "
                         "from the shipped GAN")
    a = ap.parse_args()
    if a.generated:
        sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
        from measure_retarget_dataset import generated_actions

        cs = generated_actions(a.generated)
    else:
        cs = clips(a.data, a.clips)
    first = Retargeter(config=RetargetConfig.per_frame())
    rts = {"per-frame": first, "new": Retargeter(robot=first.robot)}
    for rt in rts.values():
        rt.retarget(cs[0])  # warm-up
    p50s = {n: [] for n in rts}
    p95s = {n: [] for n in rts}
    for r in range(a.repeats):
        ts = {n: [] for n in rts}
        for c in cs:
            for n, rt in rts.items():  # interleaved: both see the same machine load
                t0 = time.perf_counter()
                rt.retarget(c)
                ts[n].append((time.perf_counter() - t0) * 1e3)
        for n in rts:
            p50s[n].append(np.percentile(ts[n], 50))
            p95s[n].append(np.percentile(ts[n], 95))
        print(f"repeat {r}: " + ", ".join(f"{n} p50 {p50s[n][-1]:.2f} ms, p95 {p95s[n][-1]:.2f} ms" for n in rts)
              + f" over {len(cs)} clips")
    src = f"{len(cs)} generated actions" if a.generated else "dataset clips" if a.data else "random walks"
    for n, rt in rts.items():
        slow = np.median([rt.retarget_with_info(c).slowdown for c in cs])
        print(f"{n:>9}: retarget one 32-frame clip ({src}): median p50 {np.median(p50s[n]):.2f} ms, "
              f"median p95 {np.median(p95s[n]):.2f} ms; slow-down p50 {slow:.2f}")

if __name__ == "__main__":
    main()

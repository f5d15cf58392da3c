"""Time to retarget one 32-frame action (IK + self-collision + time scaling), in ms: a reference commit
beside the working tree, and their slow-downs.

    python bench/bench_retarget.py [--data DIR] [--clips 50 | --every N] [--repeats 3] [--generated N]
        [--hard] [--ref 2cc7bb7]

Each retargeter (``Retargeter()``, its defaults) runs in a process of its own (``bench/retarget_worker.py``,
the reference's tree unpacked by ``git archive``), on the same actions, interleaved action by action. The
actions: ``--clips`` random dataset clips (seeded) or every N-th clip (``--every``) when ``--data`` or
``T2A_DATA`` is given, else seeded random walks; with ``--generated N``, N samples of each of 20 sentences
from the shipped GAN; with ``--hard``, the 26 hard clips of bench/compare_ik_pink.py. Prints p50 and p95 per
repeat, the median of those over the repeats, the ratio to the reference, the slow-down p50 and the CPU.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from measure_retarget_dataset import (REFERENCE, REPO, Worker, cpu_name, generated_actions,  # noqa: E402
                                      hard_set, reference_tree)


def clips(data: str | None, n: int, every: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    if data:
        from t2a_model.data import load_dataset

        all_clips = load_dataset(data).clips
        if every:
            return [c.action for c in all_clips[::every]]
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
    ap.add_argument("--every", "--subset", type=int, default=0, help="every N-th dataset clip instead of --clips")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--generated", type=int, default=0,
                    help="instead of clips: N samples of each of the 20 sentences of measure_retarget_dataset.py "
                         "from the shipped GAN")
    ap.add_argument("--hard", action="store_true", help="instead of clips: the 26 hard clips")
    ap.add_argument("--ref", default=REFERENCE, help="the reference commit")
    a = ap.parse_args()
    if a.generated:
        cs, src = [a_ for _, a_ in generated_actions(a.generated)], f"{20 * a.generated} generated actions"
    elif a.hard:
        from baxter_sim.retarget import Retargeter
        from t2a_model.data import load_dataset

        rt = Retargeter()
        cs, src = [c.action for c in hard_set(load_dataset(a.data).clips, rt.ik, rt.collision)], "26 hard clips"
    else:
        cs = clips(a.data, a.clips, a.every)
        src = f"{len(cs)} dataset clips" if a.data else f"{len(cs)} random walks"
    workers = {f"ref {a.ref}": Worker(reference_tree(a.ref)), "this tree": Worker(REPO)}
    for w in workers.values():
        w.retarget(cs[0])  # warm-up
    p50s = {n: [] for n in workers}
    p95s = {n: [] for n in workers}
    slow = {n: [] for n in workers}
    for r in range(a.repeats):
        ts = {n: [] for n in workers}
        for c in cs:
            for n, w in workers.items():  # interleaved: both see the same machine load
                out = w.retarget(c)
                ts[n].append(out["ms"])
                if r == 0:
                    slow[n].append(out["slowdown"])
        for n in workers:
            p50s[n].append(np.percentile(ts[n], 50))
            p95s[n].append(np.percentile(ts[n], 95))
        print(f"repeat {r}: " + ", ".join(f"{n} p50 {p50s[n][-1]:.2f} ms, p95 {p95s[n][-1]:.2f} ms" for n in workers)
              + f" over {len(cs)} actions")
    ref = np.median(p50s[f"ref {a.ref}"])
    for n in workers:
        print(f"{n:>12}: retarget one action ({src}): median p50 {np.median(p50s[n]):.2f} ms "
              f"({np.median(p50s[n]) / ref:.2f} x ref {a.ref}), median p95 {np.median(p95s[n]):.2f} ms; "
              f"slow-down p50 {np.median(slow[n]):.3f}")
    print(f"CPU: {cpu_name()}")
    for w in workers.values():
        w.close()


if __name__ == "__main__":
    main()

"""The retargeter with the collision term in its IK (this tree) against a reference commit, side by side.

    python bench/compare_collision_ik.py [--ref COMMIT] [--sets hard,every] [--every 10] [--limit N]

The reference's ``src/baxter_sim`` is exported from git (``git archive``) into a temporary folder and
imported as ``baxter_sim_ref``; both retargeters run ``retarget_with_info(poses)`` on the same clips,
interleaved clip by clip (so that their times see the same load). Figures per clip set, as
bench/compare_ik_pink.py defines them: time per clip (median, p95, and the ratio of the medians),
bone/link cosine (mean, p10 over frames, arms and bones), frozen clips (a bone swings > 30 deg
while its link swings < 10 deg), frames in collision (coal, every pair, the meshes as Pinocchio
loads them, margins 0 and 0.01 m), and the repaired frames. Clip sets: ``hard``: the 26 clips of
compare_ik_pink.py (its six named clips plus the 20 of every 10th clip whose raw BoneIK collides
in the most frames, >= 8); ``every``: every ``--every``-th clip; with ``--generated N``, N actions of each of
bench/measure_retarget_dataset.py's 20 sentences from the shipped model.
"""

from __future__ import annotations

import argparse
import importlib
import io
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

from baxter_sim.collision import SelfCollision
from baxter_sim.retarget import Retargeter, human_bones
from baxter_sim.robot import ARM_JOINTS, load_baxter

HARD_CLIPS = ("0003", "1139", "2167", "1830", "0678", "0684")  #: as in bench/compare_ik_pink.py
ROOT = Path(__file__).resolve().parents[1]


def swing(d: np.ndarray) -> np.ndarray:
    """(2, 2) degrees: how far each unit direction of (T, 2, 2, 3) swings (bench/measure_retarget_dataset.py)."""
    m = d.mean(0)
    m = m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)
    return 2.0 * np.degrees(np.arccos(np.clip((d * m).sum(-1), -1.0, 1.0))).max(0)


def import_ref(commit: str):
    """``baxter_sim`` of ``commit``, imported as ``baxter_sim_ref``."""
    data = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "src/baxter_sim"], check=True,
                          capture_output=True).stdout
    root = Path(tempfile.mkdtemp(prefix="ref_"))
    with tarfile.open(fileobj=io.BytesIO(data)) as tf:
        tf.extractall(root, filter="data")
    (root / "src" / "baxter_sim").rename(root / "baxter_sim_ref")
    sys.path.insert(0, str(root))
    return importlib.import_module("baxter_sim_ref.retarget")


def hard_set(clips, rt) -> list:
    """compare_ik_pink.py's hard set: the named clips plus the 20 of every 10th whose raw BoneIK collides most."""
    by_id = {c.clip_id: c for c in clips}
    named = [by_id[i] for i in HARD_CLIPS if i in by_id]
    counts = []
    for c in clips[::10]:
        if c.clip_id in HARD_CLIPS:
            continue
        seed, n = None, 0
        for b in human_bones(c.action):
            seed = rt.ik.solve(b, seed)
            n += rt.collision.in_collision(rt.ik.full_q(seed))
        if n >= 8:
            counts.append((n, c.clip_id, c))
    counts.sort(key=lambda t: (-t[0], t[1]))
    return named + [c for _, _, c in counts[:20]]


class Tally:
    def __init__(self, ik, check: SelfCollision):
        self.ik, self.check = ik, check
        self.ms, self.cos, self.frozen, self.hit0, self.hit1, self.frames, self.repaired = [], [], [], 0, 0, 0, 0

    def add(self, clip_id, poses, q, ms, repaired):
        self.ms.append(ms)
        bones = human_bones(poses)
        links = np.stack([self.ik.link_directions(x) for x in q])
        self.cos.extend((links * bones).sum(-1).ravel())
        if np.any((swing(bones) > 30.0) & (swing(links) < 10.0)):
            self.frozen.append(clip_id)
        self.hit0 += sum(self.check.in_collision_exhaustive(self.ik.full_q(x), margin=0.0) for x in q)
        self.hit1 += sum(self.check.in_collision_exhaustive(self.ik.full_q(x)) for x in q)
        self.frames += len(q)
        self.repaired += repaired

    def row(self) -> str:
        c = np.array(self.cos)
        return (f"ms p50 {np.median(self.ms):6.1f} p95 {np.percentile(self.ms, 95):6.1f} | cosine mean {c.mean():.4f} "
                f"p10 {np.percentile(c, 10):.4f} | frozen {len(self.frozen)} {self.frozen} | frames in collision "
                f"m=0 {self.hit0}, m=0.01 {self.hit1} of {self.frames} | repaired frames {self.repaired}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("T2A_DATA"))
    ap.add_argument("--ref", default="main", help="reference commit (default main)")
    ap.add_argument("--sets", default="hard,every")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--limit", type=int, default=0)
    ap.add_argument("--generated", type=int, default=0,
                    help="also N generated actions of each of measure_retarget_dataset.py's 20 sentences")
    a = ap.parse_args(argv)
    from t2a_model.data import load_dataset

    ref_mod = import_ref(a.ref)
    clips = load_dataset(a.data).clips
    robot = load_baxter()
    new, ref = Retargeter(robot), ref_mod.Retargeter(robot)
    check = SelfCollision(robot, obb_meshes=False, certify=False)
    cpu = next((ln.split(":", 1)[1].strip() for ln in subprocess.run(["lscpu"], capture_output=True, text=True)
                .stdout.splitlines() if ln.startswith("Model name")), "?")
    print(f"CPU: {cpu}; reference {a.ref} ({subprocess.run(['git', '-C', str(ROOT), 'rev-parse', '--short', a.ref], capture_output=True, text=True).stdout.strip()})")
    sets = {}
    want = a.sets.split(",")
    if "hard" in want:
        sets["hard"] = hard_set(clips, ref)
    if "every" in want:
        sets[f"every {a.every}th"] = clips[::a.every]
    if a.generated:
        sys.path.insert(0, str(ROOT / "bench"))
        from types import SimpleNamespace

        from measure_retarget_dataset import generated_actions

        sets[f"generated ({a.generated} x 20)"] = [SimpleNamespace(clip_id=label, action=x)
                                                   for label, x in generated_actions(a.generated)]
    for title, cs in sets.items():
        cs = cs[:a.limit] if a.limit else cs
        for rt in (new, ref):
            rt.retarget_with_info(cs[0].action)  # warm-up
        tallies = {"ref": Tally(ref.ik, check), "new": Tally(new.ik, check)}
        for c in cs:
            for name, rt in (("ref", ref), ("new", new)):
                t0 = time.perf_counter()
                info = rt.retarget_with_info(c.action)
                ms = 1e3 * (time.perf_counter() - t0)
                tj = info.trajectory
                cols = [tj.joint_names.index(n) for n in ARM_JOINTS]
                tallies[name].add(c.clip_id, c.action, tj.positions[:, cols], ms, len(info.repaired_frames))
        print(f"\n== {title}: {len(cs)} clips")
        for name, t in tallies.items():
            print(f"{name:>4}: {t.row()}")
        print(f"time ratio new / ref (medians): {np.median(tallies['new'].ms) / np.median(tallies['ref'].ms):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Retarget Text2Action dataset clips and generated actions: a reference commit beside the working tree.

    python bench/measure_retarget_dataset.py --data DIR [--sets clips,generated,hard] [--every N | --limit N]
        [--generated N] [--ref 2cc7bb7] [--no-toppra] [--blends] [--json out.json]

Two retargeters, each ``Retargeter()`` with its defaults, each in a process of its own
(``bench/retarget_worker.py``): the reference commit (``--ref``, its tree unpacked with ``git archive`` into
``/tmp/t2a-ref-COMMIT``) and this tree. They get the same actions, interleaved action by action (one runs
while the other waits, so the times see the same machine load), and everything below is measured here, by
this tree's code, on the trajectories they return. The sets: ``clips``, the dataset clips (every N-th with
``--every``, the first N with ``--limit``); ``generated``, N samples of each of 20 sentences from the shipped
model (``Text2Action.load().generate(sentence, N, seed=i)``; this imports torch, the retargeter does not);
``hard``, the 26 hard clips of ``bench/compare_ik_pink.py`` (:func:`hard_set`). Per action (no start
configuration):

* limits: positions on the Hermite curve (20 samples a segment) against the URDF position limits; velocity
  and acceleration against the URDF velocity limit x 0.9 and 4 rad/s^2, both as the exact per-segment peaks
  and sampled every 1 ms the way the simulator interpolates (relative tolerance 1e-6). A trajectory counts
  once if it exceeds any of them.
* self-collision: every knot checked by coal on *every* pair (no broad phase) with the meshes as Pinocchio
  loads them; and the executed path (the Hermite curve, 10 points a segment) for contact (margin 0).
* agreement: cosine between each human bone direction and the robot's link direction (s1->e1 upper arm,
  e1->w1 forearm) per frame, arm and bone (mean, 10th percentile); frozen: an action where a person's bone
  swings more than 30 deg while the robot's link swings less than 10 deg.
* slow-down: trajectory duration / nominal duration (10 frames/s); and on the same paths (each
  retargeter's frames as it returns them, no start), TOPP-RA (toppra 0.6.10, optional:
  ``pip install toppra==0.6.10``): the not-a-knot cubic spline through the frames at 0.1 s spacing,
  joint velocity and acceleration constraints (the same limits), 4 grid points a segment, rest to rest;
  "capped" adds ds/dt <= 1 (no faster than 10 frames/s), and "capped, 1 ms" is that duration stretched
  until its own output holds the limits sampled every 1 ms (TOPP-RA holds them at its grid points only).
  Beside it, this tree's time scalings on the same paths (without the curve check's rest knots), and their
  time a path; "optimal uncapped" lets segments run down to a tenth of the frame time, as TOPP-RA uncapped
  (with 3 finer passes of its choice of speeds, as the wider speed range needs).
* time per action (ms) of ``Retargeter.retarget_with_info``: p50, p95 and the ratio to the reference.
* with ``--blends``, each action also from the previous action's last frame (a robot going on from one
  action to the next): the blend's route (each tree's names), its duration and contact along it (margin 0);
  ``bench/bench_blend.py`` measures the blends themselves.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from baxter_sim.collision import SelfCollision
from baxter_sim.ik import BoneIK
from baxter_sim.retarget import Retargeter, human_bones
from baxter_sim.robot import ARM_JOINTS, load_baxter
from baxter_sim.timeopt import TIME_SCALINGS, optimal_segments, time_scale
from baxter_sim.timescale import hermite_rates, hermite_sample, segment_peaks

TOL = 1e-6
REPO = Path(__file__).resolve().parents[1]
REFERENCE = "2cc7bb7"  #: the retargeter of issue 23's "today"

#: the generated set: 20 sentences (seed i for sentence i)
SENTENCES = (
    "a man is waving his hand", "a woman drinks a coffee", "a person raises both arms", "a man is throwing a ball",
    "a woman is clapping her hands", "a man points to the left", "a person stretches his arms",
    "a woman is brushing her hair", "a man is boxing", "a person is waving goodbye",
    "a girl is dancing to the hip hop beat", "a person plays the violin", "a man lifts a heavy box",
    "a woman is swimming", "a man is playing the drums", "a person claps above the head", "a man salutes",
    "a woman is stretching her arms up", "a boy is punching", "a man is playing the guitar",
)
#: the clips that the old per-frame retargeter froze or that collide in many frames (compare_ik_pink.py's)
HARD_CLIPS = ("0003", "1139", "2167", "1830", "0678", "0684")


def swing(d: np.ndarray) -> np.ndarray:
    """(2 arms, 2 bones) degrees: how far each unit direction of (T, 2, 2, 3) swings over the clip
    (twice the largest angle from its mean direction)."""
    m = d.mean(0)
    m = m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)
    return 2.0 * np.degrees(np.arccos(np.clip((d * m).sum(-1), -1.0, 1.0))).max(0)


def boneik_raw(ik: BoneIK, poses: np.ndarray) -> np.ndarray:
    """Per-frame BoneIK, warm-started, no smoothing or repair (FrameRepair.solve's first loop, baxter_sim.frames)."""
    bones = human_bones(poses)
    q = np.empty((len(bones), len(ARM_JOINTS)))
    seed = None
    for k, b in enumerate(bones):
        q[k] = seed = ik.solve(b, seed)
    return q


def hard_set(clips, ik: BoneIK, col: SelfCollision, every: int = 10, extra: int = 20, min_frames: int = 8) -> list:
    """The named hard clips plus the ``extra`` clips of every ``every``-th whose raw BoneIK collides most.

    "Raw" is the per-frame IK without the collision term (the IK the set was chosen with, before issue 23):
    with the term, few clips collide per frame and the set would shrink to the named clips; ``ik`` is
    rebuilt without it when it has one."""
    if getattr(ik, "spheres", None) is not None:
        ik = BoneIK(ik.robot, collision=None)
    by_id = {c.clip_id: c for c in clips}
    named = [by_id[i] for i in HARD_CLIPS if i in by_id]
    counts = []
    for c in clips[::every]:
        if c.clip_id in HARD_CLIPS:
            continue
        n = sum(col.in_collision(ik.full_q(x)) for x in boneik_raw(ik, c.action))
        if n >= min_frames:
            counts.append((n, c.clip_id, c))
    counts.sort(key=lambda t: (-t[0], t[1]))
    print(f"hard set: {len(named)} named clips + {min(extra, len(counts))} of {len(counts)} clips (every {every}-th) "
          f"whose raw BoneIK collides in >= {min_frames} frames")
    return named + [c for _, _, c in counts[:extra]]


def generated_actions(n: int) -> list[tuple[str, np.ndarray]]:
    """(label, action): n samples of each of SENTENCES, sentence i with seed i."""
    from t2a_model import Text2Action  # torch: only here, never in baxter_sim

    model = Text2Action.load()
    return [(f"'{s}' #{k}", a) for i, s in enumerate(SENTENCES) for k, a in enumerate(model.generate(s, n, seed=i))]


def reference_tree(commit: str) -> Path:
    """This repository's tree at ``commit``, unpacked once (git archive) into /tmp."""
    full = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", commit], check=True,
                          capture_output=True, text=True).stdout.strip()
    root = Path(f"/tmp/t2a-ref-{full}")
    if not (root / "src").is_dir():
        root.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", full], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    return root


class Worker:
    """A retargeter of one source tree in its own process (bench/retarget_worker.py)."""

    def __init__(self, tree: Path):
        env = {**os.environ, "PYTHONPATH": str(tree / "src")}
        self.p = subprocess.Popen([sys.executable, str(REPO / "bench" / "retarget_worker.py")], env=env,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.limits = pickle.load(self.p.stdout)

    def retarget(self, poses: np.ndarray, start=None) -> dict:
        pickle.dump((np.asarray(poses), start), self.p.stdin)
        self.p.stdin.flush()
        return pickle.load(self.p.stdout)

    def close(self) -> None:
        self.p.stdin.close()
        self.p.wait(timeout=30)


def cpu_name() -> str:
    out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    return next((ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), "unknown")


def dense_excess(t: np.ndarray, q: np.ndarray, v: np.ndarray, vmax, amax, step: float = 1e-3) -> tuple[float, float]:
    """Largest |velocity| / vmax and |acceleration| / amax of the Hermite curve sampled every ``step`` s,
    segment by segment as the simulator's executor interpolates it (baxter_sim.executor.Plan.sample)."""
    ts = np.arange(0.0, t[-1], step)
    k = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 2)
    h = (t[k + 1] - t[k])[:, None]
    s = ((ts - t[k]) / h[:, 0])[:, None]
    vel, acc = hermite_rates(q[k], q[k + 1], v[k], v[k + 1], h, s)
    return float(np.max(np.abs(vel) / vmax)), float(np.max(np.abs(acc) / amax))


class Toppra:
    """TOPP-RA's duration on a path (see the module docstring), or None without toppra."""

    def __init__(self, vmax, amax, dt: float):
        try:
            import toppra as ta
            import toppra.algorithm as algo
            import toppra.constraint as con
        except ImportError:
            self.ok = False
            return
        import logging

        logging.getLogger("toppra").setLevel(logging.ERROR)
        self.ok, self.ta, self.algo, self.con, self.dt = True, ta, algo, con, dt
        self.vlim, self.alim, self.vmax, self.amax = np.stack([-vmax, vmax], 1), np.stack([-amax, amax], 1), vmax, amax

        class Capped(con.JointVelocityConstraint):  # and ds/dt <= 1: x = (ds/dt)^2 <= 1
            def compute_constraint_params(self, path, gridpoints):
                out = list(super().compute_constraint_params(path, gridpoints))
                out[-1][:, 1] = np.minimum(out[-1][:, 1], 1.0)
                return tuple(out)

        self.Capped = Capped

    def slowdowns(self, q: np.ndarray) -> tuple[float, float, float]:
        """(uncapped, capped, capped and stretched to hold the limits every 1 ms) duration / nominal."""
        n = len(q)
        ss = np.arange(n) * self.dt
        path = self.ta.SplineInterpolator(ss, q)
        grid = np.linspace(0.0, ss[-1], 4 * (n - 1) + 1)
        out = []
        for vcon in (self.con.JointVelocityConstraint(self.vlim), self.Capped(self.vlim)):
            inst = self.algo.TOPPRA([vcon, self.con.JointAccelerationConstraint(self.alim)], path, gridpoints=grid)
            jnt = inst.compute_trajectory(0, 0)
            out.append(jnt)
        if any(j is None for j in out):
            return np.nan, np.nan, np.nan
        jc = out[1]
        ts = np.arange(0.0, jc.duration, 1e-3)
        f = max(1.0, np.max(np.abs(jc(ts, 1)) / self.vmax), np.sqrt(np.max(np.abs(jc(ts, 2)) / self.amax)))
        return out[0].duration / ss[-1], jc.duration / ss[-1], f * jc.duration / ss[-1]


class Tally:
    """The figures of one retargeter on one set of actions, measured here on the trajectories it returns."""

    def __init__(self, rt: Retargeter, col: SelfCollision, limits: dict):
        self.rt, self.col, self.lim = rt, col, limits
        self.exceeded = {"position": 0, "peaks": 0, "1 ms": 0, "any": 0}
        self.frames = self.colliding = self.repaired = self.rest_knots = 0
        self.path_contact_samples = self.path_contact_traj = self.path_samples = 0
        self.cos, self.slow, self.ms, self.paths, self.worst = [], [], [], [], []
        self.frozen: list[str] = []  #: the actions that froze (clip ids; a generated one as 'sentence' #sample)
        self.routes: dict[str, int] = {}
        self.blend_s, self.blend_contact = [], 0

    def add_blend(self, r: dict) -> None:
        """A retargeting with the previous action's end as start: its lead-in to frame 0."""
        off, t = r["frame_offset"], r["times"]
        self.routes[r["blend_route"]] = self.routes.get(r["blend_route"], 0) + 1
        self.blend_s.append(float(t[off]))
        if off > 0:
            _, qb, _, _ = hermite_sample(t[: off + 1], r["positions"][: off + 1], r["velocities"][: off + 1],
                                         per_segment=10)
            self.blend_contact += any(self.col.in_collision(self.rt.ik.full_q(x), margin=0.0) for x in qb)

    def add(self, action: np.ndarray, r: dict, label: str = "") -> None:
        rt, col, lim = self.rt, self.col, self.lim
        self.ms.append(r["ms"])
        q, v, t = r["positions"], r["velocities"], r["times"]
        vmax, amax = lim["max_velocity"], lim["max_acceleration"]
        vp, ap = segment_peaks(q, v, np.diff(t))
        _, qs, _, _ = hermite_sample(t, q, v, per_segment=20)
        wv, wa = dense_excess(t, q, v, vmax, amax)
        self.worst.append(max(wv, wa))
        bad = {"position": bool(np.any(qs < lim["lower"] - TOL) or np.any(qs > lim["upper"] + TOL)),
               "peaks": bool(np.any(vp > vmax * (1 + TOL)) or np.any(ap > amax * (1 + TOL))),
               "1 ms": wv > 1 + TOL or wa > 1 + TOL}
        bad["any"] = not (np.all(np.isfinite(q)) and np.all(np.diff(t) > 0)) or any(bad.values())
        for k, b in bad.items():
            self.exceeded[k] += b
        bones = human_bones(action)
        links = np.stack([rt.ik.link_directions(x) for x in q])
        self.cos.extend((links * bones).sum(-1).ravel())
        self.frames += len(q)
        self.colliding += sum(col.in_collision_exhaustive(rt.ik.full_q(x)) for x in q)
        if np.any((swing(bones) > 30.0) & (swing(links) < 10.0)):
            self.frozen.append(label)
        _, qd, _, _ = hermite_sample(t, q, v, per_segment=10)
        hits = sum(col.in_collision(rt.ik.full_q(x), margin=0.0) for x in qd)
        self.path_contact_samples += hits
        self.path_contact_traj += hits > 0
        self.path_samples += len(qd)
        self.rest_knots += len(r["rest_knots"])
        self.repaired += len(r["repaired_frames"])
        self.slow.append(r["slowdown"])
        self.paths.append(q)

    def figures(self) -> dict:
        cos = np.array(self.cos)
        return {
            "actions": len(self.slow), "frames": self.frames, "trajectories_exceeding_limits": dict(self.exceeded),
            "largest_1ms_limit_ratio": float(max(self.worst)),
            "frames_repaired": self.repaired, "frames_in_collision": int(self.colliding),
            "frames_brought_to_rest": int(self.rest_knots),
            "path_samples_in_contact": int(self.path_contact_samples), "path_samples": int(self.path_samples),
            "trajectories_with_path_contact": int(self.path_contact_traj), "frozen_actions": len(self.frozen),
            "frozen_which": list(self.frozen),
            "cosine_mean": float(cos.mean()), "cosine_p10": float(np.percentile(cos, 10)),
            "slowdown_p50": float(np.median(self.slow)), "slowdown_p90": float(np.percentile(self.slow, 90)),
            "retarget_ms_p50": float(np.median(self.ms)), "retarget_ms_p95": float(np.percentile(self.ms, 95)),
            "blend_routes": dict(self.routes), "blends_with_contact": int(self.blend_contact),
            "blend_s_p50": float(np.median(self.blend_s)) if self.blend_s else 0.0,
            "blend_s_p90": float(np.percentile(self.blend_s, 90)) if self.blend_s else 0.0,
        }


def rows(f: dict, ref: dict) -> list[tuple[str, str]]:
    ex = f["trajectories_exceeding_limits"]
    return [
        ("actions / frames", f"{f['actions']} / {f['frames']}"),
        ("cosine mean / p10", f"{f['cosine_mean']:.4f} / {f['cosine_p10']:.4f}"),
        ("frozen (bone > 30 deg, link < 10 deg)", str(f["frozen_actions"])
         + (f" ({', '.join(f['frozen_which'][:4])}{', ...' if len(f['frozen_which']) > 4 else ''})"
            if f["frozen_which"] else "")),
        ("exceeding pos / peaks / 1 ms / any", "{position} / {peaks} / {1 ms} / {any}".format(**ex)),
        ("largest limit ratio, 1 ms samples", f"{f['largest_1ms_limit_ratio']:.6f}"),
        ("frames in collision (coal, every pair)", str(f["frames_in_collision"])),
        ("executed path: samples in contact (trajs)",
         f"{f['path_samples_in_contact']} ({f['trajectories_with_path_contact']})"),
        ("frames repaired / brought to rest", f"{f['frames_repaired']} / {f['frames_brought_to_rest']}"),
        ("slow-down p50 / p90", f"{f['slowdown_p50']:.3f} / {f['slowdown_p90']:.3f}"),
        ("retarget ms p50 / p95", f"{f['retarget_ms_p50']:.2f} / {f['retarget_ms_p95']:.2f}"),
        ("retarget ms p50 / reference's", f"{f['retarget_ms_p50'] / ref['retarget_ms_p50']:.2f}"),
    ] + ([
        ("blends: with contact", str(f["blends_with_contact"])),
        ("blend duration p50 / p90 (s)", f"{f['blend_s_p50']:.2f} / {f['blend_s_p90']:.2f}"),
        ("blend routes", ", ".join(f"{k} {n}" for k, n in sorted(f["blend_routes"].items()))),
    ] if f["blend_routes"] else [])


def print_side_by_side(title: str, figs: dict[str, dict]) -> None:
    ref = next(iter(figs.values()))
    table = {n: rows(f, ref) for n, f in figs.items()}
    first = next(iter(table.values()))
    w0 = max(len(k) for k, _ in first)
    w = {n: max(len(n), max(len(v) for _, v in t)) for n, t in table.items()}
    print(f"\n== {title}")
    print(f"{'':<{w0}}  " + "  ".join(f"{n:>{w[n]}}" for n in table))
    for i, (k, _) in enumerate(first):
        print(f"{k:<{w0}}  " + "  ".join(f"{t[i][1]:>{w[n]}}" for n, t in table.items()))


def same_paths_table(tallies: dict[str, Tally], topp: Toppra, lim: dict) -> dict:
    """Slow-down p50 of this tree's time scalings and of TOPP-RA on each retargeter's paths."""
    out, ms_p50 = {}, {}
    bounds = (lim["lower"], lim["upper"])
    for name, tally in tallies.items():
        paths = [q for q in tally.paths if len(q) > 2]
        row = {}
        for method in TIME_SCALINGS:
            slow, ms = [], []
            for q in paths:
                t0 = time.perf_counter()
                h = time_scale(q, lim["frame_dt"], lim["max_velocity"], lim["max_acceleration"], method,
                               bounds=bounds)[0]
                ms.append((time.perf_counter() - t0) * 1e3)
                slow.append(h.sum() / (lim["frame_dt"] * (len(q) - 1)))
            row[method], ms_p50[method] = float(np.median(slow)), float(np.median(ms))
        # the same without the cap at the person's speed (segments down to a tenth of the frame time)
        row["optimal uncapped"] = float(np.median([
            optimal_segments(q, lim["frame_dt"], lim["max_velocity"], lim["max_acceleration"], bounds=bounds,
                             max_speedup=10.0, refine=3)[0].sum() / (lim["frame_dt"] * (len(q) - 1)) for q in paths]))
        if topp.ok:
            tp = np.array([topp.slowdowns(q) for q in paths])
            for i, k in enumerate(("TOPP-RA", "TOPP-RA capped", "TOPP-RA capped, 1 ms")):
                row[k] = float(np.nanmedian(tp[:, i]))
            row["optimal / TOPP-RA capped"] = row["optimal"] / row["TOPP-RA capped"]
            row["optimal / TOPP-RA"] = row["optimal"] / row["TOPP-RA"]
            row["optimal uncapped / TOPP-RA"] = row["optimal uncapped"] / row["TOPP-RA"]
        out[name] = row
    print("slow-down p50 on the same paths (each retargeter's frames; this tree's time scalings" +
          ("" if topp.ok else "; toppra not installed: pip install toppra==0.6.10") + "):")
    for name, row in out.items():
        print(f"  {name:>14} paths: " + ", ".join(f"{k} {v:.3f}" for k, v in row.items()))
    print("  time scaling ms p50 a path (the last paths): " + ", ".join(f"{k} {v:.2f}" for k, v in ms_p50.items()))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("T2A_DATA"), help="dataset folder (default $T2A_DATA)")
    ap.add_argument("--sets", default="clips,generated,hard", help="comma-separated: clips, generated, hard")
    ap.add_argument("--limit", type=int, default=0, help="only the first N clips (0: all)")
    ap.add_argument("--every", "--subset", type=int, default=1, help="every N-th clip (a quick run)")
    ap.add_argument("--generated", type=int, default=5, help="N generated samples of each of 20 sentences")
    ap.add_argument("--ref", default=REFERENCE, help="the reference commit")
    ap.add_argument("--no-toppra", action="store_true", help="skip TOPP-RA on the same paths")
    ap.add_argument("--blends", action="store_true", help="also each action from the previous action's end")
    ap.add_argument("--json", help="write the figures to this file")
    a = ap.parse_args(argv)
    if not a.data:
        ap.error("give --data or set T2A_DATA")
    from t2a_model.data import load_dataset

    all_clips = load_dataset(a.data).clips
    clips = all_clips[: a.limit] if a.limit else all_clips
    robot = load_baxter(with_collision=True)
    rt = Retargeter(robot)  # this tree's kinematics and checks, for measuring
    names = {f"ref {a.ref}": reference_tree(a.ref), "this tree": REPO}
    workers = {n: Worker(tree) for n, tree in names.items()}
    lim = next(iter(workers.values())).limits
    sets = {}
    for s in a.sets.split(","):
        if s == "clips":
            sets[f"dataset clips (every {a.every})"] = [(c.clip_id, c.action) for c in clips[:: a.every]]
        elif s == "generated":
            sets[f"generated ({len(SENTENCES)} sentences x {a.generated})"] = generated_actions(a.generated)
        elif s == "hard":
            hard = hard_set(all_clips, rt.ik, rt.collision)
            print("hard clips: " + " ".join(c.clip_id for c in hard))
            sets[f"hard clips ({len(hard)})"] = [(c.clip_id, c.action) for c in hard]
        else:
            ap.error(f"unknown set {s!r}")
    # the independent check: coal on every pair, on the meshes as Pinocchio loads them (OBBRSS)
    col = SelfCollision(robot, rt.collision.margin, obb_meshes=False, certify=False)  # independent: coal alone
    topp = Toppra(lim["max_velocity"], lim["max_acceleration"], lim["frame_dt"]) if not a.no_toppra else None
    print(f"CPU: {cpu_name()}; reference {a.ref} ({names[f'ref {a.ref}']}) and this tree ({REPO}), interleaved")
    for w in workers.values():
        w.retarget(next(iter(sets.values()))[0][1])  # warm-up (numba, caches)
    res, t_all = {}, time.perf_counter()
    for title, actions in sets.items():
        tallies = {n: Tally(rt, col, w.limits) for n, w in workers.items()}
        prev = {n: None for n in workers}
        for label, act in actions:  # interleaved: both retargeters see the same machine load
            for n, w in workers.items():
                r = w.retarget(act)
                tallies[n].add(act, r, label)
                if a.blends and prev[n] is not None:
                    tallies[n].add_blend(w.retarget(act, start=prev[n]))
                prev[n] = r["positions"][-1]
        figs = {n: t.figures() for n, t in tallies.items()}
        print_side_by_side(title, figs)
        res[title] = figs
        if topp is not None:
            res[title]["same_paths_slowdown_p50"] = same_paths_table(tallies, topp, lim)
    for w in workers.values():
        w.close()
    print(f"\nelapsed {time.perf_counter() - t_all:.0f} s; CPU: {cpu_name()}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

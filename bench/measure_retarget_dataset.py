"""Retarget Text2Action dataset clips and generated actions; today's retargeter beside the new one.

    python bench/measure_retarget_dataset.py --data DIR [--every N | --limit N] [--generated N]
        [--compare-time-scaling] [--json out.json]

Two retargeters run on the same actions, interleaved clip by clip (so the times see the
same machine load): ``per-frame`` is the retargeter before issue 11
(``RetargetConfig.per_frame()``: per-frame IK, stretch-only time scaling) and ``new`` the
default ``RetargetConfig()`` (whole-clip smoothing of the IK for tempo, rebalanced time
scaling). The sets: dataset clips (all, every N-th with ``--every``, or the first N with
``--limit``) and, with ``--generated N``, N samples of each of 20 sentences from the
shipped model (``Text2Action.load().generate(sentence, N, seed=i)``; this imports torch,
the retargeter does not). Per action (no start configuration):

* limits: positions on the Hermite curve densely sampled (20 per segment) against the
  URDF position limits; the exact per-segment velocity and acceleration peaks against
  the URDF velocity limit x safety factor and the acceleration limit (relative
  tolerance 1e-6). A trajectory counts once if it exceeds any of them.
* self-collision after repair: every knot checked by coal on *every* pair (no broad
  phase) with the meshes as Pinocchio loads them, i.e. independently of the
  retargeter's own fast check; and the executed path (the Hermite curve, 10 points per
  segment) and a blend into each action from the previous action's last frame, checked
  for contact (margin 0) with the same meshes.
* agreement: cosine between each human bone direction and the robot's link direction
  (s1->e1 upper arm, e1->w1 forearm), per frame, arm and bone (mean and 10th percentile),
  and per frame (the mean of its four cosines; 10th percentile).
* joint speed at the nominal 10 frames/s (largest |q[k+1] - q[k]| / 0.1 s of the knots
  before time scaling): the motion the time scaling has to slow down.
* slow-down factor: trajectory duration / nominal duration (3.1 s at 10 frames/s).
* time per action (ms) of ``Retargeter.retarget_with_info``, medians; and the extra time of
  the blend (the call with the previous end as start minus the call without), p50 and p95.

``--compare-time-scaling`` also prints the slow-down p50 of the three time scalings
(uniform, segments, rebalanced) on each retargeter's paths.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from baxter_sim.collision import SelfCollision
from baxter_sim.retarget import TIME_SCALINGS, BlendRoute, RetargetConfig, Retargeter, human_bones
from baxter_sim.robot import load_baxter
from baxter_sim.timescale import hermite_sample, scale_segments, segment_peaks

TOL = 1e-6

#: the generated set: 20 sentences (seed i for sentence i)
SENTENCES = (
    "a man is waving his hand", "a woman drinks a coffee", "a person raises both arms", "a man is throwing a ball",
    "a woman is clapping her hands", "a man points to the left", "a person stretches his arms",
    "a woman is brushing her hair", "a man is boxing", "a person is waving goodbye",
    "a girl is dancing to the hip hop beat", "a person plays the violin", "a man lifts a heavy box",
    "a woman is swimming", "a man is playing the drums", "a person claps above the head", "a man salutes",
    "a woman is stretching her arms up", "a boy is punching", "a man is playing the guitar",
)


def swing(d: np.ndarray) -> np.ndarray:
    """(2 arms, 2 bones) degrees: how far each unit direction of (T, 2, 2, 3) swings over the clip
    (twice the largest angle from its mean direction)."""
    m = d.mean(0)
    m = m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)
    return 2.0 * np.degrees(np.arccos(np.clip((d * m).sum(-1), -1.0, 1.0))).max(0)


class Tally:
    """The figures of one retargeter on one set of actions."""

    def __init__(self, rt: Retargeter, col: SelfCollision):
        self.rt, self.col = rt, col
        self.exceeded = {"position": 0, "velocity": 0, "acceleration": 0, "any": 0}
        self.frames = self.colliding = self.repaired = self.rest_knots = 0
        self.path_contact_samples = self.path_contact_traj = self.path_samples = self.blend_contact = 0
        self.routes: dict[str, int] = {}
        self.cos, self.cos_frame, self.slow, self.ms, self.speed = [], [], [], [], []
        self.blend_s = []  #: s, the blends' durations
        self.blend_ms = []  #: time of the retargeting with a start minus without: the blend's
        self.prev_end = None
        self.frozen = 0  #: actions where a person's bone swings > 30 deg while the robot's link swings < 10 deg

    def add(self, action: np.ndarray, blend: bool = True) -> None:
        rt, col = self.rt, self.col
        t0 = time.perf_counter()
        info = rt.retarget_with_info(action)
        self.ms.append((time.perf_counter() - t0) * 1e3)
        tr = info.trajectory
        q, v, t = tr.positions, tr.velocities, tr.times
        vp, ap_ = segment_peaks(q, v, np.diff(t))
        _, qs, _, _ = hermite_sample(t, q, v, per_segment=20)
        bad = {
            "position": bool(np.any(qs < rt.lower - TOL) or np.any(qs > rt.upper + TOL)),
            "velocity": bool(np.any(vp > rt.max_velocity * (1 + TOL))),
            "acceleration": bool(np.any(ap_ > rt.max_acceleration * (1 + TOL))),
        }
        bad["any"] = not (np.all(np.isfinite(q)) and np.all(np.diff(t) > 0)) or any(bad.values())
        for k, b in bad.items():
            self.exceeded[k] += b
        bones = human_bones(action)
        links = []
        for k in range(len(q)):
            self.frames += 1
            self.colliding += col.in_collision_exhaustive(rt.ik.full_q(q[k]))
            links.append(rt.ik.link_directions(q[k]))
            cs = (links[-1] * bones[k]).sum(-1)
            self.cos.extend(cs.ravel())
            self.cos_frame.append(cs.mean())
        self.frozen += bool(np.any((swing(bones) > 30.0) & (swing(np.stack(links)) < 10.0)))
        if len(q) > 1:
            self.speed.append(float(np.abs(np.diff(q, axis=0)).max() / rt.config.frame_dt))
        # the executed path (Hermite curve, 10 points per segment) and a blend from the previous
        # action's last frame (a robot going on from one action to the next): contact at margin 0
        _, qd, _, _ = hermite_sample(t, q, v, per_segment=10)
        hits = sum(col.in_collision(rt.ik.full_q(x), margin=0.0) for x in qd)
        self.path_contact_samples += hits
        self.path_contact_traj += hits > 0
        self.path_samples += len(qd)
        if blend and self.prev_end is not None:
            t0 = time.perf_counter()
            tbi = rt.retarget_with_info(action, start=self.prev_end)
            self.blend_ms.append((time.perf_counter() - t0) * 1e3 - self.ms[-1])
            tb, off = tbi.trajectory, tbi.frame_offset
            self.routes[tbi.blend_route.value] = self.routes.get(tbi.blend_route.value, 0) + 1
            self.blend_s.append(tbi.blend_duration)
            _, qb, _, _ = hermite_sample(tb.times[: off + 1], tb.positions[: off + 1], tb.velocities[: off + 1], per_segment=10)
            self.blend_contact += any(col.in_collision(rt.ik.full_q(x), margin=0.0) for x in qb)
        self.prev_end = q[-1]
        self.rest_knots += len(info.rest_knots)
        self.repaired += len(info.repaired_frames)
        self.slow.append(info.slowdown)

    def figures(self) -> dict:
        slow, cos = np.array(self.slow), np.array(self.cos)
        return {
            "actions": len(self.slow), "frames": self.frames,
            "trajectories_exceeding_limits": dict(self.exceeded),
            "frames_repaired": self.repaired,
            "frames_in_collision_after_repair": int(self.colliding),
            "frames_brought_to_rest": int(self.rest_knots),
            "path_samples_in_contact": int(self.path_contact_samples), "path_samples": int(self.path_samples),
            "trajectories_with_path_contact": int(self.path_contact_traj),
            "blend_routes": dict(self.routes), "blends_with_contact": int(self.blend_contact),
            "blend_s_p50": float(np.median(self.blend_s)) if self.blend_s else 0.0,
            "blend_s_p90": float(np.percentile(self.blend_s, 90)) if self.blend_s else 0.0,
            "blend_extra_ms_p50": float(np.median(self.blend_ms)) if self.blend_ms else 0.0,
            "blend_extra_ms_p95": float(np.percentile(self.blend_ms, 95)) if self.blend_ms else 0.0,
            "frozen_actions": int(self.frozen),
            "cosine_mean": float(cos.mean()), "cosine_p10": float(np.percentile(cos, 10)),
            "cosine_per_frame_p10": float(np.percentile(self.cos_frame, 10)),
            "joint_speed_at_10fps_p50": float(np.median(self.speed)),
            "joint_speed_at_10fps_p90": float(np.percentile(self.speed, 90)),
            "slowdown_percentiles": {str(p): float(np.percentile(slow, p)) for p in (10, 50, 90, 100)},
            "retarget_ms_p50": float(np.median(self.ms)), "retarget_ms_p95": float(np.percentile(self.ms, 95)),
        }


def rows(f: dict) -> list[tuple[str, str]]:
    ex = f["trajectories_exceeding_limits"]
    return [
        ("actions / frames", f"{f['actions']} / {f['frames']}"),
        ("trajectories exceeding pos/vel/acc/any", "{position} / {velocity} / {acceleration} / {any}".format(**ex)),
        ("frames repaired (collision)", str(f["frames_repaired"])),
        ("frames in collision after repair", str(f["frames_in_collision_after_repair"])),
        ("frames brought to rest (curve check)", str(f["frames_brought_to_rest"])),
        ("executed path: samples in contact (trajs)", f"{f['path_samples_in_contact']} ({f['trajectories_with_path_contact']})"),
        ("blends from previous end: with contact", str(f["blends_with_contact"])),
        ("blends: in collision (no free route)", str(f["blend_routes"].get(BlendRoute.IN_COLLISION.value, 0))),
        ("blends: direct / planned / at the first frame",
         " / ".join(str(f["blend_routes"].get(r.value, 0))
                    for r in (BlendRoute.DIRECT, BlendRoute.PLANNED, BlendRoute.AT_FIRST_FRAME))),
        ("blend duration p50 / p90 (s)", f"{f['blend_s_p50']:.2f} / {f['blend_s_p90']:.2f}"),
        ("blend extra ms p50 / p95", f"{f['blend_extra_ms_p50']:.1f} / {f['blend_extra_ms_p95']:.1f}"),
        ("bone swings > 30 deg, link < 10 deg (actions)", str(f["frozen_actions"])),
        ("cosine mean / p10", f"{f['cosine_mean']:.4f} / {f['cosine_p10']:.4f}"),
        ("cosine p10 of the per-frame mean", f"{f['cosine_per_frame_p10']:.4f}"),
        ("max joint speed at 10 fps p50 / p90 (rad/s)",
         f"{f['joint_speed_at_10fps_p50']:.2f} / {f['joint_speed_at_10fps_p90']:.2f}"),
        ("slow-down p10 / p50 / p90 / max", " / ".join(f"{f['slowdown_percentiles'][k]:.2f}" for k in ("10", "50", "90", "100"))),
        ("retarget ms p50 / p95", f"{f['retarget_ms_p50']:.1f} / {f['retarget_ms_p95']:.1f}"),
    ]


def print_side_by_side(title: str, names: list[str], figs: list[dict]) -> None:
    table = [rows(f) for f in figs]
    w0 = max(len(k) for k, _ in table[0])
    w = [max(len(n), max(len(v) for _, v in t)) for n, t in zip(names, table)]
    print(f"\n== {title}")
    print(f"{'':<{w0}}  " + "  ".join(f"{n:>{wi}}" for n, wi in zip(names, w)))
    for i, (k, _) in enumerate(table[0]):
        print(f"{k:<{w0}}  " + "  ".join(f"{t[i][1]:>{wi}}" for t, wi in zip(table, w)))


def time_scaling_table(rts: dict[str, Retargeter], actions: list[np.ndarray]) -> dict:
    """Slow-down p50 of each time scaling on each retargeter's (collision-repaired) paths."""
    out = {}
    for name, rt in rts.items():
        paths = [rt.solve_frames(a)[0] for a in actions]
        cfg = rt.config
        for method in TIME_SCALINGS:
            sl = [scale_segments(q, cfg.frame_dt, rt.max_velocity, rt.max_acceleration, method=method)[0].sum()
                  / (cfg.frame_dt * (len(q) - 1)) for q in paths if len(q) > 1]
            out[f"{name} paths, {method}"] = float(np.median(sl))
    return out


def generated_actions(n: int) -> list[np.ndarray]:
    from t2a_model import Text2Action  # torch: only here, never in baxter_sim

    model = Text2Action.load()
    return [a for i, s in enumerate(SENTENCES) for a in model.generate(s, n, seed=i)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("T2A_DATA"), help="dataset folder (default $T2A_DATA)")
    ap.add_argument("--limit", type=int, default=0, help="only the first N clips (0: all)")
    ap.add_argument("--every", type=int, default=1, help="every N-th clip")
    ap.add_argument("--generated", type=int, default=0, help="also N generated samples of each of 20 sentences")
    ap.add_argument("--compare-time-scaling", action="store_true")
    ap.add_argument("--no-blends", action="store_true", help="skip the blends from the previous action's end")
    ap.add_argument("--json", help="write the figures to this file")
    a = ap.parse_args(argv)
    if not a.data:
        ap.error("give --data or set T2A_DATA")
    from t2a_model.data import load_dataset

    clips = load_dataset(a.data).clips
    if a.limit:
        clips = clips[: a.limit]
    sets = {f"dataset clips (every {a.every})": [c.action for c in clips[:: a.every]]}
    if a.generated:
        sets[f"generated ({len(SENTENCES)} sentences x {a.generated})"] = generated_actions(a.generated)
    robot = load_baxter(with_collision=True)
    rts = {"per-frame (before)": Retargeter(robot, RetargetConfig.per_frame()), "new": Retargeter(robot, RetargetConfig())}
    # the independent check: coal on every pair, on the meshes as Pinocchio loads them (OBBRSS)
    col = SelfCollision(robot, next(iter(rts.values())).collision.margin, obb_meshes=False)
    res = {}
    t_all = time.perf_counter()
    for title, actions in sets.items():
        tallies = {name: Tally(rt, col) for name, rt in rts.items()}
        for act in actions:  # interleaved: both retargeters see the same machine load
            for t in tallies.values():
                t.add(act, blend=not a.no_blends)
        figs = {name: t.figures() for name, t in tallies.items()}
        print_side_by_side(title, list(figs), list(figs.values()))
        res[title] = figs
        if a.compare_time_scaling:
            ts = time_scaling_table(rts, actions)
            print("slow-down p50 by time scaling: " + ", ".join(f"{k} {v:.2f}" for k, v in ts.items()))
            res[title]["time_scaling_slowdown_p50"] = ts
    print(f"\nelapsed {time.perf_counter() - t_all:.0f} s")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Collision-aware QP inverse kinematics with pink (pin-pink) against the project's retargeter.

    python bench/compare_ik_pink.py [--data DIR] [--sets hard,every] [--every 50] [--limit N]
        [--solver daqp,proxqp] [--iters 3] [--first-iters 20] [--dt 0.0333] [--backtrack 3]
        [--velocity-limits] [--no-barrier] [--json out.json]

pink, qpsolvers and a QP solver (daqp; proxsuite for ``proxqp``) are needed for this
script only (``pip install pin-pink==4.4.0 qpsolvers==4.13.0 daqp==0.11.0``); they are
not dependencies of the project. The script exits with a message when pink is missing.

Methods, run on the same clips, interleaved clip by clip (so the times see the same load):

* ``retarget``: the project's ``Retargeter(robot, RetargetConfig())`` (per-frame BoneIK,
  whole-clip smoothing, the bend-candidate self-collision repair, time scaling), timed
  as ``retarget_with_info(poses)``; its path is the trajectory's knots (the frames,
  before time scaling changes their times).
* ``boneik-raw``: BoneIK per frame, warm-started from the previous frame (frame 0 from
  the posture seed), no smoothing, no repair: what the repair starts from.
* ``pink-<solver>``: per frame, from the previous frame's solution (frame 0 from BoneIK's
  posture seed POSTURE_RIGHT/LEFT), ``--iters`` pink QP steps (``solve_ik`` + integrate,
  step ``--dt``; ``--first-iters`` for frame 0) on a reduced Pinocchio model with only the
  14 arm joints (the others locked at neutral, as BoneIK keeps them), with

  - a custom ``BoneTask``: exactly BoneIK's 6-vector residual per arm (elbow and wrist
    relative to the robot's own s1 origin, human directions scaled to 0.371 / 0.374 m).
    Absolute elbow/wrist FrameTasks would not match it: s1's origin sits 6.9 cm off the
    s0 axis and moves with s0 (measured: 6.9 cm over 1 rad of s0);
  - a ``PostureTask`` toward the posture seed (cost sqrt(1e-3), BoneIK's posture weight),
    and with ``--smooth-cost`` a second one toward the previous frame's solution (BoneIK's
    smoothness term has weight 0.01, i.e. cost 0.1);
  - configuration limits; a trust region of ``--max-step`` rad per joint and QP step (a
    ``VelocityLimit`` of a model copy, as BoneIK caps its step); with ``--velocity-limits``
    also the URDF velocity limits (|dq| <= v_max * dt per step: with the default
    dt = 0.1 s / iters a frame never moves faster than the URDF limit at the nominal
    10 frames/s, and the path would need no slow-down for velocity);
  - ``pink.barriers.SelfCollisionBarrier`` (d_min ``--d-min``, the project's repair
    margin 0.02 m by default) on only the pairs that are near: the project's
    ``SelfCollision.colliding_pairs(q, margin=--near)`` (bounding-sphere broad phase +
    coal) names the pairs within ``--near`` m of the step's start, and only those go into
    the geometry model pink computes distances for; a step whose end is near pairs that
    were not in the set is solved again with them added. ``--barrier-rate`` is the
    fraction of the remaining gap (d - d_min) a step may close (pink's gain = rate / dt).
    A pair already in contact (coal's nearest points coincide, zero Jacobian row) gets
    "do not get closer" instead of pink's unsatisfiable row (``RobustSelfCollisionBarrier``).
  - ``--backtrack N`` (default 3): a step that ends within the project's 0.01 m margin
    (its fast check) is halved up to N times, else refused. Measured: without it the
    barrier's linearisation of the mesh distances misses contacts over 0.1-0.2 rad steps
    (the torso mesh is not convex), and a frame in contact then stays there (the QP of
    the next steps is infeasible), freezing the rest of the clip.

  With ``--smooth``, ``pink-<solver>+smooth`` is pink's path through the retargeter's
  whole-clip smoothing (``BoneIK.smooth_path`` with its tempo weights; the time includes
  pink's), with no repair after it: what pink's path would be if it replaced the per-frame
  IK and repair but kept the tempo smoothing.

  A QP the solver reports infeasible (``NoSolutionFound``) is retried without the URDF
  velocity limits (when on), then the frame keeps the last iterate; both are counted,
  with the re-solved, backtracked and refused steps.

Figures per method and clip set (the definitions of bench/measure_retarget_dataset.py,
whose ``swing`` is reused):

* time per clip (ms): median and p95;
* cosine between each human bone and the robot link (s1->e1, e1->w1): mean and p10 over
  frames, arms and bones; p10 of the per-frame mean;
* frozen clips: a person's bone swings > 30 deg while the robot's link swings < 10 deg;
* frames in collision: coal on *every* checked pair of the project (no broad phase,
  meshes as Pinocchio loads them) at margin 0 (contact) and at the project's 0.01 m;
  and the clips with any such frame;
* tempo: mean over clips of the mean over frames of max_j |q[k+1] - q[k]| (rad), and the
  largest joint speed at the nominal 10 frames/s (rad/s, p50 / p90 / max over clips);
  the slow-down the project's rebalanced time scaling would need for the path (not
  included in the time).

Clip sets: ``hard``: data_0003, 1139, 2167, 1830, 0678, 0684 plus the ``--hard-extra``
clips (of every ``--hard-every``-th clip) whose raw BoneIK solution collides (project
check, 0.01 m) in the most frames, at least ``--hard-min-frames``; ``every``: every
``--every``-th clip. ``--limit`` keeps the first N clips of each set.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import pinocchio as pin

try:
    import qpsolvers
    from pink import Configuration, solve_ik
    from pink.barriers import SelfCollisionBarrier
    from pink.exceptions import NoSolutionFound
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import PostureTask, Task
except ImportError as exc:  # pragma: no cover - the message is the point
    sys.exit(f"compare_ik_pink.py needs pink and a QP solver ({exc}); install them for this comparison only:\n"
             "    .venv/bin/pip install pin-pink==4.4.0 qpsolvers==4.13.0 daqp==0.11.0 [proxsuite==0.8.0]")

from baxter_sim.collision import SelfCollision
from baxter_sim.ik import BoneIK
from baxter_sim.retarget import RetargetConfig, Retargeter, human_bones
from baxter_sim.robot import ARM_JOINTS, ARMS, Baxter, load_baxter
from baxter_sim.timescale import scale_segments

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from measure_retarget_dataset import boneik_raw, hard_set, swing  # noqa: E402

FRAME_DT = 0.1  #: s, nominal


class RobustSelfCollisionBarrier(SelfCollisionBarrier):
    """pink's SelfCollisionBarrier, except that a pair whose Jacobian row is zero (coal's nearest
    points coincide, i.e. in contact) gets the bound "do not get closer" (0 <= 0) instead of an
    unsatisfiable 0 <= gain (d - d_min) < 0, which made every such QP infeasible."""

    def compute_qp_inequalities(self, configuration: Configuration, dt: float = 1e-3):
        G, h = super().compute_qp_inequalities(configuration, dt)
        dead = ~np.any(G, axis=1) & (h < 0)
        if dead.any():
            h = np.where(dead, 0.0, h)
        return G, h


class BoneTask(Task):
    """BoneIK's residual as a pink task: per arm [e1 - s1, w1 - e1] (m) against the human bone
    directions scaled to Baxter's upper-arm and forearm lengths (see baxter_sim.ik)."""

    def __init__(self, model: pin.Model, lengths: tuple[float, float], cost: float = 1.0):
        super().__init__(cost=cost, gain=1.0, lm_damping=0.0)
        self.ids = [tuple(model.getJointId(f"{side}_{j}") for j in ("s1", "e1", "w1")) for side in ARMS]
        self.lengths = lengths
        self.target = np.zeros(12)

    def set_bones(self, bones: np.ndarray) -> None:
        """``bones`` (2 arms [right, left], 2 bones, 3) unit directions in the base frame."""
        t = np.empty((2, 2, 3))
        t[:, 0] = self.lengths[0] * bones[:, 0]
        t[:, 1] = self.lengths[1] * bones[:, 1]
        self.target = t.reshape(12)

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        oMi = configuration.data.oMi
        cur = []
        for s, e, w in self.ids:
            ps, pe, pw = oMi[s].translation, oMi[e].translation, oMi[w].translation
            cur += [pe - ps, pw - pe]
        return np.concatenate(cur) - self.target

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        m, d = configuration.model, configuration.data
        rows = []
        for ids in self.ids:  # computeJointJacobians was run by Configuration.update
            Js, Je, Jw = (pin.getJointJacobian(m, d, j, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3] for j in ids)
            rows += [Je - Js, Jw - Je]
        return np.vstack(rows)

    def __repr__(self) -> str:
        return f"BoneTask(lengths={self.lengths}, cost={self.cost})"


class PinkRetargeter:
    """Per-frame pink QP IK of the 14 arm joints with a self-collision barrier on near pairs."""

    def __init__(self, robot: Baxter, ik: BoneIK, collision: SelfCollision, solver: str = "daqp", iters: int = 3,
                 first_iters: int = 20, dt: float | None = None, posture_cost: float = 1e-3 ** 0.5,
                 damping: float = 1e-2, d_min: float = 0.02, near: float = 0.06, barrier_rate: float = 0.5,
                 safe_displacement_gain: float = 0.0, velocity_limits: bool = True, tol: float = 1e-3,
                 barrier: bool = True, max_step: float = 0.2, backtrack: int = 0, smooth_cost: float = 0.0):
        self.ik, self.col = ik, collision
        self.solver, self.iters, self.first_iters = solver, iters, first_iters
        self.dt = dt if dt else FRAME_DT / iters
        self.damping, self.d_min, self.near, self.tol = damping, d_min, near, tol
        self.backtrack = backtrack
        self.barrier_gain = barrier_rate / self.dt
        self.safe_displacement_gain, self.use_barrier = safe_displacement_gain, barrier
        m = robot.model
        lock = [j for j in range(1, m.njoints) if m.names[j] not in ARM_JOINTS]
        self.model, self.geom = pin.buildReducedModel(m, robot.collision_model, lock, pin.neutral(m))
        self.geom.removeAllCollisionPairs()
        self.data = self.model.createData()
        #: reduced q index of each ARM_JOINTS entry (the reduced model keeps URDF order: left arm first)
        self.perm = np.array([self.model.joints[self.model.getJointId(n)].idx_q for n in ARM_JOINTS])
        self.pair_ids = {names: (self.geom.getGeometryId(names[0]), self.geom.getGeometryId(names[1]))
                         for names in collision.pair_names}
        self.bone_task = BoneTask(self.model, (ik.upper_arm_length, ik.forearm_length))
        self.posture_task = PostureTask(cost=posture_cost)
        self.posture = self.to_reduced(ik.posture)
        self.posture_task.set_target(self.posture)
        #: BoneIK's smoothness term: a second posture task toward the previous frame's solution
        self.prev_task = PostureTask(cost=smooth_cost) if smooth_cost > 0 else None
        self.lower = self.model.lowerPositionLimit + 1e-6
        self.upper = self.model.upperPositionLimit - 1e-6
        # trust region: every QP step moves each joint by at most max_step rad (a VelocityLimit of a
        # model copy whose velocity limits are max_step / dt), as BoneIK caps its Gauss-Newton step
        capped = pin.Model(self.model)
        capped.velocityLimit[:] = max_step / self.dt
        self.limits_pos = [ConfigurationLimit(self.model)] + ([VelocityLimit(capped)] if max_step > 0 else [])
        self.limits = self.limits_pos + [VelocityLimit(self.model)] if velocity_limits else self.limits_pos
        self.conf = Configuration(self.model, self.data, self.posture, copy_data=False)
        self._warm = False
        self.stats = {"qp_steps": 0, "no_solution_retried": 0, "no_solution_kept": 0, "barrier_pairs": 0, "resolved_new_pairs": 0, "backtracked": 0, "step_refused": 0}

    def to_reduced(self, arm_q: np.ndarray) -> np.ndarray:
        q = np.empty(self.model.nq)
        q[self.perm] = arm_q
        return q

    def from_reduced(self, q: np.ndarray) -> np.ndarray:
        return q[self.perm]

    def _near(self, q: np.ndarray) -> list[tuple[str, str]]:
        """The project's named pairs within ``near`` m at reduced ``q`` (sphere broad phase + coal)."""
        if not self.use_barrier:
            return []
        return self.col.colliding_pairs(self.ik.full_q(self.from_reduced(q)), margin=self.near)

    def _solve(self, q: np.ndarray, names) -> np.ndarray | None:
        """One QP from reduced ``q`` with the barrier on ``names``; the new q or None (no QP solved)."""
        conf, barriers = self.conf, []
        if names:
            gm = self.geom
            gm.removeAllCollisionPairs()
            for n in names:
                gm.addCollisionPair(pin.CollisionPair(*self.pair_ids[n]))
            conf.collision_model, conf.collision_data = gm, pin.GeometryData(gm)
            barriers = [RobustSelfCollisionBarrier(len(names), gain=self.barrier_gain, d_min=self.d_min,
                                                   safe_displacement_gain=self.safe_displacement_gain)]
            self.stats["barrier_pairs"] += len(names)
        else:
            conf.collision_model = conf.collision_data = None
        conf.update(q)
        self.stats["qp_steps"] += 1
        tasks = [self.bone_task, self.posture_task] + ([self.prev_task] if self.prev_task and self._warm else [])
        tries = (self.limits, self.limits_pos) if len(self.limits) > len(self.limits_pos) else (self.limits,)
        for i, limits in enumerate(tries):
            try:
                v = solve_ik(conf, tasks, self.dt, solver=self.solver, damping=self.damping, limits=limits,
                             barriers=barriers, safety_break=False)
                self.stats["no_solution_retried"] += i
                return np.clip(conf.integrate(v, self.dt), self.lower, self.upper)
            except NoSolutionFound:
                pass
        self.stats["no_solution_kept"] += 1
        return None

    def _step(self, q: np.ndarray, names) -> tuple[np.ndarray | None, list]:
        """One QP step: (new q or None, the near pairs at the new q). When the new q is near pairs
        that were not barriered (the step moved more than ``near``), the step is solved once more
        with those pairs added; the near pairs at the new q are the next step's."""
        qn = self._solve(q, names)
        if qn is None:
            return None, names
        qn = self._backtrack(q, qn)
        after = self._near(qn)
        added = set(after) - set(names)
        if added:
            self.stats["resolved_new_pairs"] += 1
            qr = self._solve(q, sorted(set(names) | added))
            if qr is None:
                return None, names
            qn = self._backtrack(q, qr)
            after = self._near(qn)
        return qn, after

    def _backtrack(self, q: np.ndarray, qn: np.ndarray) -> np.ndarray:
        """With ``backtrack`` > 0: a step whose end is within the project's collision margin
        (0.01 m, its fast check) is halved up to ``backtrack`` times, else not taken (the barrier's
        linearisation of a mesh distance can miss a contact over a large step)."""
        if not self.backtrack or not self.col.in_collision(self.ik.full_q(self.from_reduced(qn))):
            return qn
        self.stats["backtracked"] += 1
        for _ in range(self.backtrack):
            qn = q + 0.5 * (qn - q)
            if not self.col.in_collision(self.ik.full_q(self.from_reduced(qn))):
                return qn
        self.stats["step_refused"] += 1
        return q

    def solve_clip(self, poses: np.ndarray) -> np.ndarray:
        """Joint angles (T, 14) rad, ARM_JOINTS order, for a (T, 24) pose sequence."""
        bones = human_bones(poses)
        out = np.empty((len(bones), len(ARM_JOINTS)))
        q = self.posture.copy()
        names = self._near(q)
        for k, b in enumerate(bones):
            self.bone_task.set_bones(b)
            self._warm = k > 0
            if self.prev_task is not None:
                self.prev_task.set_target(q)
            for _ in range(self.first_iters if k == 0 else self.iters):
                qn, names = self._step(q, names)
                if qn is None:
                    break
                done = np.abs(qn - q).max() < self.tol
                q = qn
                if done:
                    break
            out[k] = self.from_reduced(q)
        return out


def smooth(rt: Retargeter, q: np.ndarray) -> np.ndarray:
    """The retargeter's whole-clip smoothing (BoneIK.smooth_path, its tempo weights) of a path, no repair."""
    wa, wv = rt.frames.smooth_weights
    return rt.ik.smooth_path(q, wa, wv)


class Tally:
    """Figures of one method over a clip set (paths (T, 14) in ARM_JOINTS order)."""

    def __init__(self, ik: BoneIK, check: SelfCollision, rt: Retargeter):
        self.ik, self.check, self.rt = ik, check, rt
        self.ms, self.cos, self.cos_frame, self.step, self.speed, self.slow = [], [], [], [], [], []
        self.frames = self.hit0 = self.hit1 = self.clips_hit0 = self.clips_hit1 = self.frozen = 0
        self.frozen_ids, self.hit_ids = [], []

    def add(self, clip_id: str, poses: np.ndarray, q: np.ndarray, ms: float) -> None:
        self.ms.append(ms)
        bones = human_bones(poses)
        links = np.stack([self.ik.link_directions(x) for x in q])
        cs = (links * bones).sum(-1)  # (T, 2, 2)
        self.cos.extend(cs.ravel())
        self.cos_frame.extend(cs.mean((1, 2)))
        if np.any((swing(bones) > 30.0) & (swing(links) < 10.0)):
            self.frozen += 1
            self.frozen_ids.append(clip_id)
        h0 = sum(self.check.in_collision_exhaustive(self.ik.full_q(x), margin=0.0) for x in q)
        h1 = sum(self.check.in_collision_exhaustive(self.ik.full_q(x)) for x in q)
        self.frames += len(q)
        self.hit0 += h0
        self.hit1 += h1
        self.clips_hit0 += h0 > 0
        self.clips_hit1 += h1 > 0
        if h0:
            self.hit_ids.append(clip_id)
        dq = np.abs(np.diff(q, axis=0)).max(1)
        self.step.append(float(dq.mean()))
        self.speed.append(float(dq.max() / FRAME_DT))
        h, _, _ = scale_segments(q, FRAME_DT, self.rt.max_velocity, self.rt.max_acceleration, method="rebalanced")
        self.slow.append(float(h.sum() / (FRAME_DT * (len(q) - 1))))

    def figures(self) -> dict:
        cos = np.array(self.cos)
        return {
            "clips": len(self.ms), "frames": self.frames,
            "ms_p50": float(np.median(self.ms)), "ms_p95": float(np.percentile(self.ms, 95)),
            "cosine_mean": float(cos.mean()), "cosine_p10": float(np.percentile(cos, 10)),
            "cosine_per_frame_p10": float(np.percentile(self.cos_frame, 10)),
            "frozen_clips": self.frozen, "frozen_ids": self.frozen_ids,
            "frames_in_collision_margin0": int(self.hit0), "frames_in_collision_margin001": int(self.hit1),
            "clips_in_collision_margin0": int(self.clips_hit0), "clips_in_collision_margin001": int(self.clips_hit1),
            "collision_clip_ids_margin0": self.hit_ids,
            "mean_max_joint_step_rad": float(np.mean(self.step)),
            "max_speed_10fps_p50": float(np.median(self.speed)), "max_speed_10fps_p90": float(np.percentile(self.speed, 90)),
            "max_speed_10fps_max": float(np.max(self.speed)),
            "slowdown_rebalanced_p50": float(np.median(self.slow)), "slowdown_rebalanced_max": float(np.max(self.slow)),
        }


ROWS = (
    ("clips / frames", lambda f: f"{f['clips']} / {f['frames']}"),
    ("ms per clip p50 / p95", lambda f: f"{f['ms_p50']:.1f} / {f['ms_p95']:.1f}"),
    ("cosine mean / p10", lambda f: f"{f['cosine_mean']:.4f} / {f['cosine_p10']:.4f}"),
    ("cosine p10 of per-frame mean", lambda f: f"{f['cosine_per_frame_p10']:.4f}"),
    ("frozen clips", lambda f: str(f["frozen_clips"])),
    ("frames in collision m=0 (clips)", lambda f: f"{f['frames_in_collision_margin0']} ({f['clips_in_collision_margin0']})"),
    ("frames in collision m=0.01 (clips)",
     lambda f: f"{f['frames_in_collision_margin001']} ({f['clips_in_collision_margin001']})"),
    ("mean of max joint step (rad)", lambda f: f"{f['mean_max_joint_step_rad']:.4f}"),
    ("max speed 10fps p50/p90/max", lambda f: f"{f['max_speed_10fps_p50']:.2f}/{f['max_speed_10fps_p90']:.2f}/"
                                              f"{f['max_speed_10fps_max']:.2f}"),
    ("slow-down if time-scaled p50/max", lambda f: f"{f['slowdown_rebalanced_p50']:.2f}/{f['slowdown_rebalanced_max']:.2f}"),
)


def print_table(title: str, figs: dict[str, dict], extra: dict[str, dict]) -> None:
    names = list(figs)
    cells = [[fn(figs[n]) for _, fn in ROWS] for n in names]
    w0 = max(len(k) for k, _ in ROWS)
    w = [max(len(n), *(len(c) for c in col)) for n, col in zip(names, cells)]
    print(f"\n== {title}")
    print(f"{'':<{w0}}  " + "  ".join(f"{n:>{wi}}" for n, wi in zip(names, w)))
    for i, (k, _) in enumerate(ROWS):
        print(f"{k:<{w0}}  " + "  ".join(f"{col[i]:>{wi}}" for col, wi in zip(cells, w)))
    for n, s in extra.items():
        steps = max(s["qp_steps"], 1)
        print(f"{n} (counts over all its columns): {s['qp_steps']} QP steps, {s['barrier_pairs'] / steps:.1f} barrier pairs per step, "
              f"{s['no_solution_retried']} infeasible QPs solved without velocity limits, "
              f"{s['no_solution_kept']} steps with no solution (frame kept its last iterate), "
              f"{s['resolved_new_pairs']} steps re-solved with new near pairs, {s['backtracked']} steps backtracked "
              f"({s['step_refused']} refused)")
    for n in names:
        if figs[n]["frozen_ids"] or figs[n]["collision_clip_ids_margin0"]:
            print(f"{n}: frozen {figs[n]['frozen_ids']}, in contact {figs[n]['collision_clip_ids_margin0']}")


#: the targets a replacement of the project's repair has to meet (per clip set)
TARGETS = {"ms_p50": 10.0, "cosine_mean": 0.97, "cosine_p10": 0.93}


def verdict(f: dict) -> list[str]:
    """The targets a method misses on one clip set (empty: it meets all)."""
    miss = []
    if f["ms_p50"] > TARGETS["ms_p50"]:
        miss.append(f"time {f['ms_p50']:.0f} ms > {TARGETS['ms_p50']:.0f} ms")
    if f["cosine_mean"] < TARGETS["cosine_mean"]:
        miss.append(f"cosine mean {f['cosine_mean']:.3f} < {TARGETS['cosine_mean']}")
    if f["cosine_p10"] < TARGETS["cosine_p10"]:
        miss.append(f"cosine p10 {f['cosine_p10']:.3f} < {TARGETS['cosine_p10']}")
    if f["frozen_clips"]:
        miss.append(f"{f['frozen_clips']} frozen")
    if f["frames_in_collision_margin0"]:
        miss.append(f"{f['frames_in_collision_margin0']} frames in contact")
    return miss


def conclusion(res: dict) -> str:
    """One paragraph from the measured figures: which method meets the targets on which set."""
    parts = []
    for title, r in res.items():
        if title == "options":
            continue
        figs = r["figures"]
        lines = []
        for n, f in figs.items():
            miss = verdict(f)
            lines.append(f"{n} {'meets all targets' if not miss else 'misses: ' + ', '.join(miss)}")
        parts.append(f"on the {title} set ({len(r['clip_ids'])} clips) " + "; ".join(lines))
    pinks = [(t, n, f) for t, r in res.items() if t != "options" for n, f in r["figures"].items()
             if n.startswith("pink")]
    quality = [x for x in pinks if not [m for m in verdict(x[2]) if not m.startswith("time")]]
    fastest = min((f["ms_p50"] for _, _, f in pinks), default=float("nan"))
    return ("Conclusion (targets: <= 10 ms per clip p50, cosine mean >= 0.97, p10 >= 0.93, 0 frozen clips, "
            "0 frames in contact): " + "; ".join(parts) + ". "
            + (f"{len(quality)} of {len(pinks)} pink columns meet the quality targets (cosine, frozen, contact) "
               f"but the fastest pink column takes {fastest:.0f} ms per clip (p50), so in this form pink does not "
               "fit the 10 ms budget." if fastest > TARGETS["ms_p50"] else
               f"the fastest pink column takes {fastest:.1f} ms per clip (p50)."))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("T2A_DATA"), help="dataset folder (default $T2A_DATA)")
    ap.add_argument("--sets", default="hard,every", help="comma-separated: hard, every")
    ap.add_argument("--every", type=int, default=50, help="the 'every' set: every N-th clip")
    ap.add_argument("--hard-every", type=int, default=10, help="the hard set's search: every N-th clip")
    ap.add_argument("--hard-extra", type=int, default=20, help="clips added to the named hard clips")
    ap.add_argument("--hard-min-frames", type=int, default=8, help="raw BoneIK frames in collision to qualify")
    ap.add_argument("--limit", type=int, default=0, help="only the first N clips of each set (0: all)")
    ap.add_argument("--solver", default="daqp,proxqp", help="comma-separated qpsolvers names")
    ap.add_argument("--iters", type=int, default=3, help="pink QP steps per frame")
    ap.add_argument("--first-iters", type=int, default=20, help="pink QP steps for frame 0 (from the posture seed)")
    ap.add_argument("--dt", type=float, default=0.0, help="pink step dt (s); 0: 0.1 s / iters")
    ap.add_argument("--damping", type=float, default=1e-2, help="pink's Tikhonov damping")
    ap.add_argument("--smooth-cost", type=float, default=0.0,
                    help="cost of a posture task toward the previous frame (BoneIK's smoothness: sqrt(0.01) = 0.1)")
    ap.add_argument("--d-min", type=float, default=0.02, help="barrier minimum distance (m)")
    ap.add_argument("--near", type=float, default=0.06, help="barrier pairs: those within this distance (m)")
    ap.add_argument("--barrier-rate", type=float, default=0.5, help="fraction of (d - d_min) one step may close")
    ap.add_argument("--safe-gain", type=float, default=0.0, help="SelfCollisionBarrier safe_displacement_gain")
    ap.add_argument("--velocity-limits", action="store_true",
                    help="URDF velocity limits in the QP (|dq| <= v_max dt per step; default off: the path is "
                         "time-scaled afterwards, as the project's is)")
    ap.add_argument("--max-step", type=float, default=0.2, help="trust region: rad per joint and QP step (0: none)")
    ap.add_argument("--backtrack", type=int, default=3,
                    help="halve a step ending within 0.01 m of a contact up to N times, else refuse it (0: off)")
    ap.add_argument("--no-barrier", action="store_true", help="pink without the collision barrier")
    ap.add_argument("--smooth", action="store_true",
                    help="also pink's path through the retargeter's whole-clip smoothing (no repair after it)")
    ap.add_argument("--no-baselines", action="store_true", help="pink only (the retargeter is still built)")
    ap.add_argument("--json", help="write the figures to this file")
    a = ap.parse_args(argv)
    if not a.data:
        ap.error("give --data or set T2A_DATA")
    solvers = [s for s in a.solver.split(",") if s]
    if not solvers:
        ap.error("give at least one --solver")
    missing = [s for s in solvers if s not in qpsolvers.available_solvers]
    if missing:
        ap.error(f"QP solvers {missing} not installed (available: {qpsolvers.available_solvers})")
    from t2a_model.data import load_dataset

    clips = load_dataset(a.data).clips
    robot = load_baxter(with_collision=True)
    rt = Retargeter(robot, RetargetConfig())
    ik = rt.ik
    check = SelfCollision(robot, rt.collision.margin, obb_meshes=False, certify=False)  # the independent check
    methods = {}
    if not a.no_baselines:
        methods["retarget"] = lambda p: rt.retarget_with_info(p).trajectory.positions
        methods["boneik-raw"] = lambda p: boneik_raw(ik, p)
    pinks = {}
    for s in solvers:
        pr = PinkRetargeter(robot, ik, rt.collision, solver=s, iters=a.iters, first_iters=a.first_iters, dt=a.dt,
                            damping=a.damping, d_min=a.d_min, near=a.near, barrier_rate=a.barrier_rate,
                            safe_displacement_gain=a.safe_gain, velocity_limits=a.velocity_limits,
                            barrier=not a.no_barrier, max_step=a.max_step,
                            backtrack=a.backtrack, smooth_cost=a.smooth_cost)
        pinks[f"pink-{s}"] = pr
        methods[f"pink-{s}"] = pr.solve_clip
        if a.smooth:
            methods[f"pink-{s}+smooth"] = lambda p, pr=pr: smooth(rt, pr.solve_clip(p))
    print(f"pink: iters {a.iters} (frame 0: {a.first_iters}), dt {pr.dt:.4f} s, damping {a.damping}, d_min {a.d_min} m, "
          f"smooth cost {a.smooth_cost}, near {a.near} m, max step {a.max_step} rad, barrier rate {a.barrier_rate} (gain {pr.barrier_gain:.1f}), velocity limits "
          f"{a.velocity_limits}, barrier {not a.no_barrier}, backtrack {a.backtrack}")
    sets = {}
    want = a.sets.split(",")
    if "hard" in want:
        sets["hard"] = hard_set(clips, ik, rt.collision, a.hard_every, a.hard_extra, a.hard_min_frames)
    if "every" in want:
        sets[f"every {a.every}th"] = clips[:: a.every]
    res = {"options": vars(a)}
    t_all = time.perf_counter()
    for title, cs in sets.items():
        if a.limit:
            cs = cs[: a.limit]
        for fn in methods.values():  # warm-up (numba cache, first allocations)
            fn(cs[0].action)
        for pr in pinks.values():
            pr.stats = dict.fromkeys(pr.stats, 0)
        tallies = {n: Tally(ik, check, rt) for n in methods}
        for c in cs:  # interleaved: every method sees the same machine load
            for n, fn in methods.items():
                t0 = time.perf_counter()
                q = fn(c.action)
                ms = (time.perf_counter() - t0) * 1e3
                tallies[n].add(c.clip_id, c.action, q, ms)
        figs = {n: t.figures() for n, t in tallies.items()}
        extra = {n: dict(pr.stats) for n, pr in pinks.items()}
        print_table(f"{title}: {len(cs)} clips", figs, extra)
        res[title] = {"figures": figs, "pink_stats": extra, "clip_ids": [c.clip_id for c in cs]}
    print(f"\nelapsed {time.perf_counter() - t_all:.0f} s\n")
    print(conclusion(res))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

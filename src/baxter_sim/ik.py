"""Bone-direction inverse kinematics for Baxter's two arms, with Pinocchio.

The human skeleton gives, per arm, two unit directions: shoulder -> elbow (upper arm)
and elbow -> wrist (forearm). On Baxter the matching points are joint origins:

* shoulder = origin of ``<side>_s1`` (the shoulder pitch joint),
* elbow    = origin of ``<side>_e1`` (the elbow pitch joint),
* wrist    = origin of ``<side>_w1`` (the wrist pitch joint).

The task for one arm is a 6-vector residual (metres)::

    r = [ L_upper * d_upper - (p_e1 - p_s1) ;  L_fore * d_fore - (p_w1 - p_e1) ]

i.e. elbow and wrist position targets *relative to the robot's own shoulder*, with the
human directions scaled to Baxter's upper-arm (0.371 m) and forearm (0.374 m) lengths.
Each iteration computes the three points and their Jacobians (a point p moves with
z_k x (p - o_k) on each joint k before it in the chain) from the joint placements of
Pinocchio's model (:func:`~baxter_sim.ik_kernels._arm_kinematics`, compiled; equal to Pinocchio's
``computeJointJacobians`` / ``getJointJacobian(..., LOCAL_WORLD_ALIGNED)`` to 1e-12, tested in
``test_retarget.py``). The step is damped least
squares with a posture term and a smoothness term toward the warm start q_prev (the
previous frame)::

    dq = (J^T J + (lambda^2 + w + w_s) I)^-1 (J^T r + w (q_posture - q) + w_s (q_prev - q))

The smoothness term keeps the elbow twist (e0) from swinging when the arm is nearly
straight and the bend plane is ill-defined, which would otherwise force a large slow-down.

A joint at a limit that the step pushes outward is frozen for that step (active set),
the step is capped at ``max_step`` rad (trust region), and q is clamped to the URDF
position limits (minus a small inner margin, rad). Both
arms are independent 7-DOF chains and are solved as two 7x7 systems per iteration.
Wrist joints w1 and w2 do not move the three points, so the posture term holds them.

Self-collision (with a ``collision`` checker given to :class:`BoneIK`): the sphere pairs of
:mod:`baxter_sim.spheres` closer than ``IKConfig.clearance`` (m) add ``collision_weight (clearance - d)^2``
to the cost, d the pair's distance with its gradient from the same compiled kinematics; while a pair
is near, both arms are one 14 x 14 Gauss-Newton system (arm-arm pairs couple them)
(:func:`~baxter_sim.ik_kernels._solve_clear`). The whole-clip smoothing carries the same term,
linearised at its result and solved again (:func:`~baxter_sim.ik_kernels._path_terms`).

Whole clip (:meth:`BoneIK.smooth_path`, issue 11): the per-frame solutions are then
smoothed together, a cost on joint accelerations and velocities between frames against
the bone change J^T J it causes, so that joint motion which moves no bone (near the
hanging-arm singularity s0 and e0 turn against each other; per-frame jitter) is removed
while the bones are still followed; it is zero-phase (the clip is known as a whole), so
it does not lag as the warm-start term does. One banded linear solve per arm.

Speed: the whole iteration loop runs in one function compiled with numba (:func:`~baxter_sim.ik_kernels._solve`;
its machine code is cached on disk after the first compile, ~3 s). Why not Pinocchio's
kinematics inside it: Pinocchio's ``computeJointJacobians`` takes 0.8 us, but reading the
six joint origins back into NumPy through its Python binding took 4.6 us an iteration;
with the kinematics compiled too an iteration takes 1.1 us instead of 7.7 us (same solutions
to 1e-12 rad on 100 generated actions and every 20th dataset clip, 2-core CPU). Written in
NumPy alone, an iteration took ~60 us. :meth:`BoneIK.link_directions`, which tests and benches
use to measure what the robot does, stays on Pinocchio.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import solveh_banded

from .ik_kernels import _arm_kinematics, _bone_vectors, _path_terms, _solve, _solve_clear, _solve_clip
from .robot import ARMS, ARM_JOINTS, Baxter, arm_joint_names
from .spheres import SphereModel, arm_chains

#: A comfortable arm posture (rad) per arm, in s0 s1 e0 e1 w0 w1 w2 order: elbows bent,
#: forearms forward. It is the first frame's seed and the posture term's target.
#: Mirrored between arms (s0, e0, w0, w2 change sign).
POSTURE_RIGHT = np.array([0.0, -0.4, 0.0, 1.2, 0.0, 0.6, 0.0])
POSTURE_LEFT = POSTURE_RIGHT * np.array([-1, 1, -1, 1, -1, 1, -1])


@dataclass
class IKConfig:
    damping: float = 0.02  #: lambda of the damped least squares (m)
    posture_weight: float = 1e-3  #: w of the posture term (m^2 / rad^2)
    smooth_weight: float = 0.01  #: weight (m^2 / rad^2) pulling toward the warm-start seed (the previous frame)
    max_iters: int = 8  #: iteration cap per warm-started frame
    first_frame_iters: int = 40  #: iteration cap for a frame solved from the posture seed
    step_tol: float = 5e-3  #: stop when the largest joint step is below this (rad)
    limit_margin: float = 1e-3  #: stay this far inside the URDF position limits (rad)
    max_step: float = 0.25  #: largest joint change of one iteration (rad)
    #: m: the collision term (with a ``collision`` checker given to :class:`BoneIK`) acts on sphere pairs
    #: (:mod:`baxter_sim.spheres`) closer than this, pushing them out to it; it exceeds the checker's
    #: margin (0.01 m), so that the mesh check passes the frames it shapes
    clearance: float = 0.025
    collision_weight: float = 10.0  #: of the collision term ((reach - d)^2, m^2), against the bone error (m^2)


class BoneIK:
    """Solves both arms for upper-arm and forearm directions given in Baxter's base frame."""

    def __init__(self, robot: Baxter, config: IKConfig | None = None, collision=None):
        self.robot = robot
        self.config = config or IKConfig()
        m = robot.model
        self.model = m
        self.data = m.createData()  # own data: a Baxter is shared, its data is not ours
        #: q and v indices (both models have nq == nv, all joints 1-DOF) of the 14 arm joints
        self.arm_q = np.array([robot.q_index(n) for n in ARM_JOINTS])
        self.arm_v = np.array([m.joints[m.getJointId(n)].idx_v for n in ARM_JOINTS])
        self.joint_ids = {
            side: tuple(m.getJointId(f"{side}_{j}") for j in ("s1", "e1", "w1")) for side in ARMS
        }
        mg = self.config.limit_margin
        self.lower = m.lowerPositionLimit[self.arm_q] + mg  #: (14,) rad
        self.upper = m.upperPositionLimit[self.arm_q] - mg  #: (14,) rad
        self.posture = np.clip(np.concatenate([POSTURE_RIGHT, POSTURE_LEFT]), self.lower, self.upper)
        # Baxter's link lengths (m), measured at the neutral configuration.
        d = self.data
        pin.forwardKinematics(m, d, pin.neutral(m))
        s, e, w = (d.oMi[j].translation.copy() for j in self.joint_ids["right"])
        self.upper_arm_length = float(np.linalg.norm(e - s))  #: m, s1 -> e1
        self.forearm_length = float(np.linalg.norm(w - e))  #: m, e1 -> w1
        self._q = pin.neutral(m)
        # contiguous q / v ranges of each arm (asserted: the fast path relies on them)
        self._v_slices = []
        for side in ARMS:
            v = [m.joints[m.getJointId(n)].idx_v for n in arm_joint_names(side)]
            if v != list(range(v[0], v[0] + 7)):
                raise RuntimeError(f"{side} arm joints are not contiguous in Pinocchio's model")
            self._v_slices.append((v[0], v[0] + 7))
        self._q_right = slice(robot.q_index("right_s0"), robot.q_index("right_s0") + 7)
        self._q_left = slice(robot.q_index("left_s0"), robot.q_index("left_s0") + 7)
        if not np.array_equal(self.arm_q, np.r_[self._q_right, self._q_left]):
            raise RuntimeError("arm joints are not contiguous in Pinocchio's configuration vector")
        # the compiled kinematics (:func:`_arm_kinematics`): each arm a serial chain s0 .. w1 of
        # revolute-z joints from the world, whose placements it takes from Pinocchio's model
        # (all 7 joints: the bones need s0 .. w1, the collision spheres of baxter_sim.spheres w2 too)
        self._MR, self._Mp = arm_chains(m)
        #: the sphere model of ``collision``'s pairs (a :class:`~baxter_sim.collision.SelfCollision`; its own, which
        #: certifies its checks, where it has one) for the collision term, or None (no term)
        self.spheres = None
        if collision is not None:
            own = getattr(collision, "spheres", None)
            self.spheres = own if own is not None else SphereModel(collision, self._MR, self._Mp)
        if self.spheres is not None:
            P = len(self.spheres.kind)
            self._near = (np.empty(P, dtype=np.int64), np.empty(P), np.empty((P, 14)), np.empty(2))
        self.iterations = 0  #: iterations used by the last :meth:`solve`
        # compile (first use on this machine, ~3 s) or load the cached machine code (~0.2 s) now,
        # not at the first request (the solve, and the bone Jacobians of the whole-clip smoothing)
        self.solve(self.link_directions(self.posture), self.posture)
        self.bone_jacobians(self.posture)
        self.bone_vectors(self.posture[None])
        if self.spheres is not None:  # and the clip's solve and the smoothing's collision term
            self.solve_clip(self.link_directions(self.posture)[None])
            self.smooth_path(np.repeat(self.posture[None], 3, axis=0), np.ones(14), np.ones(14))

    # -- forward quantities ------------------------------------------------------------
    def full_q(self, arm_q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration vector with the 14 arm joints (rad) set, rest neutral."""
        q = self._q.copy()
        q[self._q_right] = arm_q[:7]  # the two contiguous ranges of arm_q (checked in __init__)
        q[self._q_left] = arm_q[7:]
        return q

    def link_directions(self, arm_q: np.ndarray) -> np.ndarray:
        """Unit directions (2 arms, 2 bones, 3) of s1->e1 and e1->w1 in the base frame."""
        pin.forwardKinematics(self.model, self.data, self.full_q(arm_q))
        out = np.empty((2, 2, 3))
        for a, side in enumerate(ARMS):
            s, e, w = (self.data.oMi[j].translation for j in self.joint_ids[side])
            out[a, 0] = e - s
            out[a, 1] = w - e
        return out / np.linalg.norm(out, axis=-1, keepdims=True)

    # -- the solver -------------------------------------------------------------------
    def solve(self, bones: np.ndarray, seed: np.ndarray | None = None, max_iters: int | None = None,
              max_step: float | None = None, clearance: float | None = None) -> np.ndarray:
        """Arm joint angles (14,) rad, ARM_JOINTS order, for target bone directions.

        ``bones`` is (2, 2, 3): [right, left] x [upper arm, forearm] unit directions in
        Baxter's base frame. ``seed`` (14,) is the warm start (the previous frame);
        without one the solve starts from :data:`POSTURE_RIGHT`/``POSTURE_LEFT``. ``max_iters``,
        ``max_step`` (rad) and ``clearance`` (m) override the config's.
        """
        cfg = self.config
        step = cfg.max_step if max_step is None else max_step
        if seed is None:
            qa = self.posture.copy()
            iters = cfg.first_frame_iters if max_iters is None else max_iters
        else:
            qa = np.clip(np.asarray(seed, dtype=float), self.lower, self.upper)
            iters = cfg.max_iters if max_iters is None else max_iters
        targets = np.empty((2, 2, 3))
        targets[:, 0] = self.upper_arm_length * bones[:, 0]
        targets[:, 1] = self.forearm_length * bones[:, 1]
        targets = targets.reshape(2, 6)
        ws = cfg.smooth_weight if seed is not None else 0.0
        lam = cfg.damping**2 + cfg.posture_weight + ws
        lower, upper = self.lower.reshape(2, 7), self.upper.reshape(2, 7)
        qa = qa.reshape(2, 7).copy()
        # posture and smoothness gradient: wp (posture - q) + ws (prev - q) = pull - (wp + ws) q
        pull = cfg.posture_weight * self.posture.reshape(2, 7) + ws * qa
        w = cfg.posture_weight + ws
        if self.spheres is None:
            self.iterations = _solve(qa, self._MR, self._Mp, targets, pull, w, lam, lower, upper, step, 1e6,
                                     cfg.step_tol, iters)
        else:
            self.iterations = _solve_clear(qa, self._MR, self._Mp, targets, pull, w, lam, lower, upper, step,
                                           1e6, cfg.step_tol, iters, *self.spheres.args(),
                                           cfg.clearance if clearance is None else clearance,
                                           cfg.collision_weight, *self._near)
        return qa.reshape(14)

    def solve_clip(self, bones: np.ndarray) -> np.ndarray:
        """(T, 14) rad: :meth:`solve` of each frame of ``bones`` (T, 2, 2, 3), frame 0 from the posture, each later
        one warm-started from the one before; with the collision term, in one compiled call (the same solutions)."""
        bones = np.ascontiguousarray(bones, dtype=float)
        if self.spheres is None or len(bones) == 0:
            out, seed = np.empty((len(bones), 14)), None
            for k, b in enumerate(bones):
                out[k] = seed = self.solve(b, seed)
            return out
        cfg = self.config
        out = np.empty((len(bones), 14))
        _solve_clip(bones, np.array([self.upper_arm_length, self.forearm_length]), self.posture.reshape(2, 7),
                    cfg.posture_weight, cfg.smooth_weight, cfg.damping, self._MR, self._Mp, self.lower.reshape(2, 7),
                    self.upper.reshape(2, 7), cfg.max_step, 1e6, cfg.step_tol, cfg.max_iters, cfg.first_frame_iters,
                    *self.spheres.args(), cfg.clearance, cfg.collision_weight, *self._near, out)
        return out

    # -- the whole clip -----------------------------------------------------------------
    def bone_jacobians(self, arm_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bone vectors (2 arms, 6) [e1 - s1, w1 - e1] (m) and their Jacobians (2, 6, 7) (m/rad) at ``arm_q`` (14,) rad."""
        cur, J = np.empty((2, 6)), np.empty((2, 6, 7))
        _arm_kinematics(np.ascontiguousarray(arm_q, dtype=float).reshape(2, 7), self._MR, self._Mp, cur, J)
        return cur, J

    def bone_vectors(self, q: np.ndarray) -> np.ndarray:
        """(T, 2 arms, 2 bones, 3) m: :meth:`bone_jacobians`' bone vectors at each frame of ``q`` (T, 14) rad."""
        out = np.empty((len(q), 2, 6))
        _bone_vectors(np.ascontiguousarray(q, dtype=float), self._MR, self._Mp, out)
        return out.reshape(-1, 2, 2, 3)

    def smooth_path(self, q: np.ndarray, acceleration_weight: np.ndarray, velocity_weight: np.ndarray,
                    hold_weight: float = 1e-4, collision_passes: int = 3) -> np.ndarray:
        """A zero-phase smoothing of per-frame IK solutions ``q`` (T, 14) rad that keeps the bones.

        Minimises, per arm, over the whole clip (frames x_k, 7 joints each)::

            sum_k (x_k - q_k)^T (J_k^T J_k + hold I) (x_k - q_k)
              + sum_k sum_j wa_j (x_{k+1} - 2 x_k + x_{k-1})_j^2 + wv_j (x_{k+1} - x_k)_j^2

        with J_k the bone Jacobian at q_k (m/rad), so the first term is the change of the
        bone vectors (m^2, linearised). Joint motion that does not change the bones (near
        the hanging-arm singularity, s0 and e0 turning together) costs only ``hold``
        (m^2/rad^2), so the smoothing takes it out first; motion that moves the bones costs
        its bone-endpoint error. ``acceleration_weight`` and ``velocity_weight`` (14,) are
        m^2 per rad^2 of second and first difference between frames. Zero-phase: every
        frame sees the frames before and after it (the whole clip is known), so the smoothed
        motion does not lag as a per-frame (causal) cost on the change from the previous
        frame does. One banded solve per arm (7T unknowns, bandwidth 14, Cholesky:
        ``scipy.linalg.solveh_banded``); the result is clipped to the position limits.

        With the collision term (a ``collision`` given to the constructor), the sphere pairs closer
        than ``clearance`` at the result add the IK's collision cost, linearised there
        (:func:`_path_terms`), and the clip is solved again, up to ``collision_passes`` times.
        """
        T = len(q)
        if T < 3:
            return q.copy()
        # L1 = D1^T D1 and L2 = D2^T D2 (D1, D2: first and second differences over frames),
        # as their diagonals at frame offsets 0, 1, 2
        L1 = (np.r_[1.0, np.full(T - 2, 2.0), 1.0], np.full(T - 1, -1.0), np.zeros(T - 2))
        L2 = (np.r_[1.0, 5.0, np.full(T - 4, 6.0), 5.0, 1.0] if T > 3 else np.array([1.0, 4.0, 1.0]),
              np.r_[-2.0, np.full(T - 3, -4.0), -2.0], np.ones(T - 2))
        Js = np.array([self.bone_jacobians(x)[1] for x in q])  # (T, 2, 6, 7)
        M = np.einsum("kaxi,kaxj->kaij", Js, Js) + hold_weight * np.eye(7)  # (T, 2, 7, 7)
        r, c = np.triu_indices(7)
        cols = (7 * np.arange(T)[:, None] + c[None]).ravel()
        rows = 14 - np.tile(c - r, T)
        out = np.empty_like(q)
        bands, rhs = [], []
        for a in range(2):
            sl = slice(7 * a, 7 * a + 7)
            # upper banded storage: ab[14 + i - j, j] = H[i, j] for i <= j; unknowns frame-major
            ab = np.zeros((15, 7 * T))
            for o in range(3):  # frame offset o is the diagonal 7 o of H: diagonal blocks
                ab[14 - 7 * o, 7 * o:] = (np.outer(L2[o], acceleration_weight[sl])
                                          + np.outer(L1[o], velocity_weight[sl])).ravel()
            ab[rows, cols] += M[:, a][:, r, c].ravel()
            g = np.einsum("kij,kj->ki", M[:, a], q[:, sl]).ravel()
            bands.append(ab)
            rhs.append(g)
            out[:, sl] = solveh_banded(ab, g, check_finite=False).reshape(T, 7)
        out = np.clip(out, self.lower, self.upper)
        if self.spheres is None:
            return out
        # the collision term (see :func:`_path_terms`), linearised at the smoothed frames, then at the result
        # of that, ... (its terms kept: the pairs a pass pushes apart stay apart in the next)
        cfg = self.config
        Mc, gc = np.zeros((T, 2, 7, 7)), np.zeros((T, 2, 7))
        for _ in range(collision_passes):
            if not _path_terms(out, self._MR, self._Mp, *self.spheres.args(), cfg.clearance, cfg.collision_weight,
                               *self._near, Mc, gc):
                break
            for a in range(2):
                sl = slice(7 * a, 7 * a + 7)
                ab = bands[a].copy()
                ab[rows, cols] += Mc[:, a][:, r, c].ravel()
                out[:, sl] = solveh_banded(ab, rhs[a] + gc[:, a].ravel(), check_finite=False).reshape(T, 7)
            out = np.clip(out, self.lower, self.upper)
        return out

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
Pinocchio's model (:func:`_arm_kinematics`, compiled; equal to Pinocchio's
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

Whole clip (:meth:`BoneIK.smooth_path`, issue 11): the per-frame solutions are then
smoothed together, a cost on joint accelerations and velocities between frames against
the bone change J^T J it causes, so that joint motion which moves no bone (near the
hanging-arm singularity s0 and e0 turn against each other; per-frame jitter) is removed
while the bones are still followed; it is zero-phase (the clip is known as a whole), so
it does not lag as the warm-start term does. One banded linear solve per arm.

Speed: the whole iteration loop runs in one function compiled with numba (:func:`_solve`;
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

import numba
import numpy as np
import pinocchio as pin
from scipy.linalg import solveh_banded

from .robot import ARMS, ARM_JOINTS, Baxter, arm_joint_names

#: A comfortable arm posture (rad) per arm, in s0 s1 e0 e1 w0 w1 w2 order: elbows bent,
#: forearms forward. It is the first frame's seed and the posture term's target.
#: Mirrored between arms (s0, e0, w0, w2 change sign).
POSTURE_RIGHT = np.array([0.0, -0.4, 0.0, 1.2, 0.0, 0.6, 0.0])
POSTURE_LEFT = POSTURE_RIGHT * np.array([-1, 1, -1, 1, -1, 1, -1])


@numba.njit(cache=True)
def _arm_kinematics(qa, MR, Mp, cur, J):
    """Bone vectors and their Jacobians of both arms at arm joint angles ``qa`` (2, 7) rad.

    ``MR`` (2, 6, 3, 3), ``Mp`` (2, 6, 3): Pinocchio's ``jointPlacements`` of s0, s1, e0, e1,
    w0, w1 (each in its parent joint's frame; s0's parent is the world), every joint a
    revolute about its own z axis (checked in :class:`BoneIK`), so that joint k's world
    placement is its parent's times ``M_k`` times Rz(q_k), as Pinocchio computes it. Writes
    ``cur`` (2, 6) = [e1 - s1, w1 - e1] (origins, m) and ``J`` (2, 6, 7): a point p moves
    with z_k x (p - o_k) on each joint k before it in the chain (origin o_k, world axis z_k);
    w2 (column 6) moves none of the three points.
    """
    R = np.empty((3, 3))
    Rm = np.empty((3, 3))
    o = np.empty((6, 3))
    z = np.empty((6, 3))
    Jp = np.empty((3, 3, 7))
    for a in range(2):
        for i in range(3):
            for j in range(3):
                R[i, j] = 1.0 if i == j else 0.0
        px, py, pz = 0.0, 0.0, 0.0
        for k in range(6):
            M, t = MR[a, k], Mp[a, k]
            npx = px + R[0, 0] * t[0] + R[0, 1] * t[1] + R[0, 2] * t[2]
            npy = py + R[1, 0] * t[0] + R[1, 1] * t[1] + R[1, 2] * t[2]
            npz = pz + R[2, 0] * t[0] + R[2, 1] * t[1] + R[2, 2] * t[2]
            px, py, pz = npx, npy, npz
            for i in range(3):
                for j in range(3):
                    Rm[i, j] = R[i, 0] * M[0, j] + R[i, 1] * M[1, j] + R[i, 2] * M[2, j]
            c, s = np.cos(qa[a, k]), np.sin(qa[a, k])
            for i in range(3):  # R = Rm Rz(q): columns x, y turn about z, which stays
                R[i, 0] = c * Rm[i, 0] + s * Rm[i, 1]
                R[i, 1] = -s * Rm[i, 0] + c * Rm[i, 1]
                R[i, 2] = Rm[i, 2]
                z[k, i] = Rm[i, 2]
            o[k, 0], o[k, 1], o[k, 2] = px, py, pz
        for i in range(3):  # the points s1, e1, w1: origins of chain joints 1, 3, 5
            c = 2 * i + 1
            for k in range(7):
                if k <= c:
                    dx, dy, dz = o[c, 0] - o[k, 0], o[c, 1] - o[k, 1], o[c, 2] - o[k, 2]
                    Jp[i, 0, k] = z[k, 1] * dz - z[k, 2] * dy
                    Jp[i, 1, k] = z[k, 2] * dx - z[k, 0] * dz
                    Jp[i, 2, k] = z[k, 0] * dy - z[k, 1] * dx
                else:
                    Jp[i, 0, k] = 0.0
                    Jp[i, 1, k] = 0.0
                    Jp[i, 2, k] = 0.0
        for x in range(3):
            cur[a, x] = o[3, x] - o[1, x]
            cur[a, 3 + x] = o[5, x] - o[3, x]
            for k in range(7):
                J[a, x, k] = Jp[1, x, k] - Jp[0, x, k]
                J[a, 3 + x, k] = Jp[2, x, k] - Jp[1, x, k]


@numba.njit(cache=True)
def _solve_spd7(A, b, x):
    """x = A^-1 b for a symmetric positive definite 7x7 A (Cholesky; A is overwritten by L)."""
    for i in range(7):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = np.sqrt(s) if i == j else s / A[j, j]
    for i in range(7):  # L y = b
        s = b[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(6, -1, -1):  # L^T x = y
        s = x[i]
        for k in range(i + 1, 7):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]


@numba.njit(cache=True)
def _dls_step(cur, J, targets, qa, pull, w, lam, lower, upper, max_step, freeze):
    """One damped least-squares step of both arms (see the module docstring) from the bones
    ``cur`` and Jacobians ``J`` at ``qa`` (2, 7), in place on ``qa``; returns the largest joint
    change (rad)."""
    dq = np.empty((2, 7))
    JtJ = np.empty((7, 7))
    A = np.empty((7, 7))
    g = np.empty(7)
    gf = np.empty(7)
    free = np.empty(7)
    d = np.empty(7)
    for a in range(2):
        for i in range(7):
            s = pull[a, i] - w * qa[a, i]
            for x in range(6):
                s += J[a, x, i] * (targets[a, x] - cur[a, x])
            g[i] = s
            for j in range(i + 1):
                s = 0.0
                for x in range(6):
                    s += J[a, x, i] * J[a, x, j]
                JtJ[i, j] = s
                JtJ[j, i] = s
        for i in range(7):
            for j in range(7):
                A[i, j] = JtJ[i, j]
            A[i, i] += lam
        _solve_spd7(A, g, d)
        # Active set: a joint at a limit that the step pushes further out is frozen
        # (its row and column cleared, a large diagonal) and the step re-solved without
        # it, so the other joints compensate.
        nb = 0
        for i in range(7):
            if (qa[a, i] <= lower[a, i] + 1e-9 and d[i] < 0) or (qa[a, i] >= upper[a, i] - 1e-9 and d[i] > 0):
                free[i] = 0.0
                nb += 1
            else:
                free[i] = 1.0
        if nb:
            for i in range(7):
                for j in range(7):
                    A[i, j] = JtJ[i, j] * free[i] * free[j]
                A[i, i] += lam + freeze * (1.0 - free[i])
                gf[i] = g[i] * free[i]
            _solve_spd7(A, gf, d)
        for i in range(7):
            dq[a, i] = d[i]
    big = np.abs(dq).max()
    if big > max_step:  # trust region: keeps the Gauss-Newton step in its valid range
        dq *= max_step / big
    step = 0.0
    for a in range(2):
        for k in range(7):
            v = min(max(qa[a, k] + dq[a, k], lower[a, k]), upper[a, k])
            step = max(step, abs(v - qa[a, k]))
            qa[a, k] = v
    return step


@numba.njit(cache=True)
def _solve(qa, MR, Mp, targets, pull, w, lam, lower, upper, max_step, freeze, step_tol, iters):
    """Up to ``iters`` steps of :func:`_dls_step` on ``qa`` (2, 7), in place, until the largest
    joint step is below ``step_tol``; returns the number of iterations."""
    cur = np.empty((2, 6))
    J = np.empty((2, 6, 7))
    n = 0
    for n in range(1, iters + 1):
        _arm_kinematics(qa, MR, Mp, cur, J)
        if _dls_step(cur, J, targets, qa, pull, w, lam, lower, upper, max_step, freeze) < step_tol:
            break
    return n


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


class BoneIK:
    """Solves both arms for upper-arm and forearm directions given in Baxter's base frame."""

    def __init__(self, robot: Baxter, config: IKConfig | None = None):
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
        self._MR, self._Mp = np.empty((2, 6, 3, 3)), np.empty((2, 6, 3))
        for a, side in enumerate(ARMS):
            parent = 0
            for k, name in enumerate(arm_joint_names(side)[:6]):
                jid = m.getJointId(name)
                if m.parents[jid] != parent or m.joints[jid].shortname() != "JointModelRZ":
                    raise RuntimeError(f"{name}: the compiled arm kinematics needs a serial chain of revolute-z "
                                       f"joints from the world, got {m.joints[jid].shortname()} under "
                                       f"{m.names[m.parents[jid]]}")
                self._MR[a, k] = m.jointPlacements[jid].rotation
                self._Mp[a, k] = m.jointPlacements[jid].translation
                parent = jid
        self.iterations = 0  #: iterations used by the last :meth:`solve`
        # compile (first use on this machine, ~3 s) or load the cached machine code (~0.2 s) now,
        # not at the first request
        self.solve(self.link_directions(self.posture), self.posture)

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
    def solve(self, bones: np.ndarray, seed: np.ndarray | None = None, max_iters: int | None = None) -> np.ndarray:
        """Arm joint angles (14,) rad, ARM_JOINTS order, for target bone directions.

        ``bones`` is (2, 2, 3): [right, left] x [upper arm, forearm] unit directions in
        Baxter's base frame. ``seed`` (14,) is the warm start (the previous frame);
        without one the solve starts from :data:`POSTURE_RIGHT`/``POSTURE_LEFT``.
        """
        cfg = self.config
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
        self.iterations = _solve(qa, self._MR, self._Mp, targets, pull, w, lam, lower, upper, cfg.max_step, 1e6,
                                 cfg.step_tol, iters)
        return qa.reshape(14)

    # -- the whole clip -----------------------------------------------------------------
    def bone_jacobians(self, arm_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bone vectors (2 arms, 6) [e1 - s1, w1 - e1] (m) and their Jacobians (2, 6, 7) (m/rad) at ``arm_q`` (14,) rad."""
        cur, J = np.empty((2, 6)), np.empty((2, 6, 7))
        _arm_kinematics(np.ascontiguousarray(arm_q, dtype=float).reshape(2, 7), self._MR, self._Mp, cur, J)
        return cur, J

    def smooth_path(self, q: np.ndarray, acceleration_weight: np.ndarray, velocity_weight: np.ndarray,
                    hold_weight: float = 1e-4) -> np.ndarray:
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
        for a in range(2):
            sl = slice(7 * a, 7 * a + 7)
            # upper banded storage: ab[14 + i - j, j] = H[i, j] for i <= j; unknowns frame-major
            ab = np.zeros((15, 7 * T))
            for o in range(3):  # frame offset o is the diagonal 7 o of H: diagonal blocks
                ab[14 - 7 * o, 7 * o:] = (np.outer(L2[o], acceleration_weight[sl])
                                          + np.outer(L1[o], velocity_weight[sl])).ravel()
            ab[rows, cols] += M[:, a][:, r, c].ravel()
            g = np.einsum("kij,kj->ki", M[:, a], q[:, sl]).ravel()
            out[:, sl] = solveh_banded(ab, g, check_finite=False).reshape(T, 7)
        return np.clip(out, self.lower, self.upper)

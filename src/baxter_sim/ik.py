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
Each iteration runs Pinocchio's ``computeJointJacobians`` (forward kinematics and all
joint Jacobians at once); the point Jacobians are formed from its world-frame joint
Jacobians ``data.J`` (columns (v, w) at the world origin: a point p moves with
``v + w x p`` on the joints that support it, which is ``getJointJacobian(...,
LOCAL_WORLD_ALIGNED)``, checked in ``test_retarget.py``). The step is damped least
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

Speed: everything of an iteration but Pinocchio's kinematics runs in one function
compiled with numba (:func:`_dls_step`; its machine code is cached on disk after the
first compile, ~3 s). Written with NumPy, the ~100 small array operations of an
iteration took ~60 us, mostly interpreter overhead; with the compiled step an iteration
takes ~17 us, most of it the Pinocchio calls (same results to 1e-11 rad, measured on
dataset clips, 2-core CPU).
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
def _bone_jacobians(P, Jw, cols, support, cur, J):
    """Bone vectors and their Jacobians from point positions and world joint Jacobians.

    ``P`` (6, 3): origins of s1, e1, w1 of the right then the left arm (m); ``Jw`` (6, nv):
    Pinocchio's ``data.J`` after ``computeJointJacobians`` (rows v then w, at the world
    origin); ``cols`` (2, 7) each arm's v indices; ``support`` (2, 3, 7) 1 where the joint
    moves the point. Writes ``cur`` (2, 6) = [e1 - s1, w1 - e1] and ``J`` (2, 6, 7).
    """
    Jp = np.empty((3, 3, 7))
    for a in range(2):
        for i in range(3):
            px, py, pz = P[3 * a + i, 0], P[3 * a + i, 1], P[3 * a + i, 2]
            for k in range(7):
                c = cols[a, k]
                s = support[a, i, k]
                wx, wy, wz = Jw[3, c], Jw[4, c], Jw[5, c]
                Jp[i, 0, k] = s * (Jw[0, c] + wy * pz - wz * py)
                Jp[i, 1, k] = s * (Jw[1, c] + wz * px - wx * pz)
                Jp[i, 2, k] = s * (Jw[2, c] + wx * py - wy * px)
        for x in range(3):
            cur[a, x] = P[3 * a + 1, x] - P[3 * a, x]
            cur[a, 3 + x] = P[3 * a + 2, x] - P[3 * a + 1, x]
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
def _dls_step(P, Jw, cols, support, targets, qa, pull, w, lam, lower, upper, max_step, freeze, cur, J):
    """One damped least-squares step of both arms (see the module docstring), in place on
    ``qa`` (2, 7); returns the largest joint change (rad)."""
    _bone_jacobians(P, Jw, cols, support, cur, J)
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
        self._point_ids = self.joint_ids["right"] + self.joint_ids["left"]
        #: v indices (2 arms, 7) and support masks (2 arms, 3 points, 7) for _dls_step
        self._cols = np.array([np.arange(lo, hi) for lo, hi in self._v_slices], dtype=np.int64)
        self._support = np.zeros((2, 3, 7))
        for a, side in enumerate(ARMS):
            for i, jid in enumerate(self.joint_ids[side]):
                for k, name in enumerate(arm_joint_names(side)):
                    self._support[a, i, k] = float(m.getJointId(name) in m.supports[jid])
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
        m, d = self.model, self.data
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
        q = self._q.copy()
        ws = cfg.smooth_weight if seed is not None else 0.0
        lam = cfg.damping**2 + cfg.posture_weight + ws
        lower, upper = self.lower.reshape(2, 7), self.upper.reshape(2, 7)
        qa = qa.reshape(2, 7).copy()
        # posture and smoothness gradient: wp (posture - q) + ws (prev - q) = pull - (wp + ws) q
        pull = cfg.posture_weight * self.posture.reshape(2, 7) + ws * qa
        w = cfg.posture_weight + ws
        P = np.empty((6, 3))
        cur = np.empty((2, 6))
        J = np.empty((2, 6, 7))
        jids, cols, support = self._point_ids, self._cols, self._support
        qr, ql = self._q_right, self._q_left
        n = 0
        for n in range(1, iters + 1):
            q[qr] = qa[0]
            q[ql] = qa[1]
            pin.computeJointJacobians(m, d, q)
            oMi = d.oMi
            for i, j in enumerate(jids):
                P[i] = oMi[j].translation
            step = _dls_step(P, d.J, cols, support, targets, qa, pull, w, lam, lower, upper,
                             cfg.max_step, 1e6, cur, J)
            if step < cfg.step_tol:
                break
        qa = qa.reshape(14)
        self.iterations = n
        return qa

    # -- the whole clip -----------------------------------------------------------------
    def bone_jacobians(self, arm_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bone vectors (2 arms, 6) [e1 - s1, w1 - e1] (m) and their Jacobians (2, 6, 7) (m/rad) at ``arm_q`` (14,) rad."""
        pin.computeJointJacobians(self.model, self.data, self.full_q(arm_q))
        P = np.array([self.data.oMi[j].translation for j in self._point_ids])
        cur, J = np.empty((2, 6)), np.empty((2, 6, 7))
        _bone_jacobians(P, self.data.J, self._cols, self._support, cur, J)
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

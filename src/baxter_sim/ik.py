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
joint Jacobians at once) and reads the point Jacobians with ``getJointJacobian`` in the
``LOCAL_WORLD_ALIGNED`` frame; the step is damped least squares with a posture term
and a smoothness term toward the warm start q_prev (the previous frame)::

    dq = (J^T J + (lambda^2 + w + w_s) I)^-1 (J^T r + w (q_posture - q) + w_s (q_prev - q))

The smoothness term keeps the elbow twist (e0) from swinging when the arm is nearly
straight and the bend plane is ill-defined, which would otherwise force a large slow-down.

A joint at a limit that the step pushes outward is frozen for that step (active set),
the step is capped at ``max_step`` rad (trust region), and q is clamped to the URDF
position limits (minus a small inner margin, rad). Both
arms are independent 7-DOF chains and are solved as two 7x7 systems per iteration.
Wrist joints w1 and w2 do not move the three points, so the posture term holds them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv as posv

from .robot import ARMS, ARM_JOINTS, Baxter, arm_joint_names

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
        self._point_ids = self.joint_ids["right"] + self.joint_ids["left"]
        self._freeze_eye = np.eye(7) * 1e6
        self.iterations = 0  #: iterations used by the last :meth:`solve`

    # -- forward quantities ------------------------------------------------------------
    def full_q(self, arm_q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration vector with the 14 arm joints (rad) set, rest neutral."""
        q = self._q.copy()
        q[self.arm_q] = arm_q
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
        eye = np.eye(7) * lam
        posture = self.posture.reshape(2, 7)
        prev = qa.reshape(2, 7).copy()
        lower, upper = self.lower.reshape(2, 7), self.upper.reshape(2, 7)
        qa = qa.reshape(2, 7)
        jids = self._point_ids
        J = np.empty((2, 6, 7))
        r = np.empty((2, 6))
        LWA = pin.LOCAL_WORLD_ALIGNED
        getJ = pin.getJointJacobian
        n = 0
        for n in range(1, iters + 1):
            q[self._q_right] = qa[0]
            q[self._q_left] = qa[1]
            pin.computeJointJacobians(m, d, q)
            oMi = d.oMi
            for a in (0, 1):
                js, je, jw = jids[3 * a: 3 * a + 3]
                lo, hi = self._v_slices[a]
                ps, pe, pw = oMi[js].translation, oMi[je].translation, oMi[jw].translation
                Js = getJ(m, d, js, LWA)[:3, lo:hi]
                Je = getJ(m, d, je, LWA)[:3, lo:hi]
                Jw = getJ(m, d, jw, LWA)[:3, lo:hi]
                r[a, :3] = pe - ps
                r[a, 3:] = pw - pe
                J[a, :3] = Je - Js
                J[a, 3:] = Jw - Je
            r = targets - r
            Jt = J.transpose(0, 2, 1)
            g = (Jt @ r[..., None])[..., 0] + cfg.posture_weight * (posture - qa) + ws * (prev - qa)
            H = Jt @ J + eye
            dq = np.empty((2, 7))  # H is SPD: Cholesky solves (LAPACK dposv), one per arm
            dq[0], dq[1] = posv(H[0], g[0])[1], posv(H[1], g[1])[1]
            # Active set: a joint at a limit that the step pushes further out is frozen
            # and the step re-solved without it, so the other joints compensate.
            blocked = ((qa <= lower + 1e-9) & (dq < 0)) | ((qa >= upper - 1e-9) & (dq > 0))
            if blocked.any():
                free = 1.0 - blocked
                Jf = J * free[:, None, :]
                Jft = Jf.transpose(0, 2, 1)
                Hf = Jft @ Jf + eye + self._freeze_eye * blocked[:, None, :]
                gf = g * free
                dq[0], dq[1] = posv(Hf[0], gf[0])[1], posv(Hf[1], gf[1])[1]
            big = np.abs(dq).max()
            if big > cfg.max_step:  # trust region: keeps the Gauss-Newton step in its valid range
                dq *= cfg.max_step / big
            q_new = np.minimum(np.maximum(qa + dq, lower), upper)
            step = np.abs(q_new - qa).max()
            qa = q_new
            if step < cfg.step_tol:
                break
        qa = qa.reshape(14)
        self.iterations = n
        return qa

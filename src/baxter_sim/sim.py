"""A simulated Baxter in pybullet that executes joint trajectories like ros2_control's
joint_trajectory_controller. No ROS.

* pybullet in DIRECT mode (``gui=True`` opens a window), Baxter from the installed
  example-robot-data URDF, fixed base, gravity, a fixed physics step (1 kHz by default).
* Every movable joint (19: head_pan, 2 x 7 arm joints, 4 gripper fingers) runs a pybullet
  position motor whose force is the URDF effort limit and whose speed is the URDF velocity
  limit (head_pan's URDF says 10000 rad/s; it is capped at
  :data:`baxter_sim.validate.HEAD_PAN_MAX_VELOCITY`).
* Gravity compensation: the real Baxter's joint controllers compensate gravity and its
  shoulders (s1) carry springs. With the arms stretched out, s1 needs 56.4 N m just to hold
  its arm, more than its 50 N m effort limit, so without compensation the arm sags by
  0.6 rad. The simulator therefore adds the gravity torque g(q) (pybullet's inverse
  dynamics) as a feedforward on top of the motors; the motors' own torque stays limited to
  the URDF effort. ``gravity_compensation=False`` turns it off.
* Trajectories: cubic Hermite interpolation between points when velocities are given,
  linear otherwise; the first segment starts from the current setpoint (position and
  velocity), so a new trajectory replaces a running one without a jump; a first point at
  ``time_from_start`` 0 is taken as is (as the controller does), or replaced by the current
  setpoint with ``from_setpoint`` (the bridge, after :meth:`BaxterSim.check_motion`). Joints not named in a
  trajectory hold their setpoint. The last point is held when the trajectory ends.
* :func:`baxter_sim.validate.validate_trajectory` checks a trajectory before anything
  moves; it raises :class:`~baxter_sim.validate.TrajectoryError` (a ``ValueError``) naming
  the problem.
* A controller's safety layer (:mod:`baxter_sim.safety`), for the bridge:
  :meth:`BaxterSim.check_motion` rejects a first point the robot cannot reach in time from
  where it is (:data:`~baxter_sim.safety.JUMP_TOLERANCE`) and a path into self-collision
  (:class:`~baxter_sim.safety.PathChecker`, the retargeter's mesh checker);
  :class:`~baxter_sim.safety.Tolerances` abort a trajectory that is not tracked (like JTC's
  path and goal tolerances), and the robot then holds where it is.
* Elsewhere: named start poses in :mod:`baxter_sim.poses`, real-time pacing in a thread in
  :mod:`baxter_sim.runner`.

Units: rad, rad/s, N m for the revolute joints; m, m/s, N for the fingers; seconds.
"""

from __future__ import annotations

import collections
import itertools
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np

from .native import captured_stdout
from .native import pybullet as p
from .poses import resolve_pose
from .robot import joint_limits
from .safety import JUMP_TOLERANCE, START_STATE_AGE, START_STATE_EVERY, JointTolerances, PathChecker, Tolerances
from .timescale import hermite, hermite_rates
from .trajectory import Trajectory
from .urdf import resolved_urdf_path
from .validate import TrajectoryError, has_velocities, validate_trajectory, velocity_limits

DEFAULT_TIME_STEP = 1.0 / 1000.0  # s
#: pybullet position-motor gains (its ``positionGain`` / ``velocityGain``), tuned for tracking.
POSITION_GAIN = 0.5
VELOCITY_GAIN = 1.0
GRAVITY = 9.81  # m/s^2


# --------------------------------------------------------------------------- interpolation


@dataclass
class _Plan:
    """A validated trajectory anchored in sim time, with the start state as its knot 0."""

    id: int
    traj: Trajectory
    idx: np.ndarray  #: indices into the simulator's 19 joints
    t: np.ndarray  #: (K,) absolute sim times of the knots, s
    q: np.ndarray  #: (K, J)
    v: np.ndarray | None  #: (K, J) or None: linear
    tol: "Tolerances | None" = None  #: None: not checked
    lim: "JointTolerances | None" = None  #: tol for this trajectory's joints (made on the first check)
    sq_err: float = 0.0
    n_err: int = 0
    max_err: float = 0.0

    @property
    def t_end(self) -> float:
        return float(self.t[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Setpoint position and velocity at sim time ``t`` (held at the ends)."""
        if t <= self.t[0]:
            return self.q[0], (self.v[0] if self.v is not None else np.zeros(self.q.shape[1]))
        if t >= self.t[-1]:
            return self.q[-1], np.zeros(self.q.shape[1])
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        t0, t1 = self.t[k], self.t[k + 1]
        h = t1 - t0
        s = (t - t0) / h
        q0, q1 = self.q[k], self.q[k + 1]
        if self.v is None:  # linear
            return q0 + s * (q1 - q0), (q1 - q0) / h
        ends = (q0, q1, self.v[k], self.v[k + 1], h, s)
        return hermite(*ends), hermite_rates(*ends)[0]


# --------------------------------------------------------------------------- the simulator


@dataclass
class JointState:
    """The simulated joint state at sim time ``time`` (s), every movable joint in URDF order."""

    time: float
    names: tuple[str, ...]
    position: np.ndarray  #: rad or m
    velocity: np.ndarray  #: rad/s or m/s
    effort: np.ndarray  #: N m or N: motor torque plus gravity compensation


@dataclass
class TrajectoryEvent:
    """A change in a trajectory's execution: ``kind`` is started, done, preempted or aborted
    (a tolerance exceeded: ``info["reason"]`` says which, joint and error)."""

    id: int
    kind: str
    time: float  #: sim time, s
    info: dict = field(default_factory=dict)  #: for done/preempted: rms_error, max_error (rad), ...


@dataclass(frozen=True)
class SelfContact:
    link_a: str
    link_b: str
    distance: float  #: m, <= 0 (penetration)


class BaxterSim:
    """Baxter in pybullet, stepping at a fixed ``time_step`` (s).

    Thread-safe: ``step``, ``execute``, ``state`` and friends take one lock, so a
    :class:`baxter_sim.runner.RealTimeRunner` thread can step while another thread sends
    trajectories.
    """

    def __init__(self, *, gui: bool = False, time_step: float = DEFAULT_TIME_STEP,
                 start_pose: str | Mapping[str, float] | Sequence[float] = "neutral",
                 gravity: bool = True, gravity_compensation: bool = True,
                 position_gain: float = POSITION_GAIN, velocity_gain: float = VELOCITY_GAIN):
        if not (0 < time_step <= 0.05):
            raise ValueError(f"time_step must be in (0, 0.05] s, got {time_step}")
        self.lock = threading.RLock()
        self.time_step = float(time_step)
        self.limits = joint_limits()
        self.joint_names: tuple[str, ...] = self.limits.names
        self.gravity_compensation = gravity_compensation
        #: what pybullet's C library printed while connecting and loading the URDF (see baxter_sim.native)
        self.native_output: list[str] = []
        with captured_stdout(self.native_output):
            self._client = p.connect(p.GUI if gui else p.DIRECT)
            if self._client >= 0:
                self.robot = p.loadURDF(str(resolved_urdf_path()), useFixedBase=True, physicsClientId=self._client)
        if self._client < 0:
            raise RuntimeError("pybullet could not connect" + (" to a GUI (is there a display?)" if gui else ""))
        c = self._client
        p.setTimeStep(self.time_step, physicsClientId=c)
        p.setGravity(0, 0, -GRAVITY if gravity else 0.0, physicsClientId=c)
        by_name = {}
        self._link_names = {-1: p.getBodyInfo(self.robot, physicsClientId=c)[0].decode()}
        for j in range(p.getNumJoints(self.robot, physicsClientId=c)):
            info = p.getJointInfo(self.robot, j, physicsClientId=c)
            by_name[info[1].decode()] = j
            self._link_names[j] = info[12].decode()
        self._bullet_idx = [by_name[n] for n in self.joint_names]
        self._effort = self.limits.effort.astype(float).copy()
        self._max_vel = velocity_limits(self.limits)
        n = len(self.joint_names)
        self._kp = [float(position_gain)] * n
        self._kd = [float(velocity_gain)] * n
        q0 = resolve_pose(start_pose, self.limits)
        for k, j in enumerate(self._bullet_idx):
            p.resetJointState(self.robot, j, q0[k], 0.0, physicsClientId=c)
            # maxVelocity is stored in the motor and kept by later array commands
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=q0[k], force=self._effort[k],
                                    maxVelocity=self._max_vel[k], physicsClientId=c)
        self._q_des = q0.copy()
        self._v_des = np.zeros(n)
        self._q = q0.copy()
        self._v = np.zeros(n)
        self._tau_motor = np.zeros(n)
        self._tau_ff = np.zeros(n)
        self._steps = 0
        self._plan: _Plan | None = None
        #: (start time, trajectory, id, tolerances, from_setpoint) of a trajectory waiting to start
        self._pending: tuple[float, Trajectory, int, Tolerances | None, bool] | None = None
        self._ids = itertools.count(1)
        self._events: list[TrajectoryEvent] = []
        self._record_every = max(1, int(round(START_STATE_EVERY / self.time_step)))
        #: setpoints of the last START_STATE_AGE s, every START_STATE_EVERY s (see check_motion)
        self._recent = collections.deque(maxlen=int(round(START_STATE_AGE / START_STATE_EVERY)))
        self._path_checker: PathChecker | None = None
        self._contact_pairs = set(self._contact_candidates())
        self._read()

    # -- lifecycle
    def close(self) -> None:
        with self.lock:
            if self._client is not None and self._client >= 0:
                try:
                    p.disconnect(physicsClientId=self._client)
                except p.error:
                    pass
                self._client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def client(self) -> int:
        return self._client

    @property
    def time(self) -> float:
        """Sim time, s (an integer number of steps, so it never drifts)."""
        return self._steps * self.time_step

    # -- trajectories
    def validate(self, joint_names, positions, velocities, times, info=None) -> Trajectory:
        return validate_trajectory(joint_names, positions, velocities, times, self.limits, info)

    def execute(self, traj: Trajectory, start_time: float | None = None, *, tolerances: Tolerances | None = None,
                from_setpoint: bool = False) -> int:
        """Validate ``traj`` and run it from sim time ``start_time`` (default: now).

        Replaces the running trajectory (its event: preempted) from the current setpoint;
        a start in the future lets the running one go on until then. ``tolerances``: abort
        it when exceeded (None: never). ``from_setpoint``: a first point at time 0 is
        replaced by the current setpoint (position and velocity) instead of being jumped
        to (for a first point that :meth:`check_motion` found near a recent setpoint).
        Returns an id that the :class:`TrajectoryEvent` s of this trajectory carry. Raises
        :class:`TrajectoryError` (and nothing changes) when the trajectory is invalid.
        """
        traj = self.validate(traj.joint_names, traj.positions, traj.velocities if has_velocities(traj) else None,
                             traj.times, traj.info)
        with self.lock:
            tid = next(self._ids)
            if self._pending is not None:
                self._events.append(TrajectoryEvent(self._pending[2], "preempted", self.time, {"before_start": True}))
                self._pending = None
            if start_time is None or start_time <= self.time + 1e-12:
                self._start(traj, tid, self.time, tolerances, from_setpoint)
            else:
                self._pending = (float(start_time), traj, tid, tolerances, from_setpoint)
            return tid

    def _knots(self, traj: Trajectory, idx: np.ndarray, q_des: np.ndarray, v_des: np.ndarray,
               from_setpoint: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(times from now (K,), positions (K, J), velocities (K, J) or None) of the curve the
        trajectory makes from the setpoint ``q_des``, ``v_des`` (all joints)."""
        t_rel = traj.times
        q, v = traj.positions, (traj.velocities if has_velocities(traj) else None)
        if t_rel[0] > 0:  # a first segment from the current setpoint
            t_rel = np.concatenate([[0.0], t_rel])
            q = np.vstack([q_des[idx], q])
            if v is not None:
                v = np.vstack([v_des[idx], v])
        elif from_setpoint:
            q = np.vstack([q_des[idx], q[1:]])
            if v is not None:
                v = np.vstack([v_des[idx], v[1:]])
        return t_rel, q, v

    def _start(self, traj: Trajectory, tid: int, t_now: float, tolerances: Tolerances | None = None,
               from_setpoint: bool = False) -> None:
        idx = np.array([self.limits.index(n) for n in traj.joint_names])
        if self._plan is not None:
            self._finish("preempted")
            # joints of the old trajectory that the new one leaves out hold their setpoint
            others = np.setdiff1d(np.arange(len(self._v_des)), idx)
            self._v_des[others] = 0.0
        t_rel, q, v = self._knots(traj, idx, self._q_des, self._v_des, from_setpoint)
        self._plan = _Plan(tid, traj, idx, t_now + t_rel, q, v, tolerances)
        self._events.append(TrajectoryEvent(tid, "started", t_now, {"duration": float(traj.times[-1]),
                                                                     "points": len(traj)}))

    def _finish(self, kind: str, reason: str = "", tolerance: str = "") -> None:
        pl = self._plan
        rms = math.sqrt(pl.sq_err / pl.n_err) if pl.n_err else 0.0
        err_now = np.abs(self._q[pl.idx] - pl.q[-1])
        self._events.append(TrajectoryEvent(pl.id, kind, self.time, {
            "rms_error": rms, "max_error": pl.max_err,
            "goal_error": float(err_now.max()),
            "joint_names": pl.traj.joint_names,
        } | ({"reason": reason} if reason else {}) | ({"tolerance": tolerance} if tolerance else {})))
        self._plan = None

    def _abort(self, reason: str, tolerance: str = "") -> None:
        """End the running trajectory as aborted (``tolerance``: "path" or "goal", the one exceeded);
        its joints hold where they are (no jump)."""
        idx = self._plan.idx
        self._finish("aborted", reason, tolerance)
        self._q_des[idx] = self._q[idx]
        self._v_des[idx] = 0.0

    def _check_tolerances(self, pl: _Plan) -> None:
        """After a step: abort ``pl`` past a tolerance, end it as done at its goal."""
        tol, t = pl.tol, self.time
        if tol is not None and pl.lim is None:
            pl.lim = tol.for_joints(pl.traj.joint_names)
        i = pl.idx
        if tol is not None and t < pl.t_end - 1e-12:
            why = pl.lim.path_violation(self._q[i], self._q_des[i], self._v[i], self._v_des[i], t - pl.t[0])
            if why:
                self._abort(why, "path")
            return
        if t < pl.t_end - 1e-12:
            return
        self._v_des[i] = 0.0
        if tol is None:
            self._finish("done")
            return
        why = pl.lim.goal_violation(self._q[i], pl.q[-1], self._v[i])
        if not why:
            self._finish("done")
        elif t >= pl.t_end + tol.goal_time - 1e-12:
            self._abort(why, "goal")

    @property
    def path_checker(self) -> PathChecker:
        """The self-collision checker of :meth:`check_motion` (loaded on first use, ~1 s)."""
        if self._path_checker is None:
            self._path_checker = PathChecker(self.limits)
        return self._path_checker

    def load_path_checker(self) -> PathChecker:
        """Load :attr:`path_checker` now (about 1 s) rather than with the first trajectory."""
        return self.path_checker

    def check_motion(self, traj: Trajectory, check_collisions: bool = True, from_setpoint: bool = True) -> dict:
        """What a controller's safety layer checks against the robot's state before it runs a
        (validated) trajectory from now; raises :class:`TrajectoryError` naming the problem.

        * The move to the first point: no joint may be farther from where it is than its
          velocity limit covers in the first point's ``time_from_start``, plus
          :data:`JUMP_TOLERANCE`. "Where it is" is the current setpoint (what the motors
          track; while a trajectory runs, where it is now), the measured position, or any
          setpoint of the last :data:`START_STATE_AGE` s (a plan from a joint state that old
          passes; run it with ``from_setpoint`` so that the robot does not go back there).
        * ``check_collisions``: the path (as :meth:`execute` with ``from_setpoint`` would run
          it, joints it leaves out held) must stay clear of self-collision
          (:class:`~baxter_sim.safety.PathChecker`, points :data:`~baxter_sim.safety.PATH_RESOLUTION` rad apart).

        Returns ``{"path_points": points checked, "check_ms": time taken}``.
        """
        t_start = time.perf_counter()
        idx = np.array([self.limits.index(n) for n in traj.joint_names])
        with self.lock:
            q_des, v_des = self._q_des.copy(), self._v_des.copy()
            refs = np.vstack([*self._recent, self._q, q_des])[:, idx]  # current setpoint last
        t0 = float(traj.times[0])
        vlim = self._max_vel[idx]
        allowed = vlim * t0 + JUMP_TOLERANCE
        dist = np.abs(traj.positions[0] - refs)
        if not np.any(np.all(dist <= allowed, axis=1)):
            j = int(np.argmax(dist[-1] - allowed))
            name = traj.joint_names[j]
            unit = "m" if "finger" in name else "rad"
            raise TrajectoryError(
                f"the first point is a jump: {name} at {traj.positions[0][j]:.4g} is {dist[-1][j]:.4g} {unit} from "
                f"where it is ({refs[-1][j]:.4g}), more than its velocity limit {vlim[j]:.4g} {unit}/s covers in "
                f"{t0:.4g} s plus {JUMP_TOLERANCE:g} {unit} (limit {allowed[j]:.4g} {unit})")
        checked = 0
        if check_collisions:
            t_rel, q, v = self._knots(traj, idx, q_des, v_des, from_setpoint)
            Q = np.tile(q_des, (len(q), 1))
            Q[:, idx] = q
            V = None
            if v is not None:
                V = np.zeros_like(Q)
                V[:, idx] = v
            hit, checked = self.path_checker.first_collision(t_rel, Q, V)
            if hit is not None:
                t_hit, (a, b) = hit
                now = self.path_checker.in_collision(Q[0])
                raise TrajectoryError(
                    f"the path collides: {a} with {b} at t={t_hit:.3f} s"
                    + (f" (the robot is in self-collision now, {now[0][0]} with {now[0][1]}: turn the collision "
                       "check off to move it out)" if now else ""))
        return {"path_points": checked, "check_ms": (time.perf_counter() - t_start) * 1e3}

    def cancel(self, reason: str = "", only: int | None = None) -> None:
        """Stop the running trajectory (its event: preempted, with ``reason`` if given) and drop one
        waiting to start; the robot holds its current setpoint. ``only``: stop or drop only the trajectory
        of this id, if it is running or waiting (an action goal's, which a newer trajectory may have replaced)."""
        info = {"reason": reason} if reason else {}
        with self.lock:
            if self._plan is not None and only in (None, self._plan.id):
                self._finish("preempted", reason)
                self._v_des[:] = 0.0
            if self._pending is not None and only in (None, self._pending[2]):
                if only is not None:  # a drop the caller asked for by id: its end is an event
                    self._events.append(TrajectoryEvent(only, "preempted", self.time, {"before_start": True} | info))
                self._pending = None
            if only is None:
                self._v_des[:] = 0.0

    @property
    def active(self) -> bool:
        """A trajectory is running or waiting for its start time."""
        return self._plan is not None or self._pending is not None

    def take_events(self) -> list[TrajectoryEvent]:
        with self.lock:
            ev, self._events = self._events, []
            return ev

    # -- stepping
    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``time_step`` seconds."""
        with self.lock:
            c = self._client
            for _ in range(n):
                t_next = (self._steps + 1) * self.time_step
                if self._pending is not None and t_next >= self._pending[0] - 1e-12:
                    _, traj, tid, tol, from_setpoint = self._pending
                    self._pending = None
                    self._start(traj, tid, self.time, tol, from_setpoint)
                pl = self._plan
                if pl is not None:
                    qd, vd = pl.sample(t_next)
                    self._q_des[pl.idx] = qd
                    self._v_des[pl.idx] = vd
                if self.gravity_compensation:
                    self._tau_ff = np.asarray(p.calculateInverseDynamics(
                        self.robot, self._q.tolist(), [0.0] * len(self._q), [0.0] * len(self._q), physicsClientId=c))
                p.setJointMotorControlArray(
                    self.robot, self._bullet_idx, p.POSITION_CONTROL, targetPositions=self._q_des.tolist(),
                    targetVelocities=self._v_des.tolist(), forces=self._effort.tolist(),
                    positionGains=self._kp, velocityGains=self._kd, physicsClientId=c)
                if self.gravity_compensation:
                    p.setJointMotorControlArray(self.robot, self._bullet_idx, p.TORQUE_CONTROL,
                                                forces=self._tau_ff.tolist(), physicsClientId=c)
                p.stepSimulation(physicsClientId=c)
                self._steps += 1
                self._read()
                if self._steps % self._record_every == 0:
                    self._recent.append(self._q_des.copy())
                if pl is not None:
                    e = self._q[pl.idx] - self._q_des[pl.idx]
                    pl.sq_err += float(e @ e)
                    pl.n_err += len(e)
                    pl.max_err = max(pl.max_err, float(np.abs(e).max()))
                    self._check_tolerances(pl)

    def run(self, seconds: float) -> None:
        """Advance the physics by ``seconds`` (rounded to whole steps), unpaced."""
        self.step(max(0, int(round(seconds / self.time_step))))

    def run_until_idle(self, timeout: float = 60.0) -> None:
        """Step (unpaced) until no trajectory is running, or ``timeout`` sim seconds pass."""
        end = self.time + timeout
        while self.active and self.time < end:
            self.step(10)

    def _read(self) -> None:
        s = p.getJointStates(self.robot, self._bullet_idx, physicsClientId=self._client)
        self._q = np.fromiter((x[0] for x in s), float, len(s))
        self._v = np.fromiter((x[1] for x in s), float, len(s))
        self._tau_motor = np.fromiter((x[3] for x in s), float, len(s))

    # -- readout
    def state(self) -> JointState:
        with self.lock:
            eff = self._tau_motor + (self._tau_ff if self.gravity_compensation else 0.0)
            return JointState(self.time, self.joint_names, self._q.copy(), self._v.copy(), np.asarray(eff, float).copy())

    def positions(self, names: Iterable[str] | None = None) -> np.ndarray:
        with self.lock:
            if names is None:
                return self._q.copy()
            return self._q[[self.limits.index(n) for n in names]]

    def setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """The commanded position and velocity of every joint (URDF order)."""
        with self.lock:
            return self._q_des.copy(), self._v_des.copy()

    def reset(self, pose: str | Mapping[str, float] | Sequence[float] = "neutral") -> None:
        """Teleport to ``pose`` and hold it (cancels any trajectory)."""
        q = resolve_pose(pose, self.limits)
        with self.lock:
            self.cancel()
            for k, j in enumerate(self._bullet_idx):
                p.resetJointState(self.robot, j, q[k], 0.0, physicsClientId=self._client)
            self._q_des = q.copy()
            self._v_des[:] = 0.0
            self._recent.clear()
            self._read()

    # -- self-contacts
    def _contact_candidates(self) -> list[tuple[int, int]]:
        """Link pairs whose contact counts as a self-contact.

        Excluded, as MoveIt's setup assistant does for its collision matrix: links joined by
        fixed joints (one rigid body); rigid bodies at most two movable joints apart in the
        kinematic tree (adjacent links, and e.g. wrist vs. upper forearm, whose convex
        collision hulls overlap in ordinary poses though the joint limits keep the real
        links apart); and pairs already touching in the all-zero and the neutral pose (the
        torso and the shoulders; the wrist and the upper forearm's cover, whose hulls
        overlap by 1.2 cm at rest).
        """
        c = self._client
        nj = p.getNumJoints(self.robot, physicsClientId=c)
        parent = {j: p.getJointInfo(self.robot, j, physicsClientId=c)[16] for j in range(nj)}
        fixed = {j: p.getJointInfo(self.robot, j, physicsClientId=c)[2] == p.JOINT_FIXED for j in range(nj)}

        def group(link: int) -> int:  # the root link of the rigid body containing ``link``
            while link >= 0 and fixed[link]:
                link = parent[link]
            return link

        def ancestors(g: int) -> list[int]:  # g, its parent body, grandparent body, ...
            out = [g]
            while g >= 0:
                g = group(parent[g])
                out.append(g)
            return out

        def joints_apart(ga: int, gb: int) -> int:  # movable joints between two bodies
            aa, ab = ancestors(ga), ancestors(gb)
            common = next(x for x in aa if x in ab)
            return aa.index(common) + ab.index(common)

        links = [j for j in range(-1, nj) if p.getCollisionShapeData(self.robot, j, physicsClientId=c)]
        saved = [p.getJointState(self.robot, j, physicsClientId=c)[0] for j in self._bullet_idx]
        touching_at_rest = set()
        for pose in ("zero", "neutral"):
            for j, q in zip(self._bullet_idx, resolve_pose(pose, self.limits)):
                p.resetJointState(self.robot, j, q, 0.0, physicsClientId=c)
            touching_at_rest |= {tuple(sorted((cp[3], cp[4]))) for cp in
                                 p.getClosestPoints(self.robot, self.robot, 0.0, physicsClientId=c)}
        for j, q in zip(self._bullet_idx, saved):
            p.resetJointState(self.robot, j, q, 0.0, physicsClientId=c)
        pairs = []
        for a, b in itertools.combinations(sorted(links), 2):
            if joints_apart(group(a), group(b)) <= 2:
                continue
            if (a, b) in touching_at_rest:
                continue
            pairs.append((a, b))
        return pairs

    def self_contacts(self, margin: float = 0.0) -> list[SelfContact]:
        """Pairs of non-adjacent robot links in contact (closer than ``margin`` m) now.

        pybullet collides the convex hull of each link's mesh, so this over-reports: the
        pedestal's hull (its feet span 0.84 m) reaches up to the hands when the arms hang
        down, and the torso's hull meets the upper elbows. Physics ignores self-contacts
        (as a real Baxter's controller would not stop); this is a report only.
        """
        out = []
        with self.lock:
            c = self._client
            for cp in p.getClosestPoints(self.robot, self.robot, margin, physicsClientId=c):
                a, b = sorted((cp[3], cp[4]))
                if (a, b) in self._contact_pairs:
                    out.append(SelfContact(self._link_names[a], self._link_names[b], float(cp[8])))
        best: dict[tuple[str, str], SelfContact] = {}
        for sc in out:
            k = (sc.link_a, sc.link_b)
            if k not in best or sc.distance < best[k].distance:
                best[k] = sc
        return sorted(best.values(), key=lambda s: (s.link_a, s.link_b))

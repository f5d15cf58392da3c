"""The trajectory executor of the simulated Baxter, like joint_trajectory_controller's: it turns
validated trajectories into a setpoint (position and velocity of every joint) at each physics step,
hands a running trajectory over to a new one without a jump, and applies the tracking tolerances.
No pybullet: :class:`baxter_sim.sim.BaxterSim` steps the physics and calls it.

* Between points: cubic Hermite interpolation where velocities are given, linear otherwise.
* The first segment starts from the current setpoint (position and velocity), so a new trajectory
  replaces a running one without a jump. A first point at ``time_from_start`` 0 is taken as is (as
  the controller does), or replaced by the current setpoint with ``from_setpoint``.
* A plan from a state (a first point at 0 replaced by the setpoint, ``from_setpoint``: the retarget
  node's, planned from a joint state while the robot moves) is handed over within the limits: where
  its first segment from the current setpoint would need more than the joints' velocity limits or
  :data:`HANDOVER_ACCELERATION` (a robot moving fast, a plan that starts at rest) -- and more than
  the trajectory's own first segment needs -- it is lengthened until it does not, and the rest
  comes that much later (:func:`handover_knots`). The robot then keeps tracking as it does a
  single trajectory; from rest a trajectory keeps its timing. A trajectory whose first point is
  ahead (``time_from_start`` > 0: be there then, a hold) keeps its timing, as in the controller.
* Joints not named in a trajectory hold their setpoint; the last point is held when it ends.
* :class:`~baxter_sim.safety.Tolerances`: a trajectory whose tracking leaves its path tolerance,
  or that does not reach its goal in time, is aborted, and the robot holds where it is.

Units: rad, rad/s (m, m/s for the fingers), seconds of sim time.
"""

from __future__ import annotations

import collections
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from .robot import JointLimits
from .safety import START_STATE_AGE, START_STATE_EVERY, JointTolerances, Tolerances
from .timescale import DEFAULT_ACCELERATION, hermite, hermite_rates, segment_peaks
from .trajectory import Trajectory
from .validate import has_velocities

#: rad/s^2: the most acceleration the first segment from the current setpoint may need (the
#: retargeter's default limit, which the robot tracks to about 1 mrad)
HANDOVER_ACCELERATION = DEFAULT_ACCELERATION
#: the first segment is lengthened by this factor at a time until it is within the limits
_HANDOVER_STEP = 1.05
_HANDOVER_MAX_STEPS = 200  #: at most about 17,000 times its length


def handover_knots(t: np.ndarray, q: np.ndarray, v: np.ndarray | None, vmax: np.ndarray, own: tuple,
                   amax: float = HANDOVER_ACCELERATION) -> np.ndarray:
    """Knot times ``t`` (K,) with the first segment (from the current setpoint, knot 0, to knot 1)
    lengthened until its Hermite curve needs no more velocity than ``vmax`` (J,) and no more acceleration
    than ``amax`` rad/s^2 -- or than the trajectory's own first segment needs, from ``own`` = (position,
    velocity) (J,) of its own start (its first point, or the setpoint at rest): a hand-over never slows down
    what the trajectory itself asks for -- and every later knot shifted by as much. Segments with no
    velocities (linear) and first segments already within those bounds are left alone (returned unchanged)."""
    if v is None or len(t) < 2:
        return t
    h0 = float(t[1] - t[0])
    if h0 <= 0:
        return t
    qs, vs = q[:2], v[:2]
    own_v, own_a = segment_peaks(np.vstack([own[0], q[1]]), np.vstack([own[1], v[1]]), np.array([h0]))
    tol = 1 + 1e-6
    vlim = np.maximum.reduce([vmax, np.abs(vs).max(axis=0), own_v[0]]) * tol + 1e-9
    alim = np.maximum(amax, own_a[0]) * tol + 1e-9
    h = h0
    for _ in range(_HANDOVER_MAX_STEPS):
        peak_v, peak_a = segment_peaks(qs, vs, np.array([h]))
        if np.all(peak_v[0] <= vlim) and np.all(peak_a[0] <= alim):
            break
        h *= _HANDOVER_STEP
    if h == h0:
        return t
    out = t.astype(float).copy()
    out[1:] += h - h0
    return out


@dataclass
class Plan:
    """A validated trajectory anchored in sim time, with the start setpoint as its knot 0."""

    id: int
    traj: Trajectory
    idx: np.ndarray  #: indices into the simulator's joints
    t: np.ndarray  #: (K,) absolute sim times of the knots, s
    q: np.ndarray  #: (K, J)
    v: np.ndarray | None  #: (K, J) or None: linear
    tol: Tolerances | None = None  #: None: not checked
    lim: JointTolerances | None = None  #: tol for this trajectory's joints (made on the first check)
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


@dataclass
class TrajectoryEvent:
    """A change in a trajectory's execution: ``kind`` is started, done, preempted or aborted
    (a tolerance exceeded: ``info["reason"]`` says which, joint and error)."""

    id: int
    kind: str
    time: float  #: sim time, s
    info: dict = field(default_factory=dict)  #: for done/preempted: rms_error, max_error (rad), ...


class TrajectoryExecutor:
    """The setpoint of every joint (:attr:`q_des`, :attr:`v_des`), from the trajectories given to
    :meth:`execute`. Not thread-safe by itself: the simulator calls it under its lock."""

    def __init__(self, limits: JointLimits, q0: np.ndarray, max_velocity: np.ndarray, time_step: float):
        self.limits = limits
        self.max_velocity = max_velocity  #: (J,) rad/s, what trajectories are validated against
        self.q_des = np.asarray(q0, float).copy()
        self.v_des = np.zeros(len(self.q_des))
        self.plan: Plan | None = None
        #: (start time, trajectory, id, tolerances, from_setpoint) of a trajectory waiting to start
        self.pending: tuple[float, Trajectory, int, Tolerances | None, bool] | None = None
        self._ids = itertools.count(1)
        self.events: list[TrajectoryEvent] = []
        self._record_every = max(1, int(round(START_STATE_EVERY / time_step)))
        #: setpoints of the last START_STATE_AGE s, every START_STATE_EVERY s (the first-point check)
        self.recent = collections.deque(maxlen=int(round(START_STATE_AGE / START_STATE_EVERY)))

    def index(self, names) -> np.ndarray:
        return np.array([self.limits.index(n) for n in names])

    @property
    def active(self) -> bool:
        """A trajectory is running or waiting for its start time."""
        return self.plan is not None or self.pending is not None

    def execute(self, traj: Trajectory, now: float, start_time: float | None, tolerances: Tolerances | None,
                from_setpoint: bool, q: np.ndarray) -> int:
        """Run the validated ``traj`` from ``start_time`` (None: now); its id. ``q``: the measured positions."""
        tid = next(self._ids)
        if self.pending is not None:
            self.events.append(TrajectoryEvent(self.pending[2], "preempted", now, {"before_start": True}))
            self.pending = None
        if start_time is None or start_time <= now + 1e-12:
            self._start(traj, tid, now, tolerances, from_setpoint, q)
        else:
            self.pending = (float(start_time), traj, tid, tolerances, from_setpoint)
        return tid

    def knots(self, traj: Trajectory, idx: np.ndarray, q_des: np.ndarray, v_des: np.ndarray,
              from_setpoint: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(times from now (K,), positions (K, J), velocities (K, J) or None) of the curve the
        trajectory makes from the setpoint ``q_des``, ``v_des`` (all joints), hand-over included."""
        t_rel = traj.times
        q, v = traj.positions, (traj.velocities if has_velocities(traj) else None)
        if t_rel[0] > 0:  # a first segment from the current setpoint, on the trajectory's own timing (JTC's:
            t_rel = np.concatenate([[0.0], t_rel])  # "be there at t"; a hold stops the robot in its own time)
            q = np.vstack([q_des[idx], q])
            if v is not None:
                v = np.vstack([v_des[idx], v])
            return t_rel, q, v
        if from_setpoint:  # a plan from a (recent) state: its own start is its first point; hand over within limits
            own = (q[0], v[0] if v is not None else None)
            q = np.vstack([q_des[idx], q[1:]])
            if v is not None:
                v = np.vstack([v_des[idx], v[1:]])
        else:
            return t_rel, q, v  # the first point taken as is: no segment from the setpoint
        return handover_knots(t_rel, q, v, self.max_velocity[idx], own), q, v

    def _start(self, traj: Trajectory, tid: int, now: float, tolerances: Tolerances | None, from_setpoint: bool,
               q_meas: np.ndarray) -> None:
        idx = self.index(traj.joint_names)
        if self.plan is not None:
            self._finish("preempted", now, q_meas)
            # joints of the old trajectory that the new one leaves out hold their setpoint
            others = np.setdiff1d(np.arange(len(self.v_des)), idx)
            self.v_des[others] = 0.0
        t_rel, q, v = self.knots(traj, idx, self.q_des, self.v_des, from_setpoint)
        self.plan = Plan(tid, traj, idx, now + t_rel, q, v, tolerances)
        self.events.append(TrajectoryEvent(tid, "started", now, {"duration": float(t_rel[-1]), "points": len(traj)}))

    def _finish(self, kind: str, now: float, q_meas: np.ndarray, reason: str = "", tolerance: str = "") -> None:
        pl = self.plan
        rms = math.sqrt(pl.sq_err / pl.n_err) if pl.n_err else 0.0
        err_now = np.abs(q_meas[pl.idx] - pl.q[-1])
        self.events.append(TrajectoryEvent(pl.id, kind, now, {
            "rms_error": rms, "max_error": pl.max_err,
            "goal_error": float(err_now.max()),
            "joint_names": pl.traj.joint_names,
        } | ({"reason": reason} if reason else {}) | ({"tolerance": tolerance} if tolerance else {})))
        self.plan = None

    def _abort(self, reason: str, now: float, q_meas: np.ndarray, tolerance: str = "") -> None:
        """End the running trajectory as aborted (``tolerance``: "path" or "goal", the one exceeded);
        its joints hold where they are (no jump)."""
        idx = self.plan.idx
        self._finish("aborted", now, q_meas, reason, tolerance)
        self.q_des[idx] = q_meas[idx]
        self.v_des[idx] = 0.0

    def cancel(self, now: float, q_meas: np.ndarray, reason: str = "", only: int | None = None) -> None:
        """Stop the running trajectory (its event: preempted, with ``reason`` if given) and drop one
        waiting to start; the robot holds its current setpoint. ``only``: stop or drop only the trajectory
        of this id, if it is running or waiting (an action goal's, which a newer trajectory may have replaced)."""
        info = {"reason": reason} if reason else {}
        if self.plan is not None and only in (None, self.plan.id):
            self._finish("preempted", now, q_meas, reason)
            self.v_des[:] = 0.0
        if self.pending is not None and only in (None, self.pending[2]):
            if only is not None:  # a drop the caller asked for by id: its end is an event
                self.events.append(TrajectoryEvent(only, "preempted", now, {"before_start": True} | info))
            self.pending = None
        if only is None:
            self.v_des[:] = 0.0

    def hold(self, q: np.ndarray) -> None:
        """Hold ``q`` (the robot was put there): no trajectory, no memory of earlier setpoints."""
        self.q_des = np.asarray(q, float).copy()
        self.v_des[:] = 0.0
        self.recent.clear()

    def take_events(self) -> list[TrajectoryEvent]:
        ev, self.events = self.events, []
        return ev

    # -- one physics step
    def setpoint(self, t_next: float, now: float, q_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The setpoint for the step that ends at ``t_next`` (a pending trajectory due by then starts now)."""
        if self.pending is not None and t_next >= self.pending[0] - 1e-12:
            _, traj, tid, tol, from_setpoint = self.pending
            self.pending = None
            self._start(traj, tid, now, tol, from_setpoint, q_meas)
        pl = self.plan
        if pl is not None:
            qd, vd = pl.sample(t_next)
            self.q_des[pl.idx] = qd
            self.v_des[pl.idx] = vd
        return self.q_des, self.v_des

    def after_step(self, steps: int, t: float, q_meas: np.ndarray, v_meas: np.ndarray) -> None:
        """Account the step that ended at sim time ``t`` (step count ``steps``), measured ``q_meas``, ``v_meas``."""
        if steps % self._record_every == 0:
            self.recent.append(self.q_des.copy())
        pl = self.plan
        if pl is None:
            return
        e = q_meas[pl.idx] - self.q_des[pl.idx]
        pl.sq_err += float(e @ e)
        pl.n_err += len(e)
        pl.max_err = max(pl.max_err, float(np.abs(e).max()))
        self._check_tolerances(pl, t, q_meas, v_meas)

    def _check_tolerances(self, pl: Plan, t: float, q_meas: np.ndarray, v_meas: np.ndarray) -> None:
        """Abort ``pl`` past a tolerance, end it as done at its goal."""
        tol = pl.tol
        if tol is not None and pl.lim is None:
            pl.lim = tol.for_joints(pl.traj.joint_names)
        i = pl.idx
        if tol is not None and t < pl.t_end - 1e-12:
            why = pl.lim.path_violation(q_meas[i], self.q_des[i], v_meas[i], self.v_des[i], t - pl.t[0])
            if why:
                self._abort(why, t, q_meas, "path")
            return
        if t < pl.t_end - 1e-12:
            return
        self.v_des[i] = 0.0
        if tol is None:
            self._finish("done", t, q_meas)
            return
        why = pl.lim.goal_violation(q_meas[i], pl.q[-1], v_meas[i])
        if not why:
            self._finish("done", t, q_meas)
        elif t >= pl.t_end + tol.goal_time - 1e-12:
            self._abort(why, t, q_meas, "goal")

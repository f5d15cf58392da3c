"""baxter_sim.safety.Tolerances per joint (what a FollowJointTrajectory goal's tolerances become): no ROS, no pybullet."""

from __future__ import annotations

import math

import numpy as np

from baxter_sim.safety import JointTolerance, Tolerances

NAMES = ("right_s0", "right_e1")


def test_a_joints_own_tolerance_replaces_the_default_and_the_worst_offender_is_named():
    lim = Tolerances(path=0.2, goal=0.02, path_joints=(("right_e1", JointTolerance(position=0.01)),)).for_joints(NAMES)
    q_des, v = np.zeros(2), np.zeros(2)
    assert lim.path_violation(np.array([0.15, 0.005]), q_des, v, v, 0.5) == ""
    why = lim.path_violation(np.array([0.15, 0.05]), q_des, v, v, 0.5)
    # right_s0 is farther from its setpoint, but within its tolerance: right_e1 is the one out of it
    assert why.startswith("path tolerance exceeded: right_e1 is 0.05") and "(tolerance 0.01)" in why, why


def test_velocity_tolerances_and_none_at_all():
    tol = Tolerances(goal_joints=(("right_s0", JointTolerance(position=math.inf, velocity=0.1)),))
    lim = tol.for_joints(NAMES)
    q = np.array([5.0, 0.0])  # right_s0 far from its goal: no position tolerance there
    assert lim.goal_violation(q, np.zeros(2), np.array([0.05, 0.0])) == ""
    why = lim.goal_violation(q, np.zeros(2), np.array([0.5, 0.0]))
    assert "right_s0's velocity is 0.5" in why, why
    assert lim.goal_violation(np.array([0.0, 0.03]), np.zeros(2), np.zeros(2)).startswith(
        "goal tolerance exceeded: right_e1"), "the default goal tolerance applies to the other joint"

"""The suite's ROS 2 action types, loaded when they are there.

rclpy needs generated type support for an action, and the registry's wheels have no control_msgs:
``t2a-build-interfaces`` (:mod:`t2a_ros.build_interfaces`) generates ``control_msgs`` (its
FollowJointTrajectory part) and ``t2a_interfaces`` into the venv. Where that could not run (no cmake
or compiler), :func:`action_type` gives None and the reason, and the nodes run on their topics alone.
"""

from __future__ import annotations

import importlib

from t2a_ros.interface import ACTION_TYPES


def action_type(action: str) -> tuple[type | None, str]:
    """(the generated action class of ``action``, "") or (None, why it cannot be loaded)."""
    pkg, _, name = ACTION_TYPES[action].split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.action"), name), ""
    except (ImportError, AttributeError) as exc:
        return None, (f"{ACTION_TYPES[action]} is not built in this environment ({type(exc).__name__}: {exc}); "
                      "run t2a-build-interfaces (it needs cmake and a C++ compiler) for the action, "
                      "the topics work without it")


def unavailable(actions=tuple(ACTION_TYPES)) -> dict[str, str]:
    """action -> why it cannot be served, for those of ``actions`` whose type is not built."""
    out = {}
    for a in actions:
        cls, why = action_type(a)
        if cls is None:
            out[a] = why
    return out

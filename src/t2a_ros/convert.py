"""Message conversion shared by the nodes: pose sequences and joint trajectories.

* ``/t2a/pose_sequence`` (std_msgs/Float32MultiArray): ``layout.dim[0]`` label ``frame``,
  size T, stride T*24; ``layout.dim[1]`` label ``pose``, size 24, stride 24; ``data``
  row-major (the topic and its QoS: :mod:`t2a_ros.interface`); optionally a third dim, label ``request:<id>``, size 1,
  stride 1, naming the request (the same data read as (T, 24, 1)); :func:`pose_sequence_request`
  reads it. :func:`msg_to_pose_sequence` raises ValueError naming what is wrong (layout, size,
  non-finite values, empty).
* ``/baxter/joint_trajectory`` (trajectory_msgs/JointTrajectory) <->
  :class:`baxter_sim.trajectory.Trajectory`; every point has positions, velocities and
  ``time_from_start``; a zero ``header.stamp`` means "start now"; ``header.frame_id``
  ``request:<id>`` names the request (:func:`trajectory_request`), empty for none.
  :func:`trajectory_header` reads the request and the number of points from the serialized message
  (CDR) without converting it, so the bridge refuses an oversized trajectory before any conversion.
"""

from __future__ import annotations

import struct

import numpy as np
from std_msgs.msg import Float32MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from baxter_sim.trajectory import Trajectory
from t2a_model.pose import MAX_FRAMES, POSE_DIM
from t2a_ros.interface import REQUEST_PREFIX, request_of_tag, request_tag
from t2a_ros.rostime import duration_msg, seconds


def pose_sequence_to_msg(poses, request: str = "") -> Float32MultiArray:
    """(T, 24) pose vectors as the suite's Float32MultiArray (with a ``request:<id>`` dim if given)."""
    a = np.asarray(poses, dtype=np.float32)
    if a.ndim != 2 or a.shape[1] != POSE_DIM:
        raise ValueError(f"pose sequence must have shape (T, {POSE_DIM}), got {a.shape}")
    t = a.shape[0]
    msg = Float32MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label="frame", size=t, stride=t * POSE_DIM),
        MultiArrayDimension(label="pose", size=POSE_DIM, stride=POSE_DIM),
    ]
    if request:
        msg.layout.dim.append(MultiArrayDimension(label=request_tag(request), size=1, stride=1))
    msg.layout.data_offset = 0
    msg.data = a.reshape(-1).tolist()
    return msg


def msg_to_pose_sequence(msg: Float32MultiArray) -> np.ndarray:
    """The (T, 24) float64 array a pose-sequence message carries, or ValueError."""
    dims = list(msg.layout.dim)
    if len(dims) == 3 and dims[2].label.startswith(REQUEST_PREFIX):
        r = dims.pop()
        if r.size != 1 or r.stride != 1:
            raise ValueError(f"the request dimension must have size and stride 1, got size {r.size}, stride {r.stride}")
    if len(dims) != 2:
        raise ValueError(f"layout must have 2 dimensions (frame, pose) and optionally a third, "
                         f"label {REQUEST_PREFIX}<id>; got {len(msg.layout.dim)}")
    (f, p) = dims
    if f.label != "frame" or p.label != "pose":
        raise ValueError(f"layout labels must be ('frame', 'pose'), got ({f.label!r}, {p.label!r})")
    if p.size != POSE_DIM or p.stride != POSE_DIM:
        raise ValueError(f"pose dimension must have size and stride {POSE_DIM}, got size {p.size}, stride {p.stride}")
    if f.size == 0:
        raise ValueError("pose sequence is empty (0 frames)")
    if f.size > MAX_FRAMES:  # before reading the data
        raise ValueError(f"pose sequence has {f.size} frames; the limit is {MAX_FRAMES}")
    if f.stride != f.size * POSE_DIM:
        raise ValueError(f"frame stride must be T*{POSE_DIM} = {f.size * POSE_DIM}, got {f.stride}")
    if msg.layout.data_offset != 0:
        raise ValueError(f"data_offset must be 0, got {msg.layout.data_offset}")
    data = np.asarray(msg.data, dtype=np.float64)
    if data.size != f.size * POSE_DIM:
        raise ValueError(f"layout says {f.size} frames x {POSE_DIM} = {f.size * POSE_DIM} values, data has {data.size}")
    bad = ~np.isfinite(data)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(f"pose sequence has {int(bad.sum())} non-finite values (first at frame {first // POSE_DIM}, value {first % POSE_DIM})")
    return data.reshape(f.size, POSE_DIM)


def pose_sequence_request(msg: Float32MultiArray) -> str:
    """The request id a pose-sequence message carries (third dim ``request:<id>``), or ""."""
    dims = msg.layout.dim
    return request_of_tag(dims[2].label) if len(dims) == 3 else ""


def trajectory_request(msg: JointTrajectory) -> str:
    """The request id a trajectory carries (``header.frame_id`` ``request:<id>``), or ""."""
    return request_of_tag(msg.header.frame_id)


#: bytes: the largest serialized trajectory converted at all (10,000 points of every Baxter joint with positions,
#: velocities and accelerations take about 4.8 MB)
MAX_TRAJECTORY_BYTES = 8_000_000


def trajectory_header(data: bytes) -> tuple[str, int, int]:
    """(request id, number of joint names, number of points) of a serialized JointTrajectory (CDR, as on the
    wire), read from its first bytes without converting the message; ValueError when they are malformed."""
    if len(data) < 4 or data[1] not in (0, 1):
        raise ValueError("not a CDR-serialized message (bad encapsulation header)")
    order = "<" if data[1] == 1 else ">"
    body, off = memoryview(data)[4:], 8  # header.stamp: sec, nanosec

    def uint32() -> int:
        nonlocal off
        off = (off + 3) & ~3
        if off + 4 > len(body):
            raise ValueError("serialized trajectory is truncated")
        (value,) = struct.unpack_from(order + "I", body, off)
        off += 4
        return value

    def string() -> str:
        nonlocal off
        n = uint32()
        if off + n > len(body):
            raise ValueError("serialized trajectory is truncated")
        text = bytes(body[off:off + max(0, n - 1)]).decode("utf-8", errors="replace")
        off += n
        return text

    frame_id = string()
    names = uint32()
    if names > len(body) // 4:
        raise ValueError(f"serialized trajectory says {names} joint names in {len(data)} bytes")
    for _ in range(names):
        string()
    return request_of_tag(frame_id), names, uint32()


def trajectory_arrays(msg: JointTrajectory) -> tuple[list[str], list, list, list]:
    """JointTrajectory -> (joint names, positions per point, velocities per point, times s), unchecked
    (``baxter_sim.validate.validate_trajectory`` checks them)."""
    pts = msg.points
    return (list(msg.joint_names), [list(pt.positions) for pt in pts], [list(pt.velocities) for pt in pts],
            [seconds(pt.time_from_start) for pt in pts])


def trajectory_to_msg(traj: Trajectory, request: str = "") -> JointTrajectory:
    """A Trajectory as JointTrajectory (zero header stamp: start now; frame_id ``request:<id>`` if given)."""
    msg = JointTrajectory()
    msg.header.frame_id = request_tag(request)
    msg.joint_names = list(traj.joint_names)
    pts = []
    for q, v, t in zip(np.asarray(traj.positions, float), np.asarray(traj.velocities, float), np.asarray(traj.times, float)):
        pt = JointTrajectoryPoint()
        pt.positions = q.tolist()
        pt.velocities = v.tolist()
        pt.time_from_start = duration_msg(float(t))
        pts.append(pt)
    msg.points = pts
    return msg

"""One retargeter in a process of its own, so that two source trees (a reference commit and the working
tree) run side by side in one bench: ``bench/measure_retarget_dataset.py`` and ``bench/bench_retarget.py``
start it as

    PYTHONPATH=TREE/src python bench/retarget_worker.py

It uses only what every tree since issue 11 has (``Retargeter().retarget_with_info(poses, start)``). It
writes its limits first, then answers each pickled request ``(poses, start)`` on standard input with a
pickled dict on standard output (the trajectory, what the result says, and the time of the call in ms).
What libraries print goes to standard error.
"""

from __future__ import annotations

import os
import pickle
import sys
import time


def main() -> int:
    proto = os.fdopen(os.dup(1), "wb")  # the answers; file descriptor 1 itself goes to standard error
    os.dup2(2, 1)
    from baxter_sim.retarget import Retargeter

    rt = Retargeter()
    pickle.dump({"joint_names": rt.joint_names, "max_velocity": rt.max_velocity,
                 "max_acceleration": rt.max_acceleration, "lower": rt.lower, "upper": rt.upper,
                 "frame_dt": rt.config.frame_dt}, proto)
    proto.flush()
    inp = sys.stdin.buffer
    while True:
        try:
            poses, start = pickle.load(inp)
        except EOFError:
            return 0
        t0 = time.perf_counter()
        r = rt.retarget_with_info(poses, start=start)
        ms = (time.perf_counter() - t0) * 1e3
        tr = r.trajectory
        pickle.dump({"ms": ms, "positions": tr.positions, "velocities": tr.velocities, "times": tr.times,
                     "slowdown": r.slowdown, "rest_knots": list(r.rest_knots),
                     "repaired_frames": list(r.repaired_frames), "frame_offset": r.frame_offset,
                     "blend_route": getattr(r.blend_route, "value", str(r.blend_route))}, proto)
        proto.flush()


if __name__ == "__main__":
    sys.exit(main())

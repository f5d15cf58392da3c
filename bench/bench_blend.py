"""The start blend into dataset clips: from the bridge's "neutral" start pose and from the previous clip's end.

    python bench/bench_blend.py [--data DIR] [--every N] [--json out.json]

For every N-th clip (load order) the retargeter's first frame is planned to from the "neutral" pose
(baxter_sim.poses, the bridge's default start) and from the last frame of the clip before it in the
subset. Prints, per start: the routes taken, the blend's duration (s) p50 / p90 / sum, the planning
time (ms) p50 / p95 / max, the collision checks p50 / max, and the w1 travel (rad). Runs on any
checkout that has ``Retargeter.blend.plan`` or the older ``Retargeter._blend``, so that a reference
commit can be measured with the same script (``PYTHONPATH=<ref>/src``), alternating runs for times.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter

import numpy as np

from baxter_sim.poses import NAMED_POSES
from baxter_sim.retarget import Retargeter
from t2a_model.data import load_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("T2A_DATA"))
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--json")
    a = ap.parse_args()
    clips = load_dataset(a.data).clips[:: a.every]
    rt = Retargeter()
    plan = rt.blend.plan if hasattr(rt, "blend") else rt._blend
    counter = (lambda: rt.paths.points_checked) if hasattr(rt, "paths") else (lambda: rt.points_checked)
    w1 = [rt.joint_names.index("right_w1"), rt.joint_names.index("left_w1")]
    neutral = np.clip(np.array(NAMED_POSES["neutral"]["right"] + NAMED_POSES["neutral"]["left"]), rt.lower, rt.upper)
    frames = [rt.solve_frames(c.action)[0] for c in clips]
    plan(neutral, frames[0][0])  # warm-up
    out = {}
    for name in ("neutral", "previous clip"):
        routes, dur, ms, checks, w1_travel = Counter(), [], [], [], []
        for k, q in enumerate(frames):
            if name == "previous clip" and k == 0:
                continue
            start = neutral if name == "neutral" else frames[k - 1][-1]
            c0, t0 = counter(), time.perf_counter()
            t, qb, _, route = plan(start, q[0])
            ms.append((time.perf_counter() - t0) * 1e3)
            checks.append(counter() - c0)
            routes[route.value] += 1
            dur.append(float(t[-1]))
            w1_travel.append(float(np.abs(np.diff(qb[:, w1], axis=0)).sum(axis=0).max()) if len(qb) > 1 else 0.0)
        out[name] = {"blends": len(dur), "routes": dict(routes), "duration_s_p50": float(np.median(dur)),
                     "duration_s_p90": float(np.percentile(dur, 90)), "duration_s_sum": float(np.sum(dur)),
                     "plan_ms_p50": float(np.median(ms)), "plan_ms_p95": float(np.percentile(ms, 95)),
                     "plan_ms_max": float(np.max(ms)), "checks_p50": float(np.median(checks)),
                     "checks_max": int(np.max(checks)), "w1_travel_rad_p50": float(np.median(w1_travel))}
        f = out[name]
        print(f"from {name}: {f['blends']} blends, routes {f['routes']}")
        print(f"  duration p50 {f['duration_s_p50']:.3f} s, p90 {f['duration_s_p90']:.3f} s, sum {f['duration_s_sum']:.1f} s; "
              f"plan p50 {f['plan_ms_p50']:.2f} ms, p95 {f['plan_ms_p95']:.2f} ms, max {f['plan_ms_max']:.1f} ms; "
              f"checks p50 {f['checks_p50']:.0f}, max {f['checks_max']}; w1 travel p50 {f['w1_travel_rad_p50']:.3f} rad")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()

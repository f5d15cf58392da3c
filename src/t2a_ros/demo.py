"""The README's demo: one sentence in, an animated GIF of Baxter acting it out.

    python -m t2a_ros.demo ["a woman drinks a coffee"] [--out demo.gif] [--model gan] [--seed 3]
                           [--mcap run.mcap]

1. starts the suite headless (:class:`t2a_ros.bringup.Suite`: the three nodes in their own
   processes, localhost discovery, on a domain of its own unless ``--domain-id``);
2. publishes the sentence and follows it (:class:`t2a_ros.say.SentenceFollower`),
   recording ``/baxter/joint_states``, the generated ``/t2a/pose_sequence`` and the
   trajectory's point times; with ``--mcap PATH`` the suite also runs
   ``python -m t2a_ros.record PATH`` (:mod:`t2a_ros.record`), which records the run's
   topics as MCAP for Foxglove and ``ros2 bag``;
3. stops the suite (every process, SIGINT first);
4. replays the recorded joint states in a DIRECT pybullet Baxter and renders each frame
   with pybullet's TinyRenderer camera, lit, with shadows on a floor (:mod:`baxter_sim.render`),
   beside the generated human skeleton (:func:`t2a_model.pose.pose_to_joints`, an
   orthographic projection from the robot camera's direction, drawn with PIL), under
   captions (the sentence, the stage, the clock), and writes the GIF (960 px wide; the
   layout is in :class:`DemoFrames`).

Both pictures are seen from Baxter's front left (a three-quarter view, so forward and
backward motion shows): the person's left and Baxter's left arm are on the right of the
picture (the robot imitates, it does not mirror). The skeleton's frame shown is the one
the robot is executing at that moment (the retargeter's time scaling maps frame k to a
trajectory point; during the lead-in from the start pose frame 0 is shown).
"""

from __future__ import annotations

import argparse
import os
import random
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from t2a_ros.bringup import NodeSpec, Suite, print_sink, suite_env, suite_specs

DEFAULT_SENTENCE = "a woman drinks a coffee"
ROBOT_SIZE = (560, 520)  #: px, width x height of the robot panel (the skeleton panel is as high)
SKELETON_WIDTH = 400  #: px
CAPTION_HEIGHT = 70  #: px, above the panels: the sentence, the stage, the clock
TIMELINE_HEIGHT = 22  #: px, below the panels: how far through the recording this frame is
MAX_FRAMES = 120  #: longer recordings are played faster (the caption says so)
RECORDER = "t2a_record"  #: the --mcap recorder's name among the suite's processes
BACKGROUND = (244, 246, 249)
#: the robot camera (fitted to the whole robot over the recording, see DemoFrames): from
#: Baxter's front left, 35 deg round, 15 deg from above; the skeleton is drawn from there too
CAMERA = dict(yaw=125.0, pitch=-15.0, fov=40.0)


@dataclass
class Recording:
    """What the demo recorded of one sentence (times in s, ``time.monotonic()``)."""

    sentence: str
    joint_names: tuple[str, ...]
    state_times: np.ndarray  #: (N,)
    states: np.ndarray  #: (N, J) rad
    poses: np.ndarray  #: (T, 24) the generated action
    t_exec: float  #: when the trajectory started
    t_end: float  #: when it ended
    point_times: np.ndarray  #: time_from_start of every trajectory point, s
    frame_offset: int  #: index of pose frame 0 among the points
    summary: str = ""
    model: str = ""  #: the kind of model that generated it (the language node's status), e.g. "retrieval"


#: what the skeleton panel and the caption call each kind of model (Text2Action.kind)
MODEL_TITLES = {"retrieval": "retrieval-augmented GAN", "gan": "GAN", "baseline": "baseline", "nearest": "caption lookup"}


def model_title(kind: str) -> str:
    """What the GIF calls the model of ``kind`` (an unknown kind by its name; none said: "model")."""
    return MODEL_TITLES.get(kind, kind or "model")


def _model_kind(o) -> str:
    """The model kind in the language node's 'generated' status for the sentence (empty if none said)."""
    from t2a_ros.interface import LANGUAGE_NODE, MODEL_KEY

    return next((ev.values.get(MODEL_KEY, "") for ev in o.events
                 if ev.node == LANGUAGE_NODE and ev.stage == "generated"), "")


def record(sentence: str, *, model: str | None, seed: int | None, domain_id: int | None,
           verbose: bool, timeout: float, log_path: Path, mcap: Path | None = None) -> Recording:
    """Start the suite, send ``sentence``, record until it is done, stop the suite.

    ``mcap``: also run ``python -m t2a_ros.record mcap`` beside the nodes, from before the
    sentence until the suite stops (its lines are printed whether ``verbose`` or not)."""
    domain = domain_id if domain_id is not None else random.SystemRandom().randint(1, 101)
    env = suite_env(domain_id=domain)
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]  # this process's node too
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    log = open(log_path, "w")
    file_sink = print_sink(log)
    recorder_up = threading.Event()

    def sink(name: str, line: str) -> None:
        file_sink(name, line)
        if verbose or name == RECORDER:
            print(f"[{name}] {line}", flush=True)
        if name == RECORDER and line.startswith("record: recording"):
            recorder_up.set()

    specs = suite_specs(real_time=True, model=model, seed=seed)
    if mcap is not None:
        specs.append(NodeSpec(RECORDER, "t2a_ros.record", [str(mcap)]))
    suite = Suite(specs, env, sink=sink)
    print(f"demo: starting the suite headless on ROS_DOMAIN_ID={domain} (node logs: {log_path})", flush=True)
    suite.start()  # before rclpy: no DDS threads in this process when it forks
    import rclpy

    from t2a_ros.say import SentenceFollower

    rclpy.init()
    follower = None
    try:
        follower = SentenceFollower("t2a_demo", record=True)
        problem = follower.wait_ready(120.0)
        if problem or suite.exited():
            dead = ", ".join(f"{c.name} exited with {c.proc.returncode}" for c in suite.exited())
            raise RuntimeError(f"the suite did not come up: {dead or problem}")
        if mcap is not None:
            _wait_recorder(follower, suite, recorder_up)
        follower.wait_still(10.0)
        print(f"demo: suite up; sending {sentence!r}", flush=True)
        o = follower.send(sentence)
        follower.follow(o, timeout, progress=lambda text: print("  " + text, flush=True))
        if not o.ok:
            raise RuntimeError(f"the sentence did not play out: {o.reason}")
        follower.spin_until(lambda: False, 0.6)  # the robot at rest after the end
        t_exec, t_end = o.t_sent + o.stages["executing"], o.t_sent + o.stages["done"]
        poses = [p for t, p in follower.poses if t >= o.t_sent]
        trajs = [tt for t, tt in follower.trajectories if t >= o.t_sent]
        if not poses or not trajs:
            raise RuntimeError("the pose sequence or the trajectory was not received")
        frames = len(poses[0])
        point_times = trajs[-1]
        states = [(t, q) for t, q in follower.states if len(q) == len(follower.joint_names)]
        return Recording(sentence, follower.joint_names, np.array([t for t, _ in states]),
                         np.array([q for _, q in states]), poses[0], t_exec, t_end, point_times,
                         max(0, len(point_times) - frames), o.summary(), _model_kind(o))
    finally:
        if follower is not None:
            follower.close()
        rclpy.try_shutdown()
        codes = suite.stop()
        print("demo: suite stopped (" + ", ".join(f"{n} exit {c}" for n, c in codes.items()) + ")", flush=True)
        log.close()


def _wait_recorder(follower, suite: Suite, up: threading.Event, timeout: float = 30.0) -> None:
    """Until the recorder has said it records and this process sees its subscriptions."""
    from t2a_ros.record import suite_topics
    from t2a_ros.run import subscribes

    def subscribed() -> bool:
        return up.is_set() and all(subscribes(follower.node, RECORDER, t) for t in suite_topics())

    follower.spin_until(lambda: subscribed() or bool(suite.exited()), timeout)
    if suite.exited():
        dead = ", ".join(f"{c.name} exited with {c.proc.returncode}" for c in suite.exited())
        raise RuntimeError(f"the suite did not come up: {dead}")
    if not subscribed():
        raise RuntimeError(f"the MCAP recorder did not subscribe within {timeout:g} s")


class SkeletonPainter:
    """The generated human skeleton as (H, W, 3) pictures: an orthographic view from
    ``azimuth`` deg round (0: in front, positive: from the person's left) and ``elevation``
    deg above (:func:`t2a_model.render.project`; :func:`render_gif` passes the robot camera's),
    drawn with PIL over a floor grid that shows each joint's shadow (straight down), so
    forward/backward motion reads as it does on the robot's floor.

    Right arm red, left arm blue, head and shoulders grey; nearer bones are drawn last.
    """

    SUPERSAMPLE = 2
    FLOOR_DROP = 0.6  #: the floor, in the dataset's units (a bone is 0.6-0.9) below the lowest joint

    def __init__(self, joints: np.ndarray, width: int, height: int, azimuth: float = 0.0, elevation: float = 12.0):
        from PIL import ImageColor

        from t2a_model.pose import BONES
        from t2a_model.render import BONE_COLORS, project

        self.bones = BONES
        self.colors = [ImageColor.getrgb(c) for c in BONE_COLORS]
        self.size = (width, height)
        j = joints - joints[:, 1:2, :]  # neck at the origin: the robot ignores its position too
        floor = j[..., 2].min() - self.FLOOR_DROP
        shadow = j.copy()
        shadow[..., 2] = floor
        g = np.arange(-2.0, 2.01, 0.5)  # the floor grid around the neck, 0.5 units a square
        grid = np.array([[[x, g[0], floor], [x, g[-1], floor]] for x in g]
                        + [[[g[0], y, floor], [g[-1], y, floor]] for y in g])  # (lines, 2 ends, 3)
        xy, self.depth = project(j, azimuth, elevation)  # (T, 8, 2), larger depth is farther
        sxy, _ = project(shadow, azimuth, elevation)
        gxy, _ = project(grid, azimuth, elevation)
        both = np.concatenate([xy.reshape(-1, 2), sxy.reshape(-1, 2)])
        lo, hi = both.min(0), both.max(0)
        s = self.SUPERSAMPLE
        margin = 0.1 * min(width, height) * s
        scale = min((width * s - 2 * margin) / max(hi[0] - lo[0], 1e-6),
                    (height * s - 2 * margin) / max(hi[1] - lo[1], 1e-6))
        centre = (lo + hi) / 2

        def px(uv):
            return np.stack([width * s / 2 + (uv[..., 0] - centre[0]) * scale,
                             height * s / 2 - (uv[..., 1] - centre[1]) * scale], axis=-1)

        self.px, self.shadow_px, self.grid_px = px(xy), px(sxy), px(gxy)

    def frame(self, k: int) -> np.ndarray:
        from PIL import Image, ImageDraw

        s = self.SUPERSAMPLE
        w, h = self.size
        img = Image.new("RGB", (w * s, h * s), BACKGROUND)
        d = ImageDraw.Draw(img)
        for a, b in self.grid_px:
            d.line([tuple(a), tuple(b)], fill=(218, 222, 228), width=s)
        p, sp, z = self.px[k], self.shadow_px[k], self.depth[k]
        for a, c in self.bones:
            d.line([tuple(sp[a]), tuple(sp[c])], fill=(196, 200, 207), width=5 * s)
        lw, r = 6 * s, 4.5 * s
        for b in sorted(range(len(self.bones)), key=lambda b: -z[list(self.bones[b])].mean()):  # far first
            a, c = self.bones[b]
            d.line([tuple(p[a]), tuple(p[c])], fill=self.colors[b], width=lw)
        for i in np.argsort(-z):
            d.ellipse([p[i, 0] - r, p[i, 1] - r, p[i, 0] + r, p[i, 1] + r], fill=(40, 40, 40))
        hr = 13 * s  # the head
        d.ellipse([p[0, 0] - hr, p[0, 1] - hr, p[0, 0] + hr, p[0, 1] + hr], fill=(255, 255, 255), outline=(60, 60, 60),
                  width=2 * s)
        return np.asarray(img.resize((w, h), Image.LANCZOS))


def pose_frame_at(rec: Recording, tau: float) -> int:
    """The generated frame the robot executes ``tau`` s after the trajectory started."""
    frames = len(rec.poses)
    t = rec.point_times[rec.frame_offset:rec.frame_offset + frames]
    if len(t) < 2 or tau <= t[0]:
        return 0
    return int(np.clip(np.searchsorted(t, tau, side="right") - 1, 0, frames - 1))


def stage_at(rec: Recording, t: float) -> str:
    """What the suite is doing at ``t`` (``time.monotonic()``): generated, executing or done."""
    return "generated" if t < rec.t_exec else "executing" if t < rec.t_end else "done"


STAGE_COLORS = {"generated": (52, 101, 164), "executing": (214, 110, 20), "done": (46, 139, 87)}
STAGE_TEXT = {"generated": "the {model} generated 3.2 s of human motion; the robot is about to start",
              "executing": "Baxter executes the retargeted action, slowed to its joint speed limits",
              "done": "the trajectory has ended"}


class DemoFrames:
    """The demo GIF's frames of ``rec``, replayed in ``sim`` (a DIRECT BaxterSim of its own:
    a floor is added to it). Layout, ``frame(t)`` is (W, H) = (960, 612) px:

    * caption (70 px): the sentence; the stage (generated / executing / done) with a line
      on it; the clock (s since the trajectory started, of its duration; the playback speed);
    * the robot panel (560 x 520, left): pybullet's TinyRenderer, lit, with shadows on a
      floor, the camera fitted to the whole robot over the whole recording;
    * the skeleton panel (400 x 520, right): the generated pose the robot is executing now
      (:func:`pose_frame_at`), seen from the robot camera's direction, its frame number below;
    * a timeline (22 px) along the bottom, the trajectory's start and end marked.
    """

    def __init__(self, rec: Recording, sim, speed: float = 1.0):
        from PIL import ImageFont

        from baxter_sim.render import add_floor, fit_view, robot_points
        from t2a_model.pose import pose_to_joints

        self.rec, self.sim, self.speed = rec, sim, speed  # speed: the playback's, for the caption
        self.model_title = model_title(rec.model)
        self.t0, self.t1 = rec.t_exec - 0.6, rec.t_end + 0.6
        self.order = [rec.joint_names.index(nm) for nm in sim.joint_names]
        w, h = ROBOT_SIZE
        pts = []
        for i in np.linspace(0, len(rec.states) - 1, min(len(rec.states), 40)).astype(int):
            sim.reset(self._q(i))
            pts.append(robot_points(sim))
        sim.reset(self._q(0))
        self.view = fit_view(np.concatenate(pts), aspect=w / h, margin=0.04, **CAMERA)
        add_floor(sim)
        self.painter = SkeletonPainter(pose_to_joints(rec.poses), SKELETON_WIDTH, h, azimuth=self.view.azimuth,
                                       elevation=self.view.elevation)
        self.font = {n: ImageFont.load_default(size=n) for n in (13, 15, 22)}  # Pillow's scalable font
        self._robot: tuple[int, np.ndarray] | None = None  # (state index, picture): still frames render once
        self._skeleton: dict[int, np.ndarray] = {}

    @property
    def size(self) -> tuple[int, int]:
        return ROBOT_SIZE[0] + SKELETON_WIDTH, CAPTION_HEIGHT + ROBOT_SIZE[1] + TIMELINE_HEIGHT

    def _q(self, i: int) -> np.ndarray:
        return np.clip(self.rec.states[i, self.order], self.sim.limits.lower, self.sim.limits.upper)

    def robot(self, t: float) -> np.ndarray:
        """The robot panel at ``t`` (``time.monotonic()`` of the recording)."""
        from baxter_sim.render import Light, render

        rec = self.rec
        i = int(np.clip(np.searchsorted(rec.state_times, t), 0, len(rec.state_times) - 1))
        if self._robot is None or not np.array_equal(rec.states[i], rec.states[self._robot[0]]):
            self.sim.reset(self._q(i))
            self._robot = (i, render(self.sim, *ROBOT_SIZE, view=self.view, background=BACKGROUND, light=Light()))
        return self._robot[1]

    def skeleton(self, k: int) -> np.ndarray:
        if k not in self._skeleton:
            self._skeleton[k] = self.painter.frame(k)
        return self._skeleton[k]

    def frame(self, t: float):
        """The whole picture at ``t`` (``time.monotonic()`` of the recording), a PIL RGB image."""
        from PIL import Image, ImageDraw

        rec, f = self.rec, self.font
        (w, h), W = ROBOT_SIZE, self.size[0]
        tau, stage = t - rec.t_exec, stage_at(rec, t)
        k = pose_frame_at(rec, tau)
        img = Image.new("RGB", self.size, BACKGROUND)
        img.paste(Image.fromarray(self.robot(t)), (0, CAPTION_HEIGHT))
        img.paste(Image.fromarray(self.skeleton(k)), (w, CAPTION_HEIGHT))
        d = ImageDraw.Draw(img)
        d.rectangle([0, 0, W, CAPTION_HEIGHT - 1], fill=(255, 255, 255))
        d.line([0, CAPTION_HEIGHT - 1, W, CAPTION_HEIGHT - 1], fill=(200, 205, 212))
        d.line([w, CAPTION_HEIGHT, w, CAPTION_HEIGHT + h], fill=(200, 205, 212))
        sentence = rec.sentence if len(rec.sentence) <= 64 else rec.sentence[:61] + "..."
        d.text((14, 8), f"\u201c{sentence}\u201d", fill=(20, 20, 20), font=f[22])
        color = STAGE_COLORS[stage]
        bw = d.textlength(stage.upper(), font=f[13]) + 16
        d.rounded_rectangle([14, 40, 14 + bw, 60], radius=5, fill=color)
        d.text((22, 43), stage.upper(), fill=(255, 255, 255), font=f[13])
        d.text((24 + bw, 42), STAGE_TEXT[stage].format(model=self.model_title), fill=(70, 70, 70), font=f[15])
        clock = f"t = {min(max(0.0, tau), rec.t_end - rec.t_exec):4.1f} s  of {rec.t_end - rec.t_exec:.1f} s"
        d.text((W - 14 - d.textlength(clock, font=f[22]), 8), clock, fill=(20, 20, 20), font=f[22])
        note = "robot time" + (f", played x{self.speed:.1f}" if self.speed > 1 else "")
        d.text((W - 14 - d.textlength(note, font=f[13]), 44), note, fill=(110, 110, 110), font=f[13])
        y = CAPTION_HEIGHT + 8
        d.text((12, y), "Baxter (pybullet), three-quarter view", fill=(90, 90, 90), font=f[13])
        d.text((w + 12, y), f"generated human action ({self.model_title}), same view", fill=(90, 90, 90), font=f[13])
        frames = len(rec.poses)
        label = f"pose frame {k + 1} / {frames}  ({k / 10:.1f} s of {frames / 10:.1f} s)"
        d.text((w + 12, CAPTION_HEIGHT + h - 22), label, fill=(90, 90, 90), font=f[13])
        # the timeline: the recording from t0 to t1, the trajectory's start and end marked
        y0, x0, x1 = CAPTION_HEIGHT + h + 7, 14, W - 14

        def x(tt):
            return x0 + (x1 - x0) * float(np.clip((tt - self.t0) / (self.t1 - self.t0), 0, 1))

        d.rounded_rectangle([x0, y0, x1, y0 + 8], radius=4, fill=(222, 226, 232))
        d.rounded_rectangle([x0, y0, max(x0 + 8, x(t)), y0 + 8], radius=4, fill=color)
        for tt in (rec.t_exec, rec.t_end):
            d.line([x(tt), y0 - 3, x(tt), y0 + 11], fill=(60, 60, 60), width=2)
        return img


def render_gif(rec: Recording, out: Path, fps: float = 10.0) -> tuple[Path, int, float]:
    """Write the GIF (:class:`DemoFrames`, one adaptive palette for all frames); (path, frames, speed-up)."""
    from PIL import Image

    from baxter_sim.sim import BaxterSim

    with BaxterSim(gui=False, gravity=False) as sim:
        frames = DemoFrames(rec, sim)
        n = int(np.ceil((frames.t1 - frames.t0) * fps))
        frames.speed = speed = max(1.0, n / MAX_FRAMES)
        n = min(n, MAX_FRAMES)
        pictures = [frames.frame(t) for t in frames.t0 + np.arange(n) * speed / fps]
    sample = Image.new("RGB", (pictures[0].width, pictures[0].height * 3))
    for r, k in enumerate((0, n // 2, n - 1)):
        sample.paste(pictures[k], (0, r * pictures[0].height))
    palette = sample.quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    gif = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in pictures]
    out.parent.mkdir(parents=True, exist_ok=True)
    gif[0].save(out, save_all=True, append_images=gif[1:], duration=int(round(1000 / fps)), loop=0)
    return out, len(gif), speed


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m t2a_ros.demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("sentence", nargs="?", default=DEFAULT_SENTENCE, help=f"default: {DEFAULT_SENTENCE!r}")
    ap.add_argument("--out", type=Path, default=Path("demo.gif"), help="the GIF to write (default demo.gif)")
    ap.add_argument("--model", default=None, help="default (the retrieval-augmented GAN where $T2A_DATA holds the dataset, else the paper's GAN), retrieval, gan, baseline, nearest (retrieval and nearest need $T2A_DATA) or a model folder")
    ap.add_argument("--seed", type=int, default=None, help="the language node's seed (default: fresh noise)")
    ap.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a random one of its own)")
    ap.add_argument("--fps", type=float, default=10.0, help="GIF frames per second (default 10)")
    ap.add_argument("--timeout", type=float, default=90.0, help="seconds for the robot to finish (default 90)")
    ap.add_argument("--mcap", type=Path, default=None, metavar="PATH",
                    help="also record the run's topics as MCAP (python -m t2a_ros.record PATH)")
    ap.add_argument("-v", "--verbose", action="store_true", help="print the nodes' log lines too")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    log_path = Path(tempfile.gettempdir()) / f"t2a_demo_{os.getpid()}.log"
    t = time.monotonic()
    if args.mcap is not None:  # fail before starting anything; the recorder overwrites it
        from t2a_ros.record import cannot_write, open_output

        try:
            open_output(args.mcap, "ab").close()
        except OSError as exc:
            print(f"demo: --mcap: {cannot_write(args.mcap, exc)}", file=sys.stderr)
            return 2
    try:
        rec = record(args.sentence, model=args.model, seed=args.seed, domain_id=args.domain_id,
                     verbose=args.verbose, timeout=args.timeout, log_path=log_path, mcap=args.mcap)
    except (RuntimeError, ValueError) as exc:
        print(f"demo: {exc}", file=sys.stderr)
        if log_path.exists():
            print("demo: last node log lines:\n" + "".join(log_path.read_text().splitlines(True)[-25:]), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    print(rec.summary, flush=True)
    print("demo: rendering ...", flush=True)
    out, n, speed = render_gif(rec, args.out, args.fps)
    size = out.stat().st_size
    print(f"demo: wrote {out.resolve()} ({n} frames, {n / args.fps:.1f} s"
          f"{f' at x{speed:.1f} speed' if speed > 1 else ''}, {size / 1e6:.2f} MB) in {time.monotonic() - t:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

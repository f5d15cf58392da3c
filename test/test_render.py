"""The pictures: the skeleton renderer (camera geometry, the command line on a tiny exported
model) and the README demo's GIF frames (the lit robot, the skeleton beside it, the captions)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from t2a_model.render import project, render_png
from test_data import write_clip


def test_front_view_puts_the_persons_left_on_the_viewers_right():
    pts = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    uv, depth = project(pts, azim_deg=0, elev_deg=0)
    np.testing.assert_allclose(uv[0], [1.0, 0.0], atol=1e-12)  # +y (left) -> screen right
    np.testing.assert_allclose(uv[1], [0.0, 1.0], atol=1e-12)  # +z (up) -> screen up
    assert depth[2] < depth[3]  # the camera is in front (+x): a point ahead is nearer
    uv, _ = project(pts, azim_deg=90, elev_deg=0)  # from the person's left side
    np.testing.assert_allclose(uv[2], [-1.0, 0.0], atol=1e-12)


def test_render_png_rejects_bad_actions(tmp_path):
    with pytest.raises(ValueError, match="NaN"):
        render_png([("x", np.full((32, 24), np.nan))], tmp_path / "a.png")
    with pytest.raises(ValueError, match=r"\(T, 24\)"):
        render_png([("x", np.zeros((32, 23)))], tmp_path / "a.png")


@pytest.fixture(scope="module")
def tiny_models(tmp_path_factory):
    """A real (tiny, short) two-stage training run exported as model folders, as in test_model.py."""
    root = tmp_path_factory.mktemp("t2a_render")
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2 * np.pi, 32)
    n = 1
    for g, w in enumerate(["wave", "drink", "dance", "clap"]):
        for _ in range(5):
            pose = np.tile(rng.normal(size=(24, 1)) * 0.1, (1, 32))
            pose[6:9] += np.sin(t * (g + 1)) * 0.5
            write_clip(root / "data", n, [f"a man is going to {w} now", f"someone will {w}"], rng, pose=pose)
            n += 1
    cmd = [sys.executable, "-m", "t2a_model.train", "--data", str(root / "data"), "--run-dir", str(root / "run"),
           "--tiny", "--schedule", "cpu", "--epochs1", "2", "--epochs2", "1", "--checkpoint-every", "1",
           "--threads", "1", "--export", str(root / "models")]
    env = {**os.environ, "T2A_CACHE": str(root / "cache"), "T2A_MODELS": str(root / "models")}
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    return root, env


def _render(env, *args):
    return subprocess.run([sys.executable, "-m", "t2a_model.render", *args], capture_output=True, text=True, env=env)


def test_render_cli_writes_png_and_gif(tiny_models, tmp_path):
    _, env = tiny_models
    png, gif = tmp_path / "fig.png", tmp_path / "fig.gif"
    res = _render(env, "a girl is dancing to the hip hop beat", "--samples", "2", "--out", str(png), "--gif", str(gif))
    assert res.returncode == 0, res.stderr[-3000:]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert gif.read_bytes()[:6] in (b"GIF89a", b"GIF87a") and gif.stat().st_size > 10_000
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 32
    with Image.open(png) as im:
        assert im.size[0] > im.size[1]  # 7 frames wide, 2 rows high


def test_render_cli_fixed_z_across_sentences(tiny_models, tmp_path):
    _, env = tiny_models
    out = tmp_path / "fixed.png"
    res = _render(env, "--sentences", "someone will wave", "someone will clap", "a man is going to drink now",
                  "--seed", "4", "--model", "baseline", "--out", str(out))
    assert res.returncode == 0, res.stderr[-3000:]
    assert out.stat().st_size > 10_000


def test_render_cli_clear_errors(tiny_models, tmp_path):
    _, env = tiny_models
    res = _render(env, "   ", "--out", str(tmp_path / "x.png"))
    assert res.returncode == 2 and "empty" in res.stderr and "Traceback" not in res.stderr
    res = _render(env, "--out", str(tmp_path / "x.png"))
    assert res.returncode == 2 and "either one sentence" in res.stderr
    res = _render(env, "someone will wave", "--model", str(tmp_path / "nothing"), "--out", str(tmp_path / "x.png"))
    assert res.returncode == 2 and "does not exist" in res.stderr
    assert not (tmp_path / "x.png").exists()


# ------------------------------------------------------------------ the README demo's GIF frames
# Real pybullet, the real URDF, a real retargeted trajectory: only the ROS run is left out
# (the Recording is what t2a_ros.demo.record returns after it).


def _wave_action() -> np.ndarray:
    """(32, 24): the right arm swings forward and up, the left arm out to the side."""
    a = np.linspace(0.0, 1.5, 32)
    pose = np.zeros((32, 8, 3))
    pose[:, 1] = (0, 0, 1)  # neck -> head
    pose[:, 2] = (0, -1, 0)  # neck -> right shoulder
    pose[:, 3] = pose[:, 4] = np.stack([np.sin(a), 0 * a, -np.cos(a)], axis=1)  # right arm forward
    pose[:, 5] = (0, 1, 0)
    pose[:, 6] = pose[:, 7] = np.stack([0 * a, np.sin(a / 2), -np.cos(a / 2)], axis=1)  # left arm out
    return pose.reshape(32, 24)


@pytest.fixture(scope="module")
def recording():
    from baxter_sim.retarget import Retargeter
    from baxter_sim.sim import BaxterSim
    from t2a_ros.demo import Recording

    with BaxterSim(gui=False, gravity=False, visuals=False) as sim:  # its joints and start pose: nothing to draw
        names, q0 = sim.joint_names, sim.state().position
    poses = _wave_action()
    res = Retargeter().retarget_with_info(poses, start=dict(zip(names, q0)))
    traj = res.trajectory
    t_exec = 100.0  # the recording's clock (time.monotonic() in the demo)
    state_times = np.arange(t_exec - 1.0, t_exec + traj.duration + 1.0, 0.01)  # 100 Hz joint states
    states = np.tile(q0, (len(state_times), 1))
    for j, name in enumerate(traj.joint_names):
        states[:, names.index(name)] = np.interp(state_times - t_exec, traj.times, traj.positions[:, j])
    return Recording("a man is waving his hand", names, state_times, states, poses, t_exec, t_exec + traj.duration,
                     traj.times, res.frame_offset)


@pytest.fixture(scope="module")
def demo_frames(recording):
    from baxter_sim.sim import BaxterSim
    from t2a_ros.demo import DemoFrames

    with BaxterSim(gui=False, gravity=False) as sim:
        yield DemoFrames(recording, sim)


def test_fit_view_frames_every_point_from_the_asked_direction():
    from baxter_sim.render import fit_view
    from baxter_sim.render import project as to_picture

    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.9, -0.9], [0.7, 0.9, 1.4], size=(200, 3))
    view = fit_view(pts, yaw=125.0, pitch=-15.0, fov=40.0, aspect=560 / 520, margin=0.05)
    assert (view.yaw, view.pitch, view.azimuth, view.elevation) == (125.0, -15.0, 35.0, 15.0)
    ndc = to_picture(pts, view, 560 / 520)
    assert np.abs(ndc).max() <= 0.951  # all inside the margin ...
    assert np.abs(ndc).max() > 0.94  # ... and as large as it allows
    np.testing.assert_allclose((ndc.min(0) + ndc.max(0)) / 2, 0.0, atol=0.01)  # centred


def _robotlike(rgb: np.ndarray) -> np.ndarray:
    """Pixels a viewer sees as robot: Baxter's red or its dark grey/black, not the light
    background, the light floor or the soft shadow on it."""
    rgb = rgb.astype(int)
    return ((rgb.max(-1) - rgb.min(-1)) > 60) | (rgb.max(-1) < 110)


def test_demo_frame_shows_the_whole_lit_robot_beside_the_skeleton(recording, demo_frames):
    from t2a_ros.demo import CAPTION_HEIGHT, ROBOT_SIZE

    mid = (recording.t_exec + recording.t_end) / 2
    img = np.asarray(demo_frames.frame(mid))
    h, w, _ = img.shape
    assert w >= 960 and h >= 500
    rw, rh = ROBOT_SIZE
    robot = _robotlike(img[CAPTION_HEIGHT:CAPTION_HEIGHT + rh, :rw])
    assert robot.mean() > 0.08  # the robot is big in its panel
    rows, cols = np.flatnonzero(robot.any(1)), np.flatnonzero(robot.any(0))
    assert rows[-1] - rows[0] > 0.75 * rh  # pedestal to head (or raised hand): most of the panel's height
    assert rows[0] > 2 and rows[-1] < rh - 3 and cols[0] > 2 and cols[-1] < rw - 3  # whole: touches no edge
    panel = img[CAPTION_HEIGHT:CAPTION_HEIGHT + rh, :rw].astype(int)
    red = robot & (panel[..., 0] > panel[..., 1] + 60)
    shades = np.percentile(panel[red][:, 0], [5, 95])
    assert shades[1] - shades[0] > 45  # shaded: lit and unlit sides of the red arms (pybullet's default: about 30)
    lum, grey = panel.mean(-1), np.ptp(panel, axis=-1) < 30
    floor = np.median(lum[-40:][grey[-40:] & ~robot[-40:]])  # the floor in front of the robot
    shadow = grey & ~robot & (lum > 120) & (lum < floor - 12)
    assert shadow.sum() > 6000  # the robot casts a shadow on the floor (unlit: about 2000 px of dark floor edge)
    skeleton = img[CAPTION_HEIGHT:CAPTION_HEIGHT + rh, rw:].astype(int)
    red = (skeleton[..., 0] > 150) & (skeleton[..., 1] < 90)
    blue = (skeleton[..., 2] > 140) & (skeleton[..., 0] < 90)
    assert red.sum() > 300 and blue.sum() > 300  # both arms drawn
    caption = img[:CAPTION_HEIGHT].astype(int)
    assert (caption.max(-1) < 100).mean() > 0.02  # the sentence and the clock are written
    assert (caption != caption[0, 0]).any(-1).mean() > 0.05


def test_demo_captions_follow_the_stage_and_the_clock(recording, demo_frames):
    from t2a_ros.demo import CAPTION_HEIGHT, stage_at

    before, mid = recording.t_exec - 0.3, (recording.t_exec + recording.t_end) / 2
    assert [stage_at(recording, t) for t in (before, mid, recording.t_end + 0.1)] == ["generated", "executing", "done"]
    caps = [np.asarray(demo_frames.frame(t))[:CAPTION_HEIGHT] for t in (before, mid, mid + 0.5, recording.t_end + 0.3)]
    assert all(not np.array_equal(a, b) for a, b in zip(caps, caps[1:]))  # stage or clock changed


def test_skeleton_frame_follows_the_robot_clock(recording):
    from t2a_ros.demo import pose_frame_at

    rec = recording
    first = rec.point_times[rec.frame_offset]  # the end of the lead-in from the start pose
    assert pose_frame_at(rec, 0.0) == 0 and pose_frame_at(rec, first) == 0
    assert pose_frame_at(rec, rec.t_end - rec.t_exec + 1.0) == len(rec.poses) - 1
    ks = [pose_frame_at(rec, t) for t in np.linspace(first, rec.t_end - rec.t_exec + 1e-6, 400)]  # (t_end - t_exec rounds)
    assert ks == sorted(ks) and len(set(ks)) == len(rec.poses)  # every frame shown, in order
    for k in (5, 17, 30):  # at the time of trajectory point k the robot executes pose frame k
        assert pose_frame_at(rec, rec.point_times[rec.frame_offset + k] + 1e-6) == k


def test_demo_gif_is_wide_small_and_in_step(recording, tmp_path):
    from PIL import Image

    from t2a_ros.demo import render_gif

    fps = 5.0  # half the demo's 10 fps: the same checks on half the frames to draw (the suite's costliest test)
    out, n, speed = render_gif(recording, tmp_path / "demo.gif", fps=fps)
    assert out.read_bytes()[:6] == b"GIF89a"
    with Image.open(out) as im:
        assert im.size[0] >= 960
        durations = []  # Pillow merges identical neighbours (a robot at rest) into one longer frame
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
    step = round(1000 / fps)
    assert sum(durations) == step * n and min(durations) == step
    expected = (recording.t_end - recording.t_exec + 1.2) * fps / speed
    assert abs(n - expected) <= 1.5
    assert out.stat().st_size < 3e6 * n / 60  # at most 3 MB for the longest GIF (120 frames at 10 fps)


def test_the_demo_names_the_model_that_generated_the_action():
    """The GIF's skeleton panel and caption say which model made the action, as the language node's
    'generated' status for the sentence says (the default falls back to the paper's GAN without the dataset)."""
    from t2a_ros.demo import _model_kind, model_title
    from t2a_ros.interface import LANGUAGE_NODE, RETARGET_NODE
    from t2a_ros.say import Event, Outcome

    said = Outcome("a man walks", events=[Event(1.0, RETARGET_NODE, "retargeted", "", {"model": "no"}),
                                          Event(0.5, LANGUAGE_NODE, "generated", "generated 32 frames", {"model": "retrieval"})])
    assert _model_kind(said) == "retrieval"
    assert _model_kind(Outcome("a man walks")) == ""
    assert [model_title(k) for k in ("retrieval", "gan", "nearest", "FOLDER", "")] == [
        "retrieval-augmented GAN", "GAN", "caption lookup", "FOLDER", "model"]

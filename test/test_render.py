"""The skeleton renderer: camera geometry, and the command line on a tiny exported model."""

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

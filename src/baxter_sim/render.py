"""Headless pictures of the simulated Baxter (pybullet's TinyRenderer, no GPU, no window).

``render(sim)`` returns an (H, W, 3) uint8 RGB image; about 80 ms a frame at 320x240.
Save it with ``save_png`` or collect frames for ``save_gif``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pybullet as p


@dataclass(frozen=True)
class View:
    """A camera looking at ``target`` (m, world frame) from ``distance`` m away."""

    target: tuple[float, float, float] = (0.0, 0.0, 0.35)
    distance: float = 2.6
    yaw: float = 90.0  #: deg; 90 looks at Baxter's front (its x axis points at the camera)
    pitch: float = -12.0  #: deg
    fov: float = 50.0  #: vertical field of view, deg


FRONT = View()
SIDE = View(yaw=0.0)
TOP = View(pitch=-80.0, distance=2.8)


def render(sim, width: int = 320, height: int = 240, view: View = FRONT,
           background: tuple[int, int, int] | None = None) -> np.ndarray:
    """An RGB image (height, width, 3) uint8 of the robot in ``sim`` (a BaxterSim) now."""
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    vm = p.computeViewMatrixFromYawPitchRoll(cameraTargetPosition=view.target, distance=view.distance,
                                             yaw=view.yaw, pitch=view.pitch, roll=0.0, upAxisIndex=2)
    pm = p.computeProjectionMatrixFOV(fov=view.fov, aspect=width / height, nearVal=0.05, farVal=20.0)
    with sim.lock:
        w, h, rgba, _depth, seg = p.getCameraImage(width, height, viewMatrix=vm, projectionMatrix=pm,
                                                   renderer=p.ER_TINY_RENDERER, physicsClientId=sim.client)
    img = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    if background is not None:
        img[np.asarray(seg).reshape(h, w) < 0] = background
    return img


def save_png(image: np.ndarray, path) -> Path:
    from PIL import Image

    path = Path(path)
    Image.fromarray(image).save(path)
    return path


def save_gif(frames: Sequence[np.ndarray], path, fps: float = 10.0) -> Path:
    """An animated GIF of ``frames`` (each (H, W, 3) uint8) at ``fps`` frames per second."""
    from PIL import Image

    if not len(frames):
        raise ValueError("no frames to save")
    path = Path(path)
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(1000 / fps)), loop=0)
    return path

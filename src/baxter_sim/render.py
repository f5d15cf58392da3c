"""Headless pictures of the simulated Baxter (pybullet's TinyRenderer, no GPU, no window).

``render(sim)`` returns an (H, W, 3) uint8 RGB image; about 80 ms a frame at 320x240
(about 0.2 s at 560x520 with ``light=Light()``: diffuse light and shadows, twice the work).
Save it with ``save_png`` or collect frames for ``save_gif``.

For a picture a reader takes in at a glance: ``add_floor(sim)`` (a visual-only floor under
the pedestal for the shadows to fall on), ``fit_view(points, ...)`` (a camera that keeps
every point, e.g. :func:`robot_points` over a whole motion, in the picture) and
``render(sim, ..., light=Light())``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from .native import pybullet as p


@dataclass(frozen=True)
class View:
    """A camera looking at ``target`` (m, world frame) from ``distance`` m away."""

    target: tuple[float, float, float] = (0.0, 0.0, 0.35)
    distance: float = 2.6
    yaw: float = 90.0  #: deg; 90 looks at Baxter's front (its x axis points at the camera)
    pitch: float = -12.0  #: deg
    fov: float = 50.0  #: vertical field of view, deg

    @property
    def azimuth(self) -> float:
        """deg: where the camera stands around Baxter, 0 in front (+x), positive to its left (+y)."""
        return self.yaw - 90.0

    @property
    def elevation(self) -> float:
        """deg: how far above the target the camera looks down from."""
        return -self.pitch


FRONT = View()
SIDE = View(yaw=0.0)
#: from Baxter's front left, 35 deg round, looking down 15 deg: forward/backward motion shows
THREE_QUARTER = View(yaw=125.0, pitch=-15.0, fov=40.0)


@dataclass(frozen=True)
class Light:
    """TinyRenderer lighting: a light at ``direction`` (world frame, from the scene towards
    the light) ``distance`` m away, the ambient / diffuse / specular shares, and shadows cast
    from it (its shadow map covers the floor of :func:`add_floor`; farther, the shadows fade out)."""

    direction: tuple[float, float, float] = (1.0, 0.45, 2.5)
    distance: float = 8.0
    ambient: float = 0.55
    diffuse: float = 0.5
    specular: float = 0.1
    shadow: bool = True


def _matrices(view: View, aspect: float) -> tuple[list, list]:
    vm = p.computeViewMatrixFromYawPitchRoll(cameraTargetPosition=view.target, distance=view.distance,
                                             yaw=view.yaw, pitch=view.pitch, roll=0.0, upAxisIndex=2)
    pm = p.computeProjectionMatrixFOV(fov=view.fov, aspect=aspect, nearVal=0.05, farVal=20.0)
    return vm, pm


def render(sim, width: int = 320, height: int = 240, view: View = FRONT,
           background: tuple[int, int, int] | None = None, light: Light | None = None) -> np.ndarray:
    """An RGB image (height, width, 3) uint8 of the robot in ``sim`` (a BaxterSim) now.

    ``background``: the colour of pixels that show no body (default: pybullet's);
    ``light``: the lighting and shadows (None: pybullet's as they are; they stick to the
    pybullet client, so after a call with a ``light`` the next call without one looks the same)."""
    if width < 1 or height < 1:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if not sim.visuals:
        raise ValueError("this BaxterSim was made with visuals=False: it has not loaded the robot's visual meshes")
    vm, pm = _matrices(view, width / height)
    lit = {}
    if light is not None:
        lit = dict(shadow=int(light.shadow), lightDirection=light.direction, lightDistance=light.distance,
                   lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
                   lightSpecularCoeff=light.specular)
    with sim.lock:
        w, h, rgba, _depth, seg = p.getCameraImage(width, height, viewMatrix=vm, projectionMatrix=pm,
                                                   renderer=p.ER_TINY_RENDERER, physicsClientId=sim.client, **lit)
    img = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    if background is not None:
        img[np.asarray(seg).reshape(h, w) < 0] = background
    return img


def robot_points(sim) -> np.ndarray:
    """(8 L, 3) m: the corners of the world-frame bounding box of each of the robot's L links now."""
    pts = []
    with sim.lock:
        for link in range(-1, p.getNumJoints(sim.robot, physicsClientId=sim.client)):
            lo, hi = p.getAABB(sim.robot, link, physicsClientId=sim.client)
            lo, hi = np.asarray(lo), np.asarray(hi)
            if np.all(hi >= lo):
                pts.extend(np.where(np.array([[(k >> i) & 1 for i in range(3)] for k in range(8)]), hi, lo))
    return np.asarray(pts)


def project(points: np.ndarray, view: View, aspect: float) -> np.ndarray:
    """(..., 2): where ``points`` (..., 3) m land in the picture, in normalised device
    coordinates (-1 to 1 across, -1 at the bottom to 1 at the top)."""
    vm, pm = (np.asarray(m, dtype=np.float64).reshape(4, 4).T for m in _matrices(view, aspect))
    x = np.concatenate([np.asarray(points, np.float64), np.ones(np.shape(points)[:-1] + (1,))], axis=-1)
    clip = x @ (pm @ vm).T
    return clip[..., :2] / clip[..., 3:4]


def fit_view(points: np.ndarray, yaw: float = THREE_QUARTER.yaw, pitch: float = THREE_QUARTER.pitch,
             fov: float = THREE_QUARTER.fov, aspect: float = 1.0, margin: float = 0.05) -> View:
    """The camera from ``yaw``/``pitch`` (deg) that frames ``points`` (N, 3) m: centred, the
    larger extent filling the picture up to ``margin`` (a fraction of the half-size) from its edge."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    lo, hi = points.min(0), points.max(0)
    view = View(target=tuple((lo + hi) / 2), distance=float(np.linalg.norm(hi - lo)) + 1.0, yaw=yaw,
                pitch=pitch, fov=fov)
    vm = np.asarray(_matrices(view, aspect)[0]).reshape(4, 4).T
    right, up = vm[0, :3], vm[1, :3]  # the camera's axes in the world frame
    for _ in range(30):
        ndc = project(points, view, aspect)
        a, b = ndc.min(0), ndc.max(0)
        half = view.distance * np.tan(np.radians(fov) / 2) * np.array([aspect, 1.0])  # m at the target
        shift = (a + b) / 2 * half
        scale = float(((b - a) / 2).max()) / (1.0 - margin)
        target = np.asarray(view.target) + shift[0] * right + shift[1] * up
        view = View(target=tuple(target), distance=view.distance * (1 + 0.8 * (scale - 1)), yaw=yaw,
                    pitch=pitch, fov=fov)
        if abs(scale - 1) < 2e-3 and np.abs(shift).max() < 2e-3:
            break
    return view


def add_floor(sim, rgba: tuple[float, float, float, float] = (0.80, 0.82, 0.86, 1.0), half_size: float = 2.5) -> int:
    """A visual-only floor (no collision shape: nothing touches it) just under the robot's
    lowest point, for the shadows of :class:`Light` to fall on; its pybullet body id."""
    z = float(robot_points(sim)[:, 2].min()) - 0.002
    with sim.lock:
        shape = p.createVisualShape(p.GEOM_BOX, halfExtents=(half_size, half_size, 0.001), rgbaColor=rgba,
                                    physicsClientId=sim.client)
        return p.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shape,
                                 basePosition=(0.0, 0.0, z - 0.001), physicsClientId=sim.client)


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

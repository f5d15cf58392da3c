"""Locating Baxter's URDF and meshes in the installed example-robot-data package.

example-robot-data 6 ships no Python module: the Baxter files are data of the
distribution, found here through its metadata (never a hard-coded path).
"""

from __future__ import annotations

import functools
import importlib.metadata
import re
import tempfile
from pathlib import Path

URDF_SUFFIX = "baxter_description/urdf/baxter.urdf"
PACKAGE_PREFIX = "package://example-robot-data/robots/"


class RobotModelNotFound(RuntimeError):
    """example-robot-data is missing or has no Baxter URDF."""


@functools.lru_cache(maxsize=1)
def baxter_urdf_path() -> Path:
    """The installed ``baxter_description/urdf/baxter.urdf``."""
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError:
        raise RobotModelNotFound(
            "the Python distribution 'example-robot-data' is not installed (pip install example-robot-data)"
        ) from None
    for f in files:
        if str(f).replace("\\", "/").endswith(URDF_SUFFIX):
            path = Path(f.locate()).resolve()
            if path.is_file():
                return path
    raise RobotModelNotFound("example-robot-data is installed but contains no " + URDF_SUFFIX)


def robots_dir() -> Path:
    """The ``.../example-robot-data/robots`` folder that ``package://`` URIs point into."""
    return baxter_urdf_path().parents[2]


def package_share_dir() -> Path:
    """The ``share`` folder to hand Pinocchio as a package directory."""
    return baxter_urdf_path().parents[4]


@functools.lru_cache(maxsize=1)
def resolved_urdf_path() -> Path:
    """A copy of baxter.urdf with ``package://`` mesh URIs rewritten to absolute paths.

    pybullet does not understand ``package://``; the copy lives in a temporary folder
    for the life of the process.
    """
    text = baxter_urdf_path().read_text()
    text = re.sub(re.escape(PACKAGE_PREFIX), str(robots_dir()) + "/", text)
    out = Path(tempfile.mkdtemp(prefix="baxter_urdf_")) / "baxter.urdf"
    out.write_text(text)
    return out

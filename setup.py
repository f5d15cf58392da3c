"""Shim for colcon's ament_python build; all metadata lives in setup.cfg.

The data files: the ament index marker and package.xml (``ros2 run t2a_baxter <node>`` finds the
package through them), the shipped models under ``share/t2a_baxter/models``, where an
installed copy of :func:`t2a_model.sample.models_dir` looks for them, and the interface packages under
``share/t2a_baxter/interfaces``.
"""
from pathlib import Path

from setuptools import setup

DATA_FILES = {}
# the ROS 2 interface packages that t2a-build-interfaces generates (share/t2a_baxter/interfaces, where an
# installed copy of t2a_ros.build_interfaces looks for them)
for f in sorted(Path("interfaces").rglob("*")):
    if f.is_file():
        DATA_FILES.setdefault(str(Path("share/t2a_baxter") / f.parent), []).append(str(f))
for f in sorted(Path("models").rglob("*")):
    if f.is_file():
        DATA_FILES.setdefault(str(Path("share/t2a_baxter") / f.parent), []).append(str(f))

setup(
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/t2a_baxter"]),
        ("share/t2a_baxter", ["package.xml"]),
        *DATA_FILES.items(),
    ],
)

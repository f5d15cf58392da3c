"""Shim for colcon's ament_python build; all metadata lives in setup.cfg.

The data files: the ament index marker and package.xml (``ros2 run t2a_baxter <node>`` finds the
package through them), and the shipped models under ``share/t2a_baxter/models``, where an
installed copy of :func:`t2a_model.sample.models_dir` looks for them.
"""
from pathlib import Path

from setuptools import setup

MODEL_FILES = {}
for f in sorted(Path("models").rglob("*")):
    if f.is_file():
        MODEL_FILES.setdefault(str(Path("share/t2a_baxter") / f.parent), []).append(str(f))

setup(
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/t2a_baxter"]),
        ("share/t2a_baxter", ["package.xml"]),
        *MODEL_FILES.items(),
    ],
)

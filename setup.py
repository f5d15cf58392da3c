"""Shim for colcon's ament_python build; all metadata lives in setup.cfg."""
from setuptools import setup

setup(
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/t2a_baxter"]),
        ("share/t2a_baxter", ["package.xml"]),
    ],
)

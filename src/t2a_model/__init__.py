"""Text2Action (Ahn, Ha, Choi, Yoo, Oh; ICRA 2018): dataset, GAN, training and sampling.

No ROS here. ``t2a_model.data`` and ``t2a_model.pose`` import numpy only; the networks
(and torch) load lazily on first use of :class:`Text2Action`.
"""

__all__ = ["Text2Action", "DEFAULT_MODEL"]

from .names import DEFAULT_MODEL


def __getattr__(name):
    if name == "Text2Action":
        from .sample import Text2Action

        return Text2Action
    raise AttributeError(name)

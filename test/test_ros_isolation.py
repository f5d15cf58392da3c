"""The test session's ROS 2 isolation: a real publisher in another process is heard on
our domain, and one on a different domain is not."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from std_msgs.msg import String

from conftest import spin_until

pytestmark = pytest.mark.ros
ECHO = str(Path(__file__).with_name("ros_echo.py"))


def _publisher(topic, text, domain):
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
    return subprocess.Popen([sys.executable, ECHO, "pub", topic, text], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def test_environment_is_isolated(ros_domain):
    assert 1 <= ros_domain <= 100
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_pub_sub_between_processes(ros_node, ros_domain):
    got = []
    ros_node.create_subscription(String, "/t2a_test/chatter", lambda m: got.append(m.data), 10)
    same = _publisher("/t2a_test/chatter", "same-domain", ros_domain)
    other = _publisher("/t2a_test/chatter", "other-domain", (ros_domain % 100) + 101)
    try:
        assert spin_until(ros_node, lambda: "same-domain" in got, 20.0), "no message from the child process"
        spin_until(ros_node, lambda: False, 1.5)
    finally:
        for p in (same, other):
            p.terminate()
            p.wait(10)
    assert "other-domain" not in got, "a publisher on another ROS_DOMAIN_ID was heard"

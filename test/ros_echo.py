"""A minimal real rclpy process for the isolation test: publishes or echoes std_msgs/String.

    python test/ros_echo.py pub TOPIC TEXT     # publish TEXT at 10 Hz until killed
"""

import sys

import rclpy
from rclpy.node import Node
from std_msgs.msg import String


def main() -> None:
    mode, topic, text = sys.argv[1], sys.argv[2], sys.argv[3]
    rclpy.init()
    node = Node("ros_echo_" + mode)
    pub = node.create_publisher(String, topic, 10)
    node.create_timer(0.1, lambda: pub.publish(String(data=text)))
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

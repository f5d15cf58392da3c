"""The suite's ``/t2a/status`` messages (diagnostic_msgs/DiagnosticStatus), shared by every node.

One message per state change of a request: ``name`` the node, ``level`` OK/WARN/ERROR,
``message`` for a person, ``values`` with at least ``sentence``, ``stage`` (accepted,
generated, retargeted, executing, done, rejected) and ``reason`` when rejected.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy, HistoryPolicy

STATUS_TOPIC = "/t2a/status"
#: statuses and log lines carry the first this many characters of a sentence
SENTENCE_SHOWN = 200
STAGES = ("accepted", "generated", "retargeted", "executing", "done", "rejected")
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)


class StatusReporter:
    """Publishes the node's request-state changes on /t2a/status and logs them."""

    def __init__(self, node: Node, topic: str = STATUS_TOPIC):
        self._node = node
        self._pub = node.create_publisher(DiagnosticStatus, topic, STATUS_QOS)

    def report(self, stage: str, message: str, *, sentence: str = "", reason: str = "",
               level: bytes | None = None, **values) -> DiagnosticStatus:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}")
        if level is None:
            level = DiagnosticStatus.ERROR if stage == "rejected" else DiagnosticStatus.OK
        msg = DiagnosticStatus()
        msg.level = level
        msg.name = self._node.get_name()
        msg.message = message
        sentence = sentence[:SENTENCE_SHOWN]
        kv = {"sentence": sentence, "stage": stage}
        if reason or stage == "rejected":
            kv["reason"] = reason or message
        kv.update({k: str(v) for k, v in values.items()})
        msg.values = [KeyValue(key=k, value=str(v)) for k, v in kv.items()]
        self._pub.publish(msg)
        log = self._node.get_logger()
        text = f"[{stage}] {message}" + (f" (sentence: {sentence!r})" if sentence else "")
        # one call site per severity: rclpy refuses a second severity from the same line
        if level == DiagnosticStatus.ERROR:
            log.error(text)
        elif level == DiagnosticStatus.WARN:
            log.warning(text)
        else:
            log.info(text)
        return msg


def status_values(msg: DiagnosticStatus) -> dict[str, str]:
    """A status message's key/value pairs as a dict."""
    return {kv.key: kv.value for kv in msg.values}

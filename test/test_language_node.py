"""The t2a_language node over real ROS topics (``python -m``): unknown words are named at WARN
level, a sentence with no known word is rejected with that reason, and ``model:=nearest``
serves the caption lookup."""

from __future__ import annotations

import numpy as np
from conftest import spin_until

from t2a_ros.convert import msg_to_pose_sequence


def _io(ros_node, launch, *params, env=None):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float32MultiArray, String

    from t2a_ros.status import STATUS_QOS, status_values

    args = ["--ros-args", *[a for p in params for a in ("-p", p)]] if params else []
    proc = launch("t2a_ros.language_node", *args, env=env)
    got = {"poses": [], "status": []}
    rel = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    ros_node.create_subscription(Float32MultiArray, "/t2a/pose_sequence", got["poses"].append, rel)
    ros_node.create_subscription(DiagnosticStatus, "/t2a/status",
                                 lambda m: got["status"].append((m.level, m.message, status_values(m))), STATUS_QOS)
    pub = ros_node.create_publisher(String, "/t2a/sentence", rel)
    ok = spin_until(ros_node, lambda: pub.get_subscription_count() > 0 and "loaded" in proc.output(), 60)
    assert ok, "language node did not come up:\n" + proc.output()
    return pub, proc, got


def _say(ros_node, pub, got, text):
    from std_msgs.msg import String

    pub.publish(String(data=text))
    assert spin_until(ros_node, lambda: any(v["sentence"] == text and v["stage"] in ("generated", "rejected")
                                            for _, _, v in got["status"]), 20)
    return [s for s in got["status"] if s[2]["sentence"] == text]


def test_unknown_words_warn_and_no_known_word_is_rejected(ros_node, launch):
    from diagnostic_msgs.msg import DiagnosticStatus

    pub, proc, got = _io(ros_node, launch, "seed:=0")
    st = _say(ros_node, pub, got, "a man waves qzxwv his hand")
    level, message, values = st[-1]
    assert values["stage"] == "generated" and level == DiagnosticStatus.WARN, st
    assert "qzxwv" in message and "no vocabulary" in message and values["oov"] == "qzxwv"
    st = _say(ros_node, pub, got, "a man waves his hand")
    assert st[-1][2]["stage"] == "generated" and st[-1][0] == DiagnosticStatus.OK, st
    st = _say(ros_node, pub, got, "qzxwv zzkvtq")
    level, message, values = st[-1]
    assert values["stage"] == "rejected" and level == DiagnosticStatus.ERROR
    assert "no known word" in values["reason"] and "qzxwv" in values["reason"], values
    assert spin_until(ros_node, lambda: len(got["poses"]) == 2, 5) and len(got["poses"]) == 2
    assert proc.alive()


def test_nearest_model_by_name(ros_node, launch, real_data):
    pub, proc, got = _io(ros_node, launch, "model:=nearest", "seed:=0", env={"T2A_DATA": str(real_data)})
    assert "loaded nearest model" in proc.output(), proc.output()
    st = _say(ros_node, pub, got, "a woman drinks a coffee")
    assert st[-1][2]["stage"] == "generated" and st[-1][2]["model"] == "nearest", st
    assert spin_until(ros_node, lambda: got["poses"], 5)
    poses = msg_to_pose_sequence(got["poses"][0])
    from t2a_model.data import load_dataset

    train = np.stack([c.action for c in load_dataset(real_data).split("train")])
    assert poses.shape == (32, 24)
    assert np.min(np.abs(train - poses).max(axis=(1, 2))) < 1e-3, "the published action is a training clip"


def test_nearest_without_the_dataset_exits_with_a_clear_message(ros_node, launch, tmp_path):
    proc = launch("t2a_ros.language_node", "--ros-args", "-p", "model:=nearest", env={"T2A_DATA": str(tmp_path / "none")})
    assert proc.proc.wait(60) == 2
    out = proc.output()
    assert "cannot load the text-to-action model 'nearest'" in out and "Traceback" not in out, out


def test_huge_sentences_are_rejected_with_short_statuses(ros_node, launch):
    pub, proc, got = _io(ros_node, launch, "seed:=0")
    from std_msgs.msg import String

    big = "wave " * 200_000  # 1 MB
    for _ in range(3):
        pub.publish(String(data=big))
    st = _say(ros_node, pub, got, "a man waves his hand")
    assert st[-1][2]["stage"] == "generated"
    spin_until(ros_node, lambda: False, 0.3)
    cut = [s for s in got["status"] if s[2]["sentence"] == big[:200]]
    assert cut and all(s[2]["stage"] == "rejected" or "superseded" in s[1] for s in cut), cut
    assert all(len(s[1]) + sum(len(v) for v in s[2].values()) < 2000 for s in got["status"]), "a status carries the sentence uncut"
    assert max(len(line) for line in proc.output().splitlines()) < 2000, "a log line carries the sentence uncut"

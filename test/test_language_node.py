"""The t2a_language node over real ROS topics (``python -m``): unknown words are named at WARN
level, a sentence with no known word is rejected with that reason, ``model:=nearest``
serves the caption lookup, and each parameter takes effect at run time or is refused."""

from __future__ import annotations

import os
import numpy as np
import pytest
from conftest import spin_until

from t2a_ros.convert import msg_to_pose_sequence


def _io(ros_node, launch, *params, env=None):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float32MultiArray, String

    from t2a_ros.status import STATUS_QOS, status_values

    args = ["--ros-args", *[a for p in params for a in ("-p", p)]] if params else []
    proc = launch("t2a_ros.language_node", *args, env=env)
    # no t2a_retarget runs here: each generated request is then reported failed, kept apart
    got = {"poses": [], "status": [], "failed": []}
    rel = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    ros_node.create_subscription(Float32MultiArray, "/t2a/pose_sequence", got["poses"].append, rel)

    def on_status(m):
        v = status_values(m)
        got["failed" if v["stage"] == "failed" else "status"].append((m.level, m.message, v))

    ros_node.create_subscription(DiagnosticStatus, "/t2a/status", on_status, STATUS_QOS)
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
    st = _say(ros_node, pub, got, "un homme mange une pomme")  # GloVe knows French words; the captions do not
    level, message, values = st[-1]
    assert values["stage"] == "generated" and level == DiagnosticStatus.WARN, st
    assert "trained on English captions" in message and "homme" in message and values["oov"] == "", message
    st = _say(ros_node, pub, got, "qzxwv zzkvtq")
    level, message, values = st[-1]
    assert values["stage"] == "rejected" and level == DiagnosticStatus.ERROR
    assert "no known word" in values["reason"] and "qzxwv" in values["reason"], values
    assert spin_until(ros_node, lambda: len(got["poses"]) == 3, 5) and len(got["poses"]) == 3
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

    from t2a_ros.interface import status_requests

    big = "wave " * 200_000  # 1 MB
    for _ in range(3):
        pub.publish(String(data=big))
    st = _say(ros_node, pub, got, "a man waves his hand")
    assert st[-1][2]["stage"] == "generated"
    spin_until(ros_node, lambda: False, 0.3)
    cut = [s for s in got["status"] if s[2]["sentence"] == big[:200]]
    assert all(s[2]["stage"] in ("accepted", "rejected", "superseded") for s in cut), cut  # statuses carry 200 chars
    # each of the three got an id and ends rejected or superseded (several superseded at once come in one batch
    # status, which lists their ids and no sentence)
    prefix, k = st[-1][2]["request"].rsplit("-", 1)
    ended = {r: v["stage"] for _, _, v in got["status"] if v["stage"] in ("rejected", "superseded")
             for r in status_requests(v)}
    assert all(ended.get(f"{prefix}-{int(k) - i}") for i in (1, 2, 3)), (ended, st[-1])
    assert all(len(s[1]) + sum(len(v) for v in s[2].values()) < 2000 for s in got["status"]), "a status carries the sentence uncut"
    assert max(len(line) for line in proc.output().splitlines()) < 2000, "a log line carries the sentence uncut"


def test_parameters_set_at_run_time_take_effect_or_are_refused(ros_node, launch):
    """num_samples changes how many skeletons are drawn, model switches the network; out-of-range
    values and a model that does not load are refused with the reason, and the node goes on."""
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import MarkerArray

    from t2a_ros.language_node import MAX_NUM_SAMPLES

    pub, proc, got = _io(ros_node, launch, "seed:=0")
    skeletons = []
    ros_node.create_subscription(MarkerArray, "/t2a/skeleton", skeletons.append,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    client = AsyncParameterClient(ros_node, "t2a_language")
    assert client.wait_for_services(10.0)

    def call(fut):
        assert spin_until(ros_node, fut.done, 60)
        return fut.result()

    def set_(name, value):
        return call(client.set_parameters([Parameter(name, value=value)])).results[0]

    names = [n for n in call(client.list_parameters()).result.names
             if n not in ("use_sim_time", "start_type_description_service")]
    assert sorted(names) == ["model", "num_samples", "seed"], names
    for d in call(client.describe_parameters(names)).descriptors:
        assert d.description and (d.integer_range or d.type == ParameterType.PARAMETER_STRING), d

    n = MAX_NUM_SAMPLES  # the largest the node allows: the model accepts it too
    assert set_("num_samples", n).successful
    st = _say(ros_node, pub, got, "a man waves his hand")
    assert st[-1][2]["stage"] == "generated" and st[-1][2]["samples"] == str(n), st
    assert spin_until(ros_node, lambda: skeletons, 5) and len(skeletons[-1].markers) == 2 * n
    for name, value, words in (("num_samples", 100_000, "out of range"), ("num_samples", 0, "out of range"),
                               ("seed", -2, "out of range"), ("num_samples", "three", "type"),
                               ("model", "/etc", "cannot load the text-to-action model '/etc'")):
        res = set_(name, value)
        assert not res.successful and words in res.reason, (name, value, res.reason)
    vals = call(client.get_parameters(["num_samples", "model"])).values
    assert (vals[0].integer_value, vals[1].string_value) == (n, "default")
    st = _say(ros_node, pub, got, "a woman drinks a coffee")
    kind = "retrieval" if os.environ.get("T2A_DATA") else "gan"  # the default: the retrieval model with the dataset
    assert st[-1][2]["stage"] == "generated" and st[-1][2]["model"] == kind and st[-1][2]["samples"] == str(n), st
    assert set_("model", "baseline").successful
    st = _say(ros_node, pub, got, "a man is throwing a ball")
    assert st[-1][2]["stage"] == "generated" and st[-1][2]["model"] == "baseline", st
    assert proc.alive()


@pytest.mark.parametrize("param, words", [
    ("num_samples:=100000", "num_samples out of range"), ("num_samples:=0", "num_samples out of range"),
    ("seed:=-2", "seed out of range"), ("model:=/etc", "cannot load the text-to-action model '/etc'"),
])
def test_bad_parameters_at_start_up_exit_2_with_a_message(launch, param, words):
    proc = launch("t2a_ros.language_node", "--ros-args", "-p", param)
    assert proc.proc.wait(60) == 2
    out = proc.output()
    assert words in out and "Traceback" not in out, out


def test_a_request_fails_naming_the_missing_retarget_node(ros_node, launch):
    """Item 7: with no t2a_retarget, a generated request fails at once naming it; with a
    t2a_retarget that subscribes but never answers, it fails after DOWNSTREAM_TIMEOUT_S. Every
    status carries the request id, also the pose sequence's layout."""
    import time

    from rclpy.node import Node
    from std_msgs.msg import Float32MultiArray

    from t2a_ros.convert import pose_sequence_request
    from t2a_ros.interface import DOWNSTREAM_TIMEOUT_S

    pub, proc, got = _io(ros_node, launch, "seed:=0")
    st = _say(ros_node, pub, got, "a man waves his hand")
    request = st[-1][2]["request"]
    assert st[-1][2]["stage"] == "generated" and request, st
    assert spin_until(ros_node, lambda: any(f[2]["request"] == request for f in got["failed"]), 5), got["failed"]
    level, message, values = next(f for f in got["failed"] if f[2]["request"] == request)
    assert "no t2a_retarget node is running" in values["reason"], values
    assert values["sentence"] == "a man waves his hand" and "t2a_retarget" in message
    assert spin_until(ros_node, lambda: got["poses"], 5) and pose_sequence_request(got["poses"][-1]) == request
    # a t2a_retarget that takes the pose sequences and says nothing
    mute = Node("t2a_retarget")
    mute.create_subscription(Float32MultiArray, "/t2a/pose_sequence", lambda m: None, 10)
    try:
        assert spin_until(ros_node, lambda: any(i.node_name == "t2a_retarget"
                                                for i in ros_node.get_subscriptions_info_by_topic("/t2a/pose_sequence")), 10)
        time.sleep(1.0)  # the language node's graph sees it too
        st = _say(ros_node, pub, got, "a person raises both arms")
        request2 = st[-1][2]["request"]
        assert request2 != request and st[-1][2]["stage"] == "generated"
        t0 = time.monotonic()
        assert spin_until(ros_node, lambda: any(f[2]["request"] == request2 for f in got["failed"]),
                          DOWNSTREAM_TIMEOUT_S + 5)
        waited = time.monotonic() - t0
        values = next(f for f in got["failed"] if f[2]["request"] == request2)[2]
        assert f"no answer from t2a_retarget within {DOWNSTREAM_TIMEOUT_S:g} s" in values["reason"], values
        assert DOWNSTREAM_TIMEOUT_S - 1.5 < waited, waited
    finally:
        mute.destroy_node()
    assert all(v["request"] for _, _, v in got["status"] + got["failed"])
    assert proc.alive()

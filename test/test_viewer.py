"""The browser view (``t2a_ros.viewer``): its plain logic, and the page in a real browser.

The browser test starts the whole suite (test_e2e's ``suite`` fixture) and the viewer, opens
the page in headless Chromium and drives it over the Chrome DevTools Protocol (a small client
on the ``websockets`` package viser already needs): the screenshot shows the robot, a
sentence typed into the page's text box and the button clicked make ``/baxter/joint_states``
move, and the bridge keeps its 100 Hz with the page open. Chromium is Debian's package
(``.ci/run`` installs it); without it the browser test skips, saying so.
"""

from __future__ import annotations

import base64
import io
import itertools
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from t2a_model.pose import BONES, NUM_FRAMES, POSE_DIM
from t2a_ros.interface import FINAL_STAGES, Stage
from t2a_ros.viewer import (BUTTON_LABEL, DEFAULT_SENTENCE, SKELETON_OFFSET, RequestLog, animation_frame, joint_index,
                            skeleton_segments)

import test_e2e  # the whole suite, started once for this module (its module-scoped ``suite`` fixture)

suite = test_e2e.suite

# -- plain logic -----------------------------------------------------------------------------------


def _rest_pose(frames: int = NUM_FRAMES) -> np.ndarray:
    row = np.zeros(POSE_DIM)
    row[3:6] = (0, 0, 1)  # head up
    row[6:9], row[9:12], row[12:15] = (0, -1, 0), (0, 0, -1), (0, 0, -1)  # right arm down
    row[15:18], row[18:21], row[21:24] = (0, 1, 0), (0, 0, -1), (0, 0, -1)  # left arm down
    return np.tile(row, (frames, 1))


def test_skeleton_segments_are_bones_beside_the_robot():
    seg = skeleton_segments(_rest_pose())
    assert seg.shape == (NUM_FRAMES, len(BONES), 2, 3)
    neck = seg[0, 0, 0]
    np.testing.assert_allclose(neck, SKELETON_OFFSET)
    # consecutive bones share joints: the elbow ends the upper arm and starts the forearm
    np.testing.assert_allclose(seg[0, 2, 1], seg[0, 3, 0])
    assert seg[0, 0, 1, 2] > neck[2] and seg[0, 1, 1, 1] < neck[1] < seg[0, 4, 1, 1]  # head up, right arm at -y


def test_animation_loops_at_10_fps():
    assert [animation_frame(t, 32) for t in (0.0, 0.09, 0.1, 3.19, 3.2, 3.35)] == [0, 0, 1, 31, 0, 1]
    assert animation_frame(-1.0, 32) == 0 and animation_frame(5.0, 0) == 0


def test_joint_index_maps_by_name_and_ignores_the_rest():
    si, mi = joint_index(["right_s0", "left_s0", "unknown"], ("head_pan", "left_s0", "right_s0"))
    assert list(zip(si, mi)) == [(1, 1), (0, 2)]


def test_request_log_keeps_the_last_requests_with_their_stages():
    log = RequestLog(keep=2)
    for k in range(3):
        r = f"abc-{k}"
        log.add({"request": r, "sentence": f"sentence {k}", "stage": Stage.ACCEPTED.value})
        log.add({"request": r, "sentence": f"sentence {k}", "stage": Stage.GENERATED.value})
    log.add({"request": "abc-2", "sentence": "sentence 2", "stage": Stage.GENERATED.value})  # repeated: once
    log.add({"request": "abc-2", "stage": Stage.DONE.value, "outcome": "succeeded"})
    log.add({"request": "abc-1", "stage": Stage.REJECTED.value, "reason": "too short"})
    assert list(log.entries) == ["abc-1", "abc-2"]
    e = log.entries["abc-2"]
    assert e.stages == ["accepted", "generated", "done"] and e.detail == "succeeded" and e.sentence == "sentence 2"
    assert log.entries["abc-1"].detail == "too short" and "rejected" in FINAL_STAGES
    md = log.markdown()
    assert md.index("sentence 2") < md.index("sentence 1")  # newest first
    assert "accepted → generated → done (succeeded)" in md
    assert log.add({"message": "no request, no stage"}) is None
    assert "No request" in RequestLog().markdown()


def test_viewer_module_imports_no_torch_and_no_viser_until_used():
    code = "import sys, t2a_ros.viewer; print(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"
    mods = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())
    assert "torch" not in mods and "viser" not in mods and "pybullet" not in mods


def test_console_script_prints_its_usage():
    script = Path(sys.executable).parent / "t2a_viewer"
    assert script.is_file(), f"{script} is missing: reinstall with pip install -e ."
    r = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("usage:") and "--host" in r.stdout and "--port" in r.stdout, r
    r = subprocess.run([sys.executable, "-m", "t2a_ros.viewer", "--fps", "0"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "--fps" in r.stderr, r


# -- the page in headless Chromium -------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class DevTools:
    """A minimal Chrome DevTools Protocol client on one page target (synchronous websockets)."""

    def __init__(self, ws_url: str):
        from websockets.sync.client import connect

        self.ws = connect(ws_url, max_size=None, open_timeout=20)
        self.ids = itertools.count(1)
        self.events: list[tuple[float, str, dict]] = []

    def call(self, method: str, timeout: float = 30.0, **params) -> dict:
        i = next(self.ids)
        self.ws.send(json.dumps({"id": i, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self._event(msg)

    def _event(self, msg: dict) -> None:
        if "method" not in msg:
            return
        self.events.append((time.monotonic(), msg["method"], msg.get("params", {})))
        if msg["method"] == "Target.attachedToTarget":
            # viser's client talks over its websocket from a Web Worker: watch its network too
            self.ws.send(json.dumps({"id": next(self.ids), "method": "Network.enable",
                                     "sessionId": msg["params"]["sessionId"]}))
            self.ws.send(json.dumps({"id": next(self.ids), "method": "Runtime.runIfWaitingForDebugger",
                                     "sessionId": msg["params"]["sessionId"]}))

    def pump(self, seconds: float) -> None:
        """Collect events for ``seconds``."""
        import websockets

        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                msg = json.loads(self.ws.recv(timeout=left))
            except TimeoutError:
                break
            except websockets.ConnectionClosed:
                raise
            self._event(msg)

    def js(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression[:80]}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def screenshot(self) -> np.ndarray:
        from PIL import Image

        data = base64.b64decode(self.call("Page.captureScreenshot", timeout=60, format="png")["data"])
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

    def click(self, x: float, y: float) -> None:
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def close(self) -> None:
        self.ws.close()


#: the part of the 1280 x 800 page the robot stands in with the viewer's initial camera
ROBOT_REGION = (slice(120, 720), slice(250, 900))  # rows, columns


def robot_pixels(img: np.ndarray) -> int:
    """Pixels in :data:`ROBOT_REGION` that are the robot's: its red arms or dark body, not the
    white background or the grey grid."""
    r, g, b = (img[ROBOT_REGION][..., k].astype(int) for k in range(3))
    red = (r > 120) & (r - g > 60) & (r - b > 60)
    dark = np.maximum(np.maximum(r, g), b) < 90
    return int((red | dark).sum())


@pytest.fixture
def browser(tmp_path):
    """Headless Chromium with remote debugging; a :class:`DevTools` on its first page."""
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (Debian package `chromium`; .ci/run installs it as root)")
    port = _free_port()
    log = open(tmp_path / "chromium.log", "wb")
    # the browser stands in for a user's, which draws on its own GPU: here SwiftShader draws the meshes on the same
    # two cores as the suite, so it runs niced (and its renderer and GPU processes with it); otherwise a frame of
    # software drawing can starve the bridge's physics thread, and the test would measure the test machine
    # WebGL without antialiasing (multisampling): a frame of SwiftShader drawing took 10-14 s here with it, 2.6 s
    # without, the same page and the same robot pixels but for its edges (each screenshot waits for a frame); the
    # README's picture (T2A_VIEWER_SCREENSHOT) keeps it
    no_aa = [] if os.environ.get("T2A_VIEWER_SCREENSHOT") else ["--webgl-antialiasing-mode=none",
                                                                 "--webgl-msaa-sample-count=0"]
    # and on one core of those the suite may use (its processes share that core and keep the other): niced alone,
    # its renderer and GPU processes together still took 1-2 cores, and the bridge fell to 75 Hz (1 CI run of 4)
    cpus = sorted(os.sched_getaffinity(0))
    pin = ["taskset", "-c", str(cpus[-1])] if len(cpus) > 1 and shutil.which("taskset") else []
    proc = subprocess.Popen([*pin, "nice", "-n", "10", CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                             "--enable-unsafe-swiftshader", "--no-first-run", "--disable-extensions", *no_aa,
                             "--window-size=1280,800", f"--remote-debugging-port={port}",
                             f"--user-data-dir={tmp_path / 'chromium-profile'}", "about:blank"],
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    dt = None
    try:
        deadline = time.monotonic() + 30
        pages = []
        while time.monotonic() < deadline and not pages:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                    pages = [t for t in json.load(r) if t.get("type") == "page"]
            except OSError:
                time.sleep(0.3)
        assert pages, "chromium did not open its debugging port:\n" + (tmp_path / "chromium.log").read_text()[-2000:]
        dt = DevTools(pages[0]["webSocketDebuggerUrl"])
        dt.call("Page.enable")
        dt.call("Runtime.enable")
        yield dt
    finally:
        if dt is not None:
            dt.close()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()


def _rate(stamps: list[float], t0: float, t1: float) -> float:
    return sum(t0 <= t < t1 for t in stamps) / (t1 - t0)


def _stamp_rate(stamps: list[tuple[float, float]], t0: float, t1: float) -> float:
    """Joint states a second the bridge published (by their header stamps) among those received
    between ``t0`` and ``t1`` (monotonic receive times): a stall of the test's own spin does not
    bias it, a message the bridge did not send (or that was lost) lowers it."""
    sel = sorted(st for t, st in stamps if t0 <= t < t1)
    return (len(sel) - 1) / (sel[-1] - sel[0]) if len(sel) > 1 and sel[-1] > sel[0] else 0.0


@pytest.mark.ros
@pytest.mark.slow
def test_page_shows_the_robot_and_a_typed_sentence_moves_it(browser, suite, tmp_path):  # no browser: skip first
    from conftest import NodeProcess

    from sensor_msgs.msg import JointState

    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from t2a_ros.interface import JOINT_STATES_TOPIC

    stamps: list[tuple[float, float]] = []  # (receive time, header stamp s)
    sub = suite.node.create_subscription(
        JointState, JOINT_STATES_TOPIC,
        lambda m: stamps.append((time.monotonic(), m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)),
        # 30 s deep: a screenshot that holds this process's spin up for a second or two loses nothing
        QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=3000, reliability=ReliabilityPolicy.BEST_EFFORT))
    suite.spin(0.5)
    t_base = time.monotonic()
    suite.spin(2.0)  # the bridge's rate before the viewer and the page exist
    base_hz = _stamp_rate(stamps, t_base, time.monotonic())
    viewer = NodeProcess("t2a_ros.viewer", ["--port", "0"], tmp_path / "viewer.log")  # any free port
    try:
        printed = re.compile(r"open (http://127\.0\.0\.1:\d+) in a browser")
        suite.wait(lambda: printed.search(viewer.output()) or not viewer.alive(), 60, "the viewer to print its URL")
        assert viewer.alive(), viewer.output()
        url = printed.search(viewer.output()).group(1)

        # before the page opens its websocket: count the frames it receives (in the page or a worker)
        browser.call("Network.enable")
        browser.call("Target.setAutoAttach", autoAttach=True, waitForDebuggerOnStart=False, flatten=True)
        browser.call("Emulation.setDeviceMetricsOverride", width=1280, height=800, deviceScaleFactor=1, mobile=False)
        browser.call("Page.navigate", url=url)
        # the page is a JS app over a websocket: wait for the text box, then for the robot's pixels
        find_input = f"[...document.querySelectorAll('input')].find(e => e.value === {json.dumps(DEFAULT_SENTENCE)})"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not browser.js(f"!!({find_input})"):
            suite.spin(0.5)
        assert browser.js(f"!!({find_input})"), "the page never showed its text box"
        pixels, img = 0, None
        while time.monotonic() < deadline:
            suite.spin(1.0)
            img = browser.screenshot()
            pixels = robot_pixels(img)
            if pixels > 3000:
                break
        from PIL import Image

        Image.fromarray(img).save(tmp_path / "page.png")
        assert pixels > 3000, f"the screenshot shows no robot ({pixels} robot pixels; {tmp_path / 'page.png'})"

        # type a sentence into the text box and click the button, as a person would
        sentence = "a girl is dancing to the hip hop beat"  # the action that moves most
        browser.js(f"(() => {{ const e = {find_input}; e.focus(); e.select(); }})()")
        browser.call("Input.insertText", text=sentence)
        suite.spin(0.5)  # the box sends its value to the server as it changes
        box = browser.js(f"(() => {{ const b = [...document.querySelectorAll('button')].find("
                         f"b => b.textContent.trim() === {json.dumps(BUTTON_LABEL)}); "
                         f"const r = b.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; }})()")
        rest = suite.wait_still()
        t_click = time.monotonic()
        browser.click(*box)
        suite.wait(lambda: f"said: {sentence!r}" in viewer.output(), 20, "the viewer to publish the typed sentence")
        suite.wait(lambda: any(e[2].get("sentence") == sentence and e[2].get("stage") == "executing"
                               for e in suite.events(t_click)), 60, "the bridge to execute the typed sentence")
        suite.wait(lambda: float(np.abs(suite.states[-1][1] - rest).max()) > 0.05, 30,
                   "/baxter/joint_states to move")

        # with the page open and the robot moving: the bridge's rate and the page's
        browser.js("document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())")
        # the rates over 3 s of the page open and the robot moving; the screenshot after them (a frame of
        # SwiftShader drawing takes seconds here and would be measured as the page's rate)
        t0 = time.monotonic()
        while time.monotonic() < t0 + 3.0:
            browser.pump(0.05)
            suite.spin(0.05)
        t1 = time.monotonic()
        moving_shot = browser.screenshot()  # mid-action: the README's picture
        bridge_hz = _stamp_rate(stamps, t0, t1)
        sel = [(t, q) for t, q in suite.states if t0 <= t < t1]
        moving = [b[0] for a, b in zip(sel, sel[1:]) if float(np.abs(b[1] - a[1]).max()) > 1e-6]
        t_moved = max(moving, default=t0 + 1.0)  # the page's rate while the robot moves
        frames = [t for t, m, _ in browser.events if m == "Network.webSocketFrameReceived"]
        page_hz = _rate(frames, t0, t_moved)
        text = browser.js("document.body.innerText")
        Image.fromarray(moving_shot).save(tmp_path / "page_moving.png")
        if os.environ.get("T2A_VIEWER_SCREENSHOT"):  # the README's picture: docs/viewer.png
            Image.fromarray(moving_shot).save(os.environ["T2A_VIEWER_SCREENSHOT"])
        rates = re.findall(r"rates: (.*)", viewer.output())
        print(f"\nbridge joint states: {base_hz:.1f} Hz without the viewer (2 s, robot still), "
              f"{bridge_hz:.1f} Hz with the page open (over {t1 - t0:.1f} s, robot moving); "
              f"page websocket frames received while the robot moved ({t_moved - t0:.1f} s): {page_hz:.1f}/s; "
              f"viewer: {' | '.join(rates[-3:]) if rates else '-'}")
        assert bridge_hz > 90, f"the bridge slowed to {bridge_hz:.1f} Hz with the page open"
        assert page_hz > 5, f"the page received only {page_hz:.1f} websocket frames a second"
        assert sentence in text and Stage.EXECUTING.value in text, f"the page lists no stages:\n{text[-1500:]}"
        assert robot_pixels(moving_shot) > 3000
        assert viewer.alive(), viewer.output()[-3000:]
    finally:
        viewer.stop()
        suite.node.destroy_subscription(sub)

"""The suite's ``/t2a/status`` messages (diagnostic_msgs/DiagnosticStatus), shared by every node.

One message per state change of a request: ``name`` the node, ``level`` OK/WARN/ERROR,
``message`` for a person, ``values`` with at least ``request`` (the request id),
``sentence``, ``stage`` (accepted, generated, retargeted, executing, done, rejected,
superseded, failed) and ``reason`` when rejected, superseded or failed. The topic, its QoS,
the stages and the keys are defined in :mod:`t2a_ros.interface`.

:class:`SentenceBook` is how the downstream nodes, which get only a request id with their
message, put the sentence into their statuses: it reads the language node's statuses.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.node import Node

# STATUS_QOS is also imported from here by the tests' status readers
from t2a_ros.interface import (LANGUAGE_NODE, OUTCOME_KEY, OUTCOMES, REASON_KEY, REQUEST_KEY, REQUESTS_KEY,
                               SENTENCE_KEY, SENTENCE_SHOWN, STAGE_KEY, STAGES, STATUS_QOS, STATUS_READER_QOS,
                               STATUS_TOPIC, Stage, status_requests)

#: stages reported at WARN unless a level is given
_WARN_STAGES = (Stage.SUPERSEDED,)
#: stages reported at ERROR unless a level is given
_ERROR_STAGES = (Stage.REJECTED, Stage.FAILED)


class StatusReporter:
    """Publishes the node's request-state changes on /t2a/status and logs them."""

    def __init__(self, node: Node, topic: str = STATUS_TOPIC):
        self._node = node
        self._pub = node.create_publisher(DiagnosticStatus, topic, STATUS_QOS)

    def report(self, stage: str, message: str, *, sentence: str = "", reason: str = "", request: str = "",
               level: bytes | None = None, **values) -> DiagnosticStatus:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}")
        if OUTCOME_KEY in values and values[OUTCOME_KEY] not in OUTCOMES:
            raise ValueError(f"unknown outcome {values[OUTCOME_KEY]!r}")
        stage = Stage(stage)
        if level is None:
            level = (DiagnosticStatus.ERROR if stage in _ERROR_STAGES
                     else DiagnosticStatus.WARN if stage in _WARN_STAGES else DiagnosticStatus.OK)
        msg = DiagnosticStatus()
        msg.level = level
        msg.name = self._node.get_name()
        msg.message = message
        sentence = sentence[:SENTENCE_SHOWN]
        kv = {REQUEST_KEY: request, SENTENCE_KEY: sentence, STAGE_KEY: stage.value}
        if reason or stage in _ERROR_STAGES or stage in _WARN_STAGES:
            kv[REASON_KEY] = reason or message
        kv.update({k: str(v) for k, v in values.items()})
        msg.values = [KeyValue(key=k, value=str(v)) for k, v in kv.items()]
        self._pub.publish(msg)
        log = self._node.get_logger()
        text = (f"[{stage.value}] {message}" + (f" (request {request})" if request else "")
                + (f" (sentence: {sentence!r})" if sentence else ""))
        # one call site per severity: rclpy refuses a second severity from the same line
        if level == DiagnosticStatus.ERROR:
            log.error(text)
        elif level == DiagnosticStatus.WARN:
            log.warning(text)
        else:
            log.info(text)
        return msg


class SupersededReports:
    """Reports the requests a node's one-slot queue dropped, off the executor, in batches.

    :meth:`add` (any thread, cheap) notes a superseded request; a thread of its own publishes them at most
    every :attr:`PERIOD` s: one ordinary status when one is waiting, else one batch status per
    :attr:`BATCH` ids (stage ``superseded``, the ids in ``requests``, one log line), so that a burst of
    2,000 sentences costs a few statuses instead of 2,000 (which pushed other nodes' statuses out of
    their readers' queues).
    """

    PERIOD = 0.05  #: s
    BATCH = 500  #: most ids in one batch status

    def __init__(self, reporter: StatusReporter, before: str):
        self._reporter, self._before = reporter, before  #: "before it was <before>"
        self._cond = threading.Condition()
        self._waiting: list[tuple[str, str, str]] = []  # (request, sentence, newer request)
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="superseded reports", daemon=True)
        self._thread.start()

    def add(self, request: str, sentence: str, newer: str) -> None:
        with self._cond:
            self._waiting.append((request, sentence, newer))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._waiting or self._stop)
                items, self._waiting = self._waiting, []
                stop = self._stop
            try:
                self._publish(items)
            except Exception as exc:  # a reporting problem must not stop the reports
                self._reporter._node.get_logger().error(f"could not report superseded requests: {exc!r}")
            if stop:
                return
            time.sleep(self.PERIOD)

    def _publish(self, items: list[tuple[str, str, str]]) -> None:
        if len(items) == 1:
            request, sentence, newer = items[0]
            why = f"superseded by {f'request {newer}' if newer else 'a newer one'}"
            self._reporter.report("superseded", f"{why} before it was {self._before}", request=request,
                                  sentence=sentence, reason=why)
            return
        for k in range(0, len(items), self.BATCH):
            part = items[k:k + self.BATCH]
            newer = part[-1][2]
            why = f"superseded by newer requests (the last, {newer})" if newer else "superseded by newer ones"
            self._reporter.report("superseded", f"{len(part)} requests, {part[0][0]} to {part[-1][0]}, {why} "
                                  f"before they were {self._before}", reason=why, count=len(part),
                                  **{REQUESTS_KEY: ",".join(r for r, _, _ in part)})

    def close(self, timeout: float = 5.0) -> None:
        """Publish what is waiting, then stop."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout)


def status_values(msg: DiagnosticStatus) -> dict[str, str]:
    """A status message's key/value pairs as a dict."""
    return {kv.key: kv.value for kv in msg.values}


class SentenceBook:
    """request id -> sentence, learnt from the ``/t2a/status`` messages that carry both.

    Subscribes the status topic on ``node``; keeps the last
    :attr:`SIZE` requests. The language node reports ``accepted`` with the sentence before it
    publishes the request's pose sequence, so a downstream node normally knows the sentence
    by the time its message arrives; statuses of different writers may arrive in any order,
    so :meth:`sentence` can wait a moment for it (from a thread other than the executor's, which
    fills the book: a node's work thread). It waits only for an id the language node may still
    report: one of a language node whose statuses it has seen (the ``<start>`` part) and numbered
    after the newest it has seen from it (one writer's statuses arrive in order). An unknown id
    (a fuzz, a tool's own trajectory) is not waited for. Thread-safe.
    """

    SIZE = 1000

    def __init__(self, node: Node, topic: str = STATUS_TOPIC):
        self._cond = threading.Condition()
        self._book: OrderedDict[str, str] = OrderedDict()
        #: a language node's start id -> the newest request number seen of it
        self._newest: dict[str, int] = {}
        node.create_subscription(DiagnosticStatus, topic, self._on_status, STATUS_READER_QOS)

    @staticmethod
    def _split(request: str) -> tuple[str, int]:
        start, _, k = request.rpartition("-")
        return (start, int(k)) if k.isdigit() else ("", -1)

    def _on_status(self, msg: DiagnosticStatus) -> None:
        v = status_values(msg)
        request, sentence = v.get(REQUEST_KEY, ""), v.get(SENTENCE_KEY, "")
        if msg.name == LANGUAGE_NODE:
            with self._cond:
                for r in status_requests(v):
                    start, k = self._split(r)
                    if start and k > self._newest.get(start, -1):
                        self._newest[start] = k
                        if len(self._newest) > 100:  # restarted language nodes: keep the recent ones
                            del self._newest[next(iter(self._newest))]
        if request and (sentence or msg.name == LANGUAGE_NODE):
            self.add(request, sentence)

    def add(self, request: str, sentence: str) -> None:
        with self._cond:
            self._book[request] = sentence
            self._book.move_to_end(request)
            while len(self._book) > self.SIZE:
                self._book.popitem(last=False)
            self._cond.notify_all()

    def sentence(self, request: str, wait: float = 0.0) -> str:
        """The request's sentence; "" for no request, or one not learnt (within ``wait`` s)."""
        if not request:
            return ""
        start, k = self._split(request)
        with self._cond:
            if request not in self._book and k > self._newest.get(start, k):  # it may still come
                self._cond.wait_for(lambda: request in self._book, timeout=wait)
            return self._book.get(request, "")

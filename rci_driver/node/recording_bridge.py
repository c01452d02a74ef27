"""What the node's session bag holds besides the loop: every message the node publishes, every
service call and action goal with its answer, and the node's log lines — through one object, so
the node's parts create publishers and callbacks as usual and carry no recorder code.

Recording off (`SessionBag(node, None)`): the plain rclpy publisher and the callbacks are handed
back unchanged; nothing is added anywhere. Recording on: a publisher serializes each message
once (recording.serialize: exact CDR), publishes those bytes and queues the same bytes for the
bag under the topic's full name and offered QoS; a service or action callback queues request
(goal) and response (result) on /rci/service_calls when it returns; the node's logger
(`SessionLog`) queues every line it emits for /rosout. A Recorder write only appends to a bounded
queue (a full queue drops and counts), so the publisher thread never waits for the disk.
"""

from __future__ import annotations

import inspect
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from rclpy.impl import rcutils_logger

from rci_driver.recording import Recorder, profile_of, qos_yaml, serialize
from rci_driver.recording.schema import type_name_of

BACKLOG = 1000  # log lines kept from before the recorder opens

# rclpy finds a log call's site (for its throttle/once filters and the console line) by walking
# up the stack past its own files; this one must be skipped too.
rcutils_logger._internal_callers.append(os.path.realpath(__file__))


@dataclass(frozen=True, slots=True)
class LogLine:
    """One line the node logged, kept until the recorder opens."""

    level: int
    text: str
    name: str
    t_ns: int

    def write_to(self, recorder: Recorder) -> None:
        recorder.write_log(self.level, self.text, self.name, self.t_ns)


class SessionLog(rcutils_logger.RcutilsLogger):
    """The node's logger: logs exactly as rclpy's does, and hands each line that passed the
    filters (level, throttle, once) to the bag. Lines logged before `attach` are kept (up to
    BACKLOG) and written then with their own times; attach(None) discards them."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self._lock = threading.Lock()
        self._recorder: Recorder | None = None
        self._backlog: list[LogLine] | None = []

    @classmethod
    def install(cls, node) -> SessionLog:
        """The node's SessionLog, installed on first use (Node.get_logger() returns _logger)."""
        log = node.get_logger()
        if not isinstance(log, cls):
            log = cls(log.name)
            node._logger = log
        return log

    def attach(self, recorder: Recorder | None) -> None:
        with self._lock:
            backlog, self._backlog = self._backlog or [], None
            self._recorder = recorder
            if recorder is not None:
                for line in backlog:
                    line.write_to(recorder)

    def log(self, message, severity, **kwargs) -> bool:
        name = kwargs.get("name", self.name)
        if not super().log(message, severity, **kwargs):
            return False
        line = LogLine(int(severity), str(message), name, time.time_ns())
        with self._lock:  # in order with the backlog
            if self._recorder is not None:
                line.write_to(self._recorder)
            elif self._backlog is not None and len(self._backlog) < BACKLOG:
                self._backlog.append(line)
        return True


class RecordedPublisher:
    """An rclpy publisher whose every message also goes into the bag, as the bytes published."""

    def __init__(self, pub, recorder: Recorder) -> None:
        self.pub = pub
        self.recorder = recorder
        self.topic_name = recorder.add_topic(pub.topic_name, type_name_of(pub.msg_type),
                                             qos_yaml([profile_of(pub.qos_profile)]))

    def publish(self, msg) -> None:
        """msg: a message, or its CDR bytes (as rclpy's publish takes them)."""
        data = msg if isinstance(msg, bytes) else serialize(msg)
        self.pub.publish(data)  # rclpy publishes bytes as the serialized message
        self.recorder.write(self.topic_name, data)

    def __getattr__(self, name: str):
        return getattr(self.pub, name)


class SessionBag:
    """The node's view of its recorder (None: recording off)."""

    def __init__(self, node, recorder: Recorder | None) -> None:
        self.node = node
        self.recorder = recorder
        self._dropped_reported = 0
        SessionLog.install(node).attach(recorder)

    def publisher(self, msg_type, topic: str, qos):
        """node.create_publisher(msg_type, topic, qos), recorded when recording is on."""
        pub = self.node.create_publisher(msg_type, topic, qos)
        return pub if self.recorder is None else RecordedPublisher(pub, self.recorder)

    def service(self, name: str, callback):
        """A service callback (plain or async) that records each call when it has answered."""
        if self.recorder is None:
            return callback
        return self._recorded(self.node.resolve_service_name(name), callback,
                              lambda request, _response: request)

    def action(self, name: str, execute):
        """An action's execute callback that records goal and result when the goal ends."""
        if self.recorder is None:
            return execute
        return self._recorded(self.node.resolve_topic_name(name), execute,
                              lambda goal_handle: goal_handle.request)

    def _recorded(self, name: str, callback, request_of):
        """callback as an async callback (rclpy awaits those in place) that records the request
        and the answer as one call of `name` once the answer is there."""
        rec = self.recorder

        async def recorded(*args):
            out = callback(*args)
            if inspect.isawaitable(out):
                out = await out
            rec.write_service(name, request_of(*args), out)
            return out
        return recorded

    def status(self) -> dict:
        """The figures for the diagnostics' recording status."""
        rec = self.recorder
        if rec is None:
            return {"enabled": False}
        s = rec.stats()
        since = s["dropped"] - self._dropped_reported
        self._dropped_reported = s["dropped"]
        return {"enabled": True, "path": str(rec.path), "written": s["written"],
                "dropped": s["dropped"], "dropped since last": since, "queue": s["queued"],
                "queue limit": rec.queue_limit, "ring lost": s["ring_lost"], "bytes": s["bytes"],
                "error": "" if rec.error is None else f"{type(rec.error).__name__}: {rec.error}"}

    def close(self) -> Path | None:
        """Close the bag (the bag folder, or None when recording is off)."""
        if self.recorder is None:
            return None
        path = self.recorder.close()
        SessionLog.install(self.node).attach(None)  # later lines: console and /rosout only
        return path


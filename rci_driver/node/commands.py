"""Command topics of the controller plugins: message -> validated setpoint -> real-time process.

Each plugin's command_topics() are subscribed at start (all plugins, so the topics exist before a
switch). A message for a controller that is not active, or one its converter refuses (length,
NaN, limits), is dropped with a throttled warning and counted in diagnostics. Timed sequences
(a JointTrajectory sampled by its converter) are played out in time by one player thread; any
new command for the controller replaces what is playing.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from rci_driver.controllers.base import TopicContext
from rci_driver.errors import RciError


class TrajectoryPlayer:
    """Plays [(t, values)] into a sink in time; play() replaces, cancel() stops."""

    def __init__(self, sink) -> None:
        self.sink = sink
        self._cond = threading.Condition()
        self._plan: list | None = None
        self._gen = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="rci-trajectory", daemon=True)
        self._thread.start()

    def play(self, plan: list) -> None:
        with self._cond:
            self._plan = plan
            self._gen += 1
            self._cond.notify_all()

    def cancel(self) -> None:
        self.play(None)

    @property
    def playing(self) -> bool:
        return self._plan is not None

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._plan is not None or self._closed)
                if self._closed:
                    return
                plan, gen = self._plan, self._gen
            t0 = time.monotonic()
            for t, values in plan:
                with self._cond:
                    delay = t0 + t - time.monotonic()
                    if delay > 0:
                        self._cond.wait_for(lambda g=gen: self._gen != g or self._closed, delay)
                    if self._gen != gen or self._closed:
                        break
                self.sink(values)
            with self._cond:
                if self._gen == gen:
                    self._plan = None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._thread.join(1.0)


class CommandRouter:
    def __init__(self, driver) -> None:
        self.driver = driver
        self.player = TrajectoryPlayer(self._send)
        self.subscriptions = []
        self.topics: dict[str, list] = {}
        d = driver
        for name, info in d.plugins.items():
            ctx = TopicContext(d.spec, d.plugin_params[name], tuple(d.joint_names),
                               d.cfg["base_frame"])
            try:
                topics = info.cls.command_topics(ctx)
            except Exception as e:  # noqa: BLE001 - a broken plugin must not stop the node
                d.log.error(f"controller {name}: command_topics() failed: {e}")
                continue
            self.topics[name] = topics
            for topic in topics:
                sub = d.node.create_subscription(
                    topic.msg_type, topic.topic,
                    lambda msg, n=name, t=topic: self._on_message(n, t, msg), 10)
                self.subscriptions.append(sub)

    def _send(self, values: np.ndarray) -> None:
        self.driver.manager.set_setpoint(values)

    def _on_message(self, name: str, topic, msg) -> None:
        d = self.driver
        m = d.manager
        if m.current != name or not m.running:
            d.drop(f"{topic.topic}: {name} is not the active controller (active: "
                   f"{m.current if m.running else 'none'})")
            return
        try:
            if topic.apply is not None:
                topic.apply(d.robot, msg)
                return
            out = topic.convert(msg)
        except (ValueError, RciError) as e:
            d.drop(f"{topic.topic}: {e}")
            return
        if isinstance(out, list):
            self.player.play(out)
        else:
            self.player.cancel()
            self._send(np.asarray(out, dtype=float))

    def close(self) -> None:
        self.player.close()

"""Replay a recorded session: publish its topics with their recorded timing, or re-drive the
simulated controller with its recorded command stream.

    python -m rci_driver.tools.replay <bag> [--rate R] [--topics T ...] [--start S] [--loop]
    python -m rci_driver.tools.replay <bag> --into-sim [--tolerance RAD]

Any bag `ros2 bag play` plays (MCAP, ros2 profile) works: messages go out as recorded bytes, on
publishers with the recorded QoS. Timing is kept against the wall clock from the first message
(never drifting: each message is due at start + (t - t0) / rate). Progress goes to stderr on one
line; Ctrl-C stops cleanly (exit code 130).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import threading
import time
from pathlib import Path

from rci_driver.recording import bagread

INTERRUPTED = 130
TEARDOWN_S = 10.0  # s: what a finished replay waits for rclpy's teardown
VOLATILE_DEPTH = 100  # publisher history for volatile topics (the recorded depth may be 5 or 10)


def message_class(msgtype: str):
    """The rclpy class of 'pkg/msg/Type', or None when its package is not installed."""
    pkg, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        return None


def qos_of(connection):
    """The recorded offered QoS of a rosbags connection as an rclpy QoSProfile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    profiles = getattr(connection.ext, "offered_qos_profiles", None) or []
    if not profiles:
        return QoSProfile(depth=10)
    p = profiles[0]
    best_effort = any(x.reliability.name == "BEST_EFFORT" for x in profiles)
    latched = all(x.durability.name == "TRANSIENT_LOCAL" for x in profiles)
    keep_all = p.history.name == "KEEP_ALL"
    depth = max(1, int(p.depth or 10))
    if not latched:  # a deeper send queue only spares a slow reliable subscriber losses
        depth = max(depth, VOLATILE_DEPTH)
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class Progress:
    """One line on stderr: a bar, bag time, rate, messages; at most 5 updates a second."""

    def __init__(self, total_s: float, rate: float, enabled: bool = True) -> None:
        self.total = max(total_s, 1e-9)
        self.rate = rate
        self.enabled = enabled
        self._next = 0.0

    def update(self, done_s: float, count: int, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (now < self._next and not force):
            return
        self._next = now + 0.2
        share = min(1.0, max(0.0, done_s / self.total))
        bar = "#" * int(share * 30)
        sys.stderr.write(f"\r[{bar:<30}] {done_s:7.2f}/{self.total:.2f} s  x{self.rate:g}  "
                         f"{count} msgs ")
        sys.stderr.flush()

    def end(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _select(reader, topics: list[str] | None) -> list:
    conns = list(reader.connections)
    if topics:
        wanted = {t if t.startswith("/") else "/" + t for t in topics}
        unknown = wanted - {c.topic for c in conns}
        if unknown:
            raise SystemExit(f"replay: no topic {', '.join(sorted(unknown))} in the bag "
                             f"(it has {', '.join(sorted({c.topic for c in conns}))})")
        conns = [c for c in conns if c.topic in wanted]
    return conns


def _wait_for_subscribers(publishers: dict, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(p.get_subscription_count() > 0 for p in publishers.values()):
            return
        time.sleep(0.05)


def _flush(publishers: dict, timeout: float = 2.0) -> None:
    """Let reliable subscribers receive the last messages before the publishers go away."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout
    for p in publishers.values():
        left = max(0.0, deadline - time.monotonic())
        p.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def play(bag, rate: float = 1.0, topics: list[str] | None = None, start: float = 0.0,
         loop: bool = False, progress: bool = True, delay: float = 0.0,
         wait_subscribers: float = 0.0, node_name: str = "rci_replay") -> int:
    """Publish the bag's messages at their recorded times / rate. Returns messages published."""
    if not rate > 0:
        raise ValueError(f"--rate {rate!r} must be > 0")
    if start < 0:
        raise ValueError(f"--start {start!r} must be >= 0 s")
    import rclpy

    rclpy.init()
    node = rclpy.create_node(node_name)
    published, code = 0, 1
    bar = None
    try:
        with bagread.open_reader(bag) as reader:
            conns = _select(reader, topics)
            publishers, skipped = {}, []
            for c in conns:
                if c.topic in publishers:
                    continue
                cls = message_class(c.msgtype)
                if cls is None:
                    skipped.append(f"{c.topic} ({c.msgtype})")
                    continue
                publishers[c.topic] = node.create_publisher(cls, c.topic, qos_of(c))
            if skipped:
                print(f"replay: not published (type not installed): {', '.join(skipped)}",
                      file=sys.stderr)
            conns = [c for c in conns if c.topic in publishers]
            if wait_subscribers > 0:
                _wait_for_subscribers(publishers, wait_subscribers)
            if delay > 0:
                time.sleep(delay)
            t0 = reader.start_time + int(start * 1e9)
            bar = Progress((reader.end_time - t0) * 1e-9, rate, progress)
            while True:
                wall0 = time.monotonic()
                for c, t, raw in reader.messages(connections=conns, start=t0):
                    due = wall0 + (t - t0) * 1e-9 / rate
                    wait = due - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    publishers[c.topic].publish(raw if isinstance(raw, bytes) else bytes(raw))
                    published += 1
                    bar.update((t - t0) * 1e-9, published)
                bar.update(bar.total, published, force=True)
                if not loop:
                    break
            _flush(publishers)
            code = 0
    except KeyboardInterrupt:
        code = INTERRUPTED
        raise
    finally:
        if bar is not None:
            bar.end()
        # said before the teardown, which a user need not wait for
        print(f"replay: published {published} messages", file=sys.stderr, flush=True)
        _bounded_teardown(node, rclpy, code)
    return published


def _bounded_teardown(node, rclpy, code: int, timeout: float = TEARDOWN_S) -> None:
    """destroy_node and shutdown, given at most `timeout` s: DDS participant teardown is known to
    hang now and then (Fast-DDS#235, rclpy#456), and a finished replay must still exit."""
    def teardown() -> None:
        node.destroy_node()
        rclpy.try_shutdown()

    worker = threading.Thread(target=teardown, name="replay-teardown", daemon=True)
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        print(f"replay: the ROS teardown did not finish within {timeout:g} s; exiting without it",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(code)  # the exit code the replay would have had


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rci_driver.tools.replay",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("bag", type=Path, help="bag folder (with metadata.yaml) or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    p.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag")
    p.add_argument("--loop", action="store_true", help="play again from the start, until Ctrl-C")
    p.add_argument("--delay", type=float, default=0.0, metavar="S",
                   help="wait S seconds after creating the publishers (discovery)")
    p.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds until every topic has a subscriber")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--into-sim", action="store_true",
                   help="re-drive a simulated controller with the recorded joint commands and "
                        "compare the measured joints with the recorded ones")
    p.add_argument("--model", help="--into-sim: the arm (default: the one the bag recorded)")
    p.add_argument("--tolerance", type=float, default=None, metavar="RAD",
                   help="--into-sim: largest joint error accepted (default "
                        "intosim.DEFAULT_TOLERANCE)")
    a = p.parse_args(argv)
    if not a.bag.exists():
        print(f"replay: {a.bag}: no such bag", file=sys.stderr)
        return 2
    try:
        if a.into_sim:
            from rci_driver.tools import intosim

            tol = intosim.DEFAULT_TOLERANCE if a.tolerance is None else a.tolerance
            result = intosim.replay_into_sim(a.bag, model=a.model)
            print(result.text(tol))
            return 0 if result.max_error <= tol else 1
        play(a.bag, a.rate, a.topics, a.start, a.loop, not a.quiet, a.delay,
                 a.wait_subscribers)
        return 0
    except KeyboardInterrupt:
        print("\nreplay: stopped (Ctrl-C)", file=sys.stderr)
        return INTERRUPTED
    except ValueError as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""A subscriber process that measures topic latency and costs as little as a subscriber can.

The rclpy executor spends 50-100 µs of Python per message on building its wait set; at 2 kHz
(joint_states and robot_state at 1 kHz) a subscriber through it took 80 % of a core here, on the
same two cores as the node it measured. This process waits on a wait set of its raw
subscriptions only and takes every message ready, keeping per message: the time it took it
(time.time()), the header stamp (read from the CDR bytes), the DDS reception time (rmw's
received_timestamp) and the time the node's DDS writer sent it (source_timestamp). `received -
stamp` is the node's latency as delivered, `source - stamp` the part of it in the node (from the
loop's receipt to the publish); `taken - stamp` adds this process's own wake-up.

Run by bench_node (TopicProbe); commands on stdin, one per line: `clear` (forget what was
received), `dump PATH` (write the samples to PATH as .npz, then print `ok`), EOF ends it.

    python bench/topic_probe.py TOPIC TYPE [TOPIC TYPE ...]     (TYPE: pkg/msg/Name)
"""

from __future__ import annotations

import importlib
import struct
import sys
import threading
import time

import numpy as np

_STAMP = struct.Struct("<iI")  # the header stamp, after the 4-byte CDR encapsulation header


class Samples:
    def __init__(self) -> None:
        self.taken: list[float] = []
        self.stamp: list[float] = []
        self.received: list[int] = []
        self.source: list[int] = []

    def arrays(self, prefix: str) -> dict[str, np.ndarray]:
        n = min(len(self.taken), len(self.stamp), len(self.received), len(self.source))
        return {prefix + "taken": np.array(self.taken[:n]),
                prefix + "stamp": np.array(self.stamp[:n]),
                prefix + "received": np.array(self.received[:n], dtype=np.int64) * 1e-9,
                prefix + "source": np.array(self.source[:n], dtype=np.int64) * 1e-9}


def message_type(name: str):
    pkg, _, cls = name.rpartition("/")
    return getattr(importlib.import_module(pkg.replace("/", ".")), cls)


def main() -> None:
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    args = sys.argv[1:]
    topics = [(args[i], message_type(args[i + 1])) for i in range(0, len(args), 2)]
    rclpy.init()
    node = rclpy.create_node("topic_probe")
    subs = [node.create_subscription(t, name, lambda _m: None, 100, raw=True)
            for name, t in topics]
    samples = {name: Samples() for name, _ in topics}
    stop = threading.Event()

    def commands() -> None:
        for line in sys.stdin:
            word, _, rest = line.strip().partition(" ")
            if word == "clear":
                for name in samples:
                    samples[name] = Samples()
            elif word == "dump":
                out = {}
                for i, (name, _) in enumerate(topics):
                    out.update(samples[name].arrays(f"t{i}_"))
                np.savez(rest, **out)
                print("ok", flush=True)
        stop.set()

    threading.Thread(target=commands, daemon=True).start()
    ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
    handles = [(s.handle, s.msg_type, name) for s, (name, _) in zip(subs, topics, strict=True)]
    print("ready", flush=True)
    unpack, now = _STAMP.unpack_from, time.time
    while not stop.is_set():
        ws.clear_entities()
        for h, _, _ in handles:
            ws.add_subscription(h)
        ws.wait(50_000_000)
        for h, t, name in handles:
            s = samples[name]
            while True:
                got = h.take_message(t, True)
                if got is None:
                    break
                data, info = got
                s.taken.append(now())
                sec, nsec = unpack(data, 4)
                s.stamp.append(sec + nsec * 1e-9)
                s.received.append(info["received_timestamp"])
                s.source.append(info["source_timestamp"])
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()

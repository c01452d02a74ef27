"""Recorder: one driver session into one MCAP bag that rosbag2 can play and rosbags can read.

    rec = Recorder("~/rci_sessions", "pick_test", model="xMatePro7")
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    rec.write("/joint_states", msg, t_ns)              # an rclpy message or CDR bytes
    rec.write_loop_records(records)                     # RealtimeProcess.read_log() batches
    rec.close()

Nothing here blocks its caller: every write goes into a bounded queue that a writer thread
drains; a full queue drops the write and counts it (`dropped`, also stored in the bag at close).
The writer finishes a chunk at least every `flush_interval` s (and fsyncs; 2 x flush_interval
when nudged drains keep stopping short, see nudge), so a process killed hard loses only its last
chunk: `python -m rci_driver.tools.recover <bag>` reads the rest.
"""

from __future__ import annotations

import atexit
import dataclasses
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import yaml
from mcap.writer import CompressionType, Writer

from rci_driver.numeric import records_copy
from rci_driver.recording import bagmeta, cdrsize, schema
from rci_driver.recording.items import AddTopic, Item, JointSlots, LoopBatch, Message, Metadata
from rci_driver.recording.loopcycle import LoopCycleEncoder

LOOP_TOPIC = "/rci/loop"
SERVICE_TOPIC = "/rci/service_calls"
PARAMETERS_TOPIC = "/rci/parameters"
ROBOT_MODEL_TOPIC = "/rci/robot_model"
ROSOUT_TOPIC = "/rosout"
STRING_TYPE = "std_msgs/msg/String"
LOOP_TYPE = "rci_msgs/msg/LoopCycle"
SERVICE_TYPE = "rci_msgs/msg/ServiceCall"
LOG_TYPE = "rcl_interfaces/msg/Log"
RECORDER_METADATA = "rci_recorder"  # MCAP metadata record with the recorder's counters
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE}
LIBRARY = "rci_driver.recording"
# the same text as yaml.SafeDumper's, libyaml's emitter when PyYAML has it: 2.6x faster (a
# goal's request and result are written from the executor's thread, the GIL held)
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
MIN_SLICE = 0.0005  # s: a nudged drain writes at least this long, whatever its `until`


def to_plain(value):
    """Messages, dataclasses and numpy values -> plain lists/dicts/scalars (for YAML)."""
    if hasattr(value, "get_fields_and_field_types"):
        return {k: to_plain(getattr(value, k)) for k in value.get_fields_and_field_types()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): to_plain(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return [to_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def one_line_yaml(value) -> str:
    return yaml.dump(to_plain(value), Dumper=_DUMPER, default_flow_style=True, width=1 << 30,
                     sort_keys=False).strip()


def service_type_of(request_msg) -> str:
    """'pkg/srv/Type' of an rclpy service request (or response) instance, 'pkg/action/Type' of
    an action goal (or result); '' if neither."""
    cls = type(request_msg)
    parts = cls.__module__.split(".")
    name = cls.__name__.rsplit("_", 1)[0]
    kind = parts[1] if len(parts) > 1 else ""
    return f"{parts[0]}/{kind}/{name}" if kind in ("srv", "action") else ""


def session_folder(parent: Path, name: str) -> Path:
    """`<parent>/<YYYY-mm-dd_HH-MM-SS>_<name>`, with _2, _3 ... if that exists already."""
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    base = Path(parent).expanduser() / f"{stamp}_{name}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}_{k}")
    return path


class Recorder:
    """Writes one session; see the module docstring. Thread-safe writers, one writer thread."""

    def __init__(self, folder, session_name: str | None = None, compression: str = "zstd",
                 chunk_size: int = 1 << 20, queue_limit: int = 20_000,
                 flush_interval: float = 0.5, fsync: bool = True, model: str | None = None,
                 frame_id: str = "base") -> None:
        """`folder`: where session folders go. `queue_limit`: messages waiting for the writer
        (a loop batch counts its records) before writes are dropped; a message is at most a
        few kB, so the queue holds at most about queue_limit * 2 kB. `model`: the arm, for the
        joint count of the loop records (else write_robot_model sets it; default 7 joints)."""
        if compression not in COMPRESSIONS:
            names = ", ".join(name for name in COMPRESSIONS if name)
            raise ValueError(f"compression {compression!r}: expected one of {names}")
        if queue_limit < 1:
            raise ValueError(f"queue_limit {queue_limit!r} must be >= 1")
        if not (flush_interval > 0):
            raise ValueError(f"flush_interval {flush_interval!r} must be > 0 s")
        name = session_name or "session"
        if not name.replace("-", "").replace("_", "").replace(".", "").isalnum():
            raise ValueError(f"session_name {name!r}: use letters, digits, '-', '_' and '.'")
        self.path = session_folder(Path(folder), name)
        self.path.mkdir(parents=True)
        self.mcap_path = self.path / f"{name}.mcap"
        self.queue_limit = int(queue_limit)
        self.flush_interval = float(flush_interval)
        self.fsync = bool(fsync)
        self.frame_id = frame_id
        self.model = model
        self.dropped = 0  # writes refused because the queue was full (or the writer failed)
        self.ring_lost = 0  # loop records overwritten in the ring before they were read
        self.written = 0  # messages in the file
        self.error: BaseException | None = None
        self.writer_cpu = 0.0  # s of CPU the writer thread used
        self._lock = threading.Lock()
        self._queue: deque[Item] = deque()
        self._pending = 0
        self._topics: dict[str, tuple[str, str]] = {}  # name -> (type, qos) as accepted
        self._encoder = LoopCycleEncoder(self._slots(model), frame_id)
        self._closing = False
        self._closed = threading.Event()
        self._wake = threading.Event()
        self._until = math.inf  # the time (monotonic) the drain a nudge asked for ends by
        self._carry: deque[tuple[Item, tuple | None]] = deque()  # taken, not yet written
        self._file = open(self.mcap_path, "wb")  # noqa: SIM115 - closed by close()
        self._mcap = Writer(self._file, chunk_size=int(chunk_size),
                            compression=COMPRESSIONS[compression])
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._info = bagmeta.BagInfo(self.mcap_path.name)
        self._channels: dict[str, tuple[int, bagmeta.TopicInfo]] = {}
        self._schemas: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="rci-recorder", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    # -- set-up -----------------------------------------------------------------------------
    @staticmethod
    def _slots(model: str | None):
        if model is None:
            return range(7)
        from rci_driver.spec import load_spec

        return load_spec(model).wire_slots

    def add_topic(self, topic: str, type_name: str, qos_yaml: str | list = "") -> str:
        """Declare a topic ('pkg/msg/Type'); `qos_yaml` is its offered QoS (bagmeta.QOS_*,
        '' = reliable, volatile, keep_last 10). Returns the topic's full name. Raises
        SchemaError for an unknown type, ValueError for a conflicting re-declaration."""
        name = topic if topic.startswith("/") else "/" + topic
        type_name = schema.normalize_type(type_name)
        schema.schema_text(type_name)  # fail here, in the caller, when the type is unknown
        qos = bagmeta.qos_yaml(qos_yaml) if isinstance(qos_yaml, list) else (
            qos_yaml.strip() or bagmeta.QOS_DEFAULT)
        bagmeta.parse_qos(qos)
        with self._lock:
            known = self._topics.get(name)
            if known is not None:
                if known[0] != type_name:
                    raise ValueError(f"topic {name} was added as {known[0]}, not {type_name}")
                return name
            self._topics[name] = (type_name, qos)
            self._queue.append(AddTopic(name, type_name, qos))
        return name

    # -- writing (any thread; never blocks) ----------------------------------------------------
    def _put(self, item: Message | LoopBatch) -> bool:
        count = item.pending
        with self._lock:
            if self._closing or self.error is not None or \
                    self._pending + count > self.queue_limit:
                self.dropped += count
                return False
            self._pending += count
            self._queue.append(item)
        return True

    def write(self, topic: str, msg, t_ns: int | None = None) -> bool:
        """Queue one message: an rclpy message (serialized here) or its CDR bytes. A topic not
        added yet is added with the message's type (bytes need add_topic first). False when the
        queue was full (the message is dropped and counted)."""
        name = topic if topic.startswith("/") else "/" + topic
        if isinstance(msg, (bytes, bytearray, memoryview)):
            if name not in self._topics:
                raise ValueError(f"topic {name}: call add_topic() before writing bytes to it")
            data = bytes(msg)
        else:
            if name not in self._topics:
                self.add_topic(name, schema.type_name_of(msg))
            data = cdrsize.serialize(msg)
        return self._put(Message(name, time.time_ns() if t_ns is None else int(t_ns), data))

    def write_loop_records(self, records: np.ndarray, lost: int = 0) -> bool:
        """Queue a batch of the real-time loop's LOG_DTYPE records (as RealtimeProcess.read_log
        returns them; copied here) for /rci/loop; `lost` = records the ring overwrote unread."""
        self.ring_lost += int(lost)
        if len(records) == 0:
            return True
        if LOOP_TOPIC not in self._topics:
            self.add_topic(LOOP_TOPIC, LOOP_TYPE, bagmeta.QOS_SENSOR)
        return self._put(LoopBatch(records_copy(records.dtype, records)))

    def write_service(self, name: str, request_msg, response_msg, t_ns: int | None = None,
                      service_type: str = "") -> bool:
        """Queue one answered service call as an rci_msgs/ServiceCall on /rci/service_calls."""
        from rci_msgs.msg import ServiceCall

        t = time.time_ns() if t_ns is None else int(t_ns)
        msg = ServiceCall(service=name, service_type=service_type or service_type_of(request_msg),
                          request_yaml=one_line_yaml(request_msg),
                          response_yaml=one_line_yaml(response_msg),
                          success=bool(getattr(response_msg, "success", True)))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
        if SERVICE_TOPIC not in self._topics:
            self.add_topic(SERVICE_TOPIC, SERVICE_TYPE, qos_yaml=[bagmeta.qos_profile(depth=100)])
        return self.write(SERVICE_TOPIC, msg, t)

    def _write_document(self, topic: str, record: str, value: dict, t_ns: int | None) -> None:
        from std_msgs.msg import String

        plain = to_plain(value)
        if topic not in self._topics:
            self.add_topic(topic, STRING_TYPE, bagmeta.QOS_LATCHED)
        with self._lock:  # never dropped: rare and needed to read the session
            self._queue.append(Metadata(record, {str(k): one_line_yaml(v)
                                                 for k, v in plain.items()}))
        self.write(topic, String(data=yaml.safe_dump(plain, sort_keys=False)), t_ns)

    def write_parameters(self, params: dict, t_ns: int | None = None) -> None:
        """The node's parameters: an MCAP metadata record `parameters` (one YAML value per
        name) and a YAML std_msgs/String on /rci/parameters (latched QoS)."""
        self._write_document(PARAMETERS_TOPIC, "parameters", dict(params), t_ns)

    def write_robot_model(self, spec, t_ns: int | None = None) -> None:
        """The arm's RobotSpec (or a dict of it): metadata record `robot_model` and YAML on
        /rci/robot_model. Sets the loop records' joint count when `wire_slots` is in it."""
        plain = to_plain(spec)
        if not isinstance(plain, dict):
            raise TypeError(f"write_robot_model takes a RobotSpec or a dict, not {type(spec)}")
        if "wire_slots" in plain:
            with self._lock:
                self._queue.append(JointSlots(list(plain["wire_slots"])))
        if plain.get("model"):
            self.model = str(plain["model"])
        self._write_document(ROBOT_MODEL_TOPIC, "robot_model", plain, t_ns)

    def write_log(self, level: int, text: str, name: str = "rci_driver",
                  t_ns: int | None = None) -> bool:
        """One rcl_interfaces/Log on /rosout (level: 10 debug, 20 info, 30 warn, 40 error)."""
        from rcl_interfaces.msg import Log

        t = time.time_ns() if t_ns is None else int(t_ns)
        msg = Log(level=int(level), name=name, msg=text)
        msg.stamp.sec, msg.stamp.nanosec = divmod(t, 1_000_000_000)
        if ROSOUT_TOPIC not in self._topics:
            self.add_topic(ROSOUT_TOPIC, LOG_TYPE,
                           [bagmeta.qos_profile(durability="transient_local", depth=1000)])
        return self.write(ROSOUT_TOPIC, msg, t)

    def nudge(self, until: float = math.inf) -> None:
        """Have the writer thread drain the queue now rather than on its own 50 ms tick, and
        stop by `until` (time.monotonic()), after at least MIN_SLICE of work: what is left
        waits for the next nudge (`behind`). The node's publisher calls this as it goes to
        sleep, with the time it wakes up: the writer holds the GIL in that sleep and not across
        the wake-up, where the publisher would wait for it up to CPython's 5 ms switch
        interval."""
        self._until = until
        self._wake.set()

    @property
    def behind(self) -> bool:
        """Whether items taken from the queue are not written yet: the last drain stopped at its
        `until` (or one is running)."""
        return bool(self._carry)

    # -- the writer thread ------------------------------------------------------------------
    def _channel(self, topic: str) -> int:
        return self._channels[topic][0]

    def _add_channel(self, topic: str, type_name: str, qos: str) -> None:
        sid = self._schemas.get(type_name)
        if sid is None:
            sid = self._mcap.register_schema(type_name, "ros2msg",
                                             schema.schema_text(type_name).encode())
            self._schemas[type_name] = sid
        digest = schema.type_hash(type_name)
        meta = {"offered_qos_profiles": qos}
        if digest:
            meta["topic_type_hash"] = digest
        cid = self._mcap.register_channel(topic, "cdr", sid, meta)
        info = bagmeta.TopicInfo(topic, type_name, qos, digest)
        self._info.topics.append(info)
        self._channels[topic] = (cid, info)

    def _add(self, topic: str, t_ns: int, data: bytes) -> None:
        cid, info = self._channels[topic]
        self._mcap.add_message(cid, t_ns, data, t_ns, info.count)
        info.count += 1
        self._info.add_time(t_ns)
        self.written += 1

    def _handle(self, item: Item, encoded: tuple | None = None) -> None:
        """Write one item; `encoded`: a loop batch's (times, messages), already encoded."""
        match item:
            case Message(topic=topic, t_ns=t_ns, data=data):
                self._add(topic, t_ns, data)
            case LoopBatch(records=records):
                times, messages = encoded or self._encoder.encode(records)
                for t, data in zip(times.tolist(), messages, strict=True):
                    self._add(LOOP_TOPIC, t, data)
            case AddTopic(name=name, type_name=type_name, qos=qos):
                self._add_channel(name, type_name, qos)
            case Metadata(name=name, values=values):
                self._mcap.add_metadata(name, values)
            case JointSlots(slots=slots):
                self._encoder = self._encoder_for(self._encoder, slots)

    def _drain(self, until: float = math.inf) -> bool:
        """Write what is queued, in order, until `until` (but for MIN_SLICE and one item at
        least: a writer always nudged late still gets on). False when it stopped there with
        items left; they stay in _carry, ahead of the queue, for the next drain."""
        until = max(until, time.monotonic() + MIN_SLICE)
        carry = self._carry
        wrote = False
        while True:
            if not carry:
                with self._lock:
                    if not self._queue:
                        return True
                    items = list(self._queue)
                    self._queue.clear()
                try:
                    encoded = self._encode_loops(items)
                except Exception:  # noqa: BLE001 - each batch then meets its error on its own
                    encoded = {}
                carry.extend((item, encoded.get(id(item))) for item in items)
            while carry:
                if wrote and time.monotonic() >= until:
                    return False
                wrote = True
                item, encoded_item = carry.popleft()
                try:
                    self._handle(item, encoded_item)
                finally:
                    if item.pending:
                        with self._lock:
                            self._pending -= item.pending

    def _encode_loops(self, items: list[Item]) -> dict[int, tuple]:
        """The loop batches of one drain (~50 ms of them, one a ms) encoded in one call per run
        between joint-slot changes: numpy's per-call cost, not the records, is what encoding a
        batch of a few records costs. The messages queued between the batches (the published
        topics, one or more a ms) do not end a run. {id(batch): (times, messages)} for runs of
        two or more."""
        out: dict[int, tuple] = {}
        run: list[LoopBatch] = []
        encoder = self._encoder
        for item in [*items, None]:
            if isinstance(item, LoopBatch):
                run.append(item)
                continue
            if item is not None and not isinstance(item, JointSlots):
                continue  # written in queue order by _handle; the encoder stays the same
            if len(run) > 1:
                joined = records_copy(run[0].records.dtype, *(b.records for b in run))
                times, messages = encoder.encode(joined)
                at = 0
                for b in run:
                    k = len(b.records)
                    out[id(b)] = (times[at:at + k], messages[at:at + k])
                    at += k
            run = []
            if isinstance(item, JointSlots):
                encoder = self._encoder_for(encoder, item.slots)
        return out

    def _encoder_for(self, encoder: LoopCycleEncoder, slots: list[int]) -> LoopCycleEncoder:
        """The encoder for these joint slots: `encoder` if it has them, else a new one."""
        if list(encoder.slots) == slots:
            return encoder
        return LoopCycleEncoder(slots, self.frame_id)

    def _flush(self) -> None:
        self._mcap.flush()  # finishes the chunk in progress
        if self.fsync:
            os.fsync(self._file.fileno())

    def _run(self) -> None:
        t_cpu = time.thread_time()
        next_flush = time.monotonic() + self.flush_interval
        try:
            while True:
                self._wake.wait(min(0.05, self.flush_interval))
                self._wake.clear()
                until, self._until = self._until, math.inf
                closing = self._closing
                done = self._drain(math.inf if closing else until)
                now = time.monotonic()
                # the chunk is finished in a drain that got through (its time is the nudger's
                # sleep), or one flush_interval late at the latest
                if now >= next_flush and (done or now >= next_flush + self.flush_interval):
                    self._flush()
                    next_flush = time.monotonic() + self.flush_interval
                self.writer_cpu = time.thread_time() - t_cpu
                if closing:
                    return
        except BaseException as e:  # noqa: BLE001 - disk full etc.: stop writing, say why
            self.error = e
            with self._lock:
                self.dropped += self._pending
                self._pending = 0
                self._queue.clear()
                self._carry.clear()
            print(f"rci_driver recorder: writing {self.mcap_path} failed: "
                  f"{type(e).__name__}: {e}", file=sys.stderr)

    # -- end --------------------------------------------------------------------------------
    @property
    def queued(self) -> int:
        """Messages waiting for the writer thread."""
        return self._pending

    def stats(self) -> dict:
        return {"written": self.written, "dropped": self.dropped, "ring_lost": self.ring_lost,
                "queued": self._pending, "writer_cpu_s": self.writer_cpu,
                "bytes": self.mcap_path.stat().st_size if self.mcap_path.exists() else 0}

    def close(self) -> Path:
        """Write what is queued, the counters and the indexes; metadata.yaml beside the file.
        Returns the bag folder. Safe to call again, from any thread (and called at exit)."""
        with self._lock:
            first = not self._closing
            self._closing = True
        if not first:
            self._closed.wait()
            return self.path
        try:
            self._finish()
        finally:
            self._closed.set()
            atexit.unregister(self.close)
        return self.path

    def _finish(self) -> None:
        self._wake.set()
        self._thread.join()
        if self.error is None:
            counters = {"dropped": str(self.dropped), "ring_lost": str(self.ring_lost),
                        "written": str(self.written), "queue_limit": str(self.queue_limit)}
            self._info.custom = {f"rci_recorder.{k}": v for k, v in counters.items()}
            if self.model:
                self._info.custom["rci_recorder.model"] = self.model
            self._mcap.add_metadata(RECORDER_METADATA, counters)
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": self._info.serialized()})
            self._mcap.finish()
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())
        self._file.close()
        if self.error is None:
            self._info.write_yaml(self.path)

    def close_on_signals(self, signals=(signal.SIGINT, signal.SIGTERM)) -> None:
        """For scripts (call from the main thread): make SIGTERM exit like SIGINT does, by an
        exception (SystemExit(128 + signal); SIGINT stays KeyboardInterrupt, or the handler that
        was installed is called), so `with Recorder(...)` blocks and the exit hook close the
        bag. Closing inside the handler itself could deadlock on a lock the interrupted code
        holds. A ROS node closes the recorder on its own shutdown path instead."""
        for sig in signals:
            previous = signal.getsignal(sig)

            def handler(signum, frame, previous=previous):
                if callable(previous):
                    previous(signum, frame)
                elif signum == signal.SIGINT:
                    raise KeyboardInterrupt
                else:
                    raise SystemExit(128 + signum)

            signal.signal(sig, handler)

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

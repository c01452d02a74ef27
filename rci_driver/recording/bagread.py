"""Reading bags back (rosbags, with the types the bag itself embeds): the loop's cycles as
numpy columns, YAML documents, and plain message lists. Used by replay --into-sim and report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from rci_driver.recording import loopcycle

LOOP_TYPE = "rci_msgs/msg/LoopCycle"
ROBOT_STATE_TYPE = "rci_msgs/msg/RobotState"
HEAVY = ("q", "q_c", "dq_m", "tau_m", "tau_c", "tau_ext_in_base", "pose_m", "pose_c")
LIGHT = ("message_id", "command_sent", "response_ns", "control_command_success_rate",
         "robot_mode", "controller_mode", "motion_generator_mode", "errors")
BLOCK = 50_000  # messages decoded at a time (bounded memory on hour-long bags)


def open_reader(bag):
    """A rosbags AnyReader on a bag folder or .mcap file (opened; use as a context manager)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    return AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY))


def raw_messages(reader, msgtype: str | None = None, topic: str | None = None):
    """[(t_ns, raw bytes)] of the connections of one type or topic, in time order."""
    conns = [c for c in reader.connections
             if (msgtype is None or c.msgtype == msgtype) and (topic is None or c.topic == topic)]
    if not conns:
        return []
    return [(t, bytes(raw)) for _c, t, raw in reader.messages(connections=conns)]


def loop_cycle_count(bag) -> int:
    with open_reader(bag) as reader:
        return sum(c.msgcount for c in reader.connections if c.msgtype == LOOP_TYPE)


def _block(reader, raw: list[bytes], first: int, stride: int) -> dict[str, np.ndarray]:
    arr = loopcycle.decode(raw)
    if arr is not None:
        def get(name):
            return arr[name]
    else:  # another layout (joint count or frame changed): the general, slower path
        msgs = [reader.deserialize(r, LOOP_TYPE) for r in raw]

        def get(name):
            return np.array([np.asarray(getattr(m, name)) for m in msgs])
    keep = np.flatnonzero((first + np.arange(len(raw))) % stride == 0)
    out = {name: np.array(get(name)) for name in LIGHT}
    for name in HEAVY:
        out[name] = np.array(get(name), dtype=float)[keep]
    out["index"] = first + keep
    return out


def loop_cycles(bag, stride: int = 1) -> dict[str, np.ndarray] | None:
    """The /rci/loop cycles (rci_msgs/LoopCycle) as columns, or None when the bag has none.

    Every cycle: t (s since the epoch), message_id, command_sent, response_ns, errors (bool),
    the modes and the success rate. Every `stride`-th cycle (rows `index` of those): q, q_c,
    dq_m, tau_m, tau_c, tau_ext_in_base (n or 6 columns), pose_m, pose_c (16)."""
    parts, times = [], []
    with open_reader(bag) as reader:
        conns = [c for c in reader.connections if c.msgtype == LOOP_TYPE]
        if not conns:
            return None
        raw: list[bytes] = []
        for _c, t, r in reader.messages(connections=conns):
            raw.append(bytes(r))
            times.append(t)
            if len(raw) == BLOCK:
                parts.append(_block(reader, raw, len(times) - len(raw), stride))
                raw = []
        if raw:
            parts.append(_block(reader, raw, len(times) - len(raw), stride))
    cols = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    cols["errors"] = cols["errors"].astype(bool)
    cols["command_sent"] = cols["command_sent"].astype(bool)
    cols["t"] = np.array(times, dtype=np.int64) * 1e-9
    return cols


def robot_states(bag) -> dict[str, np.ndarray] | None:
    """rci_msgs/RobotState messages as the same columns (no response time: -1), or None."""
    with open_reader(bag) as reader:
        raw = raw_messages(reader, ROBOT_STATE_TYPE)
        if not raw:
            return None
        msgs = [reader.deserialize(r, ROBOT_STATE_TYPE) for _t, r in raw]
    cols = {}
    for name, src in (("q", "q"), ("q_c", "q_c"), ("dq_m", "dq_m"), ("tau_m", "tau_m"),
                      ("tau_c", "tau_c"), ("tau_ext_in_base", "tau_ext_in_base"),
                      ("pose_m", "tool_to_base_pos_m"), ("pose_c", "tool_to_base_pos_c"),
                      ("errors", "errors")):
        cols[name] = np.array([np.asarray(getattr(m, src)) for m in msgs], dtype=float)
    for name in ("message_id", "control_command_success_rate", "robot_mode",
                 "controller_mode", "motion_generator_mode"):
        cols[name] = np.array([getattr(m, name) for m in msgs])
    cols["errors"] = cols["errors"].astype(bool)
    cols["command_sent"] = cols["robot_mode"] == 2  # MOVE: a motion was being commanded
    cols["response_ns"] = np.full(len(msgs), -1, dtype=np.int64)
    cols["t"] = np.array([t for t, _r in raw], dtype=np.int64) * 1e-9
    cols["index"] = np.arange(len(msgs))
    return cols


def documents(bag, topic: str) -> list[tuple[int, dict]]:
    """[(t_ns, mapping)] of a std_msgs/String topic holding YAML (parameters, robot model)."""
    with open_reader(bag) as reader:
        raw = raw_messages(reader, "std_msgs/msg/String", topic)
        out = []
        for t, r in raw:
            try:
                value = yaml.safe_load(reader.deserialize(r, "std_msgs/msg/String").data)
            except yaml.YAMLError:
                continue
            if isinstance(value, dict):
                out.append((t, value))
    return out


def messages(bag, msgtype: str) -> list[tuple[int, str, object]]:
    """[(t_ns, topic, message)] of every connection of one type, in time order."""
    with open_reader(bag) as reader:
        conns = [c for c in reader.connections if c.msgtype == msgtype]
        if not conns:
            return []
        return [(t, c.topic, reader.deserialize(raw, msgtype))
                for c, t, raw in reader.messages(connections=conns)]


def recorded_model(bag) -> str | None:
    """The robot model the session recorded (/rci/robot_model, or metadata.yaml custom_data)."""
    from rci_driver.recording.writer import ROBOT_MODEL_TOPIC

    for _t, doc in documents(bag, ROBOT_MODEL_TOPIC):
        if doc.get("model"):
            return str(doc["model"])
    from rci_driver.recording import bagmeta

    folder = Path(bag) if Path(bag).is_dir() else Path(bag).parent
    info = bagmeta.read_yaml(folder) or {}
    return (info.get("custom_data") or {}).get("rci_recorder.model")

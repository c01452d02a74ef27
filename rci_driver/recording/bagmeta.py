"""rosbag2's bag description: QoS profiles as rosbag2 writes them, and metadata.yaml version 9
(also embedded in the MCAP as the `rosbag2` metadata record, without its top-level key).

Shared by the writer and by recover, which rebuilds it from a damaged file's channels.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import yaml

VERSION = 9
ROS_DISTRO = "jazzy"
_TIME0 = {"sec": 0, "nsec": 0}  # rmw's "default" (unset) duration


def qos_profile(reliability: str = "reliable", durability: str = "volatile",
                history: str = "keep_last", depth: int = 10) -> dict:
    """One offered QoS profile in the version-9 form (policy names in lower case)."""
    choices = {"reliability": ("reliable", "best_effort", "system_default"),
               "durability": ("volatile", "transient_local", "system_default"),
               "history": ("keep_last", "keep_all", "system_default")}
    for name, value in (("reliability", reliability), ("durability", durability),
                        ("history", history)):
        if value not in choices[name]:
            raise ValueError(f"QoS {name} {value!r}: expected one of {', '.join(choices[name])}")
    return {"history": history, "depth": int(depth), "reliability": reliability,
            "durability": durability, "deadline": dict(_TIME0), "lifespan": dict(_TIME0),
            "liveliness": "automatic", "liveliness_lease_duration": dict(_TIME0),
            "avoid_ros_namespace_conventions": False}


def profile_of(qos) -> dict:
    """The version-9 form of a live QoS profile (an rclpy QoSProfile, read by attribute only:
    no rclpy import here). Policies rosbag2 cannot name become system_default."""
    def policy(value, choices: tuple[str, ...]) -> str:
        name = getattr(value, "name", str(value)).lower()
        return name if name in choices else "system_default"

    return qos_profile(policy(qos.reliability, ("reliable", "best_effort")),
                       policy(qos.durability, ("volatile", "transient_local")),
                       policy(qos.history, ("keep_last", "keep_all")), int(qos.depth))


def qos_yaml(profiles: list[dict]) -> str:
    """The channel-metadata form of offered_qos_profiles: a YAML list, as a string."""
    return yaml.safe_dump(profiles, default_flow_style=False, sort_keys=False).strip()


QOS_DEFAULT = qos_yaml([qos_profile()])
QOS_LATCHED = qos_yaml([qos_profile(durability="transient_local", depth=1)])
QOS_SENSOR = qos_yaml([qos_profile(reliability="best_effort", depth=5)])


def parse_qos(text: str | list) -> list[dict]:
    """offered_qos_profiles text (or list) -> a list of profile dicts ('' -> [])."""
    if isinstance(text, list):
        return text
    if not text.strip():
        return []
    value = yaml.safe_load(text)
    if not isinstance(value, list) or not all(isinstance(p, dict) for p in value):
        raise ValueError(f"offered_qos_profiles must be a YAML list of profiles, got {text!r}")
    return value


@dataclass
class TopicInfo:
    name: str
    type: str
    qos: str  # YAML text (channel metadata)
    type_hash: str = ""
    count: int = 0


@dataclass
class BagInfo:
    """What metadata.yaml says about one bag of one MCAP file."""

    file_name: str
    topics: list[TopicInfo] = field(default_factory=list)
    start_ns: int = 0
    end_ns: int = 0
    custom: dict[str, str] = field(default_factory=dict)

    def add_time(self, t_ns: int) -> None:
        if not self.start_ns and not self.end_ns:
            self.start_ns = self.end_ns = t_ns
        else:
            self.start_ns = min(self.start_ns, t_ns)
            self.end_ns = max(self.end_ns, t_ns)

    def information(self) -> dict:
        """The `rosbag2_bagfile_information` mapping (version 9)."""
        count = sum(t.count for t in self.topics)
        duration = {"nanoseconds": max(0, self.end_ns - self.start_ns)}
        start = {"nanoseconds_since_epoch": self.start_ns}
        return {
            "version": VERSION,
            "storage_identifier": "mcap",
            "duration": duration,
            "starting_time": start,
            "message_count": count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type,
                                    "serialization_format": "cdr",
                                    "offered_qos_profiles": parse_qos(t.qos),
                                    "type_description_hash": t.type_hash},
                 "message_count": t.count}
                for t in self.topics],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{"path": self.file_name, "starting_time": dict(start),
                       "duration": dict(duration), "message_count": count}],
            "custom_data": dict(self.custom) or None,
            "ros_distro": ROS_DISTRO,
        }

    def serialized(self) -> str:
        """The `serialized_metadata` value of the MCAP `rosbag2` metadata record."""
        return yaml.safe_dump(self.information(), sort_keys=False).strip()

    def write_yaml(self, folder: Path) -> Path:
        """metadata.yaml in `folder`, replaced atomically."""
        path = Path(folder) / "metadata.yaml"
        tmp = path.with_suffix(".yaml.tmp")
        tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": self.information()},
                                      sort_keys=False))
        os.replace(tmp, path)
        return path


def read_yaml(folder: Path) -> dict | None:
    """A bag folder's metadata.yaml information mapping, or None when there is none."""
    path = Path(folder) / "metadata.yaml"
    if not path.is_file():
        return None
    data = yaml.safe_load(path.read_text()) or {}
    return data.get("rosbag2_bagfile_information")


def mcap_files(bag: Path) -> list[Path]:
    """The MCAP files of a bag: the file itself, or those a folder's metadata.yaml lists (or,
    without one, every *.mcap in it)."""
    bag = Path(bag)
    if bag.is_file():
        return [bag]
    if not bag.is_dir():
        raise FileNotFoundError(f"{bag}: no such bag (a folder or an .mcap file)")
    info = read_yaml(bag)
    if info and info.get("relative_file_paths"):
        files = [bag / p for p in info["relative_file_paths"]]
        missing = [str(p) for p in files if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"{bag}/metadata.yaml lists missing files: {missing}")
        return files
    files = sorted(bag.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{bag}: no .mcap file in the folder")
    return files

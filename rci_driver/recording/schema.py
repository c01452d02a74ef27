"""ros2msg schemas and RIHS01 type hashes for the MCAP `ros2` profile, from the installed
interface files (`<prefix>/share/<pkg>/msg/<Type>.msg` and `.json`).

rosbag2 and Foxglove decode a channel from its schema text alone: the type's `.msg` file, then
for each type it uses (depth first, each once) a line of 80 '=', `MSG: pkg/Type` and that
type's `.msg` text. The hash is the one rosidl generated into `<Type>.json`.
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path

PRIMITIVES = frozenset((
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
))
SEPARATOR = "=" * 80
_ARRAY = re.compile(r"\[[^\]]*\]$")


class SchemaError(LookupError):
    """A message type whose definition cannot be found or understood."""


def normalize_type(type_name: str) -> str:
    """'pkg/Type' or 'pkg/msg/Type' -> 'pkg/msg/Type'; anything else is a SchemaError."""
    parts = type_name.strip().split("/")
    if len(parts) == 2 and all(parts):
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and all(parts) and parts[1] == "msg":
        return "/".join(parts)
    raise SchemaError(f"type name {type_name!r}: expected 'pkg/msg/Type' (or 'pkg/Type')")


def type_name_of(msg_or_class) -> str:
    """'pkg/msg/Type' of an rclpy message instance or class (e.g. sensor_msgs/msg/JointState)."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or parts[1] != "msg":
        raise SchemaError(f"{cls.__module__}.{cls.__name__} is not a ROS message class")
    return f"{parts[0]}/msg/{cls.__name__}"


def prefixes() -> list[Path]:
    """Where share/<pkg> is looked for: AMENT_PREFIX_PATH, then this Python's prefix."""
    out = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    out.append(Path(sys.prefix))
    return out


def interface_file(type_name: str, suffix: str) -> Path:
    pkg, kind, name = normalize_type(type_name).split("/")
    for prefix in prefixes():
        path = prefix / "share" / pkg / kind / f"{name}{suffix}"
        if path.is_file():
            return path
    where = ", ".join(str(p) for p in prefixes())
    raise SchemaError(f"{type_name}: no share/{pkg}/{kind}/{name}{suffix} under {where} "
                      "(is the package installed and AMENT_PREFIX_PATH set?)")


def dependencies(text: str, package: str) -> list[str]:
    """The message types a .msg text uses, in order of first use ('pkg/msg/Type')."""
    out: list[str] = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        base = _ARRAY.sub("", line.split()[0]).split("<=")[0]
        if base in PRIMITIVES:
            continue
        full = normalize_type(base if "/" in base else f"{package}/{base}")
        if full not in out:
            out.append(full)
    return out


@cache
def msg_text(type_name: str) -> str:
    return interface_file(type_name, ".msg").read_text()


@cache
def schema_text(type_name: str) -> str:
    """The ros2msg schema of `type_name`: its .msg text and its dependencies' (depth first)."""
    root = normalize_type(type_name)
    parts = [msg_text(root)]
    seen = {root}

    def visit(name: str) -> None:
        for dep in dependencies(msg_text(name), name.split("/")[0]):
            if dep in seen:
                continue
            seen.add(dep)
            pkg, _, typ = dep.split("/")
            body = msg_text(dep)
            parts.append(f"{SEPARATOR}\nMSG: {pkg}/{typ}\n{body}")
            visit(dep)

    visit(root)
    return "\n".join(p.rstrip("\n") for p in parts) + "\n"


@cache
def type_hash(type_name: str) -> str:
    """The RIHS01 hash rosidl computed for the type ('' when its .json is not installed)."""
    name = normalize_type(type_name)
    try:
        data = json.loads(interface_file(name, ".json").read_text())
    except (SchemaError, ValueError):
        return ""
    for entry in data.get("type_hashes", ()):
        if entry.get("type_name") == name:
            return entry.get("hash_string", "")
    return ""

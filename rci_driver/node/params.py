"""The node's parameters: defaults from config/driver.yaml, declared as ROS parameters, checked.

config/driver.yaml is both the documented default file and a valid --params-file: its values
become the declared defaults (so the node runs without a parameter file), and ROS applies any
--params-file / -p overrides on top. Every value is checked once at start against SCHEMA (typed,
ranged; joint arrays one value per joint of the chosen model); the first bad one raises
ConfigError naming the parameter, its value and what is allowed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from rci_driver.client import validate
from rci_driver.controllers.base import ParameterSpec as P
from rci_driver.errors import ArgumentError
from rci_driver.recording.writer import COMPRESSIONS
from rci_driver.spec import MODELS, load_spec

NODE_NAME = "rci_driver"
MAX_RATE = 1000.0
RATES = ("joint_states_rate", "robot_state_rate", "wrench_rate", "tcp_pose_rate", "tf_rate",
         "io_rate", "diagnostics_rate")


class ConfigError(ValueError):
    """A parameter the node cannot start with; the message names it."""


def _nonneg_rate(desc: str, hi: float = MAX_RATE) -> P:
    return P(float, None, 0.0, hi, desc + " (0 = off)", unit="Hz")


def _hz(desc: str) -> P:
    return P(float, None, lambda s: s.filter_range[0], lambda s: s.filter_range[1], desc, unit="Hz")


SCHEMA: dict[str, P] = {
    "robot_address": P(str, None, description="controller address (IPv4 or host name)"),
    "robot_port": P(int, None, 1, 65535, "RCI TCP port (and the controller's UDP port)"),
    "local_address": P(str, None, description="local address the state arrives on"),
    "local_port": P(int, None, 1, 65535, "local UDP port the controller streams to"),
    "state_source_port": P(int, None, -1, 65535, "UDP port RobotState must come from: -1 the "
                           "controller's port, 0 any port of its address"),
    "robot_model": P(str, None, description="robot model", choices=MODELS),
    "tcp_timeout": P(float, None, 0.1, 30.0, "TCP reply timeout", unit="s"),
    "state_timeout": P(float, None, 0.1, 60.0, "first-state timeout", unit="s"),
    "motor_power_at_start": P(bool, None, description="power the drives on after connecting"),
    "joint_prefix": P(str, None, description="joint name prefix"),
    "base_frame": P(str, None, description="base frame id"),
    "tcp_frame": P(str, None, description="TCP frame id"),
    "fc_frame": P(str, None, description="force-control frame id"),
    "joint_states_rate": _nonneg_rate("joint_states publish rate"),
    "robot_state_rate": _nonneg_rate("robot_state publish rate"),
    "wrench_rate": _nonneg_rate("wrench publish rate"),
    "tcp_pose_rate": _nonneg_rate("tcp_pose publish rate"),
    "tf_rate": _nonneg_rate("/tf publish rate, at most joint_states_rate"),
    "io_rate": _nonneg_rate("io publish and TCP polling rate", 100.0),
    "diagnostics_rate": _nonneg_rate("diagnostics publish rate", 100.0),
    "controller": P(str, None, description="controller plugin started at start-up ('': none)"),
    "at_connect.collision.apply": P(bool, None, description="send SetCollisionBehavior"),
    "at_connect.collision.thresholds": P(list, None, 0.0, lambda s: s.collision_max,
                                         "collision thresholds", length="n", unit="Nm"),
    "at_connect.joint_impedance.apply": P(bool, None, description="send SetJointImpedance"),
    "at_connect.joint_impedance.stiffness": P(list, None, 0.0, lambda s: s.joint_impedance_max,
                                              "joint stiffness", length="n", unit="Nm/rad"),
    "at_connect.cartesian_impedance.apply": P(bool, None,
                                              description="send SetCartesianImpedance"),
    "at_connect.cartesian_impedance.stiffness": P(
        list, None, 0.0, lambda s: s.cartesian_impedance_max, "Cartesian stiffness", length=6,
        unit="N/m x3, Nm/rad x3"),
    "at_connect.tcp.apply": P(bool, None, description="send SetCoor"),
    "at_connect.tcp.position": P(list, None, -10.0, 10.0, "TCP position in the flange frame",
                                 length=3, unit="m"),
    "at_connect.tcp.orientation": P(list, None, -1.0, 1.0, "TCP orientation (x y z w)",
                                    length=4),
    "at_connect.load.apply": P(bool, None, description="send SetLoad"),
    "at_connect.load.mass": P(float, None, 0.0, lambda s: s.payload_max, "payload mass",
                              unit="kg"),
    "at_connect.load.center": P(list, None, -10.0, 10.0, "payload centre of mass", length=3,
                                unit="m"),
    "at_connect.load.inertia": P(list, None, description="payload inertia (3 or 9 values)",
                                 unit="kg m^2"),
    "at_connect.filters.apply": P(bool, None, description="send SetFilters and "
                                  "SetTorqueFilterCutOffFrequency"),
    "at_connect.filters.joint_position_hz": _hz("joint position command filter"),
    "at_connect.filters.cartesian_position_hz": _hz("Cartesian position command filter"),
    "at_connect.filters.torque_hz": _hz("torque command filter"),
    "at_connect.filters.torque_sensor_hz": _hz("torque sensor filter"),
    "recording.enabled": P(bool, None, description="record an MCAP bag"),
    "recording.folder": P(str, None, description="recording folder"),
    "recording.compression": P(str, None, description="bag chunk compression",
                               choices=tuple(name for name in COMPRESSIONS if name)),
    "realtime.priority": P(int, None, 0, 99, "SCHED_FIFO priority of the loop (0 = normal)"),
    "realtime.cpu": P(int, None, -1, 1023, "CPU the loop is pinned to (-1 = none)"),
    "realtime.publisher_priority": P(int, None, 0, 98, "SCHED_FIFO priority of the state "
                                     "publisher (0 = normal)"),
    "realtime.spin_us": P(float, None, 0.0, 900.0, "busy-wait before each state is due",
                          unit="us"),
    "realtime.idle_poll": P(bool, None, description="spend the CPUs' idle time polling "
                            "(SCHED_IDLE), so that no wake-up waits for a halted CPU"),
    "realtime.cutoff_hz": P(float, None, 1.0, 1000.0, "command low-pass cut-off", unit="Hz"),
    "realtime.on_controller_error": P(str, None, description="controller fault policy",
                                      choices=("stop", "hold")),
}
# Changeable while the node runs (the others take effect at start only).
DYNAMIC = frozenset(RATES)
CONTROLLER_PREFIX = "controllers."


def default_file() -> Path:
    from rci_driver.spec import config_dir

    return config_dir() / "driver.yaml"


def _flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def load_defaults(path: Path | None = None) -> dict[str, Any]:
    """The `rci_driver` (or `/**`) ros__parameters of a parameter file, as dotted names."""
    path = path or default_file()
    data = yaml.safe_load(Path(path).read_text()) or {}
    for key in (NODE_NAME, f"/{NODE_NAME}", "/**"):
        if isinstance(data.get(key), dict) and "ros__parameters" in data[key]:
            return _flatten(data[key]["ros__parameters"])
    raise ConfigError(f"{path}: no '{NODE_NAME}: ros__parameters:' section")


def check(values: dict[str, Any]) -> dict[str, Any]:
    """Every SCHEMA parameter typed and range-checked; ConfigError on the first bad one."""
    missing = [n for n in SCHEMA if n not in values]
    if missing:
        raise ConfigError(f"parameter {missing[0]!r} is missing (it is in config/driver.yaml)")
    try:
        model = SCHEMA["robot_model"].check("robot_model", values["robot_model"], None)
        spec = load_spec(model)
        out = {n: rule.check(n, values[n], spec) for n, rule in SCHEMA.items()}
    except ArgumentError as e:
        raise ConfigError(f"parameter {e}") from None
    inertia = out["at_connect.load.inertia"]
    if len(inertia) not in (3, 9):
        raise ConfigError(f"parameter at_connect.load.inertia has {len(inertia)} values; allowed: "
                          "3 (diagonal) or 9 (row-major 3x3) kg m^2")
    _check_together(out, spec)
    return out


def _check_together(out: dict[str, Any], spec) -> None:
    """What one value's range cannot say: a unit TCP quaternion, a physical payload inertia
    (else the node would only fail at connect, with exit status 1 instead of 2), a publisher
    below the loop."""
    a = "at_connect."
    try:
        validate.xyz_quat_pose(a + "tcp", out[a + "tcp.position"], out[a + "tcp.orientation"])
    except ArgumentError as e:
        raise ConfigError(f"parameter {e}") from None
    try:
        validate.load(spec, out[a + "load.mass"], out[a + "load.center"],
                      out[a + "load.inertia"])
    except ArgumentError as e:
        raise ConfigError(f"parameter {a}load.{e}") from None
    loop, pub = out["realtime.priority"], out["realtime.publisher_priority"]
    if 0 < loop <= pub:
        raise ConfigError(f"parameter realtime.publisher_priority is {pub}; allowed: below "
                          f"realtime.priority ({loop}), or 0 (normal): at the loop's priority or "
                          "above, the publisher would delay the loop")


def check_rate(name: str, value) -> float:
    """One publish rate (for run-time changes); ArgumentError naming it."""
    return SCHEMA[name].check(name, value, None)

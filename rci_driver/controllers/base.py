"""The controller plugin contract: what a plugin declares as data, and what runs where.

A plugin is one class. The node (ROS side, its own process) reads its class attributes — name,
description, the StartMove modes, the output kind, the typed parameters — declares the
parameters as ROS parameters `controllers.<name>.<param>`, validates them, subscribes to the
plugin's `command_topics()` and turns each message into a setpoint array with the topic's
converter. The real-time process builds the class as `Class(spec, params, setpoint)` and calls
`start(state)` once and `update(state, dt)` every 1 ms cycle (loop.Controller).

Setpoints: the node writes `[run_id, *values]` into the shared setpoint snapshot; `new_setpoint()`
returns `values` only when it is fresh and meant for this run, so a setpoint left over from an
earlier controller is never applied. Nothing here imports rclpy: message types are imported
inside `command_topics()`, which only the node calls.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from rci_driver import protocol as wire
from rci_driver.client import validate
from rci_driver.errors import ArgumentError
from rci_driver.realtime.loop import Controller, OutputKind
from rci_driver.spec import RobotSpec

RUN_KEY = "_run_id"  # in params: the run id the node stamps on this run's setpoints


def _text(v, none: str) -> str:
    return none if v is None else np.array2string(np.asarray(v), precision=4, separator=", ")


def _resolve(value, spec: RobotSpec):
    return value(spec) if callable(value) else value


@dataclass(frozen=True)
class ParameterSpec:
    """One typed plugin parameter. `type` is float, int, bool, str or list (a list of floats,
    `length` long: an int, or "n" for one value per joint). `default`, `min` and `max` may be
    callables of the RobotSpec (e.g. `lambda s: s.joint_impedance_max`); min/max may be
    per-element sequences for lists. `choices` restricts str values."""

    type: type
    default: Any
    min: Any = None
    max: Any = None
    description: str = ""
    length: int | str | None = None
    choices: tuple[str, ...] | None = None
    unit: str = ""

    def default_for(self, spec: RobotSpec):
        d = _resolve(self.default, spec)
        return [float(v) for v in np.ravel(d)] if self.type is list else d

    def check(self, name: str, value, spec: RobotSpec):
        """The value converted to the declared type; ArgumentError naming `name` otherwise."""
        lo, hi = _resolve(self.min, spec), _resolve(self.max, spec)
        if self.type is bool:
            return validate.boolean(name, value)
        if self.type is str:
            if not isinstance(value, str):
                raise ArgumentError(name, value, "a string", problem="is not a string")
            if self.choices and value not in self.choices:
                raise ArgumentError(name, value, ", ".join(self.choices),
                                    problem="is not one of the choices")
            return value
        if self.type is list:
            n = spec.n if self.length == "n" else self.length
            if n is None:
                a = validate.vector(name, value, len(value), lo, hi, self.unit)
            else:
                what = f"(one per joint of the {spec.model})" if self.length == "n" else ""
                a = validate.vector(name, value, int(n), lo, hi, self.unit, what)
            return [float(v) for v in a]
        lo_s = -math.inf if lo is None else float(lo)
        hi_s = math.inf if hi is None else float(hi)
        if self.type is int:
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                if not (isinstance(value, float) and value.is_integer()):
                    raise ArgumentError(name, value, "an integer", problem="is not an integer")
            return int(validate.scalar(name, value, lo_s, hi_s, self.unit))
        return validate.scalar(name, value, lo_s, hi_s, self.unit)

    def describe(self, spec: RobotSpec) -> str:
        lo, hi = _resolve(self.min, spec), _resolve(self.max, spec)
        rng = ""
        if lo is not None or hi is not None:
            rng = f" [{_text(lo, '-inf')}..{_text(hi, 'inf')}]"
        if self.choices:
            rng = f" ({' | '.join(self.choices)})"
        return f"{self.description}{rng}{' ' + self.unit if self.unit else ''}"


@dataclass(frozen=True)
class CommandTopic:
    """A topic the node subscribes to for a plugin (`topic` relative to the node, e.g.
    "~/joint_position/command"). Exactly one of:
    * `convert(msg)` -> setpoint values (1-D array), or a timed sequence [(t_s, values), ...]
      the node plays out in time; raise ValueError/ArgumentError to drop a bad message;
    * `apply(robot, msg)` -> None: a node-side TCP effect (e.g. SetCartImpDesiredTau)."""

    msg_type: type
    topic: str
    convert: Callable[[Any], Any] | None = None
    apply: Callable[[Any, Any], None] | None = None
    description: str = ""


@dataclass(frozen=True)
class TopicContext:
    """What a plugin's command_topics() may use: the model, its validated parameters, the
    node's joint names and base frame."""

    spec: RobotSpec
    params: dict
    joint_names: tuple[str, ...]
    base_frame: str = "base_link"


class ControllerPlugin(Controller):
    """Base of every controller plugin (built-in or external, entry-point group
    `rci_driver.controllers`). Subclasses set the class attributes and implement the hooks."""

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    controller_mode: ClassVar[wire.ControllerMode | None] = wire.ControllerMode.JOINT_POSITION
    motion_mode: ClassVar[wire.StartMotionMode] = wire.StartMotionMode.JOINT_POSITION
    kind: ClassVar[OutputKind | None] = OutputKind.JOINT
    parameters: ClassVar[dict[str, ParameterSpec]] = {}
    realtime: ClassVar[bool] = True  # False: runs on the robot (no 1 kHz loop), e.g. hand guiding
    selectable: ClassVar[bool] = True  # False: started by the node's actions only

    def __init__(self, spec: RobotSpec, params: dict, setpoint) -> None:
        self.spec = spec
        self.params = params
        self.setpoint = setpoint
        self._run = float(params.get(RUN_KEY, 0.0))

    # -- real-time side -----------------------------------------------------------------------
    def new_setpoint(self) -> np.ndarray | None:
        """The values of a setpoint written for this run since the last call, else None."""
        sp = self.setpoint
        if sp is None or not sp.poll():
            return None
        v = sp.values
        if v.size < 1 or v[0] != self._run:
            return None
        return v[1:]

    # -- node side (class methods: no instance exists in the node process) --------------------
    @classmethod
    def command_topics(cls, ctx: TopicContext) -> list[CommandTopic]:
        """The topics that feed this controller, with their converters (node process)."""
        return []

    @classmethod
    def on_start(cls, robot, params: dict) -> None:
        """TCP set-up before StartMove (or, for realtime=False, the whole start)."""

    @classmethod
    def on_stop(cls, robot, params: dict) -> None:
        """TCP clean-up after the motion ended (realtime=False: the whole stop)."""

    @classmethod
    def check_parameters(cls, spec: RobotSpec, values: dict, prefix: str = "") -> dict:
        """Every declared parameter, typed and range-checked ({name: value}); missing ones take
        their defaults. ArgumentError names `<prefix><name>` on the first bad one."""
        out = {}
        for pname, ps in cls.parameters.items():
            raw = values.get(pname, ps.default_for(spec))
            out[pname] = ps.check(prefix + pname, raw, spec)
        return out

    @classmethod
    def same_modes(cls, other: type[ControllerPlugin] | None) -> bool:
        """True when `other` runs under the same StartMove modes (a hand-over needs no restart)."""
        return (other is not None and cls.realtime and other.realtime
                and cls.controller_mode == other.controller_mode
                and cls.motion_mode == other.motion_mode and cls.kind == other.kind)


# ---------------------------------------------------------------------------------------------
# Converters shared by the built-ins (node side; pure functions of message fields)


def joint_vector(spec: RobotSpec, name: str, values: Sequence[float], lo=None, hi=None,
                 unit: str = "") -> np.ndarray:
    """n finite values within [lo, hi] (ArgumentError naming the field otherwise)."""
    return validate.joints(name, list(values), spec, lo, hi, unit)


def joint_positions(spec: RobotSpec, name: str, values) -> np.ndarray:
    return joint_vector(spec, name, values, spec.q_min, spec.q_max, "rad")


def from_joint_state(spec: RobotSpec, msg, joint_names: Sequence[str]) -> np.ndarray:
    """sensor_msgs/JointState positions, reordered by name when names are given."""
    if msg.name:
        index = {n: i for i, n in enumerate(msg.name)}
        missing = [n for n in joint_names if n not in index]
        if missing:
            raise ArgumentError("name", list(msg.name), ", ".join(joint_names),
                                problem=f"lacks {', '.join(missing)}")
        if len(msg.position) != len(msg.name):
            raise ArgumentError("position", list(msg.position), f"{len(msg.name)} values "
                                "(one per name)", detail=f"has {len(msg.position)} values")
        values = [msg.position[index[n]] for n in joint_names]
    else:
        values = list(msg.position)
    return joint_positions(spec, "position", values)


def pose_matrix(name: str, position, orientation) -> np.ndarray:
    """A geometry_msgs Pose (position, orientation) as a 4x4 (validate.xyz_quat_pose: a
    non-unit quaternion is refused rather than silently normalised)."""
    return validate.xyz_quat_pose(name, (position.x, position.y, position.z),
                                  (orientation.x, orientation.y, orientation.z, orientation.w))


def check_frame(header, base_frame: str) -> None:
    """Targets are in the base frame (no tf here): frame_id must be empty or the base frame."""
    fid = header.frame_id
    if fid and fid != base_frame:
        raise ArgumentError("header.frame_id", fid, f"'' or '{base_frame}' (targets are in the "
                            "base frame)", problem="is not accepted")

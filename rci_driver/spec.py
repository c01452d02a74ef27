"""The robot models' data (DH, limits, inertias), read once from config/robots/*.yaml.

Every layer (wire packing, model, motion, shaping, simulator, node) takes its numbers from here,
so the manual's tables live in exactly one place.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import yaml

MODELS = ("xMatePro3", "xMatePro7", "xMate3", "xMate7")
WIRE_WIDTH = 7  # every joint array on the wire is 7 wide


def config_dir() -> Path:
    """The config/ folder: RCI_DRIVER_CONFIG, the source tree, or the installed share/ folder."""
    candidates = []
    if os.environ.get("RCI_DRIVER_CONFIG"):
        candidates.append(Path(os.environ["RCI_DRIVER_CONFIG"]))
    candidates.append(Path(__file__).resolve().parent.parent / "config")
    candidates.append(Path(sys.prefix) / "share" / "rci_driver" / "config")
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / "rci_driver" / "config")
    for c in candidates:
        if (c / "robots" / "common.yaml").is_file():
            return c
    raise FileNotFoundError(
        "rci_driver config folder not found; looked in: " + ", ".join(str(c) for c in candidates)
    )


def _angle(v: float | str) -> float:
    """Read an angle written as a number or as an expression in pi (e.g. '-pi/2')."""
    if isinstance(v, (int, float)):
        return float(v)
    return float(eval(str(v), {"__builtins__": {}}, {"pi": math.pi}))  # noqa: S307 - config data only


@dataclass(frozen=True)
class Link:
    mass: float
    com: np.ndarray  # (3,) m, in the joint frame after its rotation
    inertia: np.ndarray  # (3, 3) kg m^2 about the centre of mass


@dataclass(frozen=True)
class RobotSpec:
    model: str
    n: int
    wire_slots: np.ndarray
    dh_a: np.ndarray
    dh_alpha: np.ndarray
    dh_d: np.ndarray
    dh_theta: np.ndarray
    q_min: np.ndarray  # rad
    q_max: np.ndarray  # rad
    dq_max: np.ndarray
    ddq_max: np.ndarray
    dddq_max: np.ndarray
    tau_max: np.ndarray
    dtau_max: np.ndarray
    collision_max: np.ndarray
    joint_impedance_max: np.ndarray
    payload_max: float
    cartesian_impedance_max: np.ndarray
    wrench_max: np.ndarray
    filter_range: tuple[float, float]
    dp_max: np.ndarray  # (translation, rotation)
    ddp_max: np.ndarray
    dddp_max: np.ndarray
    cycle_time: float
    links: tuple[Link, ...] = field(repr=False)
    inertia_source: str = field(repr=False, default="")

    @property
    def has_elbow(self) -> bool:
        """Only the 7-joint arms have a redundant elbow (arm) angle."""
        return self.n == 7


def _arr(values) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    a.setflags(write=False)
    return a


@cache
def load_spec(model: str) -> RobotSpec:
    if model not in MODELS:
        raise ValueError(f"robot model {model!r} is not one of {', '.join(MODELS)}")
    cfg = config_dir() / "robots"
    common = yaml.safe_load((cfg / "common.yaml").read_text())
    data = yaml.safe_load((cfg / f"{model}.yaml").read_text())
    n = int(data["joints"])
    lim = data["limits"]
    links = tuple(
        Link(float(li["mass"]), _arr(li["com"]), _arr(li["inertia"]).reshape(3, 3))
        for li in data["links"]
    )
    spec = RobotSpec(
        model=model,
        n=n,
        wire_slots=np.asarray(data["wire_slots"], dtype=np.intp),
        dh_a=_arr(data["dh"]["a"]),
        dh_alpha=_arr([_angle(v) for v in data["dh"]["alpha"]]),
        dh_d=_arr(data["dh"]["d"]),
        dh_theta=_arr([_angle(v) for v in data["dh"]["theta"]]),
        q_min=_arr(np.radians(lim["q_min_deg"])),
        q_max=_arr(np.radians(lim["q_max_deg"])),
        dq_max=_arr(lim["dq_max"]),
        ddq_max=_arr(lim["ddq_max"]),
        dddq_max=_arr(lim["dddq_max"]),
        tau_max=_arr(lim["tau_max"]),
        dtau_max=_arr(lim["dtau_max"]),
        collision_max=_arr(data["setter_maxima"]["collision_threshold"]),
        joint_impedance_max=_arr(data["setter_maxima"]["joint_impedance"]),
        payload_max=float(data["setter_maxima"]["payload_mass"]),
        cartesian_impedance_max=_arr(common["setter_maxima"]["cartesian_impedance"]),
        wrench_max=_arr(common["setter_maxima"]["desired_wrench"]),
        filter_range=tuple(float(v) for v in common["setter_maxima"]["filter_frequency"]),
        dp_max=_arr(common["cartesian_limits"]["dp_max"]),
        ddp_max=_arr(common["cartesian_limits"]["ddp_max"]),
        dddp_max=_arr(common["cartesian_limits"]["dddp_max"]),
        cycle_time=float(common["cycle_time"]),
        links=links,
        inertia_source=str(data.get("inertia_source", "")),
    )
    for name in ("dh_a", "dh_alpha", "dh_d", "dh_theta", "q_min", "q_max", "dq_max", "ddq_max",
                 "dddq_max", "tau_max", "dtau_max", "collision_max", "joint_impedance_max"):
        if getattr(spec, name).shape != (n,):
            raise ValueError(f"{cfg / (model + '.yaml')}: {name} must have {n} values")
    if len(links) != n:
        raise ValueError(f"{cfg / (model + '.yaml')}: links must have {n} entries")
    return spec

"""Finding controller plugins: the entry-point group `rci_driver.controllers`.

Each entry point is `name = module:Class` (the value is also the factory the real-time process
builds the class from). The built-ins are declared in setup.py; BUILTIN repeats them so that a
source checkout whose metadata predates a plugin still finds it (an entry point of the same name
wins). A plugin that fails to import is reported, not fatal.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from importlib.metadata import entry_points

from rci_driver.controllers.base import ControllerPlugin

GROUP = "rci_driver.controllers"
BUILTIN = {
    "joint_position": "rci_driver.controllers.joint_position:JointPosition",
    "joint_impedance": "rci_driver.controllers.joint_impedance:JointImpedance",
    "cartesian_pose": "rci_driver.controllers.cartesian_pose:CartesianPose",
    "cartesian_impedance": "rci_driver.controllers.cartesian_impedance:CartesianImpedance",
    "joint_torque": "rci_driver.controllers.joint_torque:JointTorque",
    "hand_guiding": "rci_driver.controllers.hand_guiding:HandGuiding",
    "joint_trajectory": "rci_driver.controllers.joint_trajectory:JointTrajectory",
    "move_joints": "rci_driver.controllers.move:MoveJoints",
    "move_cartesian": "rci_driver.controllers.move:MoveCartesian",
}


@dataclass(frozen=True)
class PluginInfo:
    name: str
    factory: str  # "module:Class"
    cls: type[ControllerPlugin]
    source: str  # "builtin" or the distribution that declares the entry point


def load_factory(factory: str) -> type:
    module, _, attr = factory.partition(":")
    if not module or not attr:
        raise ValueError(f"plugin factory {factory!r} is not 'module:Class'")
    return getattr(importlib.import_module(module), attr)


def _check(name: str, cls) -> None:
    if not (isinstance(cls, type) and issubclass(cls, ControllerPlugin)):
        raise TypeError(f"{cls!r} is not a ControllerPlugin subclass")
    if cls.name != name:
        raise ValueError(f"the entry point is named {name!r} but the class says name = "
                         f"{cls.name!r}")


def discover() -> tuple[dict[str, PluginInfo], dict[str, str]]:
    """({name: PluginInfo}, {name or factory: why it could not be loaded})."""
    found: dict[str, tuple[str, str]] = {n: (f, "builtin") for n, f in BUILTIN.items()}
    for ep in entry_points(group=GROUP):
        dist = getattr(ep, "dist", None)
        found[ep.name] = (ep.value, dist.name if dist is not None else "entry point")
    plugins, problems = {}, {}
    for name, (factory, source) in sorted(found.items()):
        try:
            cls = load_factory(factory)
            _check(name, cls)
        except Exception as e:  # noqa: BLE001 - a broken plugin must not stop the driver
            problems[name] = f"{factory}: {type(e).__name__}: {e}"
            continue
        plugins[name] = PluginInfo(name, factory, cls, source)
    return plugins, problems

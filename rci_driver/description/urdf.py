"""URDF of one xMate arm from its RobotSpec: the same kinematics and dynamics as
rci_driver.kinematics.

Frames (p = prefix), exactly those of model.py's Pinocchio model:

* `p base_link`: the robot base (root, no inertia);
* revolute `p joint<i>` about its local z from `p link<i-1>` (`p base_link` for i = 1) to
  `p link<i>`, placed at the identity for i = 1 and at the static DH transform of link i-1,
  Rz(theta) Tz(d) Tx(a) Rx(alpha), otherwise; limits: the manual's position, velocity and torque;
* `p link<i>`: the frame of joint i after its rotation; its inertial is robots/<model>.yaml's
  link i (mass, centre of mass, inertia about it), link n with the payload (SetLoad) added as
  model.py adds it;
* fixed `p flange_joint` at the static DH transform of link n to `p flange`;
* fixed `p tcp_joint` at flange_T_tcp (the current tool, SetCoor) to `p tcp`.

Visual and collision geometry: cylinders sized from the DH segments (config/description.yaml).
Numbers are written with repr(), which reads back as the same double.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache

import numpy as np
import pinocchio as pin
import yaml

from rci_driver.geometry import pose_problem
from rci_driver.kinematics import dh_placement
from rci_driver.spec import RobotSpec, config_dir, load_spec

FLANGE, TCP, BASE = "flange", "tcp", "base_link"
_PREFIX = re.compile(r"[A-Za-z0-9_]*")
_EPS = 1e-12  # m: a DH length below this has no cylinder


@dataclass(frozen=True)
class Geometry:
    link_radius: float
    joint_radius: float
    joint_length: float
    flange_radius: float
    flange_length: float
    link_color: tuple[float, ...]
    joint_color: tuple[float, ...]


@cache
def load_geometry() -> Geometry:
    data = yaml.safe_load((config_dir() / "description.yaml").read_text())
    g = Geometry(**{k: (tuple(float(x) for x in v) if isinstance(v, list) else float(v))
                    for k, v in data.items()})
    for name in ("link_radius", "joint_radius", "joint_length", "flange_radius", "flange_length"):
        if not getattr(g, name) > 0.0:
            raise ValueError(f"config/description.yaml: {name} must be > 0 m")
    return g


def check_prefix(prefix: str) -> str:
    if not isinstance(prefix, str) or not _PREFIX.fullmatch(prefix):
        raise ValueError(f"prefix {prefix!r} may hold only letters, digits and '_' "
                         "(it starts every joint and frame name)")
    return prefix


def joint_names(n: int, prefix: str = "") -> list[str]:
    """The moving joints, as joint_states names them."""
    return [f"{prefix}joint{i + 1}" for i in range(n)]


def frame_names(n: int, prefix: str = "") -> list[str]:
    """Every link (TF frame), root first: base_link, link1..link<n>, flange, tcp."""
    return [f"{prefix}{BASE}", *(f"{prefix}link{i + 1}" for i in range(n)),
            f"{prefix}{FLANGE}", f"{prefix}{TCP}"]


def _f(x: float) -> str:
    return repr(float(x) + 0.0)  # + 0.0: no "-0.0"


def _v(values) -> str:
    return " ".join(_f(x) for x in values)


def _origin(parent: ET.Element, xyz, rpy=(0.0, 0.0, 0.0)) -> None:
    ET.SubElement(parent, "origin", xyz=_v(xyz), rpy=_v(rpy))


def _pose_origin(parent: ET.Element, M: pin.SE3) -> None:
    _origin(parent, M.translation, pin.rpy.matrixToRpy(M.rotation))


def _cylinder(link: ET.Element, radius: float, length: float, xyz, rpy, material: str) -> None:
    for kind in ("visual", "collision"):
        el = ET.SubElement(link, kind)
        _origin(el, xyz, rpy)
        ET.SubElement(ET.SubElement(el, "geometry"), "cylinder", radius=_f(radius),
                      length=_f(length))
        if kind == "visual":
            ET.SubElement(el, "material", name=material)


def _inertial(link: ET.Element, inertia: pin.Inertia) -> None:
    el = ET.SubElement(link, "inertial")
    _origin(el, inertia.lever)
    ET.SubElement(el, "mass", value=_f(inertia.mass))
    i = inertia.inertia
    ET.SubElement(el, "inertia", ixx=_f(i[0, 0]), ixy=_f(i[0, 1]), ixz=_f(i[0, 2]),
                  iyy=_f(i[1, 1]), iyz=_f(i[1, 2]), izz=_f(i[2, 2]))


def _segments(link: ET.Element, spec: RobotSpec, i: int, g: Geometry, prefix: str) -> None:
    """Link i's cylinders: around its joint axis, along d (z), then along a (x after theta)."""
    a, d, th = spec.dh_a[i], spec.dh_d[i], spec.dh_theta[i]
    _cylinder(link, g.joint_radius, g.joint_length, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
              f"{prefix}joint_color")
    if abs(d) > _EPS:
        _cylinder(link, g.link_radius, abs(d), (0.0, 0.0, d / 2), (0.0, 0.0, 0.0),
                  f"{prefix}link_color")
    if abs(a) > _EPS:
        c, s = math.cos(th), math.sin(th)
        _cylinder(link, g.link_radius, abs(a), (a / 2 * c, a / 2 * s, d),
                  (0.0, math.pi / 2, th), f"{prefix}link_color")


def _fixed(robot: ET.Element, name: str, parent: str, child: str, M: pin.SE3) -> None:
    j = ET.SubElement(robot, "joint", name=name, type="fixed")
    _pose_origin(j, M)
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)


def urdf(spec: RobotSpec | str, prefix: str = "", flange_T_tcp=None, load=None) -> str:
    """The URDF text. flange_T_tcp: the tool (4x4, identity if None); load: (mass, com (3,),
    inertia (3x3) about the com), in the flange frame, as RobotModel.load holds it."""
    spec = load_spec(spec) if isinstance(spec, str) else spec
    check_prefix(prefix)
    tool = np.eye(4) if flange_T_tcp is None else np.asarray(flange_T_tcp, dtype=float)
    problem = pose_problem(tool)
    if problem:
        raise ValueError(f"flange_T_tcp: {problem}")
    g = load_geometry()
    n = spec.n
    frames = frame_names(n, prefix)
    dh = [dh_placement(spec.dh_a[i], spec.dh_alpha[i], spec.dh_d[i], spec.dh_theta[i])
          for i in range(n)]
    robot = ET.Element("robot", name=spec.model)
    robot.append(ET.Comment(f" Generated by rci_driver.description from config/robots/"
                            f"{spec.model}.yaml (prefix {prefix!r}); do not edit. "))
    for name, rgba in (("link_color", g.link_color), ("joint_color", g.joint_color)):
        ET.SubElement(ET.SubElement(robot, "material", name=f"{prefix}{name}"), "color",
                      rgba=_v(rgba))
    ET.SubElement(robot, "link", name=frames[0])
    for i in range(n):
        link = ET.SubElement(robot, "link", name=frames[i + 1])
        li = spec.links[i]
        inertia = pin.Inertia(li.mass, li.com, li.inertia)
        if i == n - 1 and load is not None and float(load[0]) > 0.0:
            mass, com, inertia_l = load
            inertia = inertia + dh[n - 1].act(
                pin.Inertia(float(mass), np.asarray(com, dtype=float),
                            np.asarray(inertia_l, dtype=float).reshape(3, 3)))
        _inertial(link, inertia)
        _segments(link, spec, i, g, prefix)
        j = ET.SubElement(robot, "joint", name=f"{prefix}joint{i + 1}", type="revolute")
        _pose_origin(j, pin.SE3.Identity() if i == 0 else dh[i - 1])
        ET.SubElement(j, "parent", link=frames[i])
        ET.SubElement(j, "child", link=frames[i + 1])
        ET.SubElement(j, "axis", xyz="0 0 1")
        ET.SubElement(j, "limit", lower=_f(spec.q_min[i]), upper=_f(spec.q_max[i]),
                      effort=_f(spec.tau_max[i]), velocity=_f(spec.dq_max[i]))
    flange = ET.SubElement(robot, "link", name=frames[n + 1])
    _cylinder(flange, g.flange_radius, g.flange_length, (0.0, 0.0, -g.flange_length / 2),
              (0.0, 0.0, 0.0), f"{prefix}joint_color")
    _fixed(robot, f"{prefix}{FLANGE}_joint", frames[n], frames[n + 1], dh[n - 1])
    ET.SubElement(robot, "link", name=frames[n + 2])
    _fixed(robot, f"{prefix}{TCP}_joint", frames[n + 1], frames[n + 2], pin.SE3(tool))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"

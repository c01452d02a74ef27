"""The simulator's TCP command table and its own setter checks, in process (no sockets).

The simulator does not share the client's argument checks (a wrong check shared by both would
pass every test); the two are written apart. Here they are held against each other on values at
and around every range's edges: where they disagree, one of them is wrong.
"""

from __future__ import annotations

import numpy as np
import pytest

from rci_driver import protocol as wire
from rci_driver.client import validate
from rci_driver.errors import ArgumentError
from rci_driver.sim.options import SimOptions
from rci_driver.sim.requests import HANDLERS, handle_request
from rci_driver.sim.robot import SimRobot
from rci_driver.spec import load_spec

pytestmark = pytest.mark.unit

C = wire.Command
NAN, INF = float("nan"), float("inf")
MODELS = ("xMatePro7", "xMate3")


def test_every_tcp_command_has_a_handler():
    assert set(HANDLERS) == set(C)


def _status(robot: SimRobot, cmd: C, **fields) -> int:
    frame = wire.decode_request(wire.encode_request(cmd, 1, **fields))
    return wire.decode_reply(handle_request(robot, frame)).fields["status"]


def _client_refuses(check, *args) -> bool:
    try:
        check(*args)
    except ArgumentError:
        return True
    return False


def _seven(spec, v) -> np.ndarray:
    """n joint values in the protocol's 7-wide array (the unused slot of a 6-joint arm 0)."""
    out = np.zeros(7)
    out[spec.wire_slots] = v
    return out


def _edges(lo, hi) -> list[np.ndarray]:
    """Per-element values at, inside and just outside lo..hi, and non-finite ones."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    out = [lo, hi, 0.5 * (lo + hi), hi + 1e-6 * np.maximum(1.0, np.abs(hi)),
           lo - 1e-6 * np.maximum(1.0, np.abs(lo))]
    for bad in (NAN, INF):
        v = 0.5 * (lo + hi)
        v[-1] = bad
        out.append(v)
    return out


def _poses() -> list[np.ndarray]:
    out = [np.eye(4)]
    for i, j, d in ((3, 0, 1e-6), (3, 0, 2e-5), (3, 3, 2e-5), (0, 0, 5e-6), (0, 0, 2e-5),
                    (0, 1, 5e-6), (0, 1, 2e-5), (0, 3, NAN), (0, 3, INF)):
        T = np.eye(4)
        T[i, j] += d
        out.append(T)
    out.append(np.diag([1.0, 1.0, -1.0, 1.0]))  # a reflection
    return out


def _cases(spec):
    """(command, fields, what the client's checks say: True = refused)."""
    s7 = lambda v: _seven(spec, v)  # noqa: E731
    zeros = np.zeros(spec.n)
    for v in _edges(zeros, spec.collision_max):
        yield (C.SET_COLLISION_BEHAVIOR, {"thresholds": s7(v)},
               _client_refuses(validate.collision_thresholds, spec, v))
    for v in _edges(zeros, spec.joint_impedance_max):
        yield (C.SET_JOINT_IMPEDANCE, {"stiffness": s7(v)},
               _client_refuses(validate.joint_impedance, spec, v))
    for v in _edges(np.zeros(6), spec.cartesian_impedance_max):
        yield (C.SET_CARTESIAN_IMPEDANCE, {"stiffness": v},
               _client_refuses(validate.cartesian_impedance, spec, v))
    for v in _edges(-np.asarray(spec.wrench_max), spec.wrench_max):
        yield (C.SET_CART_IMP_DESIRED_TAU, {"wrench": v}, _client_refuses(validate.wrench, spec, v))
    for up in _edges(spec.q_min, spec.q_max) + [np.asarray(spec.q_min)]:
        lo = np.asarray(spec.q_min)
        yield (C.SET_JOINT_LIMIT, {"upper": s7(up), "lower": s7(lo)},
               _client_refuses(validate.joint_limits, spec, up, lo))
    lo, hi = spec.filter_range
    for hz in (lo, hi, 0.5 * (lo + hi), hi + 1e-6, lo - 1e-6, NAN, INF):
        fields = {"joint_position": hi, "cartesian_position": hz, "torque": hi}
        yield (C.SET_FILTERS, fields, _client_refuses(validate.frequency, spec, "f", hz))
        yield (C.SET_TORQUE_FILTER_CUT_OFF_FREQUENCY, {"frequency": hz},
               _client_refuses(validate.frequency, spec, "frequency", hz))
    for T in _poses():
        yield C.SET_COOR, {"tcp": T.ravel()}, _client_refuses(validate.pose, "tcp", T)
        yield (C.SET_FC_COOR, {"frame": T.ravel(), "type": 0},
               _client_refuses(validate.pose, "frame", T))
    for size in ([0.1, 0.2, 0.3], [0.1, 0.0, 0.3], [-0.1, 0.2, 0.3], [0.1, NAN, 0.3]):
        yield (C.SET_CARTESIAN_LIMIT, {"size": size, "frame": np.eye(4).ravel(), "activation": 1},
               _client_refuses(validate.box_size, size))
    diagonal = [0.01, 0, 0, 0, 0.02, 0, 0, 0, 0.03]
    skewed = [0.01, 1e-4, 0, 0, 0.02, 0, 0, 0, 0.03]
    negative = [0.01, 0, 0, 0, -0.02, 0, 0, 0, 0.03]
    for mass, center, inertia in (
            (0.0, [0, 0, 0], diagonal), (spec.payload_max, [0, 0, 0.1], diagonal),
            (spec.payload_max + 1e-6, [0, 0, 0], diagonal), (-1e-6, [0, 0, 0], diagonal),
            (NAN, [0, 0, 0], diagonal), (1.0, [0, INF, 0], diagonal), (1.0, [0, 0, 0], skewed),
            (1.0, [0, 0, 0], negative), (1.0, [0, 0, 0], [0.01, 0, 0, 0, NAN, 0, 0, 0, 0.03])):
        yield (C.SET_LOAD, {"mass": mass, "center": center, "inertia": inertia},
               _client_refuses(validate.load, spec, mass, center, inertia))


@pytest.mark.parametrize("model", MODELS)
def test_the_simulator_refuses_what_the_client_refuses(model):
    robot = SimRobot(SimOptions(model=model))
    disagree = []
    for cmd, fields, client_refuses in _cases(load_spec(model)):
        status = _status(robot, cmd, **fields)
        assert status in (0, 2), (cmd.name, fields, status)
        if (status == 2) != client_refuses:
            disagree.append(f"{cmd.name} {fields}: simulator status {status}, client "
                            f"{'refuses' if client_refuses else 'accepts'}")
    assert not disagree, "\n".join(disagree)


def test_a_refused_setter_names_its_argument_and_changes_nothing():
    robot = SimRobot(SimOptions())
    before = robot.collision_thresholds.copy()
    bad = _seven(robot.spec, robot.spec.collision_max + 1.0)
    assert _status(robot, C.SET_COLLISION_BEHAVIOR, thresholds=bad) == 2
    assert robot.last_rejection["command"] == "SET_COLLISION_BEHAVIOR"
    assert robot.last_rejection["reason"].startswith("thresholds[0] = ")
    np.testing.assert_array_equal(robot.collision_thresholds, before)

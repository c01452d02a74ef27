"""Session-wide environment: every test and every subprocess it starts sees DDS confined to
loopback, a ROS_DOMAIN_ID of this session's own and the venv as AMENT_PREFIX_PATH.

Set at import, before any test module imports rclpy, so in-process nodes get it too.

The tree, by layer (each folder's conftest.py says what it tests and against what):
unit/ (no sockets, no processes: `pytest -m unit`), sim/ (the simulated controller over its
own sockets), client/ (links, Robot, the Python API's loop against the simulator), node/ (the
ROS 2 node as a process), faults/ (faults injected into the real processes, bad input, fuzzing),
recording/ (the session bag), package/ (the build, the interfaces, the docs' examples).
Shared helpers sit here at the top: helpers (poll_until, sim_fixture, ports, the ROS env),
node_harness (the node rig and rig_fixture), node_calls, fault_support, fuzz_support,
limit_checks, raw_server, sim_client, vendor_client, plugins/ (controller plugins for tests).
"""

from __future__ import annotations

import multiprocessing.process
import os
import socket
import subprocess

import pytest
from helpers import ros_env
from host_timing import pytest_runtest_call, pytest_runtest_makereport  # noqa: F401 - hooks

os.environ.update(ros_env())
os.environ.pop("ROS_LOCALHOST_ONLY", None)


@pytest.fixture(scope="session")
def ros_environment() -> dict[str, str]:
    """A copy of the environment for subprocesses (the DDS, domain and ament variables set)."""
    return dict(os.environ)


@pytest.fixture
def client(sim):
    """A raw RCI client (sim_client.RawClient) on the module's `sim` fixture, with the
    simulator reset and powered, answering at SCHED_FIFO 40."""
    from sim_client import RawClient, realtime

    sim.control.reset(motors_on=True)
    c = RawClient(sim)
    with realtime():
        yield c
    c.close()


def _refuse(*_args, **_kw):
    raise AssertionError("a unit test (pytest -m unit, `make test-fast`) opens no socket and "
                         "starts no process: mark it otherwise or make it a unit test")


@pytest.fixture(autouse=True)
def _unit_tier_is_unit(request, monkeypatch):
    """Tests marked `unit` run in the fast tier; this keeps them honest (no sockets, no
    processes: deterministic and quick)."""
    if request.node.get_closest_marker("unit") is None:
        return
    monkeypatch.setattr(socket.socket, "__init__", _refuse)
    monkeypatch.setattr(subprocess.Popen, "__init__", _refuse)
    monkeypatch.setattr(multiprocessing.process.BaseProcess, "start", _refuse)

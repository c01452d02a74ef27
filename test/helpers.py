"""Tiny helpers shared by tests and benchmarks: loopback addresses, free ports, the ROS 2 env,
waiting for a condition, the one factory of simulator fixtures and a Robot on a simulator.

Import as `from helpers import ...` (test/ is on sys.path under pytest; bench scripts add it).
"""

from __future__ import annotations

import os
import random
import socket
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")

REPO = Path(__file__).resolve().parent.parent
DDS_PROFILE = REPO / "config" / "dds" / "fastdds_loopback.xml"


def loopback_address() -> str:
    """A random 127.0.0.x, x in 2..254, so that parallel runs pick different addresses."""
    return f"127.0.0.{random.randint(2, 254)}"


def free_port(address: str = "127.0.0.1", tcp_and_udp: bool = True) -> int:
    """A port free on `address` for TCP and (by default) UDP too: RCI uses one number for both."""
    for _ in range(100):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as t:
            t.bind((address, 0))
            port = t.getsockname()[1]
            if not tcp_and_udp:
                return port
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                try:
                    u.bind((address, port))
                except OSError:
                    continue
                return port
    raise RuntimeError(f"no port free for both TCP and UDP on {address} after 100 tries")


def domain_id(pid: int | None = None) -> int:
    """A ROS_DOMAIN_ID in 1..101 derived from a pid, so concurrent test sessions stay apart."""
    return 1 + (os.getpid() if pid is None else pid) % 101


def ros_env(base: dict[str, str] | None = None, domain: int | None = None) -> dict[str, str]:
    """`base` (default os.environ) plus what every ROS process here needs: DDS on loopback only,
    this session's domain, and the venv as the ament prefix."""
    env = dict(os.environ if base is None else base)
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="SYSTEM_DEFAULT",
        FASTRTPS_DEFAULT_PROFILES_FILE=str(DDS_PROFILE),
        RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
        ROS_DOMAIN_ID=str(domain_id() if domain is None else domain),
        AMENT_PREFIX_PATH=sys.prefix,
        RCI_DRIVER_LOOPBACK_ONLY="1",  # the client refuses any robot address outside 127/8
    )
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; conflicts with the discovery range
    return env


def poll_until(condition: Callable[[], T], timeout: float, what: str, interval: float = 0.01,
               detail: Callable[[], Any] | None = None) -> T:
    """The first truthy value of condition(), polled every `interval` s for up to `timeout` s.

    Stands where a sleep would stand for "long enough for X to happen": it waits as long as X
    takes, no longer, and on a time-out the AssertionError names X (and `detail()`, e.g. the
    last state seen) instead of failing later on an unrelated assert."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            extra = f"; {detail()}" if detail is not None else ""
            raise AssertionError(f"timed out after {timeout} s waiting for {what}{extra}")
        time.sleep(interval)


def process_ended(pid: int) -> bool:
    """Process `pid` runs no more: gone, or a zombie (its reaper may be slow; in a container
    PID 1 may never reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] in ("Z", "X")
    except OSError:
        return True


def connect_robot(sim, **kw):
    """A Robot (rci_driver.client.robot) connected to the simulator `sim` (a SimProcess): its
    address and port, the client endpoint it streams states to, its model; `kw` overrides."""
    from rci_driver.client.robot import Robot

    kw.setdefault("model", sim.model)
    kw.setdefault("local_address", sim.client_address)
    kw.setdefault("local_port", sim.client_port)
    return Robot(sim.address, sim.port, **kw)


def sim_fixture(model: str = "xMatePro7", *, scope: str = "module",
                vary: tuple[str, Sequence] | None = None, **options):
    """A pytest fixture yielding a started SimProcess(model, **options), stopped after its
    scope: `sim = sim_fixture(extra_args=("--rt-priority", "0"))` in a test module.

    `vary=("command_policy", ["arrival", "first-per-id"])` (or `("model", MODELS)`) runs every
    test using the fixture once per value, the value given as that argument; ids are the values.
    """
    import pytest

    from rci_driver.sim import SimProcess

    values = None if vary is None else list(vary[1])

    @pytest.fixture(scope=scope, params=values, ids=None if values is None else
                    [str(v) for v in values])
    def sim(request):
        kw: dict[str, Any] = {"model": model, **options}
        if vary is not None:
            kw[vary[0]] = request.param
        with SimProcess(**kw) as process:
            yield process

    return sim

"""Every knob and every inferred policy of the simulated controller, in one place.

What a real controller does with the commands it receives is not published, only inferred from
how the vendor's client behaves; each such choice is a field here (documented in docs/sim.md), so
a test or the CLI can change it without code changes.
"""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass

import numpy as np

from rci_driver.spec import RobotSpec

DEFAULT_ADDRESS = "127.0.0.2"
DEFAULT_PORT = 1337
DEFAULT_CLIENT = ("127.0.0.1", 1337)
COMMAND_POLICIES = ("arrival", "first-per-id")

# Start-up poses (degrees): bent elbow and wrist, away from every singularity, inside the limits.
_INITIAL_Q_DEG = {7: (0.0, 30.0, 0.0, 60.0, 0.0, 30.0, 0.0), 6: (0.0, -30.0, 30.0, 0.0, 60.0, 0.0)}


def default_initial_q(spec: RobotSpec) -> np.ndarray:
    return np.radians(_INITIAL_Q_DEG[spec.n])


@dataclass
class SimOptions:
    """What the simulated controller does; defaults are the documented policy (docs/sim.md)."""

    model: str = "xMatePro7"
    address: str = DEFAULT_ADDRESS  # TCP, UDP and control bind address
    port: int = DEFAULT_PORT  # TCP port
    udp_port: int | None = None  # UDP command port; None = the TCP port (as the vendor client)
    client: tuple[str, int] = DEFAULT_CLIENT  # where RobotState datagrams go
    control_port: int | None = None  # None = port + 1
    any_source: bool = False  # accept commands from any address, not only the client's host
    loss_threshold: int = 20  # consecutive missed cycles in a motion before bit 19
    rt_priority: int = 80  # SCHED_FIFO priority of the 1 kHz loop (0 = normal scheduling)
    # SCHED_FIFO priority of the cycle's work after the send (requests, physics: tick), below
    # the client loops' (80 by default) so that they preempt it; None = rt_priority - 1;
    # rt_priority or more = the whole cycle at rt_priority
    tick_priority: int | None = None
    initial_q: np.ndarray | None = None  # n joint angles (rad); None = default_initial_q
    motors_on: bool = False
    seed: int = 0
    cycle_time: float = 0.001
    spin_us: float = 0.0  # busy-wait this long before each deadline (0 = sleep only)
    # -- motion start and command acceptance (inferred; sim/inbox.py) ----------------------------
    # "arrival": each cycle runs the newest command that arrived since the last cycle, whatever
    # its id (a repeated id is the client's next sample); "first-per-id": the earlier rule, the
    # first command per id runs
    command_policy: str = "arrival"
    arm_timeout: float = 2.0  # s after StartMove: loss counting starts then if no command came
    start_tolerance: float = 0.02  # first command vs measured (rad per joint; m and rad for poses)
    strict_start: bool = False  # derivative checks assume the motion starts from rest
    limit_margin: float = 1e-9  # relative slack on every limit (float noise only)
    success_window: int = 1000  # cycles in control_command_success_rate
    # cycles without a command in which the joint target goes on at the last command's velocity
    # (sim/execute.py, coast), then stops; 0: it holds at once
    coast_cycles: int = 20
    # -- physics ----------------------------------------------------------------------------------
    servo_hz: float = 35.0  # joint position servo natural frequency (critically damped)
    velocity_feedforward: float = 0.0  # 0: a plain 2nd-order lag (2 / w = 9 ms at 35 Hz); 1: none
    impedance_damping: float = 0.7  # damping ratio of the impedance controllers
    joint_friction: float = 0.3  # viscous friction of every joint (Nm s/rad), not compensated
    elastic_factor: float = 200.0  # joint elasticity k_i = factor * tau_max_i (Nm/rad)
    gear_ratio: float = 100.0  # theta_m, motor_tau are motor side: q * ratio, tau / ratio
    torque_sensor_hz: float = 100.0  # default SetTorqueFilterCutOffFrequency
    drag_damping: tuple[float, float, float] = (50.0, 5.0, 20.0)  # N s/m, Nm s/rad, joint Nm s/rad
    ik_tol: float = 1e-6  # m, rad: one Newton step per cycle for a smooth command
    ik_max_iter: int = 20
    ik_speed: float = 0.9  # share of dq_max the IK joints may move per cycle (singularities)
    # -- controller life ----------------------------------------------------------------------
    reboot_seconds: float = 3.0  # stream pause of RebootRobot
    reboot_resets_id: bool = False  # message_id restarts at 0 after RebootRobot
    allow_non_loopback: bool = False
    parent_pid: int | None = None  # exit when this process is no longer our parent

    def __post_init__(self) -> None:
        if self.udp_port is None:
            self.udp_port = self.port
        if self.control_port is None:
            self.control_port = self.port + 1
        for name in ("port", "udp_port", "control_port"):
            value = getattr(self, name)
            if not 1 <= int(value) <= 65535:
                raise ValueError(f"{name} = {value} is not a port number (1..65535)")
        if self.command_policy not in COMMAND_POLICIES:
            raise ValueError(f"command_policy {self.command_policy!r} is not one of "
                             f"{', '.join(COMMAND_POLICIES)}")
        if self.coast_cycles < 0:
            raise ValueError(f"coast_cycles = {self.coast_cycles} must be at least 0")
        if self.loss_threshold < 1:
            raise ValueError(f"loss_threshold = {self.loss_threshold} must be at least 1")
        if not 0 <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority = {self.rt_priority} must be 0..99 (0 = no SCHED_FIFO)")
        if self.tick_priority is not None and not 1 <= self.tick_priority <= 99:
            raise ValueError(f"tick_priority = {self.tick_priority} must be 1..99")
        self.address = resolve_ipv4(self.address, "address", self.allow_non_loopback)
        host = resolve_ipv4(self.client[0], "client", self.allow_non_loopback)
        self.client = (host, int(self.client[1]))


def resolve_ipv4(host: str, what: str, allow_non_loopback: bool = False) -> str:
    """A numeric IPv4 address for `host`; refuses non-loopback ones unless allowed (the sim is a
    test tool: by default it must never listen on, or send to, a real network)."""
    try:
        addr = ipaddress.IPv4Address(host)
    except ValueError:
        try:
            addr = ipaddress.IPv4Address(socket.gethostbyname(host))
        except OSError as e:
            raise ValueError(f"{what} {host!r} is not an IPv4 address and does not resolve: "
                             f"{e}") from None
    if not addr.is_loopback and not allow_non_loopback:
        raise ValueError(f"{what} {host} is not a loopback address (127.0.0.0/8); the simulator "
                         "stays on loopback unless --allow-non-loopback is given")
    return str(addr)

"""`python -m rci_driver.sim`: run a simulated xMate controller (see docs/sim.md)."""

from __future__ import annotations

import argparse
import math
import sys

from rci_driver.sim.options import (
    COMMAND_POLICIES,
    DEFAULT_ADDRESS,
    DEFAULT_CLIENT,
    DEFAULT_PORT,
    SimOptions,
)
from rci_driver.spec import MODELS


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT")
    try:
        return host, int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port {port!r} in {text!r} is not a number") from None


def _joint_list(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers "
                                         "(radians)") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r} holds a value that is not finite")
    return values


def parser() -> argparse.ArgumentParser:
    d = SimOptions.__dataclass_fields__
    p = argparse.ArgumentParser(
        prog="python -m rci_driver.sim",
        description="Simulated ROKAE xMate controller speaking RCI over TCP + UDP (1 kHz). "
                    "Binds loopback only unless --allow-non-loopback is given.")
    p.add_argument("--model", choices=MODELS, default="xMatePro7")
    p.add_argument("--address", default=DEFAULT_ADDRESS,
                   help="bind address for TCP, UDP and the control interface (default %(default)s)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help="TCP port, and UDP port unless --udp-port (default %(default)s)")
    p.add_argument("--udp-port", type=int, default=None,
                   help="UDP port that receives commands (default: --port)")
    p.add_argument("--client", type=_host_port, default=DEFAULT_CLIENT,
                   metavar="HOST:PORT",
                   help="where RobotState datagrams go (default 127.0.0.1:1337)")
    p.add_argument("--any-source", action="store_true",
                   help="accept commands from any address (default: only from the --client host)")
    p.add_argument("--loss-threshold", type=int, default=d["loss_threshold"].default,
                   help="consecutive missed cycles in a motion before bit 19 (default %(default)s)")
    p.add_argument("--control-port", type=int, default=None,
                   help="JSON-lines control interface port on --address (default: --port + 1)")
    p.add_argument("--rt-priority", type=int, default=d["rt_priority"].default,
                   help="SCHED_FIFO priority of the 1 kHz loop, 0 = none (default %(default)s); "
                        "falls back to normal scheduling with a warning if not permitted")
    p.add_argument("--tick-priority", type=int, default=None,
                   help="SCHED_FIFO priority of each cycle's work after the send (requests, "
                        "physics), below the client loops' so that they preempt it (default: "
                        "--rt-priority - 1; --rt-priority or more: the whole cycle at it)")
    p.add_argument("--initial-q", type=_joint_list, default=None, metavar="Q1,Q2,...",
                   help="start joint angles in rad (default: a bent, non-singular pose)")
    p.add_argument("--motors-on", action="store_true", help="start powered (default: off)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injector's randomness")
    p.add_argument("--start-tolerance", type=float, default=d["start_tolerance"].default,
                   help="first command vs measured pose, rad or m (default %(default)s)")
    p.add_argument("--strict-start", action="store_true",
                   help="check the first commands as a start from rest (stricter than the vendor "
                        "client's queued-burst start allows)")
    p.add_argument("--command-policy", choices=COMMAND_POLICIES,
                   default=d["command_policy"].default,
                   help="which command runs each cycle: the newest arrival whatever its id "
                        "(arrival: a repeated message_id is the client's next sample) or the "
                        "first per id (first-per-id, the earlier rule) (default %(default)s)")
    p.add_argument("--coast-cycles", type=int, default=d["coast_cycles"].default,
                   help="cycles without a command in which the joint target goes on at the last "
                        "command's velocity before it stops; 0 = hold at once "
                        "(default %(default)s)")
    p.add_argument("--arm-timeout", type=float, default=d["arm_timeout"].default,
                   help="s after StartMove until loss counting starts without a command "
                        "(default %(default)s)")
    p.add_argument("--reboot-seconds", type=float, default=d["reboot_seconds"].default,
                   help="stream pause of RebootRobot (default %(default)s)")
    p.add_argument("--reboot-resets-id", action="store_true",
                   help="message_id restarts at 0 after RebootRobot (default: it continues)")
    p.add_argument("--spin-us", type=float, default=d["spin_us"].default,
                   help="busy-wait this many microseconds before each deadline "
                        "(default %(default)s: sleep only)")
    p.add_argument("--allow-non-loopback", action="store_true",
                   help="allow a non-loopback --address / --client (never needed for tests)")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="exit when this process stops being the parent (SimProcess sets it, so a "
                        "test that dies leaves no simulator behind)")
    return p


def options_from_args(argv: list[str] | None = None) -> SimOptions:
    a = parser().parse_args(argv)
    return SimOptions(
        model=a.model, address=a.address, port=a.port, udp_port=a.udp_port, client=a.client,
        control_port=a.control_port, any_source=a.any_source, loss_threshold=a.loss_threshold,
        rt_priority=a.rt_priority, tick_priority=a.tick_priority,
        initial_q=a.initial_q, motors_on=a.motors_on, seed=a.seed,
        start_tolerance=a.start_tolerance, strict_start=a.strict_start,
        command_policy=a.command_policy, coast_cycles=a.coast_cycles,
        arm_timeout=a.arm_timeout, reboot_seconds=a.reboot_seconds,
        reboot_resets_id=a.reboot_resets_id, spin_us=a.spin_us,
        allow_non_loopback=a.allow_non_loopback, parent_pid=a.parent_pid)


def main(argv: list[str] | None = None) -> int:
    try:
        options = options_from_args(argv)
        from rci_driver.sim.server import (
            SimServer,  # numpy, pinocchio: after the arguments are known good
        )

        server = SimServer(options)
        server.open()
    except (ValueError, OSError) as e:
        print(f"rci_driver.sim: {e}", file=sys.stderr)
        return 2
    server.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""One bringup: `ros2 run rci_driver bringup` /
`python -m rci_driver.tools.bringup [name:=value ...]`.

Arguments (ROS style `name:=value`; `--help` lists them):
  robot_ip, robot_model, namespace, prefix, use_fake_hardware (true: the built-in simulator on a
  loopback address of its own, and the driver connected to it), record, controller; and for two
  real arms on one PC robot_port, local_address, local_port, params_file.
It runs the driver node in this process (robot_description, TF and the FollowJointTrajectory
action are part of it) under `namespace`, with joint and frame names prefixed by `prefix`, so
that two bringups (namespaces left/right, prefixes left_/right_) never collide. With fake
hardware the motors are switched on at start; `controller` (default joint_trajectory, which
holds and takes trajectory goals) is started once the motors are on.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, fields

from rci_driver.spec import MODELS


@dataclass
class Args:
    robot_ip: str = "192.168.0.160"
    robot_model: str = "xMatePro7"
    namespace: str = ""
    prefix: str = ""
    use_fake_hardware: bool = True
    record: bool = True
    controller: str = "joint_trajectory"
    robot_port: int = 1337
    local_address: str = "0.0.0.0"
    local_port: int = 1337
    params_file: str = ""


HELP = {
    "robot_ip": "the controller's address (ignored with use_fake_hardware)",
    "robot_model": f"one of {', '.join(MODELS)}",
    "namespace": "ROS namespace of the node, its topics, services and actions (e.g. left)",
    "prefix": "prefix of joint and frame names (e.g. left_)",
    "use_fake_hardware": "true: start the built-in simulator on loopback and connect to it",
    "record": "record the session (MCAP bag under recording.folder)",
    "controller": "plugin started once the motors are on ('' for none)",
    "robot_port": "RCI port entered on the HMI (TCP and UDP)",
    "local_address": "this PC's address the state stream arrives on",
    "local_port": "UDP port the controller streams to",
    "params_file": "a parameter file (a copy of config/driver.yaml) applied before these",
}


def text(value) -> str:
    """An argument's value as written on a command line."""
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


class UsageError(ValueError):
    pass


def _bool(name: str, text: str) -> bool:
    low = text.lower()
    if low in ("true", "1", "yes", "on"):
        return True
    if low in ("false", "0", "no", "off"):
        return False
    raise UsageError(f"{name}:={text} is not a boolean; allowed: true, false")


def parse(argv: list[str]) -> tuple[Args, list[str]]:
    """(arguments, the rest: extra --ros-args for the node)."""
    args = Args()
    types = {f.name: f.type for f in fields(Args)}
    rest: list[str] = []
    for i, tok in enumerate(argv):
        if tok == "--ros-args":
            rest = argv[i:]
            break
        name, sep, value = tok.partition(":=")
        if not sep or name not in types:
            raise UsageError(f"{tok!r} is not an argument; allowed: "
                             + ", ".join(f"{n}:=..." for n in types))
        kind = types[name]
        if kind in (bool, "bool"):
            setattr(args, name, _bool(name, value))
        elif kind in (int, "int"):
            try:
                setattr(args, name, int(value))
            except ValueError:
                raise UsageError(f"{name}:={value} is not an integer") from None
        else:
            setattr(args, name, value)
    if args.robot_model not in MODELS:
        raise UsageError(f"robot_model:={args.robot_model} is not a model; allowed: "
                         f"{', '.join(MODELS)}")
    return args, rest


def node_arguments(args: Args, robot: tuple[str, int], local: tuple[str, int]) -> list[str]:
    """The driver's --ros-args for these arguments and controller endpoints."""
    ros = ["--ros-args"]
    if args.params_file:
        ros += ["--params-file", args.params_file]
    ns = args.namespace.strip("/")
    if ns:
        ros += ["-r", f"__ns:=/{ns}"]
    params = {
        "robot_address": robot[0], "robot_port": robot[1],
        "local_address": local[0], "local_port": local[1],
        "robot_model": args.robot_model, "joint_prefix": args.prefix,
        "base_frame": f"{args.prefix}base_link", "tcp_frame": f"{args.prefix}tcp",
        "fc_frame": f"{args.prefix}fc_frame",
        "recording.enabled": args.record, "controller": args.controller,
    }
    if args.use_fake_hardware:
        params["motor_power_at_start"] = True
    if not args.params_file:
        params.update(per_joint_defaults(args.robot_model))
    for k, v in params.items():
        if isinstance(v, list):
            v = "[" + ",".join(repr(float(x)) for x in v) + "]"
        ros += ["-p", f"{k}:={text(v) or chr(39) * 2}"]
    return ros


def per_joint_defaults(model: str) -> dict:
    """config/driver.yaml's per-joint lists (written for 7 joints) for a 6-joint model: the
    first six values, within the model's maxima."""
    from rci_driver.node.params import load_defaults
    from rci_driver.spec import load_spec

    spec = load_spec(model)
    if spec.n == 7:
        return {}
    maxima = {"collision": spec.collision_max, "impedance": spec.joint_impedance_max}
    out = {}
    for k, v in load_defaults().items():
        if isinstance(v, list) and len(v) == 7:
            top = next((m for word, m in maxima.items() if word in k), None)
            vals = v[: spec.n] if top is None else [min(a, b) for a, b in zip(v, top)]
            out[k] = [float(x) for x in vals]
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__.split("\n\n")[0])
        for f in fields(Args):
            print(f"  {f.name + ':=' + text(f.default):<36} {HELP[f.name]}")
        return 0
    try:
        args, extra = parse(argv)
    except UsageError as e:
        print(f"bringup: {e}", file=sys.stderr)
        return 2
    sim = None
    if args.use_fake_hardware:
        from rci_driver.sim.process import SimProcess

        sim = SimProcess(args.robot_model).start()
        robot, local = (sim.address, sim.port), (sim.client_address, sim.client_port)
        print(f"bringup: simulated {args.robot_model} at {sim.address}:{sim.port}", flush=True)
    else:
        robot, local = (args.robot_ip, args.robot_port), (args.local_address, args.local_port)
    from rci_driver.node.__main__ import main as driver_main

    try:
        ros = node_arguments(args, robot, local)
        return driver_main([sys.argv[0], *ros, *extra[1:]])
    finally:
        if sim is not None:
            sim.stop()


if __name__ == "__main__":
    sys.exit(main())

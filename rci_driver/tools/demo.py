"""`make run`: the simulated xMatePro7 on a loopback address, the driver node connected to it, and a
short demonstration that drives it through ROS (services, the MoveJoints action, topics).

    python -m rci_driver.tools.demo [--cycles 2] [--forever] [--no-ros] [--no-idle-poll]

--no-ros runs the same demonstration through the Python API alone (Robot, move_j, move_l).
The demo spends the CPUs' idle time polling while it runs (rci_driver.realtime.idle_poll; the node's
realtime.idle_poll), as a control PC would keep its cores out of deep idle: the simulator and
the driver share this machine, and a halted vCPU wakes a millisecond late.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from rci_driver.realtime.idle_poll import IdlePoll
from rci_driver.sim import SimProcess

POSE_A = np.radians([0, 30, 0, 60, 0, 30, 0])
POSE_B = np.radians([40, 15, -20, 80, 10, 45, 30])


def _say(text: str) -> None:
    print(f"[demo] {text}", flush=True)


def demo_python(sim: SimProcess, cycles: int) -> None:
    from rci_driver.client.robot import Robot
    from rci_driver.controllers import run as control

    with Robot(sim.address, sim.port, local_address=sim.client_address,
               local_port=sim.client_port, model=sim.model) as robot:
        robot.set_motor_power(True)
        _say(f"motors on: {robot.get_motor_state()}")
        for k in range(cycles):
            for name, goal in (("B", POSE_B), ("A", POSE_A)):
                control.move_j(robot, goal, speed_factor=0.4)
                s = robot.last_loop.stats.percentiles()
                _say(f"cycle {k + 1}: move_j to {name} done, q = "
                     f"{np.round(robot.read_state().q, 3).tolist()}, loop response p50 "
                     f"{s['p50'] * 1e6:.0f} µs, p99.9 {s['p999'] * 1e6:.0f} µs")
        pose = robot.read_state().toolTobase_pos_m.copy()
        pose[2, 3] += 0.05
        control.move_l(robot, pose, speed_factor=0.3)
        _say(f"move_l 5 cm up done, TCP z = {robot.read_state().toolTobase_pos_m[2, 3]:.4f} m")


def demo_ros(sim: SimProcess, cycles: int, forever: bool, folder: Path, idle_poll: bool) -> int:
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.node import Node

    from rci_msgs.action import MoveJoints
    from rci_msgs.srv import SetMotorPower

    args = [sys.executable, "-m", "rci_driver.node", "--ros-args",
            "-p", f"robot_address:={sim.address}", "-p", f"robot_port:={sim.port}",
            "-p", f"local_address:={sim.client_address}", "-p", f"local_port:={sim.client_port}",
            "-p", f"robot_model:={sim.model}", "-p", f"recording.folder:={folder}",
            "-p", f"realtime.idle_poll:={str(idle_poll).lower()}"]
    _say("starting the driver: " + " ".join(args[1:]))
    driver = subprocess.Popen(args)
    rclpy.init()
    node = Node("rci_demo")
    code = 1
    try:
        power = node.create_client(SetMotorPower, "/rci_driver/set_motor_power")
        if not power.wait_for_service(timeout_sec=30.0):
            _say("the driver did not come up")
            return 1
        future = power.call_async(SetMotorPower.Request(on=True))
        rclpy.spin_until_future_complete(node, future, timeout_sec=5.0)
        _say(f"set_motor_power: {future.result().message or future.result().success}")
        mover = ActionClient(node, MoveJoints, "/rci_driver/move_joints")
        mover.wait_for_server(timeout_sec=10.0)
        before = sim.control.status()["counters"]
        k = 0
        while forever or k < cycles:
            k += 1
            for name, goal in (("B", POSE_B), ("A", POSE_A)):
                g = MoveJoints.Goal(positions=goal.tolist(), speed_factor=0.4)
                sent = mover.send_goal_async(g)
                rclpy.spin_until_future_complete(node, sent, timeout_sec=5.0)
                handle = sent.result()
                if handle is None or not handle.accepted:
                    _say(f"MoveJoints to {name} was refused")
                    return 1
                done = handle.get_result_async()
                rclpy.spin_until_future_complete(node, done, timeout_sec=30.0)
                res = done.result().result
                final = np.array(res.final_positions)
                error = np.abs(final - goal).max() if final.size == goal.size else float("nan")
                _say(f"cycle {k}: MoveJoints to {name}: success={res.success}"
                     f"{' ' + res.message if res.message else ''}; final q = "
                     f"{np.round(final, 4).tolist()}, largest error to the goal "
                     f"{error * 1e3:.3f} mrad")
                if not res.success:
                    return 1
        after = sim.control.status()["counters"]
        executed = after["commands_executed"] - before["commands_executed"]
        missed = after["missed_cycles"] - before["missed_cycles"]
        _say(f"simulator, while the driver commanded: {executed} commands executed, {missed} "
             f"cycles missed, success {100.0 * executed / max(1, executed + missed):.2f} %")
        code = 0
        return code
    finally:
        node.destroy_node()
        rclpy.shutdown()
        driver.send_signal(signal.SIGINT)
        try:
            driver.wait(20)
        except subprocess.TimeoutExpired:
            driver.kill()
        if driver.returncode != 0:
            _say(f"the driver exited with status {driver.returncode}")


def newest_bag(folder: Path, since: float) -> Path | None:
    bags = [b for b in folder.glob("*_rci_driver") if b.stat().st_mtime >= since]
    return max(bags, key=lambda b: b.stat().st_mtime) if bags else None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--cycles", type=int, default=2, help="back-and-forth moves (default 2)")
    ap.add_argument("--forever", action="store_true", help="keep moving until Ctrl-C")
    ap.add_argument("--no-ros", action="store_true", help="use the Python API, not the node")
    ap.add_argument("--loss-threshold", type=int, default=100,
                    help="the simulator's consecutive missed cycles before bit 19 (default 100: "
                         "virtual machines can stall a guest for ~20 ms, and the demo should "
                         "show the driver, not the host; a real controller's is set on its HMI)")
    ap.add_argument("--no-idle-poll", action="store_true",
                    help="let idle CPUs halt (the driver's default; the demo polls them)")
    ap.add_argument("--recordings", default="recordings",
                    help="folder of the driver's session bags (default ./recordings)")
    args = ap.parse_args()
    os.environ.setdefault("RCI_DRIVER_LOOPBACK_ONLY", "1")
    folder = Path(args.recordings).resolve()
    t0 = time.time()
    with SimProcess("xMatePro7", loss_threshold=args.loss_threshold) as sim:
        _say(f"simulated xMatePro7 on {sim.address}:{sim.port}, streaming to "
             f"{sim.client_address}:{sim.client_port}")
        try:
            if args.no_ros:
                with IdlePoll() if not args.no_idle_poll else nullcontext():
                    demo_python(sim, args.cycles)
                code = 0
            else:
                code = demo_ros(sim, args.cycles, args.forever, folder, not args.no_idle_poll)
        except KeyboardInterrupt:
            code = 0
        st = sim.control.status()
        _say(f"simulator: {st['counters']['states_sent']} states sent, errors "
             f"{st['errors'] or 'none'}")
    bag = None if args.no_ros else newest_bag(folder, t0)
    if bag is not None:
        _say(f"the session is recorded in {bag}")
        _say(f"its report: python -m rci_driver.tools.report {bag}")
    return code


if __name__ == "__main__":
    sys.exit(main())

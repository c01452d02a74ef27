"""FollowJointTrajectory timing figures the tests hold loosely (they depend on the host):

1. the 10-point trajectory of test_follow_joint_trajectory.py, `--runs` times, with a path
   tolerance of 2 mrad checked by the node on every recorded cycle: how many succeed, and the
   20 Hz feedback's tracking error (p50 / p99 / max) and the simulator's missed commands;
2. two arms at once (test_bringup.py's set-up: a 7-joint and a 6-joint simulator, two bringups
   left/right), `--rounds` simultaneous 2 s goals: each link's command success while both move
   (1 - missed / states sent, from the simulators' counters), min and median over rounds.

    .venv/bin/python bench/bench_trajectory.py --runs 10 --rounds 10
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))


def following(runs: int) -> None:
    import test_follow_joint_trajectory as T
    from control_msgs.msg import JointTolerance
    from fault_support import reset
    from node_harness import NodeUnderTest

    rig = NodeUnderTest("xMatePro7", params=T.PARAMS, loss_threshold=200).start()
    ok, errors, missed = 0, [], []
    try:
        for _ in range(runs):
            reset(rig)
            q0 = T.q_now(rig)
            f = T.smooth(q0, np.array([0.1, -0.08, 0.1, 0.08, -0.1, 0.08, 0.1]), 4.0)
            ts = np.linspace(0.4, 4.0, 10)
            q, v, a = f(ts)
            g = T.goal(T.NAMES, [T.point(t, q[k], v[k], a[k]) for k, t in enumerate(ts)])
            g.path_tolerance = [JointTolerance(name=n, position=2e-3) for n in T.NAMES]
            before = rig.sim.control.status()["counters"]["missed_cycles"]
            st, res, fb = T.run(rig, g)
            ok += res.error_code == T.R.SUCCESSFUL
            errors += [float(np.abs(m.error.positions).max()) for m in fb]
            missed.append(rig.sim.control.status()["counters"]["missed_cycles"] - before)
            if res.error_code:
                print(f"  run failed: {res.error_string}; simulator: "
                      f"{rig.sim.control.status()['last_error']}; feedback {len(fb)}")
    finally:
        rig.stop()
    e = np.array(errors) * 1e3
    print(f"10-point trajectory, path tolerance 2 mrad per cycle: {ok}/{runs} succeeded; "
          f"feedback error p50 {np.median(e):.3f} p99 {np.percentile(e, 99):.3f} max "
          f"{e.max():.3f} mrad ({len(e)} samples); missed commands per run {missed}")


def two_arms(rounds: int) -> None:
    import rclpy
    import test_bringup as B
    from node_harness import wait_future
    from std_srvs.srv import Trigger

    from rci_driver.sim.process import SimProcess

    os.environ["ROS_DOMAIN_ID"] = B.ros_env()["ROS_DOMAIN_ID"]
    if not rclpy.ok():
        rclpy.init()
    node = rclpy.create_node("bench_two_arms")
    import threading

    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor()
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    sims = {"left": SimProcess("xMatePro7", loss_threshold=200).start(),
            "right": SimProcess("xMate3", loss_threshold=200).start()}
    arms = {ns: B.Bringup({"motor_power_at_start": True}, use_fake_hardware=False,
                          namespace=ns, prefix=f"{ns}_", robot_model=s.model,
                          robot_ip=s.address, robot_port=s.port,
                          local_address=s.client_address, local_port=s.client_port)
            for ns, s in sims.items()}
    rates = {ns: [] for ns in arms}
    try:
        for ns in arms:
            B.controller_running(node, f"/{ns}", list(arms.values()))
        for r in range(rounds):
            sign = 1 if r % 2 == 0 else -1
            goals, before = {}, {}
            for ns, s in sims.items():
                names, q0 = B.joint_positions(node, f"/{ns}/joint_states", list(arms.values()))
                goals[ns] = B.trajectory(names, q0, 0, sign * 0.2, 2.0)
                before[ns] = s.control.status()["counters"]
            handles = {ns: B.send(node, f"/{ns}", g)[1] for ns, g in goals.items()}
            failed = set()
            for ns, h in handles.items():
                res = wait_future(h.get_result_async(), 30.0, ns)
                if res.result.error_code:
                    failed.add(ns)
                    print(f"  {ns} round {r}: {res.result.error_string}")
            for ns in failed:  # not counted; the next round starts recovered
                recover = node.create_client(Trigger, f"/{ns}/rci_driver/error_recovery")
                recover.wait_for_service(5.0)
                wait_future(recover.call_async(Trigger.Request()), 15.0, "error_recovery")
                node.destroy_client(recover)
            for ns, s in sims.items():
                if ns in failed:
                    continue
                c, b = s.control.status()["counters"], before[ns]
                sent = c["states_sent"] - b["states_sent"]
                rates[ns].append(1.0 - (c["missed_cycles"] - b["missed_cycles"]) / sent)
    finally:
        for b in arms.values():
            b.stop()
        for s in sims.values():
            s.stop()
        ex.shutdown(1.0)
    for ns, rr in rates.items():
        a = np.array(rr) * 100
        if not len(a):
            print(f"two arms, {ns}: no round succeeded")
            continue
        print(f"two arms, {ns}: command success while both move: median {np.median(a):.3f} % "
              f"min {a.min():.3f} % over {len(a)} rounds that succeeded")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=10)
    args = ap.parse_args()
    print(f"load average: {os.getloadavg()}")
    if args.runs:
        following(args.runs)
    if args.rounds:
        two_arms(args.rounds)
    print(f"load average: {os.getloadavg()}")


if __name__ == "__main__":
    main()

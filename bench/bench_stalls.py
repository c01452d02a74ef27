"""A client the host stalls: which stall lengths a motion survives without a reflex.

The host (a busy VM, the hypervisor taking its CPUs) can stop the client process for tens of ms.
This bench does that on purpose: a child process runs motions (move_l, the Cartesian move, and
move_j) against the simulator, and this process stops it with SIGSTOP for a given time every
STALL_EVERY s, then SIGCONT. Per stall length it prints the motions that ended without an error
and the errors by name. A simulator stall-free baseline of the same run is the 0 ms row.

What to read in it (issue 14's note): up to the simulator's coast (--coast-cycles, 20: the
joint target goes on at the last command's velocity through cycles without a command, then
stops) a stalled client answers where its trajectory is and the servo sees no step; beyond the
coast the target has stopped, and the client's answer is a step the servo turns into a
velocity reflex, unless the loop refuses to answer (LinkGap, LoopConfig.max_gap_step: the
rows with 1000 are the rule off). The loss threshold is set above the stalls (LOSS_THRESHOLD)
so that bit 19 does not end the motion first; on a robot set to its usual 10-20 that bit ends
it.

    .venv/bin/python bench/bench_stalls.py [--runs 6] [--stalls 0 10 20 40 60] [--coast 20]
        [--gap-steps 0.005 1000]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "test"))

from helpers import ros_env  # noqa: E402

from rci_driver.scheduling import host_steal_s  # noqa: E402

LOSS_THRESHOLD = 100  # cycles: above every stall measured, so that bit 19 does not hide the rest
STALL_EVERY = 0.25  # s between stalls
MODEL = "xMatePro3"


def child(runs: int, coast: int, gap_step: float) -> None:
    """Run the motions; one JSON line per motion on stdout."""
    from helpers import connect_robot

    from rci_driver.controllers import run as control
    from rci_driver.realtime.loop import LoopConfig
    from rci_driver.sim import SimProcess

    print(json.dumps({"pid": os.getpid()}), flush=True)
    config = LoopConfig(max_gap_step=gap_step)
    for k in range(runs):
        for kind in ("move_l", "move_j"):
            with SimProcess(MODEL, extra_args=("--motors-on", "--coast-cycles", str(coast)),
                            loss_threshold=LOSS_THRESHOLD) as sim, connect_robot(sim) as robot:
                try:
                    if kind == "move_l":
                        goal = robot.read_state().toolTobase_pos_m.copy()
                        goal[:3, 3] += [-0.04, 0.03, 0.05]
                        control.move_l(robot, goal, speed_factor=0.5, config=config,
                                       priority=40)
                    else:
                        q = robot.read_state().q.copy() + 0.3
                        control.move_j(robot, q, speed_factor=0.5, config=config, priority=40)
                    out = "ok"
                except Exception as e:  # noqa: BLE001 - what ended the motion is the result
                    out = f"{type(e).__name__}: {str(e).splitlines()[0][:120]}"
            print(json.dumps({"run": k, "kind": kind, "result": out}), flush=True)


def run(stall_ms: float, runs: int, coast: int, gap_step: float) -> list[dict]:
    proc = subprocess.Popen([sys.executable, __file__, "--child", str(runs), "--coast",
                             str(coast), "--gap-steps", str(gap_step)],
                            stdout=subprocess.PIPE, text=True,
                            env=ros_env())  # no ROS in the child: for RCI_DRIVER_LOOPBACK_ONLY
    pid = json.loads(proc.stdout.readline())["pid"]
    results: list[dict] = []
    os.set_blocking(proc.stdout.fileno(), False)
    while proc.poll() is None:
        time.sleep(STALL_EVERY)
        if stall_ms > 0:
            try:
                os.kill(pid, signal.SIGSTOP)
                time.sleep(stall_ms * 1e-3)
            finally:
                os.kill(pid, signal.SIGCONT)
        for line in iter(proc.stdout.readline, ""):
            results.append(json.loads(line))
    os.set_blocking(proc.stdout.fileno(), True)
    results += [json.loads(line) for line in proc.stdout.read().splitlines() if line]
    return results


def report(stall: float, gap_step: float, a: argparse.Namespace) -> None:
    s0 = host_steal_s()
    results = run(stall, a.runs, a.coast, gap_step)
    steal = host_steal_s() - s0
    for kind in ("move_l", "move_j"):
        mine = [r["result"] for r in results if r["kind"] == kind]
        # the robot's error bits by name, else what the loop raised (LinkGap: a stall past the
        # coast at speed, the motion stopped before the step)
        errors = Counter(r.split(": ")[-1] if "by the controller" in r else r.split(":")[0]
                         for r in mine if r != "ok")
        print(f"stall {stall:3.0f} ms  max_gap_step {gap_step:6.3f}  {kind}: "
              f"{mine.count('ok')}/{len(mine)} "
              f"ok  {dict(errors) or ''}  (host steal {steal:.2f} s)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=6, help="motions of each kind per stall length")
    ap.add_argument("--stalls", type=float, nargs="+", default=[0, 10, 20, 40, 60],
                    help="stall lengths (ms)")
    ap.add_argument("--coast", type=int, default=20,
                    help="the simulator's --coast-cycles (its default 20)")
    ap.add_argument("--gap-steps", type=float, nargs="+", default=[0.005, 1000.0],
                    help="LoopConfig.max_gap_step values, each a row (0.005: the default; 1000: "
                         "the rule off)")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child is not None:
        child(a.child, a.coast, a.gap_steps[0])
        return
    print(f"{MODEL}, loss threshold {LOSS_THRESHOLD}, coast {a.coast} cycles, a stall every "
          f"{STALL_EVERY} s, {a.runs} motions of each kind per row")
    for stall in a.stalls:
        for gap_step in a.gap_steps:
            report(stall, gap_step, a)


if __name__ == "__main__":
    main()

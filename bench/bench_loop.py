"""The client's 1 kHz loop against the simulator: response time, success rate, missed cycles.

Two clients in the same run, idle and (with --hog) with a busy process on the other core:
* baseline: a bare echo client (receive, answer the same id with the measured q; no shaping,
  no controller) — the floor of Python UDP request/reply on this machine;
* rci_driver: control() with a callback streaming a smooth joint motion, through shaping.
Targets (issue 3): response p99.9 < 200 µs, success rate >= 99.9 %, no run of >= 5 misses.

    .venv/bin/python bench/bench_loop.py --seconds 60 [--hog] [--model xMatePro7]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "test"))

from rci_driver import control, wire  # noqa: E402
from rci_driver.errors import RciError  # noqa: E402
from rci_driver.loop import LoopConfig, MotionFinished  # noqa: E402
from rci_driver.robot import Robot  # noqa: E402
from rci_driver.rt import gc_paused, make_normal, make_realtime  # noqa: E402
from rci_driver.sim import SimProcess  # noqa: E402


def hog() -> subprocess.Popen:
    """A process that keeps one core busy (the other core of a 2-core machine)."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def steal_s() -> float:
    """Time the hypervisor ran something else while this VM wanted a CPU (/proc/stat steal)."""
    with open("/proc/stat") as f:
        return int(f.readline().split()[8]) / os.sysconf("SC_CLK_TCK")


def percentiles_us(ns: np.ndarray) -> str:
    if len(ns) == 0:
        return "no samples"
    p = np.percentile(ns, [50, 99, 99.9]) / 1000
    return (f"p50 {p[0]:7.1f}  p99 {p[1]:7.1f}  p99.9 {p[2]:7.1f}  max {ns.max() / 1000:8.1f} µs")


def sim_figures(sim: SimProcess) -> dict:
    s = sim.control.status()
    c = s["counters"]
    armed = c["missed_cycles"] + c["commands_executed"]
    return {"success": 1.0 - c["missed_cycles"] / armed if armed else 0.0,
            "window": s["success_rate"], "missed": c["missed_cycles"],
            "longest": c["longest_miss_run"], "states": c["states_sent"],
            "interval": s["timing_us"]["send_interval"]}


def run_baseline(robot: Robot, seconds: float, priority: int) -> np.ndarray:
    """Echo client: the cheapest possible answer to each state."""
    udp = robot.udp
    state = wire.new_state()
    cmd = wire.new_command()
    n = int(seconds * 1000)
    out = np.zeros(n, dtype=np.int64)
    robot.start_move(wire.ControllerMode.JOINT_POSITION, wire.StartMotionMode.JOINT_POSITION)
    udp.drain()
    udp.recv_state(state, 0.1)
    cmd["q_c"] = state["q"]
    if priority:
        make_realtime(priority)
    perf = time.perf_counter_ns
    i = 0
    with gc_paused():
        while i < n:
            if not udp.recv_state(state, 0.002):
                continue
            t0 = perf()
            cmd["message_id"] = state["message_id"]
            udp.send_command(cmd)
            out[i] = perf() - t0
            i += 1
    if priority:
        make_normal()
    robot.stop_move()
    return out


def run_driver(robot: Robot, seconds: float, priority: int,
               spin: float | None = None) -> np.ndarray:
    q0 = robot.read_state().q.copy()
    amp = np.full(robot.spec.n, 0.15)
    f = 0.25  # Hz: 0.24 rad/s peak, well inside every limit
    k = [0]
    clock = [0.0]

    def wave(state, dt):  # a function of time (dt > one cycle after lost or skipped states)
        k[0] += 1
        clock[0] += dt
        q = q0 + amp * (1 - np.cos(2 * np.pi * f * clock[0]))
        return MotionFinished(q0) if clock[0] >= seconds else q

    robot.start_move(wire.ControllerMode.JOINT_POSITION, wire.StartMotionMode.JOINT_POSITION)
    try:
        config = LoopConfig() if spin is None else LoopConfig(spin=spin)
        control.control(robot, wave, config=config, priority=priority)
    except RciError as e:  # report what the run achieved until the controller stopped it
        print(f"       run stopped after {k[0]} cycles: {e}")
        robot.automatic_error_recovery()
    s = robot.last_loop.stats
    return s.response_ns[: min(s.count, len(s.response_ns))].copy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--model", default="xMatePro7")
    ap.add_argument("--hog", action="store_true", help="also run with a busy process")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority (0 = none)")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="the loop's busy-wait before each state (default: LoopConfig's)")
    args = ap.parse_args()
    loads = ["idle"] + (["hog"] if args.hog else [])
    spin = None if args.spin_us is None else args.spin_us * 1e-6
    print(f"{args.model}, {args.seconds:g} s per run, client SCHED_FIFO {args.priority}, "
          f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    for load in loads:
        h = hog() if load == "hog" else None
        try:
            with SimProcess(args.model, extra_args=("--motors-on",)) as sim:
                with Robot(sim.address, sim.port, local_address=sim.client_address,
                           local_port=sim.client_port, model=args.model) as robot:
                    for name, fn in (("baseline echo", run_baseline), ("rci_driver", run_driver)):
                        sim.control.reset_counters()
                        steal0 = steal_s()
                        resp = (run_driver(robot, args.seconds, args.priority, spin)
                                if fn is run_driver else fn(robot, args.seconds, args.priority))
                        fig = sim_figures(sim)
                        ok = (np.percentile(resp, 99.9) < 200e3 and fig["success"] >= 0.999
                              and fig["longest"] < 5)
                        print(f"[{load:4}] {name:<14} response {percentiles_us(resp)}")
                        print(f"       {'':<14} sim: success {fig['success'] * 100:7.3f} % (last "
                              f"1000 cycles {fig['window'] * 100:.1f} %)  missed "
                              f"{fig['missed']}  longest miss run {fig['longest']}  states "
                              f"{fig['states']}  -> {'meets' if ok else 'MISSES'} targets")
                        stolen = steal_s() - steal0
                        print(f"       {'':<14} host steal during the run {stolen:.2f} s "
                              "(/proc/stat: the VM wanted a CPU the host gave elsewhere)")
        finally:
            if h is not None:
                h.kill()


if __name__ == "__main__":
    main()

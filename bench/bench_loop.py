"""The client's 1 kHz loop against the simulator: response time, success rate, missed cycles.

Three clients in the same run, idle and (with --hog) with a busy process on the other core:
* baseline: a bare echo client (receive, answer the same id with the measured q; no shaping,
  no controller) — the floor of Python UDP request/reply on this machine;
* rci_driver: control() with a callback streaming a smooth joint motion in time, through
  shaping; declared as not reading the state (reads_state=False), so the loop runs it a cycle
  ahead and answers each state with only the send;
* rci_driver, reads state: the same callback declared as reading the state (the default), so
  it runs, and is shaped, after each state arrives. Printed, and its ratio on the line before
  the last.
Targets (issue 14): response p99.9 <= 3x the echo's p99.9 of the same run and <= 200 µs,
success rate >= 99.95 %, no run of >= 3 missed cycles. --cpu pins both clients (realtime.cpu).
--arms 2: two simulators (xMatePro7, xMate3) and two clients in two processes at once, both
echoes, then both rci_driver loops, with the default real-time settings (the spin slot rule of
rt.SpinClaim decides which loop may busy-wait; --spin-us 0 turns the spin off in both). The
last line is the ratio of the p99.9s. --idle-poll: every CPU's idle time polled for the whole
run, the echo's phases included (rci_driver.realtime.idle_poll, the node's realtime.idle_poll).
Before and after the run, bench/host_freezes.py spins on every CPU (--freeze-probe s, 0: not)
for the host's vCPU freezes; the lines before the ratios say how many of each client's missed
cycles fell at one, and its success without them (shown, not judged: the targets count every
missed cycle).

    .venv/bin/python bench/bench_loop.py --seconds 60 [--hog] [--cpu 1] [--arms 2] [--idle-poll]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys
import time
from contextlib import contextmanager, nullcontext

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "test"))

import host_freezes  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.client.robot import Robot  # noqa: E402
from rci_driver.controllers import run as control  # noqa: E402
from rci_driver.errors import RciError  # noqa: E402
from rci_driver.realtime.idle_poll import IdlePoll  # noqa: E402
from rci_driver.realtime.loop import LoopConfig, MotionFinished  # noqa: E402
from rci_driver.scheduling import gc_paused, host_steal_s, make_normal, make_realtime  # noqa: E402
from rci_driver.sim import SimProcess  # noqa: E402


def hog() -> subprocess.Popen:
    """A process that keeps one core busy (the other core of a 2-core machine)."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def percentiles_us(ns: np.ndarray) -> str:
    if len(ns) == 0:
        return "no samples"
    p = np.percentile(ns, [50, 99, 99.9]) / 1000
    return (f"p50 {p[0]:7.1f}  p99 {p[1]:7.1f}  p99.9 {p[2]:7.1f}  max {ns.max() / 1000:8.1f} µs")


def sim_figures(sim: SimProcess) -> dict:
    """What the simulator counted since its counters were reset (every bench's one reading):
    success over the armed cycles, the misses by cause and when they fell, the stream."""
    s = sim.control.status()
    c = s["counters"]
    executed, missed = c["commands_executed"], c["missed_cycles"]
    armed = executed + missed
    return {"success": executed / armed if armed else 0.0, "window": s["success_rate"],
            "missed": missed, "late": c["missed_while_late"], "silent": c["missed_silent"],
            "longest": c["longest_miss_run"], "executed": executed, "armed": armed,
            "reflexes": c["reflexes"], "errors": s["errors"], "states": c["states_sent"],
            "excused": c["excused_late_states"],
            "interval": s["timing_us"]["send_interval"], "misses": sim.control.misses()}


def recovered(robot: Robot) -> None:
    """Before a phase: clear a reflex the last one left (a run of lost cycles over the
    simulator's threshold trips one; the echo answers but never reads error bits), so that the
    next phase still runs; say which."""
    names = robot.read_state().error_names
    if names:
        print(f"       the previous phase left the robot in a reflex ({', '.join(names)}): "
              "automatic error recovery")
        robot.automatic_error_recovery()


def run_baseline(robot: Robot, seconds: float, priority: int) -> np.ndarray:
    """Echo client: the cheapest possible answer to each state."""
    recovered(robot)
    udp = robot.udp
    state = wire.new_state()
    cmd = wire.new_command()
    n = int(seconds * 1000)
    out = np.zeros(n, dtype=np.int64)
    robot.start_move(wire.ControllerMode.JOINT_POSITION, wire.StartMotionMode.JOINT_POSITION)
    udp.drain()
    udp.recv_state(state, 0.1)
    cmd["q_c"] = state["q"]
    perf = time.perf_counter_ns
    i = 0
    with gc_paused():  # its full pass before the raise, as the loop's (run_controller)
        if priority:
            make_realtime(priority)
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
               spin: float | None = None, reads_state: bool = False) -> np.ndarray:
    q0 = robot.read_state().q.copy()
    amp = np.full(robot.spec.n, 0.15)
    f = 0.25  # Hz: 0.24 rad/s peak, well inside every limit
    k = [0]
    clock = [0.0]

    def wave(state, dt):  # a function of time (dt > one cycle after lost or skipped states)
        k[0] += 1
        clock[0] += dt
        q = q0 + amp * (1 - np.cos(2 * np.pi * f * clock[0]))
        return MotionFinished(q) if clock[0] >= seconds else q  # ends where it is (any length)

    recovered(robot)
    robot.start_move(wire.ControllerMode.JOINT_POSITION, wire.StartMotionMode.JOINT_POSITION)
    try:
        config = LoopConfig() if spin is None else LoopConfig(spin=spin)
        control.control(robot, wave, config=config, priority=priority, reads_state=reads_state)
    except RciError as e:  # report what the run achieved until the controller stopped it
        print(f"       run stopped after {k[0]} cycles: {e}")
        robot.automatic_error_recovery()
    s = robot.last_loop.stats
    run_driver.spinning = robot.last_loop.spinning
    return s.response_ns[: min(s.count, len(s.response_ns))].copy()


CPU: int | None = None  # --cpu: the client's thread only, while it runs (realtime.cpu)


@contextmanager
def pinned():
    """Pin the calling thread to CPU for a client run, as realtime.cpu pins the loop. Pinning the
    whole bench would pin the simulators and the hog it starts to the same core (they inherit
    the affinity), which measures a shared core, not a pinned loop."""
    if CPU is None:
        yield
        return
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {CPU})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


TARGET_RATIO, TARGET_US, TARGET_SUCCESS, TARGET_RUN = 3.0, 200.0, 0.9995, 3
FREEZE_PROBE_S = 10.0  # --freeze-probe: host_freezes.probe before and after the run
REPORTED: list[tuple[str, dict]] = []  # (client (load), its simulator figures), as reported
SIM_ARGS: tuple[str, ...] = ()  # more simulator options (--sim-arg)


def target_checks(p999: float, echo_p999: float | None, success: float,
                  longest: int) -> dict[str, bool]:
    """Issue 14's loop targets, each on its own (bench_node prints them a line each)."""
    return {"p99.9": (echo_p999 is None or p999 <= TARGET_RATIO * echo_p999) and p999 <= TARGET_US,
            "success": success >= TARGET_SUCCESS, "longest run": longest < TARGET_RUN}


def meets(resp: np.ndarray, fig: dict, echo_p999: float | None) -> bool:
    p999 = np.percentile(resp, 99.9) / 1000 if len(resp) else float("inf")
    return all(target_checks(p999, echo_p999, fig["success"], fig["longest"]).values())


def report(load: str, name: str, resp: np.ndarray, fig: dict, stolen: float,
           echo_p999: float | None, extra: str = "") -> float:
    """Print one client's figures (kept for the host-freeze lines); returns its p99.9 (µs)."""
    REPORTED.append((f"{name} ({load})", fig))
    p999 = float(np.percentile(resp, 99.9) / 1000) if len(resp) else float("nan")
    ratio = f"  p99.9 {p999 / echo_p999:.1f}x the echo's" if echo_p999 else ""
    print(f"[{load:4}] {name:<23} response {percentiles_us(resp)}{ratio}")
    print(f"       {'':<23} sim: success {fig['success'] * 100:7.3f} % (last "
          f"1000 cycles {fig['window'] * 100:.1f} %)  missed "
          f"{fig['missed']} ({fig['late']} while the simulator woke late, {fig['silent']} with "
          f"no command arrived in time)  longest miss run "
          f"{fig['longest']}  states "
          f"{fig['states']}  excused {fig['excused']}  "
          f"-> {'meets' if meets(resp, fig, echo_p999) else 'MISSES'} targets{extra}")
    print(f"       {'':<23} host steal during the run {stolen:.2f} s, load average "
          f"{os.getloadavg()[0]:.2f}")
    return p999


def spin_label(spinning: bool, spin: float | None) -> str:
    if spinning:
        return "on"
    return "off (--spin-us 0)" if spin == 0 else "off (no spin slot)"


READS_STATE = "rci_driver, reads state"  # the same wave, declared as reading the state


def one_load(load: str, model: str, seconds: float, priority: int, spin) -> tuple[float, float]:
    """Echo, then rci_driver (the wave run a cycle ahead), then the same wave declared as
    reading the state (computed after each state arrives), on one simulator; returns the
    ratios of their p99.9 to the echo's."""
    with SimProcess(model, extra_args=("--motors-on", *SIM_ARGS)) as sim, \
            Robot(sim.address, sim.port, local_address=sim.client_address,
                  local_port=sim.client_port, model=model) as robot:
        echo = None
        ratios = []
        for name in ("baseline echo", "rci_driver", READS_STATE):
            sim.control.reset_counters()
            steal0 = host_steal_s()
            with pinned():
                resp = (run_baseline(robot, seconds, priority) if echo is None
                        else run_driver(robot, seconds, priority, spin, name == READS_STATE))
            fig = sim_figures(sim)
            extra = ""
            if echo is not None:
                stats = robot.last_loop.stats
                extra = (f"; loop spin {spin_label(run_driver.spinning, spin)}"
                         f", {stats.ahead / max(stats.count, 1) * 100:.1f} % of cycles ahead")
            p = report(load, name, resp, fig, host_steal_s() - steal0, echo, extra)
            if echo is None:
                echo = p
            else:
                ratios.append(p / echo)
    return ratios[0], ratios[1]


def _arm(model: str, seconds: float, priority: int, barrier, out, sim_args=(),
         spin: float | None = None) -> None:
    """One arm of the two-arm phase, in a process of its own (no shared GIL)."""
    global SIM_ARGS
    SIM_ARGS = tuple(sim_args)
    try:
        with SimProcess(model, extra_args=("--motors-on", *SIM_ARGS)) as sim, \
                Robot(sim.address, sim.port, local_address=sim.client_address,
                      local_port=sim.client_port, model=model) as robot:
            res = {}
            for name in ("echo", "driver"):
                barrier.wait(60)
                sim.control.reset_counters()
                resp = (run_baseline(robot, seconds, priority) if name == "echo"
                        else run_driver(robot, seconds, priority, spin))
                res[name] = (resp, sim_figures(sim))
            res["spinning"] = run_driver.spinning
            out.put((model, res))
    except Exception as e:  # noqa: BLE001 - reported by the parent
        barrier.abort()
        out.put((model, f"{type(e).__name__}: {e}"))


def two_arms(load: str, seconds: float, priority: int, spin: float | None = None) -> float:
    """Two simulators and two clients at once; returns the worse ratio of the two."""
    ctx = mp.get_context("spawn")
    barrier, out = ctx.Barrier(2), ctx.Queue()
    models = ("xMatePro7", "xMate3")
    procs = [ctx.Process(target=_arm, args=(m, seconds, priority, barrier, out, SIM_ARGS, spin))
             for m in models]
    steal0 = host_steal_s()
    for p in procs:
        p.start()
    results = dict(out.get(timeout=4 * seconds + 120) for _ in procs)
    for p in procs:
        p.join(30)
    stolen = host_steal_s() - steal0
    worst = 0.0
    for model in models:
        res = results[model]
        if isinstance(res, str):
            print(f"[{load:4}] {model}: failed: {res}")
            worst = float("inf")
            continue
        echo = report(load, f"{model} echo", *res["echo"], stolen, None)
        p = report(load, f"{model} loop", *res["driver"], stolen, echo,
                   f"; loop spin {spin_label(res['spinning'], spin)}")
        worst = max(worst, p / echo)
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--model", default="xMatePro7")
    ap.add_argument("--hog", action="store_true", help="also run with a busy process")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority (0 = none)")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="the loop's busy-wait before each state (default: LoopConfig's)")
    ap.add_argument("--cpu", type=int, default=None,
                    help="pin the client threads to this CPU while they run (one arm)")
    ap.add_argument("--arms", type=int, default=1, choices=(1, 2),
                    help="2: two simulators and two loops at once (xMatePro7 and xMate3)")
    ap.add_argument("--sim-arg", action="append", default=[],
                    help="a simulator option, e.g. --sim-arg=--command-policy=first-per-id")
    ap.add_argument("--idle-poll", action="store_true",
                    help="the CPUs' idle time polled for the whole run, echo included "
                         "(rci_driver.realtime.idle_poll)")
    ap.add_argument("--freeze-probe", type=float, default=FREEZE_PROBE_S,
                    help="s of bench/host_freezes.py before and after the run, to set the "
                         "missed cycles beside the host's vCPU freezes (0: none)")
    args = ap.parse_args()
    global SIM_ARGS
    SIM_ARGS = tuple(args.sim_arg)
    loads = ["idle"] + (["hog"] if args.hog else [])
    spin = None if args.spin_us is None else args.spin_us * 1e-6
    global CPU
    CPU = args.cpu
    print(f"{args.model if args.arms == 1 else 'xMatePro7 + xMate3 at once'}, {args.seconds:g} s "
          f"per run, client SCHED_FIFO {args.priority}, {os.cpu_count()} cores"
          f"{f', clients pinned to CPU {args.cpu}' if args.cpu is not None else ''}, load "
          f"average {os.getloadavg()[0]:.2f}"
          f"{', simulator ' + ' '.join(SIM_ARGS) if SIM_ARGS else ''}"
          f"{', idle time polled' if args.idle_poll else ''}")
    ratios, reading = {}, {}
    before = host_freezes.probe(args.freeze_probe) if args.freeze_probe > 0 else None
    if before is not None:
        print(f"host: {before.summary()}")
    with IdlePoll() if args.idle_poll else nullcontext():
        for load in loads:
            h = hog() if load == "hog" else None
            try:
                if args.arms == 2:
                    ratios[load] = two_arms(load, args.seconds, args.priority, spin)
                else:
                    ratios[load], reading[load] = one_load(load, args.model, args.seconds,
                                                           args.priority, spin)
            finally:
                if h is not None:
                    h.kill()
                    h.wait()
    if before is not None:
        for line in host_freezes.report_lines(REPORTED, before,
                                              host_freezes.probe(args.freeze_probe)):
            print(line)
    if reading:
        print("ratio p99.9 rci_driver (callback reads the state)/echo: "
              + " ".join(f"{k} {v:.1f}" for k, v in reading.items()))
    print("ratio p99.9 rci_driver/echo: " + " ".join(f"{k} {v:.1f}" for k, v in ratios.items()))


if __name__ == "__main__":
    main()

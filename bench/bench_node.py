"""The ROS 2 node against the simulator, beside the client alone: what ROS costs the 1 kHz loop.

0. the baseline of the same run: a bare echo client (bench_loop's) for min(N, 30) s;
1. client alone: Robot + control.move_j back and forth for N s (no ROS in the process);
2. the node (python -m rci_driver.node) with joint_states and robot_state at 1 kHz and
   recording on, a probe process (topic_probe.py) subscribing to both (once its readers have
   matched and caught up: TopicProbe.settle): idle for N/4 s (5 s at least), then MoveJoints
   goals back and forth for N s;
3. overload, on purpose: every state topic at 1 kHz (joint_states, robot_state, wrench,
   wrench_fc, tcp_pose: more than the node can publish) for N/4 s, idle: the publisher must
   publish the newest states and count what it skipped, the latency must stay bounded.
Printed side by side: loop response time (echo and client: every cycle; node: per 1000-cycle
window from link_statistics, and every cycle as its bag recorded it, read back with rosbags),
each p99.9 as a multiple of the echo's, the simulated
controller's success rate, missed cycles and longest miss run, then the node's achieved topic
rates, topic latency (header stamp -> DDS reception in the probe) and CPU use of the node
process and of its real-time child (from /proc/<pid>/stat), idle and moving; last, the
issue's node targets one line each (meets / MISSES, and the limit) and
`ratio p99.9 node/echo: idle|hog X.X`.
With --hog a busy process competes for the CPUs during both runs. Before and after, with no
other load, bench/host_freezes.py spins on every CPU for the host's vCPU freezes (--freeze-probe
s; 0: not); the last lines say how many of each run's missed cycles fell at one, and its success
without them (shown, not judged: the targets count every missed cycle).

    .venv/bin/python bench/bench_node.py --seconds 60 [--hog] [--priority 80]
"""

from __future__ import annotations

import argparse
import glob
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "test"))

import host_freezes  # noqa: E402
from bench_loop import (  # noqa: E402
    FREEZE_PROBE_S,
    TARGET_RATIO,
    TARGET_RUN,
    TARGET_SUCCESS,
    TARGET_US,
    hog,
    percentiles_us,
    recovered,
    run_baseline,
    sim_figures,
    target_checks,
)
from helpers import ros_env  # noqa: E402

os.environ.update(ros_env())

from rci_driver.client.robot import Robot  # noqa: E402
from rci_driver.controllers import run as control  # noqa: E402
from rci_driver.errors import RciError  # noqa: E402
from rci_driver.realtime.idle_poll import IdlePoll  # noqa: E402
from rci_driver.scheduling import host_steal_s  # noqa: E402
from rci_driver.sim import SimProcess  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
SLOWEST = 5  # the node's slowest recorded cycles printed, with where in a move they were


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(entry))
            except OSError:
                pass
    return out


def realtime_child(pid: int) -> int | None:
    for c in children(pid):
        with open(f"/proc/{c}/cmdline", "rb") as f:
            cmd = f.read()
        if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
            return c
    return None


def sim_runs(client: dict, node: dict) -> list[tuple[str, dict]]:
    """The run's three readings of the simulator (sim_figures), named as the report names them."""
    return [("baseline echo", client["echo_sim"]), ("client alone", client["sim"]),
            ("node", node["sim"])]


class TopicProbe:
    """bench/topic_probe.py in a process of its own: the topics' samples, taken without an
    executor (one in this process, at 2 kHz, took 80 % of a core beside the node it measured)."""

    def __init__(self, env: dict, topics: dict[str, tuple[str, str]], timeout: float = 30.0):
        """topics: name -> (full topic name, type as pkg/msg/Name)."""
        args = [sys.executable, os.path.join(HERE, "topic_probe.py")]
        for full, kind in topics.values():
            args += [full, kind]
        self.names = list(topics)
        self.dir = tempfile.mkdtemp(prefix="bench_probe_")
        self.proc = subprocess.Popen(args, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1)
        self._expect("ready", timeout)

    def _expect(self, word: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self.proc.stdout], [], [], deadline - time.monotonic())
            if not ready:
                break
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"topic_probe exited (code {self.proc.poll()})")
            if line.strip() == word:
                return
        raise RuntimeError(f"topic_probe: no {word!r} within {timeout:g} s")

    def clear(self) -> None:
        self.proc.stdin.write("clear\n")

    def settle(self, rate: float, timeout: float = 20.0, window: float = 0.5,
               limit: float = 0.05) -> float | None:
        """Wait until every topic arrives at half `rate` at least, each within `limit` s of its
        stamp, over one `window`: the probe's readers matched and caught up (a reliable reader
        that matches late is sent the writer's history at once, samples as old as the wait for
        discovery: the probe's start, not the node's latency). Returns the s it took (None: not
        within `timeout`; the phases then run anyway and show it)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            self.clear()
            time.sleep(window)
            got = self.collect()
            if all(len(g["received"]) >= rate * window / 2 and g["received"].max() < limit
                   for g in got.values()):
                return time.monotonic() - t0
        return None

    def collect(self) -> dict[str, dict[str, np.ndarray]]:
        """name -> {"received": DDS reception - stamp, "taken": taken here - stamp, "sent": the
        node's DDS write - stamp} (s)."""
        path = os.path.join(self.dir, "samples.npz")
        self.proc.stdin.write(f"dump {path}\n")
        self._expect("ok", 30.0)
        out = {}
        with np.load(path) as z:
            for i, name in enumerate(self.names):
                stamp = z[f"t{i}_stamp"]
                out[name] = {"received": z[f"t{i}_received"] - stamp,
                             "taken": z[f"t{i}_taken"] - stamp,
                             "sent": z[f"t{i}_source"] - stamp,
                             "at": stamp - stamp[0] if len(stamp) else stamp}
        return out

    def close(self) -> None:
        try:
            self.proc.stdin.close()
            self.proc.wait(10.0)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.dir, ignore_errors=True)


def topic_figures(got: dict, seconds: float) -> dict:
    """Rates received and latencies (DDS reception and taken by the probe) of one phase."""
    out = {}
    for name in ("js", "rs"):
        out[name + "_rate"] = len(got[name]["received"]) / seconds
        out["latency_" + name] = got[name]["received"]
        out["taken_" + name] = got[name]["taken"]
        out["sent_" + name] = got[name]["sent"]
        lat = got[name]["received"]
        out["worst_at_" + name] = float(got[name]["at"][lat.argmax()]) if len(lat) else None
    return out


def published(diag) -> tuple[float, dict]:
    """(time, {topic: messages published so far}) from the node's newest diagnostics."""
    m = diag.wait(lambda m: any(s.name == "rci_driver: link" for s in m.status), timeout=5.0)
    m = diag.messages[-1] if diag.messages else m
    for s in m.status:
        if s.name == "rci_driver: link":  # "published <topic>" -> topic; "skipped <topic>" kept
            return time.monotonic(), {
                (kv.key[10:] if kv.key.startswith("published ") else kv.key): int(kv.value)
                for kv in s.values if kv.key.startswith(("published ", "skipped "))}
    return time.monotonic(), {}


def recorder_status(diag) -> tuple[float, dict]:
    """(time, the values of the node's recording status) from its newest diagnostics."""
    m = diag.wait(lambda m: any(s.name == "rci_driver: recording" for s in m.status), 5.0)
    m = diag.messages[-1] if diag.messages else m
    for s in m.status:
        if s.name == "rci_driver: recording":
            return time.monotonic(), {kv.key: kv.value for kv in s.values}
    return time.monotonic(), {}


def rate(a: tuple[float, dict], b: tuple[float, dict]) -> dict:
    dt = b[0] - a[0]
    return {k: (b[1][k] - a[1].get(k, 0)) / dt for k in b[1]} if dt > 0 else {}


def goals(q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = q0.copy(), q0.copy()
    a[0] += 0.3
    a[3] -= 0.2
    b[0] -= 0.3
    b[3] += 0.1
    return a, b


# ---------------------------------------------------------------------------------------------


ECHO_SECONDS = 30.0  # the echo baseline's length (at most the bench's --seconds)


def run_client(model: str, seconds: float, priority: int, spin_us: float | None = None) -> dict:
    from rci_driver.realtime.loop import LoopConfig

    config = None if spin_us is None else LoopConfig(spin=spin_us * 1e-6)
    with SimProcess(model, loss_threshold=1000) as sim:
        robot = Robot(sim.address, sim.port, sim.client_address, sim.client_port, model=model)
        try:
            robot.set_motor_power(True)
            # the baseline of the same run: a bare echo on the same simulator
            echo = run_baseline(robot, min(seconds, ECHO_SECONDS), priority)
            echo_sim = sim_figures(sim)  # its misses: what the host alone costs in this run
            qa, qb = goals(robot.read_state().q.copy())
            sim.control.reset_counters()
            responses, moves = [], 0
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                try:
                    control.move_j(robot, qa if moves % 2 == 0 else qb, 0.3, config=config,
                                   priority=priority)
                except RciError as e:  # a stopped move is a figure of the run, not its end
                    print(f"client alone: move {moves} stopped: {e}", flush=True)
                    recovered(robot)
                s = robot.last_loop.stats
                responses.append(s.response_ns[: min(s.count, len(s.response_ns))].copy())
                moves += 1
            return {"responses": np.concatenate(responses), "moves": moves,
                    "sim": sim_figures(sim), "echo": echo, "echo_sim": echo_sim}
        finally:
            robot.close()


NODE_RATES = {"joint_states_rate": 1000.0, "robot_state_rate": 1000.0, "wrench_rate": 0.0,
              "tcp_pose_rate": 0.0, "diagnostics_rate": 2.0}


def run_node(model: str, seconds: float, priority: int, recording=None,
             rates: dict | None = None, spin_us: float | None = None) -> dict:
    """`recording`: a folder for the node's bag (None: recording off); `rates`: the node's
    rate parameters (default NODE_RATES; {} = the node's own defaults)."""
    import rclpy  # noqa: F401 - after the environment is set
    from diagnostic_msgs.msg import DiagnosticArray
    from node_harness import NodeUnderTest, action_client

    from rci_msgs.action import MoveJoints
    from rci_msgs.msg import LinkStatistics

    rates = NODE_RATES if rates is None else rates
    rig = NodeUnderTest(model, plugins=False, loss_threshold=1000, recording=recording,
                        params={"realtime.priority": priority, **rates,
                                **({} if spin_us is None else {"realtime.spin_us": spin_us})})
    rig.start()
    probe = None
    try:
        pid = rig.proc.pid
        child = realtime_child(pid)
        probe = TopicProbe(rig.env, {
            "js": (rig.topic("joint_states"), "sensor_msgs/msg/JointState"),
            "rs": (rig.topic("robot_state"), "rci_msgs/msg/RobotState")})
        ls = rig.record(LinkStatistics, "link_statistics")
        diag = rig.record(DiagnosticArray, "diagnostics")
        diag.wait(timeout=10.0)
        settled = probe.settle(rates.get("joint_states_rate", 100.0))
        rig.sim.control.reset(motors_on=True)
        # idle: states published at 1 kHz, no motion
        time.sleep(1.0)
        c0, k0, t0 = cpu_seconds(pid), cpu_seconds(child) if child else 0.0, time.monotonic()
        probe.clear()
        d0 = published(diag)
        # As long as the overload phase (a quarter of the run, 5 s at least): the node's CPU
        # over single seconds of the idle phase goes 29-50 % with the host's speed (its
        # real-time child's 10-17 % in step, session 17), and a 5 s window measured the host.
        per_s, last = [], c0
        while time.monotonic() - t0 < max(5.0, seconds / 4):
            time.sleep(1.0)
            now = cpu_seconds(pid)
            per_s.append(now - last)
            last = now
        idle_t = time.monotonic() - t0
        got = probe.collect()
        idle = {"node_cpu": (cpu_seconds(pid) - c0) / idle_t,
                "child_cpu": ((cpu_seconds(child) - k0) / idle_t) if child else float("nan"),
                **topic_figures(got, idle_t), "published": rate(d0, published(diag)),
                "node_cpu_per_s": (min(per_s), max(per_s))}
        # moving: MoveJoints back and forth
        q0 = np.array(rig.sim.control.status()["q"])
        qa, qb = goals(q0)
        client = action_client(rig.client, MoveJoints, f"{rig.node_name}/move_joints")
        assert client.wait_for_server(10.0)
        rig.sim.control.reset_counters()
        probe.clear()
        ls.clear()
        c0, k0, t0 = cpu_seconds(pid), cpu_seconds(child) if child else 0.0, time.monotonic()
        d0, r0 = published(diag), recorder_status(diag)
        wall0 = time.time()  # the bag's cycles are stamped with the loop's time.time()
        moves, failures = 0, []
        while time.monotonic() - t0 < seconds:
            goal = MoveJoints.Goal(positions=(qa if moves % 2 == 0 else qb).tolist(),
                                   speed_factor=0.3)
            fut = client.send_goal_async(goal)
            while not fut.done():
                time.sleep(0.002)
            res = fut.result().get_result_async()
            while not res.done():
                time.sleep(0.005)
            if not res.result().result.success:
                failures.append(res.result().result.message)
                rig.sim.control.reset(motors_on=True)
            moves += 1
        move_t = time.monotonic() - t0
        wall1 = time.time()
        got = probe.collect()
        moving = {"node_cpu": (cpu_seconds(pid) - c0) / move_t,
                  "child_cpu": ((cpu_seconds(child) - k0) / move_t) if child else float("nan"),
                  **topic_figures(got, move_t),
                  "published": rate(d0, published(diag)), "recorder": (r0, recorder_status(diag))}
        stats = list(ls.messages)
        client.destroy()
        sim = sim_figures(rig.sim)
        # overload: every state topic at 1 kHz, more than the node can publish
        rig.set_params(wrench_rate=1000.0, tcp_pose_rate=1000.0)
        time.sleep(1.0)
        probe.clear()
        c0, t0, d0 = cpu_seconds(pid), time.monotonic(), published(diag)
        time.sleep(max(5.0, seconds / 4))
        over_t = time.monotonic() - t0
        got = probe.collect()
        over = {"node_cpu": (cpu_seconds(pid) - c0) / over_t, "child_cpu": float("nan"),
                **topic_figures(got, over_t), "published": rate(d0, published(diag))}
        return {"idle": idle, "moving": moving, "moves": moves, "failures": failures,
                "probe_settled": settled,
                "link": stats, "sim": sim, "overload": over, "moving_wall": (wall0, wall1)}
    finally:
        if probe is not None:
            probe.close()
        rig.stop()


# ---------------------------------------------------------------------------------------------


def _lat(x: np.ndarray) -> str:
    if len(x) == 0:
        return "no samples"
    p = np.percentile(x, [50, 99, 99.9]) * 1e3
    return f"p50 {p[0]:6.2f}  p99 {p[1]:6.2f}  p99.9 {p[2]:7.2f}  max {x.max() * 1e3:7.2f} ms"


def _p(x: np.ndarray, q: float) -> str:
    return f"{np.percentile(x, q) * 1e3:.2f} ms" if len(x) else "-"


def link_figures(messages: list) -> dict:
    """Loop response time (µs) from the node's link_statistics during motion: the median over
    the 1000-cycle windows of each window's p50, p99, p99.9, the worst window, the max."""
    link = [m for m in messages if m.cycles > 0]
    if not link:
        return {}
    p99 = [m.response_time_p99 * 1e6 for m in link]
    p999 = [m.response_time_p999 * 1e6 for m in link]
    return {"p50": float(np.median([m.response_time_p50 for m in link]) * 1e6),
            "p99": float(np.median(p99)), "p99 worst": max(p99),
            "p99.9": float(np.median(p999)), "p99.9 worst": max(p999),
            "max": max(m.response_time_max for m in link) * 1e6, "windows": len(link),
            "last": link[-1]}


def recorded_responses(folder: str, wall: tuple[float, float]) -> tuple[np.ndarray, list]:
    """Every cycle's response time (ns) the node's loop sent a command in during the moving
    phase, read back from the node's bag (rosbags, not the driver's own statistics): the same
    per-cycle figures as the echo's and the client's, not a median of windows; and the SLOWEST
    slowest of them as (s into the phase, µs, commanded cycles since the last one without a
    command, how many cycles that run without a command had: a move's first is cycle 0 after
    the tens of cycles between two moves (26-145 in session 18), a cycle after a stall comes
    after one or two), to tell a move's start from a stall."""
    from rci_driver.recording import bagread

    bags = sorted(glob.glob(os.path.join(folder, "**", "*.mcap"), recursive=True))
    cols = bagread.loop_cycles(bags[-1], stride=10**9) if bags else None  # light columns only
    if cols is None:
        return np.zeros(0, dtype=np.int64), []
    t, response = cols["t"], cols["response_ns"]
    answered = response >= 0
    unanswered = np.flatnonzero(~answered)
    inside = np.flatnonzero((t >= wall[0]) & (t <= wall[1]) & answered)
    slowest = []
    for i in inside[np.argsort(response[inside])[::-1][:SLOWEST]]:
        j = int(np.searchsorted(unanswered, i)) - 1  # the last cycle without a command before
        before, run = (int(unanswered[j]), 1) if j >= 0 else (-1, 0)
        while j - run >= 0 and unanswered[j - run] == before - run:
            run += 1
        slowest.append((float(t[i] - wall[0]), float(response[i]) / 1000, int(i) - before - 1, run))
    return response[inside], slowest


def verdicts(echo_p999: float, p999: float, node: dict, hogged: bool) -> list[str]:
    """The issue's node targets, one line each, with the figure each is judged on (`p999`: the
    node loop's, µs, from its bag)."""
    sim = node["sim"]
    loop = target_checks(p999, echo_p999, sim["success"], sim["longest"])
    lat_limit = 20.0 if hogged else 5.0
    lat = max((float(np.percentile(node[ph]["latency_" + k], 99) * 1e3)
               if len(node[ph]["latency_" + k]) else float("inf"))
              for ph in ("idle", "moving") for k in ("js", "rs"))
    cpu = max(node[ph]["node_cpu"] for ph in ("idle", "moving")) * 100
    rows = [("loop p99.9 (every recorded cycle)", f"{p999:.1f} µs",
             loop["p99.9"],
             f"<= {TARGET_RATIO:g}x echo ({TARGET_RATIO * echo_p999:.1f}) and {TARGET_US:g} µs"),
            ("loop success (simulator)", f"{sim['success'] * 100:.3f} %",
             loop["success"], f">= {TARGET_SUCCESS * 100:g} %"),
            ("longest miss run (simulator)", str(sim["longest"]), loop["longest run"],
             f"< {TARGET_RUN}"),
            ("topic latency p99 (idle, moving)", f"{lat:.2f} ms", lat <= lat_limit,
             f"<= {lat_limit:g} ms"),
            ("node CPU (idle, moving)", f"{cpu:.1f} %", cpu <= 50.0, "<= 50 % of a core")]
    return [f"target {what:<34} {fig:>10}  {'meets' if ok else 'MISSES'} ({limit})"
            for what, fig, ok, limit in rows]


def report(client: dict, node: dict, seconds: float, hogged: bool = False) -> None:
    print(f"\n=== loop ({seconds:g} s of MoveJoints / move_j back and forth, speed 0.3) ===")
    e = client["echo"]
    echo = float(np.percentile(e, 99.9) / 1000)
    recorded = node.get("responses", np.zeros(0))  # every cycle the node's bag recorded (moving)
    node_p999 = float(np.percentile(recorded, 99.9) / 1000) if len(recorded) else float("inf")
    print(f"baseline echo  response {percentiles_us(e)}   ({len(e)} cycles, no shaping)")
    r = client["responses"]
    ratio = float(np.percentile(r, 99.9) / 1000) / echo
    print(f"client alone   response {percentiles_us(r)}   ({len(r)} cycles, "
          f"{client['moves']} moves)  p99.9 {ratio:.1f}x the echo's")
    f = link_figures(node["link"])
    if f:
        print(f"node           response p50 {f['p50']:7.1f}  p99 {f['p99']:7.1f} (worst window "
              f"{f['p99 worst']:.1f})  p99.9 {f['p99.9']:7.1f} (worst {f['p99.9 worst']:.1f})  "
              f"max {f['max']:8.1f} µs   (per 1000-cycle window, {f['windows']} windows, "
              f"{node['moves']} moves)")
        print(f"               p99.9 {f['p99.9'] / echo:.1f}x the echo's (median window; worst "
              f"window {f['p99.9 worst'] / echo:.1f}x)")
        if len(recorded):
            print(f"node, recorded response {percentiles_us(recorded)}   ({len(recorded)} cycles "
                  f"from its bag)  p99.9 {node_p999 / echo:.1f}x the echo's")
            print("               slowest: " + ", ".join(
                f"{us:.1f} µs at {at:.2f} s (cycle {k} after {run} without a command)"
                for at, us, k, run in node["slowest"]))
        last = f["last"]
        print(f"               node's own count: {last.cycles} motion cycles, {last.missed_cycles}"
              f" missed, longest run {last.longest_miss_run}, SCHED_FIFO "
              f"{last.realtime_scheduling}")
    for name, d in sim_runs(client, node):
        print(f"sim, {name:<13} success {d['success']:.5f}  missed cycles {d['missed']} "
              f"({d['late']} while the simulator woke late, {d['silent']} with no command "
              f"arrived in time)  longest miss run {d['longest']}  executed {d['executed']}  "
              f"excused {d['excused']}  reflexes {d['reflexes']} {d['errors'] or ''}")
    if node["failures"]:
        print(f"node: {len(node['failures'])} failed goals, first: {node['failures'][0]}")
    print("\n=== topics (bench/topic_probe.py subscribing raw in its own process) ===")
    for phase in ("idle", "moving", "overload"):
        d = node[phase]
        pub = d["published"]
        print(f"{phase:<8} published by the node: joint_states {pub.get('joint_states', 0):6.1f}/s"
              f"  robot_state {pub.get('robot_state', 0):6.1f}/s (1000 asked); received here: "
              f"{d['js_rate']:6.1f}/s, {d['rs_rate']:6.1f}/s")
        print("         skipped (newer state published instead): " + ", ".join(
            f"{k[8:]} {v:.1f}/s" for k, v in pub.items() if k.startswith("skipped ")))
        spread = d.get("node_cpu_per_s")
        print(f"         CPU: node {d['node_cpu'] * 100:5.1f} %, real-time child "
              f"{d['child_cpu'] * 100:5.1f} % of one core"
              + (f" (node over single seconds {spread[0] * 100:.0f}-{spread[1] * 100:.0f} %)"
                 if spread else ""))
    settled = node.get("probe_settled")
    print("latency: header stamp (the loop's receipt of the state) -> DDS reception in the probe "
          "process; [sent: -> the node's DDS write; taken: -> the probe's take; worst: s into "
          "the phase]; the probe's readers settled "
          + (f"in {settled:.1f} s, before the idle phase" if settled is not None
             else "NOT within 20 s (its start may be in the idle phase)"))
    for phase, what in (("idle", "idle"), ("moving", "moving"),
                        ("overload", "overload: all 5 topics at 1 kHz")):
        d = node[phase]
        for name, topic in (("js", "joint_states"), ("rs", "robot_state")):
            worst = d.get("worst_at_" + name)
            print(f"latency {topic:<13} {_lat(d['latency_' + name])}   ({what})  [sent: p99 "
                  f"{_p(d['sent_' + name], 99)}, taken: p99 {_p(d['taken_' + name], 99)}"
                  + (f", worst at {worst:.2f} s" if worst is not None else "") + "]")
    print()
    for line in verdicts(echo, node_p999, node, hogged):
        print(line)
    shown = node_p999 if len(recorded) else float("nan")
    print(f"ratio p99.9 node/echo: {'hog' if hogged else 'idle'} {shown / echo:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--model", default="xMatePro7")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO of the loop (0: none)")
    ap.add_argument("--hog", action="store_true", help="a busy process competes for the CPUs")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="the loops' busy-poll before a state is due (realtime.spin_us; default "
                         "LoopConfig.spin)")
    ap.add_argument("--idle-poll", action="store_true",
                    help="the CPUs' idle time polled for the whole run, echo included "
                         "(rci_driver.realtime.idle_poll, the node's realtime.idle_poll)")
    ap.add_argument("--freeze-probe", type=float, default=FREEZE_PROBE_S,
                    help="s of bench/host_freezes.py before and after the run, to set the "
                         "missed cycles beside the host's vCPU freezes (0: none)")
    args = ap.parse_args()
    before = host_freezes.probe(args.freeze_probe) if args.freeze_probe > 0 else None
    h = hog() if args.hog else None
    poll = IdlePoll().start() if args.idle_poll else None
    try:
        s0 = host_steal_s()
        client = run_client(args.model, args.seconds, args.priority, args.spin_us)
        s1 = host_steal_s()
        with tempfile.TemporaryDirectory(prefix="bench_node_") as bag:
            node = run_node(args.model, args.seconds, args.priority, recording=bag,
                            spin_us=args.spin_us)
            node["responses"], node["slowest"] = recorded_responses(bag, node["moving_wall"])
        s2 = host_steal_s()
    finally:
        if poll is not None:
            poll.stop()
        if h is not None:
            h.kill()
            h.wait()
    print(f"{args.model}, loop priority {args.priority}, hog: {args.hog}, idle poll: "
          f"{args.idle_poll}, load average "
          f"{os.getloadavg()[0]:.2f}, host steal: {s1 - s0:.2f} s during echo + client alone, "
          f"{s2 - s1:.2f} s during the node's phases")
    report(client, node, args.seconds, args.hog)
    if before is not None:
        for line in host_freezes.report_lines(sim_runs(client, node), before,
                                              host_freezes.probe(args.freeze_probe)):
            print(line)


if __name__ == "__main__":
    main()

"""The session recorder: writer throughput, the CPU it adds at 1 kHz, and disk use per hour.

1. Throughput (synthetic input, as fast as it goes): LoopCycle records in batches of 100 (the
   node drains the ring in batches), JointState built + serialized + written, and JointState as
   pre-serialized bytes. Messages/s and MB/s (of CDR written; file MB/s after zstd in brackets).
2. A real 1 kHz session against the simulator: the real-time process runs joint moves back and
   forth (with rests), and this process drains its ring every 10 ms into the recorder, writing,
   as the node would, every loop record to /rci/loop, a JointState per state to /joint_states
   and a RobotState every 10th state to /robot_state. Prints the recorder's CPU per second of
   session (the caller's serialize + enqueue, and the writer thread), the bag's bytes per
   second and that extrapolated to an hour.

    .venv/bin/python bench/bench_recorder.py [--session-seconds 20] [--no-joint-states]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
from helpers import ros_env  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.realtime.rtprocess import LOG_DTYPE  # noqa: E402
from rci_driver.recording import Recorder  # noqa: E402
from rci_driver.recording.cdrsize import serialize  # noqa: E402

MB = 1e6


def synthetic_records(n: int, t0: float) -> np.ndarray:
    r = np.zeros(n, LOG_DTYPE)
    r["t_recv"] = t0 + np.arange(n) * 1e-3
    r["response_ns"] = 120_000
    phase = np.linspace(0, 20, n)[:, None] + np.arange(7)
    r["state"]["q"] = np.sin(phase)
    r["state"]["message_id"] = np.arange(n)
    r["command"]["q_c"] = np.sin(phase + 0.001)
    r["state"]["tau_m"] = np.random.default_rng(0).normal(size=(n, 7))
    return r


def joint_state(names, q, dq, tau, t_ns):
    from sensor_msgs.msg import JointState

    m = JointState(name=names, position=q, velocity=dq, effort=tau)
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    return m


def throughput(folder: Path) -> None:
    print("== throughput (synthetic, as fast as possible) ==")
    n = 100_000
    records = synthetic_records(n, time.time())
    rec = Recorder(folder, "loop", queue_limit=n + 1, fsync=False)
    t0 = time.perf_counter()
    for i in range(0, n, 100):
        rec.write_loop_records(records[i:i + 100])
    path = rec.close()
    dt = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in path.glob("*.mcap"))
    cdr = n * rec._encoder.size
    print(f"LoopCycle records   {n / dt:9.0f} msg/s  {cdr / dt / MB:6.1f} MB/s CDR "
          f"({size / dt / MB:.1f} MB/s file, {cdr / size:.1f}x zstd)  "
          f"writer CPU {rec.writer_cpu / dt * 100:.0f} % of the wall time")

    names = [f"joint{k + 1}" for k in range(7)]
    q = [0.1] * 7
    n = 30_000
    rec = Recorder(folder, "js", queue_limit=n + 1, fsync=False)
    t_ns = time.time_ns()
    t0 = time.perf_counter()
    for i in range(n):
        rec.write("/joint_states", joint_state(names, q, q, q, t_ns + i * 1_000_000))
    t_caller = time.perf_counter() - t0
    rec.close()
    dt = time.perf_counter() - t0
    print(f"JointState (build + serialize + write)  {n / t_caller:9.0f} msg/s in the caller, "
          f"{n / dt:9.0f} msg/s to disk")

    data = serialize(joint_state(names, q, q, q, t_ns))
    n = 100_000
    rec = Recorder(folder, "bytes", queue_limit=n + 1, fsync=False)
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    t0 = time.perf_counter()
    for i in range(n):
        rec.write("/joint_states", data, t_ns + i * 1_000_000)
    t_caller = time.perf_counter() - t0
    rec.close()
    dt = time.perf_counter() - t0
    print(f"JointState bytes     {n / t_caller:9.0f} msg/s in the caller, {n / dt:9.0f} msg/s "
          f"to disk, {n * len(data) / dt / MB:.1f} MB/s CDR")


def session(folder: Path, seconds: float, model: str = "xMatePro7",
            joint_states: bool = True) -> None:
    from rci_driver.client.robot import Robot
    from rci_driver.node.convert import RobotStateFiller
    from rci_driver.node.status import StatusReader
    from rci_driver.realtime.messages import Ended
    from rci_driver.realtime.rtprocess import RealtimeProcess
    from rci_driver.sim import SimProcess
    from rci_driver.spec import load_spec
    from rci_msgs.msg import RobotState

    print(f"== a {seconds:.0f} s session at 1 kHz against the simulator ({model}) ==")
    spec = load_spec(model)
    packing = wire.JointPacking(spec.wire_slots)
    names = [f"joint{k + 1}" for k in range(spec.n)]
    filler = RobotStateFiller(packing, model)
    rs = RobotState()
    with SimProcess(model, extra_args=("--motors-on",)) as sim:
        rtp = RealtimeProcess(model, sim.address, sim.port, sim.client_address,
                              sim.client_port, priority=40, log_capacity=16384)
        rtp.start()
        robot = Robot(sim.address, sim.port, model=model, state_source=StatusReader(rtp).state)
        stop = threading.Event()

        def moves() -> None:  # back and forth with a rest between: motion ~60 % of the time
            q0 = robot.read_state().q.copy()
            goal = np.clip(q0 + 0.5, spec.q_min, spec.q_max)
            k = 0
            while not stop.is_set():
                robot.start_move(wire.ControllerMode.JOINT_POSITION,
                                 wire.StartMotionMode.JOINT_POSITION)
                rtp.run_controller("rci_driver.controllers.move:MoveJoints",
                                   {"goal": list(goal if k % 2 == 0 else q0),
                                    "speed_factor": 0.4})
                while not stop.is_set() and not any(
                        isinstance(e, Ended) for e in rtp.events(0.05)):
                    pass
                robot.stop_move()
                stop.wait(0.5)
                k += 1

        mover = threading.Thread(target=moves, daemon=True)
        rec = Recorder(folder, "session", model=model)
        rec.write_robot_model(spec)
        mover.start()
        tail, caller_cpu, count = 0, 0.0, 0
        t_end = time.monotonic() + seconds
        t_start = time.monotonic()
        while time.monotonic() < t_end:
            records, tail, lost = rtp.read_log(tail)
            c0 = time.thread_time()
            rec.write_loop_records(records, lost)
            caller_cpu += time.thread_time() - c0
            for rec_i in records:
                st = wire.RobotState(rec_i["state"], packing)
                t_ns = int(rec_i["t_recv"] * 1e9)
                js = joint_state(names, st.q.tolist(), st.dq_m.tolist(), st.tau_m.tolist(), t_ns)
                if count % 10 == 0:
                    filler.fill(rs, rec_i["state"], True, 0, True)
                c0 = time.thread_time()
                if joint_states:
                    rec.write("/joint_states", js, t_ns)
                if count % 10 == 0:
                    rec.write("/robot_state", rs, t_ns)
                caller_cpu += time.thread_time() - c0
                count += 1
            time.sleep(0.01)
        wall = time.monotonic() - t_start
        stop.set()
        mover.join(10)
        path = rec.close()
        robot.close()
        rtp.close()
    size = sum(p.stat().st_size for p in path.glob("*.mcap"))
    topics = {t.name: t.count for t in rec._info.topics}
    print(f"recorded {wall:.1f} s: {count} states, topics {topics}, dropped {rec.dropped}, "
          f"ring lost {rec.ring_lost}")
    print(f"CPU per second of session: the callers' write() (serialize + enqueue; the messages "
          f"are built anyway for publishing) {caller_cpu / wall * 1e3:.1f} ms, writer thread "
          f"{rec.writer_cpu / wall * 1e3:.1f} ms")
    print(f"disk: {size / MB:.2f} MB for {wall:.1f} s = {size / wall / 1e3:.0f} kB/s "
          f"-> {size / wall * 3600 / 1e9:.2f} GB per hour (zstd chunks)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--session-seconds", type=float, default=20.0)
    p.add_argument("--skip-session", action="store_true")
    p.add_argument("--no-joint-states", action="store_true",
                   help="session without /joint_states (the loop records hold q, dq, tau)")
    a = p.parse_args()
    import os

    os.environ.update(ros_env())
    with tempfile.TemporaryDirectory() as d:
        throughput(Path(d))
        if not a.skip_session:
            session(Path(d), a.session_seconds, joint_states=not a.no_joint_states)


if __name__ == "__main__":
    main()

"""The simulated controller as a clock: how regular is its 1 kHz state stream?

Starts a simulator (SimProcess), listens for its states and timestamps each on arrival (kernel
receive timestamps, SO_TIMESTAMPNS, so the listener's own scheduling does not blur them), then
prints the achieved rate, the interval percentiles, gaps over 2 ms and the simulator's own
per-cycle compute time and wake-up latency (from its status()).

    .venv/bin/python bench/bench_sim.py --seconds 60           # idle
    .venv/bin/python bench/bench_sim.py --seconds 60 --hog     # with a busy process beside it
    .venv/bin/python bench/bench_sim.py --motion               # also answer every state

Target (docs/sim.md): interval p99 within 1 +- 0.25 ms and no gap over 2 ms in 60 s idle.
"""

from __future__ import annotations

import argparse
import socket
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_loop import hog  # noqa: E402

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.scheduling import host_steal_s  # noqa: E402
from rci_driver.sim import SimProcess  # noqa: E402
from rci_driver.spec import load_spec  # noqa: E402

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux
_TIMESPEC = struct.Struct("@qq")


def listen(sock: socket.socket, seconds: float, answer=None) -> tuple[np.ndarray, np.ndarray]:
    """(kernel arrival times, message ids) of every state in `seconds`."""
    n_max = int(seconds * 1100) + 100
    stamps = np.empty(n_max)
    ids = np.empty(n_max, dtype=np.int64)
    buf = bytearray(2048)
    state = wire.new_state()
    k = 0
    end = time.monotonic() + seconds
    sock.settimeout(0.5)
    while time.monotonic() < end and k < n_max:
        try:
            n, anc, _, _ = sock.recvmsg_into([buf], 64)
        except TimeoutError:
            continue
        ts = None
        for level, kind, data in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, ns = _TIMESPEC.unpack_from(data)
                ts = sec + ns * 1e-9
        stamps[k] = ts if ts is not None else time.time()
        wire.decode_state(memoryview(buf)[:n], out=state)
        ids[k] = int(state["message_id"])
        if answer is not None:
            answer(state)
        k += 1
    return stamps[:k], ids[:k]


def report(title: str, stamps: np.ndarray, ids: np.ndarray, seconds: float, status: dict,
           steal: float) -> None:
    iv = np.diff(stamps) * 1e3
    p = np.percentile(iv, [50, 99, 99.9]) if iv.size else [np.nan] * 3
    outside = np.mean(np.abs(iv - 1.0) > 0.25) * 100 if iv.size else np.nan
    lost = int(ids[-1] - ids[0] + 1 - len(ids)) if len(ids) else 0
    print(f"\n== {title}")
    print(f"states: {len(ids)} in {seconds:.0f} s = {len(ids) / seconds:.1f} /s; "
          f"id gaps (not received): {lost}")
    print(f"interval ms: p50 {p[0]:.3f}  p99 {p[1]:.3f}  p99.9 {p[2]:.3f}  "
          f"min {iv.min():.3f}  max {iv.max():.3f}")
    print(f"intervals outside 1 +- 0.25 ms: {outside:.2f} %;  gaps > 2 ms: {int(np.sum(iv > 2.0))}")
    big = np.flatnonzero(iv > 2.0)
    if big.size:
        at = ", ".join(f"{stamps[i] - stamps[0]:.1f} s ({iv[i]:.1f} ms)" for i in big[:12])
        print(f"gaps at: {at}{' ...' if big.size > 12 else ''}")
    print(f"host steal time during the run (/proc/stat): {steal:.0f} ms")
    t = status["timing_us"]
    for name in ("cycle_compute", "wake_latency", "send_interval"):
        h = t[name]
        print(f"sim {name:<14} us: p50 {h['p50']}  p99 {h['p99']}  p99.9 {h['p999']}  "
              f"max {h['max']}  (> 2 ms: {h['over_2ms']})")
    print(f"sim gc max {t['gc_max']} us; overruns {status['counters']['overruns']}; "
          f"{status['realtime']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--model", default="xMatePro7")
    ap.add_argument("--hog", action="store_true", help="run a CPU hog during the measurement")
    ap.add_argument("--motion", action="store_true",
                    help="power on, StartMove joint position and answer every state (hold)")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="the simulator's SCHED_FIFO priority (default: its own default)")
    a = ap.parse_args()
    spec = load_spec(a.model)
    packing = wire.JointPacking(spec.wire_slots)
    with SimProcess(a.model, rt_priority=a.rt_priority, loss_threshold=10_000) as sim:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        sock.bind((sim.client_address, sim.client_port))
        answer = None
        if a.motion:
            tcp = socket.create_connection((sim.address, sim.port), timeout=2)
            for cid, (cmd, f) in enumerate(((wire.Command.SET_MOTOR_POWER, {"power": 1}),
                                            (wire.Command.START_MOVE, {"controller_mode": 0,
                                                                       "motion_mode": 1})), 1):
                tcp.sendall(wire.encode_request(cmd, cid, **f))
                reply = wire.decode_reply(tcp.recv(64))
                assert reply.fields["status"] == 0, (cmd, reply)
            command = wire.new_command()
            udp_to = (sim.address, sim.port)

            def answer(state):
                command["message_id"] = state["message_id"]
                packing.pack(command["q_c"], packing.unpack(state["q_c"]))
                sock.sendto(command, udp_to)

        time.sleep(0.5)
        sim.control.reset_counters()
        sock.setblocking(False)
        try:  # measure fresh states only, not those queued meanwhile
            while True:
                sock.recv(4096)
        except BlockingIOError:
            pass
        h = hog() if a.hog else None
        steal0 = host_steal_s()
        try:
            stamps, ids = listen(sock, a.seconds, answer)
            steal = (host_steal_s() - steal0) * 1e3
            status = sim.control.status()
        finally:
            if h is not None:
                h.kill()
                h.wait()
        what = ("motion (answering every state)" if a.motion else "idle") + (
            " + CPU hog" if a.hog else "")
        report(f"{a.model}, {what}, {a.seconds:.0f} s", stamps, ids, a.seconds, status, steal)
        if a.motion:
            c = status["counters"]
            print(f"commands executed {c['commands_executed']}, stale {c['stale_commands']}, "
                  f"missed cycles {c['missed_cycles']}, success rate {status['success_rate']:.3f}")
        sock.close()


if __name__ == "__main__":
    main()

"""Where one cycle's time goes, as the loop runs: a stage-by-stage breakdown of the 1 kHz loop.

The real RealtimeLoop runs the same callback as bench_loop (a slow cosine wave, joint position
control) against the simulator; thin wrappers take a time stamp at each stage boundary:
received (recv_state returned) -> controller.update start -> end -> shaper.shape end -> _fill
end -> send end -> the cycle's after-work end (statistics, log: on_cycle is called). Each stage's
p50 / p99 / p99.9 / max in µs is printed. The wrappers themselves add about 0.1-0.3 µs a stage.

    .venv/bin/python bench/profile_cycle.py --seconds 10 [--priority 80] [--cpu 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from rci_driver import protocol as wire  # noqa: E402
from rci_driver.client.robot import Robot  # noqa: E402
from rci_driver.controllers.run import loop_config_for  # noqa: E402
from rci_driver.realtime.loop import CallbackController, MotionFinished, OutputKind, RealtimeLoop  # noqa: E402
from rci_driver.scheduling import gc_paused, host_steal_s, make_normal, make_realtime  # noqa: E402
from rci_driver.shaping import MODES  # noqa: E402
from rci_driver.sim import SimProcess  # noqa: E402

STAGES = ("recv->update", "update", "shape", "fill", "send", "after send")
N = 1 << 17


class _Stamps:
    def __init__(self) -> None:
        self.t = np.zeros((N, len(STAGES) + 1), dtype=np.int64)
        self.mode = np.zeros((N, 2), dtype=np.int64)  # the shaper's mode, the cycles shaped
        self.i = 0
        self.row = self.t[0]


class _Udp:
    """The UdpLink with a stamp when a state arrived and when a command was sent."""

    def __init__(self, udp, st: _Stamps) -> None:
        self._udp, self._st = udp, st

    def recv_state(self, out, timeout, *spin):
        got = self._udp.recv_state(out, timeout, *spin)
        if got and timeout > 0:
            self._st.row[0] = time.perf_counter_ns()
        return got

    def send_command(self, rec):
        ok = self._udp.send_command(rec)
        self._st.row[5] = time.perf_counter_ns()
        return ok


class _Shaper:
    def __init__(self, shaper, st: _Stamps) -> None:
        self._s, self._st = shaper, st

    def shape(self, target, cycles=1):
        out = self._s.shape(target, cycles)
        self._st.row[3] = time.perf_counter_ns()
        return out

    def shape_values(self, target, cycles=1):
        out = self._s.shape_values(target, cycles)
        st = self._st
        st.row[3] = time.perf_counter_ns()
        st.mode[st.i] = (self._s._mode, cycles)
        return out

    def __getattr__(self, name):
        return getattr(self._s, name)


class ProfiledLoop(RealtimeLoop):
    def __init__(self, udp, spec, config, st: _Stamps) -> None:
        super().__init__(_Udp(udp, st), spec, config, on_cycle=self._done)
        self._st = st

    def _make_shaper(self, kind):
        return _Shaper(super()._make_shaper(kind), self._st)

    def _fill(self, kind, shaped, psi, mid):
        super()._fill(kind, shaped, psi, mid)
        self._st.row[4] = time.perf_counter_ns()

    def _done(self, sent: bool) -> None:
        st = self._st
        if sent and st.i < N - 1:
            st.row[6] = time.perf_counter_ns()
            st.i += 1
            st.row = st.t[st.i]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--model", default="xMatePro7")
    ap.add_argument("--priority", type=int, default=80)
    ap.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU")
    ap.add_argument("--no-warm", action="store_true", help="skip the warm-up in the spin")
    ap.add_argument("--spin-us", type=float, default=None, help="LoopConfig.spin (µs)")
    args = ap.parse_args()
    st = _Stamps()
    with SimProcess(args.model, extra_args=("--motors-on",)) as sim, \
            Robot(sim.address, sim.port, local_address=sim.client_address,
                  local_port=sim.client_port, model=args.model) as robot:
        q0 = robot.read_state().q.copy()
        amp = np.full(robot.spec.n, 0.15)
        clock = [0.0]

        def wave(state, dt):
            st.row[1] = time.perf_counter_ns()
            clock[0] += dt
            q = q0 + amp * (1 - np.cos(2 * np.pi * 0.25 * clock[0]))
            out = MotionFinished(q) if clock[0] >= args.seconds else q  # ends where it is
            st.row[2] = time.perf_counter_ns()
            return out

        robot.start_move(wire.ControllerMode.JOINT_POSITION, wire.StartMotionMode.JOINT_POSITION)
        config = loop_config_for(robot)
        if args.spin_us is not None:
            config.spin = args.spin_us * 1e-6
        loop = ProfiledLoop(robot.udp, robot.spec, config, st)
        warms = [0]
        warm = loop._warm

        def counted_warm():
            warms[0] += 1
            if not args.no_warm:
                warm()

        loop._warm = counted_warm
        steal0 = host_steal_s()
        try:
            with gc_paused():  # its full pass before the raise, as run_controller's
                if args.priority or args.cpu is not None:
                    print(make_realtime(args.priority, args.cpu).summary())
                loop.run(CallbackController(wave, OutputKind.JOINT))
        finally:
            make_normal()
            robot.stop_move()
        stolen = host_steal_s() - steal0
    t = st.t[: st.i]
    ok = (t > 0).all(axis=1)  # cycles that went through every stage (not hold/finish)
    t, modes = t[ok], st.mode[: st.i][ok]
    d = np.diff(t, axis=1) / 1000.0
    print(f"{args.model}, {len(t)} cycles, load average {os.getloadavg()[0]:.2f}, host steal "
          f"{stolen:.2f} s, spinning {loop.spinning}, warm-ups {warms[0]}"
          f"{' (skipped)' if args.no_warm else ''}")
    print(f"{'stage':<14} {'p50':>7} {'p99':>7} {'p99.9':>7} {'max':>8}  µs")
    for k, name in enumerate(STAGES):
        p = np.percentile(d[:, k], [50, 99, 99.9])
        print(f"{name:<14} {p[0]:7.1f} {p[1]:7.1f} {p[2]:7.1f} {d[:, k].max():8.1f}")
    r = (t[:, 5] - t[:, 0]) / 1000.0
    p = np.percentile(r, [50, 99, 99.9])
    print(f"{'recv->sent':<14} {p[0]:7.1f} {p[1]:7.1f} {p[2]:7.1f} {r.max():8.1f}")
    print("slowest cycles (index: stages µs):")
    for i in np.argsort(r)[-8:][::-1]:
        gap = (t[i, 0] - t[i - 1, 0]) / 1000.0 if i else 0.0
        print(f"  {i:6d} ({gap:6.0f} µs after the previous state, {modes[i, 1]} cycle(s), "
              f"shaper {MODES[modes[i, 0]]}): " + " ".join(f"{x:5.1f}" for x in d[i]))
    slow = r > 100.0
    print(f"cycles over 100 µs: {int(slow.sum())}, by shaper mode: "
          + ", ".join(f"{MODES[m]} {int((modes[slow, 0] == m).sum())}" for m in range(4)))


if __name__ == "__main__":
    main()

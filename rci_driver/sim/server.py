"""The simulated controller's clock: one thread, one 1 kHz loop, non-blocking sockets.

Why one thread: the cycle is Python, and a second Python thread (TCP, control) would hold the GIL
for up to the 5 ms switch interval just when the cycle must wake. Polling every socket once per
cycle (one poll(0) system call) keeps the send instant free of contention, needs no locks, and
still answers a TCP request within a millisecond.

Each cycle, at an absolute deadline (monotonic start + k ms):
  1. drain the UDP socket: each datagram is offered to the robot, which keeps the best command;
  2. send the state prepared last cycle (through the fault injector, if any fault is set);
  3. serve TCP requests and control-interface lines;
  4. robot.tick(): run the command, limits, safety, physics; fill the next state.
At SCHED_FIFO, 3 and 4 run at tick_priority (one below the loop's by default): the 0.2-0.5 ms of
physics is preempted by the client loops it serves (SCHED_FIFO 80 too) and by other simulators'
sends, as a controller that is a machine of its own never takes a client's core (two arms, perf
sched: the loops' late wake-ups most often waited behind a simulator's tick).
"""

from __future__ import annotations

import ctypes
import gc
import math
import os
import signal
import sys
import time

from rci_driver import scheduling as rt
from rci_driver.sim.control import ControlHandler
from rci_driver.sim.faults import Faults
from rci_driver.sim.histogram import Histogram
from rci_driver.sim.options import SimOptions
from rci_driver.sim.robot import SimRobot
from rci_driver.sim.sockets import PollSet
from rci_driver.sim.tcp import CommandChannel, ControlChannel
from rci_driver.sim.udp import UdpPort

_GC_EVERY = 1000  # cycles between young-generation collections (done only with slack left)
_LATE = 0.0005  # s: a wake-up this late moves the cycle's deadline past a prompt client's answer;
# a state sent this late for its answer's deadline leaves the client less than its period
_GC_SLACK = 0.0004  # s of the cycle that must remain to collect
_PARENT_EVERY = 500  # cycles between checks that the parent (--parent-pid) still lives


def _set_timer_slack(ns: int) -> None:
    """Normal-priority sleeps overshoot by the timer slack (50 us by default); ask for less."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, ns, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


class SimServer:
    def __init__(self, options: SimOptions) -> None:
        self.options = options
        self.robot = SimRobot(options)
        self.faults = Faults(options.seed)
        self.running = False
        self.reboot_until = 0.0
        self.stall: list[float] = []  # s: control request 'stall', one per coming wake-up
        self.realtime = "not started"
        self._tick_params: tuple[os.sched_param, os.sched_param] | None = None  # (tick, send)
        self.gc_max_us = 0.0
        self.started = time.monotonic()
        self.polls = PollSet(options.address)
        self.udp = UdpPort(options, self.robot, self.faults)
        self.tcp = CommandChannel(self.polls, options.port, self.robot, self._reboot)
        self.control = ControlChannel(self.polls, options.control_port, ControlHandler(self))
        self.timing = {"compute": Histogram(), "wake_latency": Histogram(),
                       "send_interval": self.udp.send_interval}

    @property
    def requests(self) -> dict[str, int]:
        """TCP requests served, by command name (for tests)."""
        return self.tcp.requests

    def open(self) -> None:
        o = self.options
        try:
            self.udp.open(self.polls)
            self.tcp.listen()
            self.control.listen()
        except OSError as e:
            self.close()
            raise OSError(e.errno, f"cannot bind the simulator's sockets on {o.address} (TCP "
                                   f"{o.port}, UDP {o.udp_port}, control {o.control_port}): "
                                   f"{e.strerror}") from None

    def close(self) -> None:
        self.tcp.close()
        self.control.close()
        self.udp.close(self.polls)

    def drop_tcp(self) -> bool:
        return self.tcp.drop()

    def send_raw(self, data: bytes) -> None:
        self.udp.send_raw(data)

    def _reboot(self) -> None:
        """RebootRobot: drop TCP, refuse connections and pause the stream, then come back."""
        self.tcp.close()
        self.robot.reboot_begin()
        self.udp.rebooting = True
        self.reboot_until = time.monotonic() + self.options.reboot_seconds

    def _finish_reboot(self) -> None:
        self.reboot_until = 0.0
        self.udp.rebooting = False
        self.robot.reboot_end()
        try:
            self.tcp.listen()
        except OSError as e:
            print(f"rci_driver.sim: cannot listen again after the reboot: {e}", file=sys.stderr)

    # -- the loop --------------------------------------------------------------------------------

    def _wait_until(self, deadline: float) -> None:
        """Sleep to the absolute deadline; send delayed states that fall due on the way."""
        spin = self.options.spin_us * 1e-6
        link = self.faults.state
        while True:
            now = time.monotonic()
            target = min(deadline, link.next_due()) if link.active else deadline
            if target - now > spin:
                time.sleep(target - now - spin)
            while time.monotonic() < target:  # short spin only when spin_us > 0
                pass
            if link.active and link.next_due() <= time.monotonic():
                for d in link.due(time.monotonic()):
                    self.udp.sendto(d)
            if time.monotonic() >= deadline:
                return

    def _schedule(self) -> None:
        """SCHED_FIFO if allowed; else normal scheduling with the least timer slack."""
        o = self.options
        status = rt.make_realtime(o.rt_priority) if o.rt_priority > 0 else None
        if status is not None and status.fifo:
            self.realtime = f"SCHED_FIFO {status.priority}"
            tick = status.priority - 1 if o.tick_priority is None else o.tick_priority
            if 1 <= tick < status.priority:
                self._tick_params = (os.sched_param(tick), os.sched_param(status.priority))
                self.realtime += f", physics at {tick}"
        else:
            _set_timer_slack(1)
            why = status.problem if status is not None else "--rt-priority 0"
            self.realtime = f"normal scheduling ({why})"
            if status is not None:
                print(f"rci_driver.sim: warning: no real-time priority: {why}", file=sys.stderr)

    def run(self) -> None:
        """The 1 kHz loop, until stop() or SIGTERM/SIGINT."""
        o = self.options
        self.running = True  # before the handlers: a signal from now on must end the loop
        signal.signal(signal.SIGTERM, lambda *_: self.stop())
        signal.signal(signal.SIGINT, lambda *_: self.stop())
        rt.gc_settled()  # its full pass at normal priority, before the raise
        self._schedule()
        print(f"rci_driver.sim: {o.model} on {o.address} (TCP {o.port}, UDP {o.udp_port}), "
              f"states to {o.client[0]}:{o.client[1]}, control on {o.address}:{o.control_port}, "
              f"{self.realtime}", flush=True)
        gc.disable()
        period = o.cycle_time
        robot, timing, udp = self.robot, self.timing, self.udp
        compute, latency = timing["compute"], timing["wake_latency"]
        handlers, poll = self.polls.handlers, self.polls.poll
        udp_fd, command_faults = udp.sock.fileno(), self.faults.command
        lowered = self._tick_params is not None
        tick_param, send_param = self._tick_params or (None, None)
        set_param = os.sched_setparam
        deadline = time.monotonic() + period
        prev_sent, window = deadline - period, period - _LATE
        try:
            while self.running:
                self._wait_until(deadline)
                if self.stall:  # before the send, as a freeze of this CPU at its tick
                    time.sleep(self.stall.pop(0))
                wake = time.monotonic()
                # Commands first, then the new state: an answer to the state about to go out can
                # then never arrive within this cycle's drain and crowd out the answer to the
                # previous one (a fast client would otherwise miss every other cycle).
                events = poll.poll(0)
                if command_faults.active or any(fd == udp_fd for fd, _ in events):
                    udp.drain(wake, deadline)
                # the state the commands of this cycle answered went out at prev_sent: when
                # that was too late to leave its answer a period (less _LATE) before this
                # cycle's deadline, a cycle with no command is the simulator's, not the client's
                robot.short_window = deadline - prev_sent < window
                sent = udp.send_state(wake)
                robot.hold_id = not sent
                if sent:
                    robot.mark_sent()
                    prev_sent = time.monotonic()
                if lowered:  # the rest of the cycle below the clients' loops
                    set_param(0, tick_param)
                for fd, ev in events:
                    h = handlers.get(fd)
                    if h is not None:
                        h(ev)
                if self.reboot_until and wake >= self.reboot_until:
                    self._finish_reboot()
                robot.woke_late = ((robot.woke_late << 1) | (wake - deadline > _LATE)) & 3
                robot.wake = wake
                robot.tick()
                end = time.monotonic()
                compute.add(end - wake)
                latency.add(wake - deadline)
                deadline += period
                if end > deadline + period:  # more than a cycle behind: skip, don't burst
                    robot.counters["overruns"] += 1
                    deadline += math.ceil((end - deadline) / period) * period
                if robot.cycle % _PARENT_EVERY == 0 and o.parent_pid is not None:
                    if os.getppid() != o.parent_pid:
                        print("rci_driver.sim: parent process gone; exiting", file=sys.stderr)
                        break
                if robot.cycle % _GC_EVERY == 0 and deadline - end > _GC_SLACK:
                    t = time.monotonic()
                    gc.collect(1)
                    self.gc_max_us = max(self.gc_max_us, (time.monotonic() - t) * 1e6)
                if lowered:
                    set_param(0, send_param)  # to wake, drain and send at rt_priority
        finally:
            gc.enable()
            self.close()

    def stop(self) -> None:
        self.running = False

    def reset_timing(self) -> None:
        self.timing["compute"].reset()
        self.timing["wake_latency"].reset()
        self.udp.reset_timing()
        self.gc_max_us = 0.0

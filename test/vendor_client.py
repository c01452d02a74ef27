"""A client that behaves as the vendor's v1.3.1 client does, written from a description of its
real-time loop (not from anyone's code), to test the simulated controller against the vendor's
behaviour.

What it copies, item by item of that loop: it binds the UDP port the states stream to (1);
`start_move` sends StartMove, sleeps 1 s, then reads states until they show the requested modes
(2); `control` runs the callback once per received state AND once per 1 ms receive timeout, with
the last state, sending that output with the same message_id (3); any error bit stops it with
StopMove and raises (4); the callback's FINISHED means no command that cycle, then StopMove (6);
every command goes through a first-order 100 Hz low-pass seeded with the first one (8).
The callback keeps its own clock (the vendor's examples do `time += 0.001` per call).
"""

from __future__ import annotations

import gc
import math
import select
import socket
import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from sim_client import RawClient

from rci_driver import protocol as wire
from rci_driver.scheduling import gc_paused

C = wire.Command
_SPIN = 0.0003  # s before a receive timeout from which the client busy-polls (VendorClient._wait)
FINISHED = object()  # what a callback returns to end the motion (the SDK's MotionFinished)
MODES = {  # StartMove (controller, motion) -> what the state shows (motion generator, controller)
    (0, 1): (1, 0), (2, 1): (1, 2), (1, 2): (3, 1), (3, 2): (3, 3), (4, 0): (0, 4)}
KIND = {0: "joint", 2: "joint", 1: "cartesian", 3: "cartesian", 4: "torque"}


class VendorError(RuntimeError):
    """The motion stopped on an error bit (the vendor client's 'motion error: [...]')."""


@dataclass
class RunStats:
    states: int = 0  # callbacks on a received state
    resends: int = 0  # callbacks on a 1 ms receive timeout (same id as the last state)
    commands: int = 0


class LowPass:
    """First-order low-pass on the commands, seeded with the first (100 Hz by default, 1000 Hz
    off), as the vendor client filters every command before sending it."""

    def __init__(self, cutoff_hz: float = 100.0, h: float = 0.001) -> None:
        self.gain = h / (h + 1.0 / (2.0 * math.pi * cutoff_hz)) if cutoff_hz < 1000 else 1.0
        self.y = None

    def __call__(self, x: np.ndarray, pose: bool) -> np.ndarray:
        if self.y is None:
            self.y = np.array(x, dtype=float)
            return self.y
        g = self.gain
        if not pose:
            self.y += g * (x - self.y)
            return self.y
        y = self.y
        y[:3, 3] += g * (x[:3, 3] - y[:3, 3])
        y[:3, :3] = pin.exp3(g * pin.log3(x[:3, :3] @ y[:3, :3].T)) @ y[:3, :3]
        return y


class VendorClient(RawClient):
    """RawClient (plain sockets + wire.py) with the vendor's start and real-time loop."""

    def __init__(self, sim, cutoff_hz: float = 100.0, timeout_margin: float = 0.0) -> None:
        """`timeout_margin` (s) delays the first 1 ms receive timeout after a state, the later
        ones keep their 1 ms period. 0 is the vendor's client. A margin stands in for a
        controller that is never late: the vendor's client answers within microseconds, so any
        controller jitter beyond that fires a timeout just before the state comes, and the
        resend and the answer then land in one controller cycle (a double step). On a real
        controller the jitter is microseconds; the simulator on a loaded VM wakes up to
        ~0.5 ms late at times, so the tests use 0.5 ms, still far below the 2-8 ms stalls. (Much
        more would put the resends near the end of the controller's cycle, where a late one
        spills into the next: a cycle without a sample.)"""
        super().__init__(sim)
        # a plain socket's default buffer (212992 bytes): it holds the ~90-230 states that queue
        # during StartMove's sleep, the burst the vendor client answers first
        self.udp.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 106496)  # the kernel doubles it
        self.recv_state(1.0)  # (1) the controller is already streaming
        self.cutoff_hz = cutoff_hz
        self.timeout_margin = timeout_margin
        self.ctrl: int | None = None
        self.stats = RunStats()

    def start_move(self, ctrl: int, motion: int) -> None:
        if self.ctrl is not None:
            raise RuntimeError("a motion is already running")
        status = self.status(C.START_MOVE, controller_mode=ctrl, motion_mode=motion)
        if status != 0:
            raise RuntimeError(f"StartMove refused, status {status}")
        # the collector off the real-time loop (the vendor's C++ client has none): a full
        # collection in this test process takes 30-40 ms, which on a stalled host reached the
        # 100-cycle loss threshold; collected here, during the sleep's silence, and frozen
        gc.collect()
        gc.freeze()
        time.sleep(1.0)  # (2) the vendor's one-second sleep; states queue in the socket
        want = MODES[(ctrl, motion)]
        self.wait_state(lambda s: (int(s["motion_generator_mode"]),
                                   int(s["controller_mode"])) == want, timeout=2.0)
        self.ctrl = ctrl

    def stop_move(self) -> None:
        self.status(C.STOP_MOVE)
        self.ctrl = None

    def _wait(self, due: float) -> bool:
        """Whether a state came before `due`. Sleeps, then busy-polls the last 0.3 ms: a sleeping
        thread on a loaded VM wakes up to ~0.5 ms late, and a resend that late would land in the
        next controller cycle (a cycle without a sample: a velocity dip). The vendor's C++
        client on a real-time kernel keeps its 1 ms to microseconds."""
        udp = [self.udp]
        rest = due - time.monotonic() - _SPIN
        if rest > 0.0 and select.select(udp, [], [], rest)[0]:
            return True
        while time.monotonic() < due:
            if select.select(udp, [], [], 0.0)[0]:
                return True
        return bool(select.select(udp, [], [], 0.0)[0])

    def control(self, callback, max_seconds: float = 60.0) -> RunStats:
        """Run `callback(state) -> output | FINISHED` until FINISHED; raises VendorError on an
        error bit. Output: n joint positions, a 4x4 pose or (pose, psi), n joint torques."""
        with gc_paused():
            return self._control(callback, max_seconds)

    def _control(self, callback, max_seconds: float) -> RunStats:
        kind = KIND[self.ctrl]
        stats = self.stats = RunStats()
        lp = LowPass(self.cutoff_hz)
        cmd = wire.new_command()
        last = self.state.copy()  # the state the modes showed in
        have_state = False
        deadline = time.monotonic() + max_seconds
        log = self.log = []  # (time sent, message_id, on a state) per command, for a post-mortem
        arrivals = self.arrivals = []  # (time received, message_id) per state
        due = time.monotonic() + 0.001
        while time.monotonic() < deadline:
            ready = self._wait(due)
            if ready:
                s = self.recv_state(0.1)
                due = time.monotonic() + 0.001 + self.timeout_margin
                arrivals.append((time.perf_counter(), int(s["message_id"])))
                last[...] = s
                have_state = True
                stats.states += 1
                if s["errors"].any():
                    names = wire.error_names(s["errors"])
                    self.stop_move()
                    raise VendorError(f"motion error: {names}")
            elif not have_state:
                due = time.monotonic() + 0.001
                continue  # nothing to answer yet
            else:
                stats.resends += 1  # (3) 1 ms without a state: again, last state, same id
                due += 0.001
            out = callback(last)
            if out is FINISHED:  # (6) no command this cycle, then StopMove
                self.stop_move()
                return stats
            cmd[...] = 0
            cmd["message_id"] = last["message_id"]
            if kind == "joint":
                self.packing.pack(cmd["q_c"], lp(np.asarray(out, dtype=float), pose=False))
                cmd["toolTobase_pos_c"] = last["toolTobase_pos_m"]
            elif kind == "cartesian":
                pose, psi = out if isinstance(out, tuple) else (out, None)
                cmd["toolTobase_pos_c"] = lp(np.asarray(pose, dtype=float), pose=True).ravel()
                cmd["q_c"] = last["q"]
                if psi is not None:
                    cmd["psi_valid"] = 1
                    cmd["psi_c"] = psi
            else:
                self.packing.pack(cmd["tau_c"], lp(np.asarray(out, dtype=float), pose=False))
            self.send_command(cmd)
            stats.commands += 1
            log.append((time.perf_counter(), int(last["message_id"]), bool(ready)))
        self.stop_move()
        raise TimeoutError(f"the callback did not finish within {max_seconds} s")

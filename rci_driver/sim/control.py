"""The simulator's fault and control interface: JSON lines over TCP (not part of RCI).

One request object per line, one reply line: {"op": "<name>", ...arguments} ->
{"ok": true, "result": ...} or {"ok": false, "error": "<what was wrong>"}. Tests and benches
inject what a real robot cell would do to the controller (a push on the arm, an e-stop, a bad
network) and read what the controller saw. `SimControl` is the Python client; docs/sim.md
lists every request.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from rci_driver import protocol as wire
from rci_driver.protocol import DigitalInput, DigitalOutput, SafetyStopState
from rci_driver.sim.robot import MISS_CAUSES

if TYPE_CHECKING:
    from rci_driver.sim.server import SimServer


class SimControlError(RuntimeError):
    """The simulator refused a control request; the message is its reason."""


def _enum(cls, value, what: str):
    if isinstance(value, str):
        try:
            return cls[value.upper()]
        except KeyError:
            pass
    elif isinstance(value, int) and not isinstance(value, bool):
        try:
            return cls(value)
        except ValueError:
            pass
    names = ", ".join(f"{m.value} {m.name}" for m in cls)
    raise ValueError(f"{what} {value!r} is not one of {names}")


def _rate(value, what: str) -> float:
    v = float(value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{what} {value!r} must be within 0..1")
    return v


def _list(a) -> list:
    return np.asarray(a, dtype=float).round(12).tolist()


class ControlHandler:
    """Server side: runs in the simulator's loop between cycles (no locks needed)."""

    def __init__(self, server: SimServer) -> None:
        self.server = server
        self.ops = {name[3:]: getattr(self, name) for name in dir(self) if name.startswith("op_")}

    def handle_line(self, line: bytes) -> dict:
        try:
            req = json.loads(line)
            if not isinstance(req, dict) or not isinstance(req.get("op"), str):
                raise ValueError('a request is a JSON object with a string "op"')
            req = dict(req)
            op = req.pop("op")
            fn = self.ops.get(op)
            if fn is None:
                raise ValueError(f"unknown op {op!r}; known: {', '.join(sorted(self.ops))}")
            return {"ok": True, "result": fn(**req)}
        except TypeError as e:
            return {"ok": False, "error": f"bad arguments: {e}"}
        except (ValueError, KeyError) as e:
            return {"ok": False, "error": str(e)}

    # -- requests --------------------------------------------------------------------------------

    def op_ping(self) -> int:
        """The simulator's process id (so a starter knows it reached its own simulator)."""
        return os.getpid()

    def op_status(self) -> dict:
        srv = self.server
        r, o, ph = srv.robot, srv.options, srv.robot.physics
        mg, cm = r.modes
        mass, com, inertia = r.model.load
        box = r.checks.box
        return {
            "model": r.spec.model,
            "joints": r.n,
            "message_id": int(r.message_id),
            "last_sent_id": int(r.inbox.last_sent_id),
            "last_executed_id": int(r.inbox.last_executed_id),
            "cycle": int(r.cycle),
            "uptime_s": round(time.monotonic() - srv.started, 3),
            "robot_mode": r.robot_mode.name,
            "modes": {"motion_generator": wire.MotionGeneratorMode(mg).name,
                      "controller": wire.ControllerMode(cm).name},
            "motor_on": r.motor_on,
            "estop": r.estop.name,
            "moving": r.moving,
            "dragging": r.dragging,
            "rebooting": r.rebooting,
            "armed": r.loss.armed,
            "consecutive_misses": r.loss.misses,
            "recent_misses": list(r.loss.recent_misses),  # cycle numbers (see "cycle")
            "errors": wire.error_names(r.errors),
            "error_bits": [int(i) for i in np.flatnonzero(r.errors)],
            "last_error": r.last_error,
            "last_rejection": r.last_rejection,
            "q": _list(ph.q),
            "dq": _list(ph.dq),
            "q_target": _list(ph.q_t),
            "tcp_pose": _list(ph.T.ravel()),
            "tau_m": _list(ph.tau_link),
            "external_wrench": _list(ph.f_ext),
            "external_wrench_estimate": _list(ph.f_est),
            "do": list(r.do),
            "di": list(r.di),
            "success_rate": r.loss.success_rate,
            "settings": {
                "tcp": _list(r.model.flange_T_tcp.ravel()),
                "load": {"mass": mass, "center": _list(com), "inertia": _list(inertia.ravel())},
                "collision_thresholds": _list(r.collision_thresholds),
                "joint_impedance": _list(ph.K_joint),
                "cartesian_impedance": _list(ph.K_cart),
                "desired_wrench": _list(ph.F_desired),
                "filters_hz": dict(r.filter_hz),
                "joint_limits": {"lower": _list(r.checks.q_lo), "upper": _list(r.checks.q_hi)},
                "cartesian_limit": {"active": box.active, "size": _list(2 * box.half),
                                    "center": _list(box.c), "rotation": _list(box.R.ravel())},
                "fc_frame": _list(ph.fc_frame.ravel()),
                "fc_type": ph.fc_type.name,
                "virtual_guide": r.virtual_guide,
            },
            "counters": dict(r.counters),
            "command_policy": o.command_policy,
            # the command policy in four numbers (docs/sim.md, "Which command runs")
            "command_timing": {"stale_at_start": r.counters["stale_at_start"],
                               "resends_executed": r.counters["resends_executed"],
                               "superseded": r.counters["superseded"],
                               "missed": r.counters["missed_cycles"]},
            "requests": dict(srv.requests),
            "raw_sent": srv.udp.raw_sent,
            "faults": srv.faults.as_dict(),
            "stream_paused": time.monotonic() < srv.faults.pause_until,
            "timing_us": {
                "cycle_compute": srv.timing["compute"].summary(),
                "wake_latency": srv.timing["wake_latency"].summary(),
                "send_interval": srv.timing["send_interval"].summary(),
                "gc_max": round(srv.gc_max_us, 1),
            },
            "realtime": srv.realtime,
            "address": o.address,
            "port": o.port,
            "udp_port": o.udp_port,
            "control_port": o.control_port,
            "client": list(o.client),
            "loss_threshold": o.loss_threshold,
        }

    def op_set_external_force(self, wrench) -> list:
        self.server.robot.set_external_wrench(wrench)
        return _list(wrench)

    def op_clear_external_force(self) -> None:
        self.server.robot.set_external_wrench(np.zeros(6))

    def op_set_di(self, signal, level) -> dict:
        s = _enum(DigitalInput, signal, "signal")
        if level not in (0, 1, True, False):
            raise ValueError(f"level {level!r} must be 0/1 (or false/true)")
        self.server.robot.di[s] = int(level)
        return {s.name: int(level)}

    def op_get_do(self) -> dict:
        return {m.name: self.server.robot.do[m] for m in DigitalOutput}

    def op_estop(self, kind: str = "ESTOP") -> str:
        k = _enum(SafetyStopState, kind, "kind")
        if k == SafetyStopState.NONE:
            raise ValueError("kind must be ESTOP or GSTOP (use release_estop to release)")
        self.server.robot.emergency_stop(k)
        return k.name

    def op_release_estop(self) -> None:
        self.server.robot.release_emergency_stop()

    def _links(self, direction: str):
        return self.server.faults.link(direction)

    def op_set_packet_loss(self, rate, seed=None, direction: str = "both") -> dict:
        rate = _rate(rate, "rate")
        for link in self._links(direction):
            link.configure(loss=rate, seed=seed)
        return self.server.faults.as_dict()

    def op_loss_burst(self, n_cycles, direction: str = "state") -> dict:
        n = int(n_cycles)
        if n < 0:
            raise ValueError(f"n_cycles {n_cycles!r} must be >= 0")
        for link in self._links(direction):
            link.configure(burst=n)
        return self.server.faults.as_dict()

    def op_set_delay(self, ms, jitter_ms=0.0, direction: str = "both") -> dict:
        for link in self._links(direction):
            link.configure(delay=float(ms) / 1e3, jitter=float(jitter_ms) / 1e3)
        return self.server.faults.as_dict()

    def op_set_duplicate_rate(self, rate, direction: str = "both") -> dict:
        rate = _rate(rate, "rate")
        for link in self._links(direction):
            link.configure(duplicate=rate)
        return self.server.faults.as_dict()

    def op_set_reorder_rate(self, rate, direction: str = "both") -> dict:
        rate = _rate(rate, "rate")
        for link in self._links(direction):
            link.configure(reorder=rate)
        return self.server.faults.as_dict()

    def op_set_hiccups(self, every_ms, min_ms=2.0, max_ms=8.0, mode: str = "delay",
                       seed=None) -> dict:
        """Every ~every_ms (0 = off) the state stream stalls for min_ms..max_ms (faults.Hiccups)."""
        self.server.faults.hiccups.configure(float(every_ms) / 1e3, float(min_ms) / 1e3,
                                             float(max_ms) / 1e3, str(mode), seed)
        return self.server.faults.as_dict()["hiccups"]

    def op_clear_faults(self) -> None:
        f = self.server.faults
        f.state.clear()
        f.command.clear()
        f.hiccups.clear()
        f.pause_until = 0.0

    def op_pause_stream(self, seconds) -> float:
        s = float(seconds)
        if not 0.0 <= s <= 600.0:
            raise ValueError(f"seconds {seconds!r} must be within 0..600")
        self.server.faults.pause_until = time.monotonic() + s
        return s

    def op_stall(self, ms) -> list[float]:
        """Stop the simulator's loop for `ms` at its next wake-up (a list: at its next wake-ups,
        one each), before it drains and sends, as a host that stops its CPU then does (a vCPU
        freeze): the state goes out that late."""
        each = [float(x) * 1e-3 for x in (ms if isinstance(ms, list) else [ms])]
        if not 1 <= len(each) <= 10 or not all(0.0 < s <= 0.1 for s in each):
            raise ValueError(f"ms {ms!r} must be within 0..100 (not 0), or 1-10 such")
        self.server.stall = each
        return [s * 1e3 for s in each]

    def op_drop_tcp(self) -> bool:
        return self.server.drop_tcp()

    def op_set_motor_power(self, on) -> bool:
        r = self.server.robot
        if on and r.estop != SafetyStopState.NONE:
            raise ValueError(f"cannot power on: {r.estop.name} is held")
        r.set_motor_power(bool(on))
        return r.motor_on

    def op_set_joint_positions(self, q) -> list:
        self.server.robot.set_joint_positions(q)
        return _list(self.server.robot.physics.q)

    def op_send_raw(self, hex_data: str) -> int:
        """Send these bytes (hex) to the client from the RCI UDP socket (parser tests)."""
        data = bytes.fromhex(hex_data)
        if len(data) > 65507:
            raise ValueError(f"{len(data)} bytes do not fit in a UDP datagram")
        self.server.send_raw(data)
        return len(data)

    def op_misses(self) -> list:
        """The newest missed cycles (up to robot.MISS_LOG) as [time.monotonic() of the cycle's
        wake-up, cause (a MISS_CAUSES name)], oldest first: the counters say how many, this says
        when, to set beside what else the machine did then."""
        return [[t, MISS_CAUSES[c]] for t, c in self.server.robot.miss_log]

    def op_reset_counters(self) -> None:
        self.server.requests.clear()
        self.server.udp.raw_sent = 0
        r = self.server.robot
        for k in r.counters:
            r.counters[k] = 0
        r.miss_log.clear()
        for name in ("state", "command", "hiccups"):
            stats = getattr(self.server.faults, name).stats
            for k in stats:
                stats[k] = 0
        self.server.reset_timing()

    def op_reset(self, motors_on: bool = False) -> dict:
        """Start-up state (no motion, errors, faults, settings; initial pose; counters zero)."""
        self.op_clear_faults()
        self.server.robot.reset(bool(motors_on))
        self.op_reset_counters()
        return {"motor_on": self.server.robot.motor_on}

    def op_shutdown(self) -> None:
        self.server.stop()


class SimControl:
    """Client of the control interface: `SimControl(address, port).status()` etc.

    One TCP connection, opened on first use and reopened after an error; thread-safe."""

    def __init__(self, address: str, port: int, timeout: float = 5.0) -> None:
        self.address = address
        self.port = int(port)
        self.timeout = timeout
        self._sock: socket.socket | None = None
        self._buf = b""
        self._lock = threading.Lock()

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None
            self._buf = b""

    def __enter__(self) -> SimControl:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def request(self, op: str, **args) -> Any:
        """Send one request, return its result; raises SimControlError when refused."""
        line = (json.dumps({"op": op, **args}) + "\n").encode()
        with self._lock:
            try:
                if self._sock is None:
                    self._sock = socket.create_connection((self.address, self.port),
                                                          timeout=self.timeout)
                    self._buf = b""
                self._sock.sendall(line)
                while b"\n" not in self._buf:
                    chunk = self._sock.recv(65536)
                    if not chunk:
                        raise ConnectionError("the simulator closed the control connection")
                    self._buf += chunk
            except OSError:
                if self._sock is not None:
                    self._sock.close()
                self._sock = None
                raise
            reply, _, self._buf = self._buf.partition(b"\n")
        out = json.loads(reply)
        if not out.get("ok"):
            raise SimControlError(f"{op}: {out.get('error')}")
        return out.get("result")

    def ping(self) -> int:
        return self.request("ping")

    def status(self) -> dict:
        return self.request("status")

    def misses(self) -> list[tuple[float, str]]:
        """(time.monotonic() of the missed cycle's wake-up, cause) of the newest missed cycles."""
        return [(t, cause) for t, cause in self.request("misses")]

    def set_external_force(self, wrench) -> list:
        return self.request("set_external_force", wrench=_list(wrench))

    def clear_external_force(self) -> None:
        self.request("clear_external_force")

    def set_di(self, signal, level) -> dict:
        return self.request("set_di", signal=_jsonable(signal), level=int(level))

    def get_do(self) -> dict:
        return self.request("get_do")

    def estop(self, kind: str = "ESTOP") -> str:
        return self.request("estop", kind=_jsonable(kind))

    def release_estop(self) -> None:
        self.request("release_estop")

    def set_packet_loss(self, rate: float, seed: int | None = None,
                        direction: str = "both") -> dict:
        return self.request("set_packet_loss", rate=rate, seed=seed, direction=direction)

    def loss_burst(self, n_cycles: int, direction: str = "state") -> dict:
        return self.request("loss_burst", n_cycles=int(n_cycles), direction=direction)

    def set_delay(self, ms: float, jitter_ms: float = 0.0, direction: str = "both") -> dict:
        return self.request("set_delay", ms=ms, jitter_ms=jitter_ms, direction=direction)

    def set_duplicate_rate(self, rate: float, direction: str = "both") -> dict:
        return self.request("set_duplicate_rate", rate=rate, direction=direction)

    def set_reorder_rate(self, rate: float, direction: str = "both") -> dict:
        return self.request("set_reorder_rate", rate=rate, direction=direction)

    def set_hiccups(self, every_ms: float, min_ms: float = 2.0, max_ms: float = 8.0,
                    mode: str = "delay", seed: int | None = None) -> dict:
        return self.request("set_hiccups", every_ms=every_ms, min_ms=min_ms, max_ms=max_ms,
                            mode=mode, seed=seed)

    def clear_faults(self) -> None:
        self.request("clear_faults")

    def pause_stream(self, seconds: float) -> float:
        return self.request("pause_stream", seconds=seconds)

    def stall(self, ms: float | list[float]) -> list[float]:
        return self.request("stall", ms=ms)

    def drop_tcp(self) -> bool:
        return self.request("drop_tcp")

    def set_motor_power(self, on: bool) -> bool:
        return self.request("set_motor_power", on=bool(on))

    def set_joint_positions(self, q) -> list:
        return self.request("set_joint_positions", q=_list(q))

    def send_raw(self, data: bytes) -> int:
        return self.request("send_raw", hex_data=bytes(data).hex())

    def reset_counters(self) -> None:
        self.request("reset_counters")

    def reset(self, motors_on: bool = False) -> dict:
        return self.request("reset", motors_on=bool(motors_on))

    def shutdown(self) -> None:
        self.request("shutdown")


def _jsonable(v):
    return int(v) if isinstance(v, (int, np.integer)) and not isinstance(v, str) else v

"""Which controller plugin runs, and every safe transition between them (no rclpy here).

One lock serialises the transitions (start, stop, switch, moves, recovery); an event thread reads
the real-time process's events (realtime.messages: Finished, Failed, Switched, SwitchRefused,
matched by type), sends StopMove after a motion ended, and wakes whoever waits. Transitions:
* same StartMove modes (and output kind): RealtimeProcess.switch_controller — the new controller
  starts from the measured state through the same shaper, the loop never stops ("handed over");
* otherwise: the running one is brought to rest (the loop's hold), StopMove, the new one's TCP
  set-up (e.g. SetJointImpedance), StartMove with its modes, run ("restarted").
A controller that raises is reported by the loop as Failed: the status says failed with the
message, the node stays up, and error_recovery can restore it.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rci_driver import protocol as wire
from rci_driver.controllers.base import RUN_KEY, ControllerPlugin
from rci_driver.controllers.registry import PluginInfo
from rci_driver.errors import ArgumentError, RciError
from rci_driver.node.status import StatusReader
from rci_driver.realtime.messages import (
    Ended,
    Event,
    Failed,
    Finished,
    RefusalReason,
    Switched,
    SwitchRefused,
)

RUNNING, STOPPED, FAILED = "running", "stopped", "failed"
STOP_TIMEOUT = 10.0  # s for the loop to bring the arm to rest
START_TIMEOUT = 2.0


class Refused(RciError):
    """A transition refused before anything was sent (the message says why)."""


@dataclass
class Recovery:
    """What error_recovery restores: the motor power and the controller at the time of the error."""

    power: bool
    controller: str | None
    params: dict | None


class ControllerManager:
    def __init__(self, robot, rtp, plugins: dict[str, PluginInfo],
                 read_state: Callable[[], wire.RobotState | None],
                 on_change: Callable[[], None] = lambda: None,
                 log: Callable[[str], None] = print) -> None:
        self.robot = robot
        self.rtp = rtp
        self.plugins = plugins
        self.read_state = read_state
        self.on_change = on_change
        self.log = log
        self.lock = threading.RLock()
        self._cond = threading.Condition()
        self._terminal = 0
        self._last_terminal: Ended | None = None
        self._replies = 0
        self._last_reply: Switched | SwitchRefused | None = None
        self._stopping = False
        self._setpoint_lock = threading.Lock()
        self.current: str | None = None
        self.params: dict = {}
        self.status = STOPPED
        self.message = ""
        self.run_id = 0.0
        self.move_active = False  # an action's move runs (switches are refused meanwhile)
        self.restore_after_move: tuple[str, dict] | None = None
        self.recovery: Recovery | None = None
        self.user_stopped = False
        self._closed = False
        self._reader = StatusReader(rtp)
        self._thread = threading.Thread(target=self._events, name="rci-events", daemon=True)
        self._thread.start()

    # -- queries ------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self.status == RUNNING and self.current is not None

    def plugin(self, name: str) -> type[ControllerPlugin]:
        return self.plugins[name].cls

    # -- events from the real-time process ----------------------------------------------------
    def _events(self) -> None:
        while not self._closed:
            try:
                events = self.rtp.events(0.05)
            except (EOFError, OSError) as e:
                if not self._closed:
                    self._fail(f"the real-time process is gone ({e})")
                return
            for ev in events:
                try:
                    self._on_event(ev)
                except Exception as e:  # noqa: BLE001 - the event thread must keep running
                    self.log(f"event {ev!r} handling failed: {type(e).__name__}: {e}")
            if not self._closed and not self.rtp.alive:
                self._fail("the real-time process exited")
                return

    def _fail(self, text: str) -> None:
        with self._cond:
            self.status, self.message = FAILED, text
            self._terminal += 1
            self._last_terminal = Failed(self.current or "", text)
            self._cond.notify_all()
        self.on_change()

    def _on_event(self, ev: Event) -> None:
        match ev:
            case Finished() | Failed():
                self._on_ended(ev)
            case Switched() | SwitchRefused():
                with self._cond:
                    self._replies += 1
                    self._last_reply = ev
                    self._cond.notify_all()

    def _on_ended(self, ev: Ended) -> None:
        try:
            self.robot.stop_move()  # the motion ended: leave real-time mode
        except RciError as e:
            self.log(f"StopMove after '{ev.controller}' {ev.outcome}: {e}")
        if isinstance(ev, Failed):
            ev = dataclasses.replace(ev, text=ev.text + self._safety_stop_note())
        with self._cond:
            if isinstance(ev, Failed):
                self.status, self.message = FAILED, ev.text
                if ev.error_bits or ev.robot_side:
                    # the robot (error bits, motors off, the link) stopped it, not the
                    # controller: error_recovery restores it
                    target = (self.restore_after_move if self.move_active
                              else (self.current, self.params))
                    self.recovery = Recovery(True, *(target or (None, None)))
            else:
                self.status = STOPPED
                self.message = ("stopped on request (brought to rest)" if self._stopping
                                else f"{ev.controller} finished its motion")
            self._terminal += 1
            self._last_terminal = ev
            self._cond.notify_all()
        if isinstance(ev, Failed):
            self.log(f"controller {ev.controller} failed: {ev.text}")
        self.on_change()

    def _safety_stop_note(self) -> str:
        """' (ESTOP held; motors off)': what the robot shows after a failure, in words."""
        try:
            stop = self.robot.get_safety_stop_state()
            power = self.robot.get_motor_state()
        except RciError:
            return ""
        notes = [] if stop == wire.SafetyStopState.NONE else [f"{stop.name} held"]
        notes += [] if power else ["motors off"]
        return f" ({'; '.join(notes)})" if notes else ""

    def terminal_count(self) -> int:
        with self._cond:
            return self._terminal

    def wait_terminal(self, after: int, timeout: float | None) -> Ended | None:
        """The newest Finished/Failed event once there was one after count `after` (None on
        timeout)."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._terminal > after, timeout):
                return None
            return self._last_terminal

    def _wait_reply(self, after: int, timeout: float) -> Switched | SwitchRefused | None:
        with self._cond:
            if not self._cond.wait_for(lambda: self._replies > after, timeout):
                return None
            return self._last_reply

    # -- checks -------------------------------------------------------------------------------
    def check_can_move(self, what: str) -> None:
        """Refuse (nothing sent) when the arm cannot move: errors set, motors off, stop held."""
        state = self.read_state()
        st = self._reader.read()
        if state is None or st is None or not st["connected"]:
            raise Refused(f"{what}: not connected (no RobotState from the controller)")
        errors = state.error_names
        if errors:
            raise Refused(f"{what}: error bits are set ({', '.join(errors)}); call "
                          "error_recovery first")
        if not self.robot.get_motor_state():
            raise Refused(f"{what}: the motors are off; call set_motor_power with on: true first")

    def params_for(self, name: str, values: dict) -> dict:
        cls = self.plugin(name)
        return cls.check_parameters(self.robot.spec, values, f"controllers.{name}.")

    # -- setpoints ----------------------------------------------------------------------------
    def set_setpoint(self, values: np.ndarray) -> None:
        with self._setpoint_lock:
            self.rtp.set_setpoint(np.concatenate(([self.run_id], np.ravel(values))))

    # -- transitions (call with self.lock held, or use the public wrappers) --------------------
    def _start(self, name: str, params: dict) -> str:
        cls = self.plugin(name)
        if not cls.realtime:
            cls.on_start(self.robot, params)
            self.set_running(name, params)
            return f"started {name} on the robot"
        cls.on_start(self.robot, params)
        self.robot.start_move(cls.controller_mode, cls.motion_mode)
        self.run_id += 1.0
        run_params = {**params, RUN_KEY: self.run_id}
        t0 = self.terminal_count()
        self.rtp.run_controller(self.plugins[name].factory, run_params)
        ev = self._wait_started(cls, t0)
        if ev is not None:
            raise Refused(f"{name} did not start: {ev.text}")
        self.set_running(name, params)
        return (f"started {name} (StartMove {cls.controller_mode.name}, "
                f"{cls.motion_mode.name})")

    def _wait_started(self, cls, t0: int) -> Ended | None:
        """None once the loop runs `cls`, else the terminal event that ended it."""
        reader = self._reader
        deadline = time.monotonic() + START_TIMEOUT
        while time.monotonic() < deadline:
            ev = self.wait_terminal(t0, 0.005)
            if ev is not None:
                return ev
            st = reader.read()
            if st is not None and st["moving"] and st["controller"].item().decode() == cls.name:
                return None
        return Failed(cls.name, f"the loop did not start {cls.name} within {START_TIMEOUT:g} s")

    def set_running(self, name: str, params: dict) -> None:
        """Record `name` as running (also for hand guiding started by the start_drag service)."""
        with self._cond:
            self.current, self.params = name, dict(params)
            self.status, self.message = RUNNING, ""
            self.recovery = None  # a new start: an older error's record no longer applies
        self.on_change()

    def _stop(self) -> str:
        """Bring the running controller to rest and end its motion."""
        if not self.running:
            return "no controller was running"
        name, cls = self.current, self.plugin(self.current)
        if not cls.realtime:
            cls.on_stop(self.robot, self.params)
            with self._cond:
                self.status, self.message = STOPPED, "stopped on request"
            self.on_change()
            return f"stopped {name}"
        t0 = self.terminal_count()
        self._stopping = True
        try:
            self.rtp.stop_controller()
            ev = self.wait_terminal(t0, STOP_TIMEOUT)
        finally:
            self._stopping = False
        if ev is None:
            self.robot.stop_move()
            with self._cond:
                self.status = FAILED
                self.message = f"the loop did not come to rest within {STOP_TIMEOUT:g} s"
            self.on_change()
            raise RciError(f"stopping {name}: {self.message}; StopMove sent")
        cls.on_stop(self.robot, self.params)
        return f"stopped {name} (brought to rest, StopMove)"

    def _hand_over(self, name: str, params: dict) -> str:
        prev, cls = self.current, self.plugin(name)
        cls.on_start(self.robot, params)
        self.run_id += 1.0
        r0 = self._wait_reply_count()
        with self._cond:
            t0 = self._terminal
        self.rtp.switch_controller(self.plugins[name].factory, {**params, RUN_KEY: self.run_id})
        reply = self._wait_reply(r0, START_TIMEOUT)
        if reply is None:
            raise RciError(f"switch to {name}: no answer from the real-time loop")
        if isinstance(reply, SwitchRefused) and reply.reason is RefusalReason.ENDED:
            # `prev` ended by itself meanwhile: once its end is processed (StopMove sent),
            # start `name` the ordinary way
            with self._cond:
                self._cond.wait_for(lambda: self._terminal > t0, STOP_TIMEOUT)
            self.plugin(prev).on_stop(self.robot, self.params)
            return f"{prev} had just ended by itself; " + self._start(name, params)
        if isinstance(reply, SwitchRefused):
            raise Refused(f"switch to {name} refused by the loop: {reply.text}")
        self.plugin(prev).on_stop(self.robot, self.params)
        self.set_running(name, params)
        return (f"handed over from {prev} to {name} without stopping (same modes "
                f"{cls.controller_mode.name}/{cls.motion_mode.name}; seeded from the measured "
                f"state, through the same shaper)")

    def _wait_reply_count(self) -> int:
        with self._cond:
            return self._replies

    def _transition(self, name: str, params: dict) -> str:
        cls = self.plugin(name)
        prev = self.current if self.running else None
        if prev is not None and cls.same_modes(self.plugin(prev)):
            return self._hand_over(name, params)
        steps = []
        if prev is not None:
            steps.append(self._stop())
        steps.append(self._start(name, params))
        return "; ".join(steps)

    # -- public operations --------------------------------------------------------------------
    def switch(self, name: str, values: dict) -> tuple[str, str]:
        """(previous, what happened). Refused/ArgumentError/RciError say why not."""
        with self.lock:
            previous = self.current if self.running else ""
            if self.move_active:
                raise Refused(f"switch_controller: a {self.current} action goal is running; "
                              "cancel it first")
            if name == "":
                return previous, self._stop()
            if name not in self.plugins or not self.plugin(name).selectable:
                names = ", ".join(n for n, p in self.plugins.items() if p.cls.selectable)
                raise ArgumentError("name", name, names, problem="is not a selectable controller")
            params = self.params_for(name, values)
            self.check_can_move(f"switch_controller to {name}")
            self.user_stopped = False
            return previous, self._transition(name, params)

    def stop(self, user: bool = True) -> str:
        """Bring the running controller to rest and end its motion. `user`: a stop_move (an
        interrupted action then does not restore the controller that ran before it)."""
        with self.lock:
            if user:
                self.user_stopped = True
            return self._stop()

    def begin_move(self, name: str, params: dict) -> tuple[int, str]:
        """Start an action's move (refusing while another runs); (terminal count, what)."""
        with self.lock:
            if self.move_active:
                raise Refused(f"another move ({self.current}) is running")
            self.check_can_move(name)
            prev = (self.current, self.params) if self.running else None
            self.user_stopped = False
            t0 = self.terminal_count()
            what = self._transition(name, params)
            self.move_active = True
            self.restore_after_move = prev
            return t0, what

    def end_move(self) -> str:
        """After the move's terminal event: restore the controller that ran before it."""
        with self.lock:
            self.move_active = False
            prev, self.restore_after_move = self.restore_after_move, None
            if prev is None or self.user_stopped or self.status == FAILED:
                return ""
            try:
                return "; " + self._start(*prev)
            except RciError as e:
                self.log(f"restoring {prev[0]} after the move: {e}")
                return f"; could not restore {prev[0]}: {e}"

    def note_error(self, power: bool) -> None:
        """The state showed error bits: remember the motor power before them (for recovery)."""
        with self._cond:
            if self.recovery is None:
                self.recovery = Recovery(power, *((self.current, self.params)
                                                  if self.running else (None, None)))

    def recover(self) -> str:
        """error_recovery: refuse while a safety stop is held; clear the error, power the motors
        if they were on, restore the controller that was running."""
        with self.lock:
            stop = self.robot.get_safety_stop_state()
            if stop != wire.SafetyStopState.NONE:
                raise Refused(f"error_recovery: the {stop.name} is held; release it first "
                              "(nothing was sent)")
            rec = self.recovery or Recovery(False, None, None)
            steps = []
            if self.running and self.plugin(self.current).realtime:
                steps.append(self._stop())
            self.robot.automatic_error_recovery()
            steps.append("cleared the error (AutomaticErrorRecovery)")
            if rec.power and not self.robot.get_motor_state():
                self.robot.set_motor_power(True)
                steps.append("powered the motors")
            self.recovery = None
            if rec.controller and self.plugin(rec.controller).selectable:
                deadline = time.monotonic() + 1.0
                while time.monotonic() < deadline:  # the cleared bits reach the state next cycle
                    s = self.read_state()
                    if s is not None and not s.error_names:
                        break
                    time.sleep(0.002)
                steps.append("restored: " + self._start(rec.controller, rec.params or {}))
            with self._cond:
                if self.status == FAILED and not self.running:
                    self.status, self.message = STOPPED, "recovered"
            self.on_change()
            return "; ".join(steps)

    def close(self) -> None:
        try:
            with self.lock:
                if self.running:
                    self._stop()
        except RciError as e:
            self.log(f"stopping at shutdown: {e}")
        finally:
            self._closed = True
            self._thread.join(1.0)

"""replay --into-sim: re-drive a fresh simulated controller with a session's recorded joint
commands and compare what it measures with what was recorded, cycle by cycle.

Each run of commanded cycles in joint position mode (a motion) is replayed on its own: the sim's
joints are set to the recorded start, StartMove(joint position), then control() returns the
recorded q_c of each cycle (matched by message_id offset from the motion's first state). The
shaper's low-pass is off so the recorded (already shaped) stream goes out unchanged. Motions in
other modes are skipped and listed.

DEFAULT_TOLERANCE: a recorded and a replayed run of the same commands differ only where a
command arrived a cycle late in one of them (the sim then holds the previous one for that
tick); on this machine the largest joint difference seen was well below it (docs/recording.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rci_driver import protocol as wire
from rci_driver.motion import cycles_of
from rci_driver.recording import bagread

DEFAULT_TOLERANCE = 2e-3  # rad, largest |q_replayed - q_recorded| over every joint and cycle
MIN_CYCLES = 20  # shorter commanded runs (hand-over blips) are not replayed
MAX_GAP = 100  # unanswered states in a row that end a motion (0.1 s: the robot stops it)


@dataclass
class Segment:
    start: int  # index into the loop cycles
    stop: int  # one past the last
    mode: int


@dataclass
class IntoSimResult:
    model: str
    motions: int = 0
    cycles: int = 0  # compared cycles
    skipped: list[str] = field(default_factory=list)
    max_per_joint: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rms_per_joint: np.ndarray = field(default_factory=lambda: np.zeros(0))
    errors: list[str] = field(default_factory=list)  # error bits the replay raised

    @property
    def max_error(self) -> float:
        return float(self.max_per_joint.max()) if self.max_per_joint.size else float("inf")

    def text(self, tolerance: float = DEFAULT_TOLERANCE) -> str:
        lines = [f"into-sim ({self.model}): {self.motions} motion(s), {self.cycles} cycles "
                 "compared"]
        if self.max_per_joint.size:
            lines.append("joint      " + " ".join(f"{f'j{i + 1}':>9}"
                                                 for i in range(self.max_per_joint.size)))
            lines.append("max (rad)  " + " ".join(f"{v:9.2e}" for v in self.max_per_joint))
            lines.append("RMS (rad)  " + " ".join(f"{v:9.2e}" for v in self.rms_per_joint))
        for s in self.skipped:
            lines.append(f"skipped: {s}")
        for e in self.errors:
            lines.append(f"error: {e}")
        verdict = "within" if self.max_error <= tolerance else "OUTSIDE"
        lines.append(f"max joint error {self.max_error:.2e} rad: {verdict} the tolerance "
                     f"{tolerance:.1e} rad")
        return "\n".join(lines)


def segments(cycles: dict) -> list[Segment]:
    """The motions: runs of commanded cycles with one controller mode, from the first commanded
    cycle to the last. States the loop received but did not answer (passed over when behind, a
    duplicate) sit inside a motion; more than MAX_GAP of them in a row end it."""
    sent = cycles["command_sent"]
    mode = cycles["controller_mode"]
    out, i, n = [], 0, len(sent)
    while i < n:
        if not sent[i]:
            i += 1
            continue
        j = last = i
        while j < n and mode[j] == mode[i] and j - last <= MAX_GAP:
            if sent[j]:
                last = j
            j += 1
        out.append(Segment(i, last + 1, int(mode[i])))
        i = last + 1
    return out


class _Replayer:
    """The control() callback: the recorded q_c by message_id offset; keeps what it measured."""

    def __init__(self, offsets: np.ndarray, q_c: np.ndarray, cycle_time: float) -> None:
        self.offsets = offsets
        self.cycle_time = cycle_time
        self.q_c = q_c
        self.at = -1  # this run's offset of the current state
        self.measured: list[tuple[int, np.ndarray]] = []

    def __call__(self, state, dt):
        from rci_driver.realtime.loop import MotionFinished

        steps = cycles_of(dt, self.cycle_time)
        self.at = 0 if self.at < 0 else self.at + steps
        self.measured.append((self.at, state.q.copy()))
        if self.at >= self.offsets[-1]:
            return MotionFinished(self.q_c[-1].copy())
        k = max(int(np.searchsorted(self.offsets, self.at, side="right")) - 1, 0)
        a, b = self.offsets[k], self.offsets[k + 1]
        if self.at == a:
            return self.q_c[k].copy()
        # a state the recorded loop passed over: between its neighbours, as a generator that
        # keeps to time sent it (holding the last one instead would be a velocity step)
        w = (self.at - a) / (b - a)
        return (1.0 - w) * self.q_c[k] + w * self.q_c[k + 1]


def replay_into_sim(bag, model: str | None = None, priority: int = 40) -> IntoSimResult:
    from rci_driver.client.robot import Robot
    from rci_driver.controllers import run as control
    from rci_driver.errors import RciError
    from rci_driver.realtime.loop import LoopConfig, OutputKind
    from rci_driver.shaping import ShapingConfig
    from rci_driver.sim import SimProcess

    cycles = bagread.loop_cycles(bag)
    if cycles is None:
        raise ValueError(f"{bag}: no /rci/loop records (rci_msgs/LoopCycle) to replay")
    model = model or bagread.recorded_model(bag)
    if not model:
        raise ValueError(f"{bag}: the bag does not say which arm it recorded: give --model")
    result = IntoSimResult(model)
    joint_modes = (wire.ControllerMode.JOINT_POSITION,)
    todo = []
    sent = cycles["command_sent"].astype(bool)
    for seg in segments(cycles):
        length = int(sent[seg.start:seg.stop].sum())
        if seg.mode not in joint_modes:
            name = wire.ControllerMode(seg.mode).name if seg.mode < 6 else str(seg.mode)
            result.skipped.append(f"{length} cycles in {name} mode (only joint position "
                                  "motions are replayed)")
        elif length < MIN_CYCLES:
            result.skipped.append(f"{length} commanded cycles (shorter than {MIN_CYCLES})")
        else:
            todo.append(seg)
    diffs = []
    config = LoopConfig(shaping=ShapingConfig(cutoff_hz=1000.0))
    with SimProcess(model, extra_args=("--motors-on",)) as sim:
        robot = Robot(sim.address, sim.port, local_address=sim.client_address,
                      local_port=sim.client_port, model=model)
        try:
            for seg in todo:
                sl = np.flatnonzero(sent[seg.start:seg.stop]) + seg.start  # what was sent
                ids = cycles["message_id"][sl].astype(np.int64)
                offsets = ids - ids[0]
                q_rec, q_c = cycles["q"][sl], cycles["q_c"][sl]
                sim.control.set_joint_positions(q_rec[0])
                _settle(robot, q_rec[0])
                replayer = _Replayer(offsets, q_c, robot.spec.cycle_time)
                robot.start_move(wire.ControllerMode.JOINT_POSITION,
                                 wire.StartMotionMode.JOINT_POSITION)
                try:
                    control.control(robot, replayer, kind=OutputKind.JOINT, config=config,
                                    priority=priority)
                except RciError as e:
                    result.errors.append(str(e))
                at = np.array([a for a, _q in replayer.measured])
                q_sim = np.array([q for _a, q in replayer.measured])
                k = np.searchsorted(offsets, at)
                hit = (k < len(offsets)) & (offsets[np.minimum(k, len(offsets) - 1)] == at)
                diffs.append(q_sim[hit] - q_rec[k[hit]])
                result.motions += 1
        finally:
            robot.close()
    if diffs:
        d = np.concatenate(diffs)
        result.cycles = len(d)
        if len(d):
            result.max_per_joint = np.abs(d).max(axis=0)
            result.rms_per_joint = np.sqrt((d ** 2).mean(axis=0))
    return result


def _settle(robot, q, timeout: float = 1.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if np.max(np.abs(robot.read_state().q - q)) < 1e-9:
            return
        time.sleep(0.005)

"""replay --into-sim: re-drive a fresh simulated controller with a session's recorded joint
commands and compare what it measures with what was recorded, cycle by cycle.

Each run of commanded cycles in joint position mode (a motion) is replayed on its own: the sim's
joints are set to the recorded start, StartMove(joint position), then each state is answered
with the command recorded for it (matched by message_id offset from the motion's first state),
and a state the recorded loop passed over (late, stalled, behind) with nothing, as it was: the
simulator runs the same command in each cycle as when recording. Motions in other modes are
skipped and listed.

DEFAULT_TOLERANCE: a recorded and a replayed run of the same commands differ only where a
command arrived a cycle late in one of them (the sim then holds the previous one for that
tick); on this machine the largest joint difference seen was well below it (docs/recording.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from rci_driver import protocol as wire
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
    # states the recording answered that the replay, behind after the host stalled it, had to
    # pass over: where they sit the comparison is not exact (replay again)
    passed_over: int = 0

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
        if self.passed_over:
            lines.append(f"the replay passed over {self.passed_over} recorded command(s), behind "
                         "after a stall of this process: not an exact replay")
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


def _replay_motion(robot, offsets: np.ndarray, q_c: np.ndarray, timeout: float = 0.1
                   ) -> tuple[list[tuple[int, np.ndarray]], list[str], int]:
    """Re-send the recorded commands as they went out: the one recorded for each state (by
    message_id offset from the motion's first), and nothing for a state the recorded loop did
    not answer. The simulator then runs the same command in each cycle as when recording,
    missed cycles included, and measures the same motion however late or stalled the
    recorded states were. Behind after a stall of this process, only the newest state is
    answered, as the recorded loop did. Returns (offset, measured q) per state received, the
    error bits the replay raised, and how many recorded commands it had to pass over. The
    commands are sent as recorded, not shaped again: they were shaped
    when they went out, and a re-shaping loop would fill the cycles the recording left empty."""
    udp = robot.udp
    packing = robot.packing
    state, newer, cmd = wire.new_state(), wire.new_state(), wire.new_command()
    answered = dict(zip(offsets.tolist(), range(len(offsets))))
    measured: list[tuple[int, np.ndarray]] = []
    errors: list[str] = []
    passed_over = 0
    udp.drain()  # states from before StartMove answer nothing
    base = None
    last = int(offsets[-1])
    while True:
        if not udp.recv_state(state, timeout):
            errors.append(f"no state for {timeout * 1e3:.0f} ms")
            break
        mid = int(state["message_id"])
        if base is None:
            base = mid
        while udp.recv_state(newer, 0.0):  # behind: the queued ones are measured, not answered
            measured.append((mid - base, packing.unpack(state["q"]).copy()))
            passed_over += (mid - base) in answered
            state, newer = newer, state
            mid = int(state["message_id"])
        at = mid - base
        measured.append((at, packing.unpack(state["q"]).copy()))
        if state["errors"].any():
            errors.append(", ".join(wire.error_names(state["errors"])))
            break
        k = answered.get(at)
        if k is not None:
            cmd["message_id"] = mid
            packing.pack(cmd["q_c"], q_c[k])
            udp.send_command(cmd)
        if at >= last:
            break
    return measured, errors, passed_over


def replay_into_sim(bag, model: str | None = None, priority: int = 40) -> IntoSimResult:
    from rci_driver.client.robot import Robot
    from rci_driver.scheduling import make_normal, make_realtime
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
    # bit 19 only past MAX_GAP missed cycles: the passed-over states of a motion are replayed as
    # missed cycles, and a host that stalls the replay must not end it
    with SimProcess(model, extra_args=("--motors-on",), loss_threshold=MAX_GAP) as sim:
        robot = Robot(sim.address, sim.port, local_address=sim.client_address,
                      local_port=sim.client_port, model=model)
        rt = make_realtime(priority) if priority > 0 else None
        try:
            for seg in todo:
                sl = np.flatnonzero(sent[seg.start:seg.stop]) + seg.start  # what was sent
                ids = cycles["message_id"][sl].astype(np.int64)
                offsets = ids - ids[0]
                q_rec, q_c = cycles["q"][sl], cycles["q_c"][sl]
                sim.control.set_joint_positions(q_rec[0])
                _settle(robot, q_rec[0])
                robot.start_move(wire.ControllerMode.JOINT_POSITION,
                                 wire.StartMotionMode.JOINT_POSITION)
                measured, errors, passed_over = _replay_motion(robot, offsets, q_c)
                result.passed_over += passed_over
                robot.stop_move()
                if errors:
                    result.errors.extend(errors)
                    robot.automatic_error_recovery()
                at = np.array([a for a, _q in measured])
                q_sim = np.array([q for _a, q in measured])
                k = np.searchsorted(offsets, at)
                hit = (k < len(offsets)) & (offsets[np.minimum(k, len(offsets) - 1)] == at)
                diffs.append(q_sim[hit] - q_rec[k[hit]])
                result.motions += 1
        finally:
            if rt is not None and rt.fifo:
                make_normal()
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

"""The real-time loop (realtime/loop.py) against a scripted link in this process: no socket, no
clock of its own, no sleep. The link hands out one state per receive (message_id counting up, a
robot that is where it was commanded), times out where the script says so, and keeps every
command sent; running out of script ends the run with ScriptEnded."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from rci_driver import protocol as wire
from rci_driver.errors import ControlError, MotionEnded
from rci_driver.realtime.loop import (
    CallbackController,
    CartesianTarget,
    LoopConfig,
    LoopPolicy,
    MotionFinished,
    OutputKind,
    RealtimeLoop,
)
from rci_driver.spec import load_spec

pytestmark = pytest.mark.unit

SPEC = load_spec("xMatePro7")
PACKING = wire.JointPacking(SPEC.wire_slots)
Q0 = (SPEC.q_min + SPEC.q_max) / 2
POSE0 = np.array([[1.0, 0, 0, 0.4], [0, 1, 0, 0.0], [0, 0, 1, 0.5], [0, 0, 0, 1]])


class ScriptEnded(Exception):
    """The scripted link has no more states to hand out."""


class FakeLink:
    """The two methods the loop calls on its UDP link. `timeouts`: the receives (counted from
    1) that find no state; `edit(state, k)`: changes the k-th state handed out. Nothing is
    queued but the `bursts`: a receive that must not wait (timeout 0) finds nothing else."""

    def __init__(self, states: int = 200, timeouts=(), edit=None, bursts=None) -> None:
        self.state = wire.new_state()
        PACKING.pack(self.state["q"], Q0)
        self.state["toolTobase_pos_m"] = POSE0.ravel()
        self.state["robot_mode"] = int(wire.RobotMode.MOVE)
        self._bytes = memoryview(self.state.reshape(1).view(np.uint8))
        self.limit = states
        self.timeouts = set(timeouts)
        self.edit = edit
        self.bursts = bursts or {}  # k: n more states queued behind the k-th handed out
        self.queued = 0
        self.receives = 0
        self.handed = 0  # states handed out
        self.sent: list[np.ndarray] = []
        self.answered: list[int] = []  # the message_id of the state before each send

    def recv_state(self, out, timeout, spin_after=None, on_spin=None, polite=False,
                   spin_until=None) -> bool:
        if timeout == 0.0:
            if not self.queued:
                return False
            self.queued -= 1
        else:
            self.receives += 1
            if self.receives in self.timeouts:
                return False
        if self.handed >= self.limit:
            raise ScriptEnded(f"{self.handed} states handed out")
        self.handed += 1
        self.state["message_id"] += 1
        if self.edit is not None:
            self.edit(self.state, self.handed)
        self.queued += self.bursts.get(self.handed, 0)
        memoryview(out.reshape(1).view(np.uint8))[:] = self._bytes  # numpy's record copy is slow
        return True

    def send_command(self, rec) -> bool:
        cmd = np.frombuffer(bytes(rec), wire.COMMAND_DTYPE)[0].copy()
        self.sent.append(cmd)
        self.answered.append(int(self.state["message_id"]))
        self.state["q"] = cmd["q_c"]  # a robot that follows its position commands
        return True


def config(**kw) -> LoopConfig:
    """Budgets no test machine overruns (the test is of the logic, not of the timing)."""
    return LoopConfig(late_budget=10.0, lost_timeout=60.0, spin=0.0, **kw)


def make(link: FakeLink, **kw) -> RealtimeLoop:
    return RealtimeLoop(link, SPEC, config(**kw))


def joint_controller(finish_after: int | None = None, q=Q0, kind=OutputKind.JOINT):
    """A controller holding `q`; it ends the motion on update `finish_after`; `.calls` counts
    its updates and `.dts` keeps the time steps it was given."""
    calls, dts = [], []

    def update(state, dt):
        calls.append(int(state.message_id))
        dts.append(dt)
        if finish_after is not None and len(calls) >= finish_after:
            return MotionFinished(q)
        return q

    c = CallbackController(update, kind, name="holder")
    c.calls, c.dts = calls, dts
    return c


# -- ending ------------------------------------------------------------------------------------


def test_motion_finished_ends_the_run_at_rest():
    link = FakeLink()
    loop = make(link)
    c = joint_controller(finish_after=5)
    state = loop.run(c)
    assert len(c.calls) == 5  # not called again once it finished
    assert link.sent, "no command was sent"
    assert np.allclose(PACKING.unpack(link.sent[-1]["q_c"]), Q0)
    assert state.message_id == link.state["message_id"]
    assert loop.stats.count == len(link.sent)


def test_a_controller_that_raises_stops_the_loop_with_its_error():
    link = FakeLink()
    loop = make(link)
    calls = []

    def update(state, dt):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("boom")
        return Q0

    with pytest.raises(ControlError, match="raised RuntimeError: boom") as err:
        loop.run(CallbackController(update, OutputKind.JOINT, name="thrower"))
    assert isinstance(err.value.__cause__, RuntimeError)
    assert len(calls) == 3  # the fault stops calling it: the shaper brings the arm to rest
    assert loop.stats.controller_errors == 1
    assert "thrower" in loop.stats.last_fault
    assert len(link.sent) >= 3  # the cycle of the fault was answered too (held)


def test_hold_policy_holds_a_faulty_cycle_and_goes_on():
    link = FakeLink()
    loop = make(link, on_controller_error=LoopPolicy.HOLD)
    calls = []

    def update(state, dt):
        calls.append(1)
        if len(calls) == 2:
            return None  # no output this cycle
        return MotionFinished(Q0) if len(calls) == 6 else Q0

    loop.run(CallbackController(update, OutputKind.JOINT, name="gappy"))
    assert len(calls) == 6
    assert loop.stats.controller_errors == 1
    # the held cycle was answered, at the position the arm was at
    assert np.allclose(PACKING.unpack(link.sent[1]["q_c"]), Q0)


def test_an_error_bit_stops_the_loop_with_the_bits_and_the_last_cycles():
    def edit(state, k):
        if k == 6:
            state["errors"][0] = 1

    link = FakeLink(edit=edit)
    loop = make(link)
    with pytest.raises(ControlError) as err:
        loop.run(joint_controller())
    assert err.value.error_bits
    recent = loop.recent()
    assert recent[-1][0].record["errors"].any()  # the last entry carries the error


def test_the_robot_leaving_move_ends_the_motion():
    def edit(state, k):
        if k == 6:
            state["robot_mode"] = int(wire.RobotMode.IDLE)

    link = FakeLink(edit=edit)
    with pytest.raises(MotionEnded, match="robot mode IDLE"):
        make(link).run(joint_controller())


# -- missing and odd states --------------------------------------------------------------------


def test_a_missing_state_sends_nothing_and_is_counted():
    link = FakeLink(states=8, timeouts={4, 5})
    loop = make(link)
    with pytest.raises(ScriptEnded):
        loop.run(joint_controller())
    # every command answers the state just received, one command per state answered
    assert [int(c["message_id"]) for c in link.sent] == link.answered
    assert len(set(link.answered)) == len(link.answered)
    assert loop.stats.resends == 2


def test_a_lost_state_is_one_longer_step():
    def edit(state, k):
        if k == 4:
            state["message_id"] += 2  # two states lost on the way

    link = FakeLink(states=8, edit=edit)
    c = joint_controller()
    with pytest.raises(ScriptEnded):
        make(link).run(c)
    gaps = np.diff(c.calls)
    assert sorted(set(gaps.tolist())) == [1, 3]
    cycle = SPEC.cycle_time
    assert c.dts[int(np.argmax(gaps)) + 1] == pytest.approx(3 * cycle)
    assert c.dts[0] == pytest.approx(cycle)


def test_a_stale_state_is_not_answered():
    def edit(state, k):
        if k == 5:
            state["message_id"] -= 2  # an old datagram, duplicated or reordered
        elif k == 6:
            state["message_id"] += 2

    link = FakeLink(states=8, edit=edit)
    loop = make(link)
    with pytest.raises(ScriptEnded):
        loop.run(joint_controller())
    ids = [int(c["message_id"]) for c in link.sent]
    assert ids == sorted(set(ids))
    assert loop.stats.stale == 1


def test_stop_requested_brings_the_motion_to_rest():
    link = FakeLink()
    loop = make(link)
    loop.on_cycle = lambda sent: setattr(loop, "stop_requested", loop.stats.count >= 4)
    c = joint_controller()
    loop.run(c)
    assert len(c.calls) == 4


# -- output kinds --------------------------------------------------------------------------------


def test_joint_output_fills_q_c_and_the_measured_pose():
    q = Q0 + 0.001
    link = FakeLink()
    make(link).run(joint_controller(finish_after=3, q=q))
    last = link.sent[-1]
    assert np.allclose(PACKING.unpack(last["q_c"]), q, atol=1e-9)
    assert np.allclose(last["toolTobase_pos_c"], POSE0.ravel())
    assert not last["tau_c"].any()


def test_cartesian_output_fills_the_pose_and_the_elbow_angle():
    pose = POSE0.copy()
    pose[0, 3] += 0.0005

    def update(state, dt):
        out = CartesianTarget(pose, 0.3)
        return MotionFinished(out) if state.message_id >= 4 else out

    link = FakeLink(states=400)
    make(link).run(CallbackController(update, OutputKind.CARTESIAN))
    moving = link.sent[2]
    assert moving["psi_valid"] == 1 and moving["psi_c"] == pytest.approx(0.3)
    assert np.allclose(moving["q_c"], link.sent[0]["q_c"])  # the measured joints
    assert np.allclose(link.sent[-1]["toolTobase_pos_c"].reshape(4, 4), pose, atol=1e-6)


def test_a_plain_tuple_is_not_a_cartesian_output():
    """(pose, psi) is refused with words that name the type to use, never sent."""
    def update(state, dt):
        return (POSE0, 0.3)

    link = FakeLink(states=20)
    loop = make(link)
    with pytest.raises(ControlError, match=r"CartesianTarget\(pose, elbow\), not a tuple"):
        loop.run(CallbackController(update, OutputKind.CARTESIAN))
    assert all(c["psi_valid"] == 0 for c in link.sent)


def test_cartesian_output_without_an_elbow_angle_leaves_psi_unset():
    def update(state, dt):
        return MotionFinished(POSE0) if state.message_id >= 3 else POSE0

    link = FakeLink()
    make(link).run(CallbackController(update, OutputKind.CARTESIAN))
    assert all(c["psi_valid"] == 0 for c in link.sent)
    assert np.allclose(link.sent[-1]["toolTobase_pos_c"], POSE0.ravel())


def test_torque_output_fills_tau_c_only():
    tau = np.full(SPEC.n, 0.0)
    tau[0] = 0.001
    link = FakeLink()
    calls = []

    def update(state, dt):
        calls.append(1)
        return MotionFinished(tau) if len(calls) >= 3 else tau

    make(link).run(CallbackController(update, OutputKind.TORQUE))
    first = link.sent[0]
    assert PACKING.unpack(first["tau_c"])[0] != 0.0
    assert not first["q_c"].any() and not first["toolTobase_pos_c"].any()
    assert not link.sent[-1]["tau_c"].any()  # a torque motion ends at zero torque


# -- a controller that does not read the state: run a cycle ahead -------------------------------


def wave(reads_state: bool, fail_at: int | None = None, finish_at: float | None = None):
    """A trajectory in time (its output depends on dt alone); `.seen` keeps the message_id of
    the state each update was given. It raises on update `fail_at`, and ends at `finish_at` s."""
    clock, seen = [0.0], []
    amp = np.linspace(0.05, 0.15, SPEC.n)

    def update(state, dt):
        seen.append(int(state.message_id))
        if fail_at is not None and len(seen) == fail_at:
            raise RuntimeError("boom ahead")
        clock[0] += dt
        q = Q0 + amp * (1 - np.cos(2 * np.pi * 0.5 * clock[0]))
        return MotionFinished(q) if finish_at is not None and clock[0] >= finish_at else q

    c = CallbackController(update, OutputKind.JOINT, name="wave", reads_state=reads_state)
    c.seen = seen
    return c


def lost_at(k: int, n: int = 2):
    def edit(state, handed):
        if handed == k:
            state["message_id"] += n  # n states lost on the way

    return edit


def sent_q(link: FakeLink) -> np.ndarray:
    return np.array([PACKING.unpack(c["q_c"]) for c in link.sent])


@pytest.mark.parametrize("script", [{}, {"timeouts": {20, 21}}, {"edit": lost_at(30)},
                                    {"edit": lost_at(30, 1), "timeouts": {50}}],
                         ids=["steady", "no state twice", "two lost", "lost and no state"])
def test_a_controller_that_reads_no_state_runs_ahead_and_sends_the_same(script):
    links, waves, loops = {}, {}, {}
    for reads in (True, False):
        links[reads], waves[reads] = FakeLink(states=80, **script), wave(reads)
        loops[reads] = make(links[reads])
        with pytest.raises(ScriptEnded):
            loops[reads].run(waves[reads])
    now, ahead = links[True], links[False]
    assert ahead.answered == now.answered
    assert [int(c["message_id"]) for c in ahead.sent] == now.answered
    assert np.abs(sent_q(ahead) - sent_q(now)).max() < 1e-12  # dts add up to the same time
    assert np.ptp(sent_q(now), axis=0).min() > 1e-3  # it moved
    # run ahead, each output is computed with the state before the one it answers: the first
    # with the state the motion starts after, the last after the last send
    assert waves[True].seen == now.answered
    assert waves[False].seen[0] == now.answered[0] - 1
    assert waves[False].seen[-1] == now.answered[-1]
    assert loops[False].stats.ahead >= len(now.sent) - 8 and loops[True].stats.ahead == 0


def test_a_move_that_reads_no_state_settles_to_rest_ahead_too():
    """The way to rest after MotionFinished (the low-pass tail of a rest-to-rest move, dozens
    of cycles) is proposed a cycle ahead like the move itself, and sends what the cycle after
    the state would have: session 17's demo shaped it after each state's arrival, 40-70 µs a
    cycle against 20 ahead."""
    amp = np.linspace(0.05, 0.15, SPEC.n)
    links, loops, calls = {}, {}, {}
    for reads in (True, False):
        clock, n = [0.0], []

        def update(state, dt, clock=clock, n=n):  # 0.3 s rest to rest (minimum jerk)
            n.append(1)
            clock[0] += dt
            s = min(clock[0] / 0.3, 1.0)
            q = Q0 + amp * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
            return MotionFinished(q) if s >= 1.0 else q

        links[reads], calls[reads] = FakeLink(states=1000), n
        loops[reads] = make(links[reads])
        loops[reads].run(CallbackController(update, OutputKind.JOINT, reads_state=reads))
    now, ahead = links[True], links[False]
    assert ahead.answered == now.answered
    assert np.abs(sent_q(ahead) - sent_q(now)).max() < 1e-12
    assert np.abs(sent_q(ahead)[-1] - (Q0 + amp)).max() < 1e-9  # at the goal, at rest
    tail = len(ahead.sent) - len(calls[False])
    assert tail > 10  # the settling after MotionFinished was long enough to tell
    assert loops[False].stats.ahead >= len(ahead.sent) - 2, loops[False].stats.summary()


def test_a_controller_that_raises_ahead_stops_the_loop_in_the_cycle_it_was_for():
    link = FakeLink()
    loop = make(link)
    with pytest.raises(ControlError, match="raised RuntimeError: boom ahead") as err:
        loop.run(wave(False, fail_at=10))
    assert isinstance(err.value.__cause__, RuntimeError)
    assert loop.stats.controller_errors == 1
    q = sent_q(link)
    assert len(q) > 10  # the cycle it was for was answered (held), then brought to rest
    assert np.abs(q[-1] - q[-2]).max() < 1e-12


def test_garbage_ahead_is_held_in_the_cycle_it_was_for_and_the_clock_is_not_run_twice():
    link = FakeLink(states=60)
    loop = make(link, on_controller_error=LoopPolicy.HOLD)
    c = wave(False)
    inner = c.callback

    def gappy(state, dt):
        q = inner(state, dt)
        return None if len(c.seen) == 20 else q  # no output, once (None is what it returned)

    c.callback = gappy
    with pytest.raises(ScriptEnded):
        loop.run(c)
    assert loop.stats.controller_errors == 1 and "gappy" not in loop.stats.last_fault
    assert "q_target" in loop.stats.last_fault
    # one call per cycle answered, plus the one ahead after the last send: none made twice
    assert len(c.seen) == len(link.sent) + 1


def test_a_motion_finished_ahead_ends_on_its_output():
    link = FakeLink(states=2000)
    loop = make(link)
    c = wave(False, finish_at=0.2)
    state = loop.run(c)
    expected = Q0 + np.linspace(0.05, 0.15, SPEC.n) * (1 - np.cos(2 * np.pi * 0.5 * 0.2))
    assert np.allclose(sent_q(link)[-1], expected, atol=1e-9)
    assert len(c.seen) == 200  # not called again once it finished
    assert state.message_id == link.state["message_id"]


def test_a_controller_slow_ahead_counts_as_late_and_then_as_a_fault():
    import time

    link = FakeLink()
    loop = make(link)
    loop.config.late_budget = 0.0005
    loop.config.late_time_limit = 1.0

    def slow(state, dt):
        time.sleep(0.001)
        return Q0

    with pytest.raises(ControlError, match="took longer than 0.5 ms in 20 cycles"):
        loop.run(CallbackController(slow, OutputKind.JOINT, name="slow", reads_state=False))
    assert loop.stats.late == 20


def test_a_replacing_controller_answers_from_the_state_after_the_hand_over():
    link = FakeLink()
    loop = make(link)
    first, second = wave(False), joint_controller(finish_after=3)
    loop.on_cycle = lambda sent: loop.stats.count == 30 and loop.replace(second)
    loop.run(first)
    assert loop.controller is second and len(second.calls) == 3
    assert len(first.seen) == 30  # the hand-over came before it ran ahead for cycle 31

    alone = FakeLink(states=40)  # the wave on its own: what it would have sent
    with pytest.raises(ScriptEnded):
        make(alone).run(wave(False))
    q, ref = sent_q(link), sent_q(alone)
    assert np.abs(q[:30] - ref[:30]).max() < 1e-12
    assert np.abs(q[30] - ref[30]).max() > 1e-7  # the second's first command instead
    assert np.allclose(q[-1], Q0)


# -- hand-over and the host's view --------------------------------------------------------------


def test_replace_hands_over_after_the_send():
    link = FakeLink()
    loop = make(link)
    second = joint_controller(finish_after=3)
    first_ids = []

    def update(state, dt):
        first_ids.append(int(state.message_id))
        if state.message_id == 3:
            loop.replace(second)
        return Q0

    loop.run(CallbackController(update, OutputKind.JOINT, name="first"))
    assert loop.controller is second and len(second.calls) == 3
    # the first answered state 3; the second, started with it, answers 4 on, each dt since
    # the state the last output answered (so a controller counting cycles from dt keeps to
    # the robot's message_id)
    assert first_ids[-1] == 3 and second.calls == [4, 5, 6]
    assert second.dts == pytest.approx([SPEC.cycle_time] * 3)


def test_replace_refuses_another_output_kind():
    loop = make(FakeLink())
    seen = []

    def update(state, dt):
        try:
            loop.replace(CallbackController(lambda s, d: tau, OutputKind.TORQUE))
        except ValueError as e:
            seen.append(str(e))
        return MotionFinished(Q0)

    tau = np.zeros(SPEC.n)
    loop.run(CallbackController(update, OutputKind.JOINT))
    assert seen and "torque" in seen[0]


def test_a_late_cycle_answers_the_newest_state_then_hands_over_the_ones_it_passed_over():
    """Behind after a slow cycle, the loop answers the newest of the queued states first; the
    ones it passed over reach the host after that send, before the answer's own cycle, in the
    order they came (a recording stays in order)."""
    link = FakeLink(states=40, bursts={21: 2})  # behind the 21st state, two more already queued
    events = []
    loop = RealtimeLoop(link, SPEC, config(), on_cycle=lambda sent: events.append(
        ("cycle", int(loop.state_record["message_id"]), len(link.sent))),
        on_unanswered=lambda rec: events.append(
            ("passed", int(rec["message_id"]), len(link.sent))))

    def update(state, dt):
        if int(state.message_id) == 20:
            time.sleep(0.003)  # the slow cycle: the next state is received late
        return Q0

    with pytest.raises(ScriptEnded):
        loop.run(CallbackController(update, OutputKind.JOINT))
    assert 21 not in link.answered and 22 not in link.answered and 23 in link.answered
    at = link.answered.index(23) + 1  # commands sent once 23 was answered
    i = events.index(("passed", 21, at))
    assert events[i:i + 3] == [("passed", 21, at), ("passed", 22, at), ("cycle", 23, at)]
    assert loop.stats.skipped == 2


class TimedLink(FakeLink):
    """States that arrive on a 1 ms grid (the k-th handed out at k ms), `late` s late for the
    ones in `late_at`; records when each receive was told to start spinning."""

    def __init__(self, states: int, late_at: dict[int, float]) -> None:
        super().__init__(states=states)
        self.late_at = late_at
        self.t0: float | None = None
        self.spin_from: dict[int, float] = {}  # handed index -> perf_counter the spin began
        self.receive_args: dict[int, list] = {}  # handed index -> (perf_counter, spin_after,
        # spin_until, on_spin) of each receive that waited for it

    def recv_state(self, out, timeout, spin_after=None, on_spin=None, polite=False,
                   spin_until=None) -> bool:
        now = time.perf_counter()
        if self.t0 is None:
            self.t0 = now
        k = self.handed + 1
        if timeout != 0.0 and spin_after is not None:
            self.spin_from[k] = now + spin_after
        if timeout != 0.0:
            self.receive_args.setdefault(k, []).append((now, spin_after, spin_until, on_spin))
            arrival = self.t0 + k * 1e-3 + self.late_at.get(k, 0.0)
            if arrival - now > timeout:  # it times out first, after the timeout's wait
                while time.perf_counter() < now + timeout:
                    pass
                return False
            while time.perf_counter() < arrival:  # the datagram is on its way
                pass
        return super().recv_state(out, timeout, spin_after, on_spin, polite)


def test_the_spin_is_timed_by_the_arrival_grid_not_by_a_late_state():
    """The spin before a state starts `spin` before the state's place on the grid the states
    arrive on, also after a late one: timed from the last arrival, the spin after a state 0.4 ms
    late would start 0.4 ms late, and a shorter spin would start after the next state (on time)
    had woken a halted CPU."""
    link = TimedLink(states=30, late_at={15: 0.0004})
    spin = 0.0003
    loop = RealtimeLoop(link, SPEC, LoopConfig(late_budget=10.0, lost_timeout=60.0, spin=spin))
    with pytest.raises(ScriptEnded):
        loop.run(joint_controller())
    assert loop.spinning
    grid = {k: link.t0 + k * 1e-3 - spin for k in (16, 17, 25)}
    assert 16 in link.spin_from and 25 in link.spin_from, "a receive was not told to spin"
    # the state before arrived late: the spin still starts near its place on the grid (a host
    # delay that made states read late moves it by 1/64 of the delay), not 0.4 ms after it
    assert link.spin_from[16] - grid[16] < 0.0002, link.spin_from[16] - grid[16]
    assert abs(link.spin_from[25] - grid[25]) < 0.0002, link.spin_from[25] - grid[25]


def test_a_stream_that_moved_moves_the_spin_after_a_few_states():
    """From the 15th state on every state comes 2 ms later (a controller that skipped two
    periods, as the simulator does when its host froze it: its ids go on by one a cycle). After
    SHIFT_STATES of them the spin starts `spin` before the moved places; followed by 1/64 of
    the lateness a state, it would still start ~1.7 ms early at the 25th (and wait asleep for
    each state, on a halted CPU, for a hundred cycles)."""
    shift, spin = 0.002, 0.00015
    link = TimedLink(states=40, late_at={k: shift for k in range(15, 41)})
    loop = RealtimeLoop(link, SPEC, LoopConfig(late_budget=10.0, lost_timeout=60.0, spin=spin))
    with pytest.raises(ScriptEnded):
        loop.run(joint_controller())
    for k in (25, 35):
        moved = link.t0 + k * 1e-3 + shift - spin
        assert abs(link.spin_from[k] - moved) < 0.0002, (k, link.spin_from[k] - moved)


def test_a_late_state_is_busy_polled_for_up_to_late_spin_then_waited_for_asleep():
    """A receive that starts after the spin's start (the state is late; here after a short
    state timeout) spins at once, without the warm-up, until late_spin past the state's place;
    one that starts later than that sleeps (a halted CPU woke late for a state the loop had
    slept through)."""
    spin, late_spin = 0.00015, 0.0004
    link = TimedLink(states=30, late_at={12: 0.0003, 20: 0.0009})
    cfg = LoopConfig(late_budget=10.0, lost_timeout=60.0, spin=spin, late_spin=late_spin,
                     state_timeout=0.0002)
    loop = RealtimeLoop(link, SPEC, cfg)
    with pytest.raises(ScriptEnded):
        loop.run(joint_controller())
    seen = {"before": 0, "late": 0, "asleep": 0}
    for k in (10, 12, 20):
        place = link.t0 + k * 1e-3  # the state's place on the grid
        for now, spin_after, spin_until, on_spin in link.receive_args[k]:
            if now < place - spin - 5e-5:  # before the spin: it starts there, warm-up first
                assert spin_after > 0 and on_spin is not None, (k, now - place)
                assert abs(now + spin_until - (place + late_spin)) < 5e-5
                seen["before"] += 1
            elif place - spin + 5e-5 < now < place + late_spin - 5e-5:
                assert spin_after == 0.0 and on_spin is None, (k, now - place, spin_after)
                assert 0 < spin_until <= late_spin + spin
                seen["late"] += 1
            elif now > place + late_spin + 5e-5:
                assert spin_after is None and spin_until is None, (k, now - place)
                seen["asleep"] += 1
    assert all(seen.values()), seen


def test_a_late_state_is_spun_for_one_under_the_loops_priority():
    """A loop at real-time priority with a spin slot spins for a late state one under its own
    priority (level with a simulator's physics, which it yields to; under every loop and
    simulator) and is back at its own for the cycle's work, after a receive that timed out and
    for a wait asleep."""
    from rci_driver import scheduling as rt

    status = rt.make_realtime(40)
    if not status.fifo:
        pytest.skip(f"no real-time priority here: {status.problem}")
    try:
        link = TimedLink(states=30, late_at={12: 0.0003, 20: 0.0009})
        prios: dict[int, list[tuple[float, int]]] = {}
        recv = link.recv_state

        def recv_state(out, timeout, *args, **kw):
            if timeout != 0.0:
                prios.setdefault(link.handed + 1, []).append(
                    (time.perf_counter(), os.sched_getparam(0).sched_priority))
            return recv(out, timeout, *args, **kw)

        link.recv_state = recv_state
        spin, late_spin = 0.00015, 0.0004
        timeouts: list[int] = []  # the priority the host's hook ran at after each timeout

        def on_cycle(sent: bool) -> None:
            if not sent:
                timeouts.append(os.sched_getparam(0).sched_priority)

        loop = RealtimeLoop(link, SPEC, LoopConfig(late_budget=10.0, lost_timeout=60.0,
                                                  spin=spin, late_spin=late_spin,
                                                  state_timeout=0.0002), on_cycle=on_cycle)
        with pytest.raises(ScriptEnded):
            loop.run(joint_controller())
        after = os.sched_getparam(0).sched_priority
    finally:
        rt.make_normal()
    if not loop.spinning:
        pytest.skip("no spin slot free on this machine (another loop holds it)")
    assert after == 40
    seen = {"own": 0, "under": 0}
    for k in (10, 12, 20):
        place = link.t0 + k * 1e-3
        for now, prio in prios[k]:
            if now < place - spin - 5e-5 or now > place + late_spin + 5e-5:
                assert prio == 40, (k, now - place, prio)
                seen["own"] += 1
            elif place - spin + 5e-5 < now < place + late_spin - 5e-5:
                assert prio == 39, (k, now - place, prio)
                seen["under"] += 1
    assert all(seen.values()), seen
    assert timeouts and set(timeouts) == {40}, timeouts  # state 20's late receives timed out


def test_the_host_sees_each_cycle_and_every_unanswered_state():
    link = FakeLink(states=10, timeouts={5})
    cycles, unanswered = [], []
    loop = RealtimeLoop(link, SPEC, config(), on_cycle=cycles.append,
                        on_unanswered=lambda rec: unanswered.append(int(rec["message_id"])))
    with pytest.raises(ScriptEnded):
        loop.run(joint_controller())
    assert cycles.count(False) == 1 and cycles.count(True) == len(link.sent)
    assert unanswered == [1]  # the first state: the motion starts on the next one
    assert int(loop.state_record["message_id"]) == link.handed
    assert int(loop.command_record["message_id"]) == link.answered[-1]
    assert loop.stats.last_ns() == loop.stats.response_ns[loop.stats.count - 1]


def test_the_node_file_gives_the_loop_the_python_api_defaults():
    """config/driver.yaml's realtime section and the Python API's LoopConfig / ShapingConfig /
    priority are two homes of the same defaults (the node reads the file, Robot.control the
    dataclasses): a change to one must be made to the other."""
    from rci_driver.controllers.run import DEFAULT_PRIORITY
    from rci_driver.node import params
    from rci_driver.realtime.config import LoopConfig
    from rci_driver.shaping import ShapingConfig

    d = params.load_defaults()
    assert d["realtime.spin_us"] == pytest.approx(LoopConfig().spin * 1e6), d["realtime.spin_us"]
    assert d["realtime.cutoff_hz"] == ShapingConfig().cutoff_hz
    assert d["realtime.priority"] == DEFAULT_PRIORITY
    assert d["realtime.on_controller_error"] == LoopConfig().on_controller_error.value

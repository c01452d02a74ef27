"""replay: recorded topics published to a subscriber in another process with their recorded
order and timing; Ctrl-C; and --into-sim, which re-drives a fresh simulator with a recorded
control run and compares the joints.

The subscriber is a separate rclpy process on this session's loopback DDS profile (conftest).
The duration check is the issue's ±5 % of the played span; timing statistics live in bench/.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from rci_driver import protocol as wire
from rci_driver.recording import Recorder
from rci_driver.tools.intosim import DEFAULT_TOLERANCE, replay_into_sim

SPAN_NS = 2_000_000_000
CHATTER_PERIOD = 10_000_000  # 100 Hz
JOINT_PERIOD = 4_000_000  # 250 Hz

SUBSCRIBER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    expected, timeout = int(sys.argv[1]), float(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("replay_listener")
    got = []
    qos = QoSProfile(depth=1000)
    node.create_subscription(String, "/chatter",
                             lambda m: got.append(("/chatter", m.data, time.monotonic())), qos)
    node.create_subscription(JointState, "/joint_states",
                             lambda m: got.append(("/joint_states", m.header.frame_id,
                                                   time.monotonic())), qos)
    print("ready", flush=True)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(got) < expected:
        rclpy.spin_once(node, timeout_sec=0.05)
    end = time.monotonic() + 0.3  # anything extra would show up here
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(got), flush=True)  # before the teardown: the parent does not wait for it
    node.destroy_node()
    rclpy.shutdown()
""")


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """2 s of /chatter at 100 Hz and /joint_states at 250 Hz; each carries its index in the
    bag's time order (String data, JointState frame_id)."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    t0 = 1_700_000_000_000_000_000
    events = [(t, "/chatter") for t in range(0, SPAN_NS, CHATTER_PERIOD)]
    events += [(t, "/joint_states") for t in range(0, SPAN_NS, JOINT_PERIOD)]
    events.sort()
    rec = Recorder(tmp_path_factory.mktemp("replay"), "replay", fsync=False)
    for k, (t, topic) in enumerate(events):
        if topic == "/chatter":
            rec.write(topic, String(data=str(k)), t0 + t)
        else:
            m = JointState(name=["j1"], position=[k * 1e-3])
            m.header.frame_id = str(k)
            rec.write(topic, m, t0 + t)
    path = rec.close()
    return path, events


def run_tool(argv: list[str], timeout: float) -> tuple[int, str]:
    """The tool's exit code and stderr; if it outlives `timeout`, the failure carries where each
    of its threads was (faulthandler's dump on SIGABRT), not only that it hung."""
    env = dict(os.environ, PYTHONFAULTHANDLER="1")
    tool = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=env)
    try:
        _out, err = tool.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        tool.send_signal(signal.SIGABRT)
        try:
            _out, err = tool.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            tool.kill()
            _out, err = tool.communicate()
        pytest.fail(f"{argv[2:4]} still running after {timeout:g} s; its threads:\n{err}")
    return tool.returncode, err


def run_replay(bag_path, expected: int, *args: str) -> list:
    listener = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(expected), "30"],
                                stdout=subprocess.PIPE, text=True)
    try:
        assert listener.stdout.readline().strip() == "ready"
        rc, stderr = run_tool([sys.executable, "-m", "rci_driver.tools.replay", str(bag_path),
                               "--wait-subscribers", "15", "--delay", "0.3", *args], 60.0)
        assert rc == 0, stderr
        assert f"replay: published {expected} messages" in stderr, stderr
        # the listener's one result line, once it has all or its 30 s are up; not its exit: a
        # fresh-clone CI timed out in communicate() (40 s) with the replay done, and the
        # listener's teardown (destroy_node, rclpy.shutdown) is the part nothing here needs
        ready, _, _ = select.select([listener.stdout], [], [], 40.0)
        assert ready, "the listener printed no result within 40 s of the replay's end"
        out = listener.stdout.readline()
    finally:
        listener.kill()
        listener.wait(10)
    return json.loads(out)


def check_order_and_span(got: list, events: list, selected: list[int], rate: float) -> None:
    by_topic: dict[str, list[int]] = {}
    for topic, index, _t in got:
        by_topic.setdefault(topic, []).append(int(index))
    for topic, indices in by_topic.items():
        want = [k for k in selected if events[k][1] == topic]
        assert indices == want, f"{topic}: received out of order or incomplete"
    assert sorted(int(i) for _t, i, _w in got) == selected
    played = (events[selected[-1]][0] - events[selected[0]][0]) * 1e-9 / rate
    received = max(w for *_x, w in got) - min(w for *_x, w in got)
    assert abs(received - played) <= 0.05 * played, (received, played)


def test_replay_publishes_in_order_at_the_recorded_rate(bag):
    path, events = bag
    got = run_replay(path, len(events), "--quiet")
    check_order_and_span(got, events, list(range(len(events))), rate=1.0)


def test_replay_topic_filter_start_and_rate(bag):
    path, events = bag
    selected = [k for k, (t, topic) in enumerate(events)
                if topic == "/joint_states" and t >= 500_000_000]
    got = run_replay(path, len(selected), "--topics", "/joint_states", "--start", "0.5",
                     "--rate", "1.5")
    assert {topic for topic, _i, _t in got} == {"/joint_states"}
    check_order_and_span(got, events, selected, rate=1.5)


def test_replay_plays_a_bag_another_tool_wrote(tmp_path):
    """A rosbag2-layout MCAP bag written by rosbags (not by us): same order and timing."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    String = store.types["std_msgs/msg/String"]
    events = [(k * 20_000_000, "/chatter") for k in range(50)]  # 1 s at 50 Hz
    with Writer(tmp_path / "other", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for k, (t, _topic) in enumerate(events):
            w.write(conn, 1_700_000_000_000_000_000 + t,
                    store.serialize_cdr(String(data=str(k)), "std_msgs/msg/String"))
    got = run_replay(tmp_path / "other", len(events), "--quiet")
    check_order_and_span(got, events, list(range(len(events))), rate=1.0)


def test_ctrl_c_stops_cleanly(bag):
    path, _events = bag
    proc = subprocess.Popen([sys.executable, "-m", "rci_driver.tools.replay", str(path),
                             "--loop"], stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(3.0)  # the scenario: longer than the 2 s bag, so it has looped
        assert proc.poll() is None, "replay --loop ended by itself"
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "stopped" in err and "msgs" in err  # the progress line was drawn


def record_control_run(folder, model: str, hiccups: dict | None = None):
    """A real session: the real-time process runs two move_joints against the simulator and
    the ring is drained into a Recorder, as the node does. `hiccups`: the simulator's state
    stalls during it (SimControl.set_hiccups)."""
    from rci_driver.client.robot import Robot
    from rci_driver.node.status import StatusReader
    from rci_driver.realtime.messages import Ended, Finished
    from rci_driver.realtime.rtprocess import RealtimeProcess
    from rci_driver.sim import SimProcess
    from rci_driver.spec import load_spec

    spec = load_spec(model)
    rec = Recorder(folder, "control", model=model)
    rec.write_robot_model(spec)
    # bit 19 after 100 missed cycles: this session is about what the bag keeps, not about loss,
    # and a host that stalls the child for tens of ms must not end it
    with SimProcess(model, extra_args=("--motors-on",), loss_threshold=100) as sim:
        rtp = RealtimeProcess(model, sim.address, sim.port, sim.client_address,
                              sim.client_port, priority=40)
        rtp.start()
        robot = Robot(sim.address, sim.port, model=model, state_source=StatusReader(rtp).state)
        if hiccups:
            sim.control.set_hiccups(**hiccups)
        tail = 0
        try:
            q0 = robot.read_state().q.copy()
            goal = np.clip(q0 + 0.4 * np.sign(np.arange(spec.n) % 2 - 0.5), spec.q_min,
                           spec.q_max)
            for target in (goal, q0):
                robot.start_move(wire.ControllerMode.JOINT_POSITION,
                                 wire.StartMotionMode.JOINT_POSITION)
                rtp.run_controller("rci_driver.controllers.move:MoveJoints",
                                   {"goal": list(target), "speed_factor": 0.5})
                events = []
                deadline = time.monotonic() + 20
                while not events and time.monotonic() < deadline:
                    events = [e for e in rtp.events(0.02) if isinstance(e, Ended)]
                    records, tail, lost = rtp.read_log(tail)
                    rec.write_loop_records(records, lost)
                assert events and isinstance(events[0], Finished), events
                robot.stop_move()
                time.sleep(0.2)  # the scenario: a rest after each motion is recorded too
                records, tail, lost = rtp.read_log(tail)
                rec.write_loop_records(records, lost)
        finally:
            robot.close()
            rtp.close()
    return rec.close(), goal


# a replay the host stalled (it passed over recorded commands, and says so) is run again
REPLAYS = 3


def test_into_sim_reproduces_a_recorded_motion(tmp_path):
    """A clean session (whatever the host did to it: states it passed over replay as they
    were) replays within the tolerance."""
    from rci_driver.recording import bagread

    model = "xMatePro7"
    path, goal = record_control_run(tmp_path, model)
    cycles = bagread.loop_cycles(path)
    sent = cycles["command_sent"].astype(bool)
    assert sent.sum() > 500
    # the recording itself: commanded and measured agree at rest, the goal was reached
    reached = np.abs(cycles["q"] - goal).max(axis=1) < 2e-3
    assert reached.any()
    for _ in range(REPLAYS):
        result = replay_into_sim(path)
        if not result.passed_over:
            break
    else:
        pytest.skip(f"the host stalled all {REPLAYS} replays: {result.text()}")
    assert result.motions == 2 and not result.skipped and not result.errors
    assert result.cycles >= 0.95 * sent.sum()
    assert result.max_error <= DEFAULT_TOLERANCE, result.text()
    # a real comparison: the joints travelled far more than the tolerance
    moved = np.abs(np.diff(cycles["q"], axis=0)).sum()
    assert moved > 1.0


def test_into_sim_replays_a_session_with_state_stalls_within_the_tolerance(tmp_path):
    """The state stream stalled 2-8 ms every ~300 ms while recording (states held and delivered
    together: the loop sent nothing meanwhile, then answered the newest): the replay, on a clean
    simulator, sends each recorded command for the state it answered and nothing for the states
    passed over, so the simulator runs the same command in each cycle and measures the same
    motion."""
    from rci_driver.recording import bagread
    from rci_driver.tools.intosim import segments

    path, _ = record_control_run(tmp_path, "xMatePro7",
                                 dict(every_ms=300, min_ms=2, max_ms=8, mode="burst", seed=4))
    cycles = bagread.loop_cycles(path)
    sent = cycles["command_sent"].astype(bool)
    gaps = sum(int((~sent[g.start:g.stop]).sum()) for g in segments(cycles))
    assert gaps >= 5  # the stalls left states the loop passed over inside the motions
    # as a user runs it: the replay command, exit status 0 = within the tolerance
    for _ in range(REPLAYS):
        run = subprocess.run([sys.executable, "-m", "rci_driver.tools.replay", str(path),
                              "--into-sim"], capture_output=True, text=True, timeout=120)
        if "not an exact replay" not in run.stdout:
            break
    else:
        pytest.skip(f"the host stalled all {REPLAYS} replays: {run.stdout}")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "2 motion(s)" in run.stdout and "within the tolerance" in run.stdout, run.stdout
    assert "skipped" not in run.stdout and "error:" not in run.stdout, run.stdout


def test_a_motion_with_unanswered_states_inside_is_one_segment():
    """The loop records the states it passed over (behind after a stall): they sit inside a
    motion and must not split it (a split motion would be replayed from rest, 25 times)."""
    from rci_driver.tools.intosim import MAX_GAP, segments

    sent = np.ones(600, dtype=bool)
    sent[[100, 101, 102, 300]] = False  # passed over inside the motion
    sent[400:400 + MAX_GAP + 1] = False  # a real pause: the next commands are a new motion
    mode = np.zeros(600, dtype=np.uint8)
    segs = segments({"command_sent": sent, "controller_mode": mode})
    assert [(s.start, s.stop) for s in segs] == [(0, 400), (400 + MAX_GAP + 1, 600)]


def test_a_teardown_that_hangs_does_not_keep_a_finished_replay(tmp_path):
    """DDS teardown is known to hang now and then: the replay gives it TEARDOWN_S, then exits with
    the code it would have had, saying so. (A stand-in node whose destroy_node never returns;
    the bound is what is under test.)"""
    script = textwrap.dedent("""
        import sys, time, types
        from rci_driver.tools import replay
        node = types.SimpleNamespace(destroy_node=lambda: time.sleep(60))
        replay._bounded_teardown(node, types.SimpleNamespace(try_shutdown=lambda: None), 3,
                                 timeout=0.5)
        print("not reached", flush=True)
    """)
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=30)
    assert done.returncode == 3, done.stderr
    assert "not reached" not in done.stdout
    assert "did not finish within 0.5 s" in done.stderr
    assert time.monotonic() - t0 < 25

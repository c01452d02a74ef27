"""The simulator and the driver node as separate processes, and an rclpy client to talk to them.

Used by the node, fault and recording tests (through `rig_fixture`, the one factory of their
rig fixtures) and by bench/bench_node.py. The node runs `python -m rci_driver.node` with the
session's DDS environment (loopback profile, own domain); the external test plugins
(test/plugins) are put on its PYTHONPATH together with a generated dist-info holding their entry
points, so nothing is installed into the venv.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from helpers import REPO, ros_env

from rci_driver.sim.process import SimProcess, pick_endpoint

PLUGINS = REPO / "test" / "plugins"
NODE = "/rci_driver"
ASK_AGAIN = 2.0  # s: the readiness probe is asked again after this (see NodeUnderTest.wait_ready)


def plugin_path(folder: Path) -> list[str]:
    """A dist-info for test/plugins in `folder` (entry points from its pyproject.toml); the
    PYTHONPATH entries that make the plugins importable and discoverable."""
    meta = tomllib.loads((PLUGINS / "pyproject.toml").read_text())
    project = meta["project"]
    dist = folder / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\n"
                                   f"Version: {project['version']}\n")
    lines = []
    for group, eps in project["entry-points"].items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {v}" for k, v in eps.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return [str(PLUGINS), str(folder)]


class Recorder:
    """Messages of one topic with their receive times (time.time()). The client's executor
    thread appends while a test reads: `messages` and `times` are copies taken under the lock
    (iterating the live deque raised "deque mutated during iteration" in a CI run)."""

    def __init__(self, node, msg_type, topic: str, qos=10, keep: int = 20000) -> None:
        self._messages: deque = deque(maxlen=keep)
        self._times: deque = deque(maxlen=keep)
        self._cond = threading.Condition()
        self.sub = node.create_subscription(msg_type, topic, self._on, qos)

    @property
    def messages(self) -> list:
        with self._cond:
            return list(self._messages)

    @property
    def times(self) -> list[float]:
        with self._cond:
            return list(self._times)

    def _on(self, msg) -> None:
        with self._cond:
            self._messages.append(msg)
            self._times.append(time.time())
            self._cond.notify_all()

    def clear(self) -> None:
        with self._cond:
            self._messages.clear()
            self._times.clear()

    def mark(self) -> int:
        """How many messages are kept now: `wait(..., after=mark)` then sees only later ones."""
        with self._cond:
            return len(self._messages)

    def wait(self, predicate=lambda m: True, timeout: float = 5.0, after: int = 0):
        """The first message (already received or new; with `after`, received after that mark)
        that satisfies predicate."""
        deadline = time.monotonic() + timeout
        seen = after
        with self._cond:
            while True:
                msgs = list(self._messages)
                for m in msgs[seen:]:
                    if predicate(m):
                        return m
                seen = len(msgs)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"no matching message on {self.sub.topic_name} "
                                       f"within {timeout} s ({len(msgs)} received)")
                self._cond.wait(left)

    def latest(self, timeout: float = 5.0):
        with self._cond:
            if self._messages:
                return self._messages[-1]
        return self.wait(timeout=timeout)


class NodeUnderTest:
    """Simulator + node subprocess + a client node spinning in a thread of the test process."""

    def __init__(self, model: str = "xMatePro7", params: dict | None = None,
                 plugins: bool = True, domain: int | None = None, namespace: str = "",
                 loss_threshold: int = 20, recording: Path | None = None,
                 sim_first: bool = True, command_policy: str | None = None) -> None:
        """`recording`: a folder for the node's session bag (recording on); None: off.
        `sim_first=False`: the node starts with no controller there (start_sim() later).
        `command_policy`: the simulator's (--command-policy; None: its default, arrival)."""
        self.model = model
        self.ns = namespace  # e.g. "/second": topics /second/joint_states, node /second/rci_driver
        self.node_name = f"{namespace}{NODE}"
        self.params = dict(params or {})
        self.plugins = plugins
        self.domain = domain
        self.loss_threshold = loss_threshold
        self.recording = recording
        self.sim_first = sim_first
        self.command_policy = command_policy
        self.sim: SimProcess | None = None
        self.proc: subprocess.Popen | None = None
        self._log = None
        self._tmp = None
        self._clients: dict = {}

    # -- life ---------------------------------------------------------------------------------
    def start(self, timeout: float = 30.0) -> NodeUnderTest:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        address, port = pick_endpoint()
        self.sim = SimProcess(self.model, address, port, loss_threshold=self.loss_threshold,
                              command_policy=self.command_policy)
        if self.sim_first:
            self.sim.start()
        params = {"robot_address": address, "robot_port": port,
                  "local_address": "127.0.0.1", "local_port": port,
                  "robot_model": self.model, "recording.enabled": self.recording is not None,
                  **({"recording.folder": str(self.recording)} if self.recording else {}),
                  **self.params}
        env = ros_env(domain=self.domain)
        paths = [str(REPO)]
        if self.plugins:
            self._tmp = tempfile.TemporaryDirectory(prefix="rci_plugins_")
            paths += plugin_path(Path(self._tmp.name))
        env["PYTHONPATH"] = os.pathsep.join(paths + ([env["PYTHONPATH"]] if env.get("PYTHONPATH")
                                                     else []))
        self.env = env
        args = [sys.executable, "-m", "rci_driver.node", "--ros-args"]
        if self.ns:
            args += ["-r", f"__ns:={self.ns}"]
        for k, v in params.items():
            args += ["-p", f"{k}:={format_param(v)}"]
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(args, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     cwd=str(REPO))
        os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
        if not rclpy.ok():
            rclpy.init()
        self.client = rclpy.create_node(f"rci_test_client_{os.getpid()}_{id(self) % 100000}")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.client)
        self._spinning = threading.Event()
        self._spinning.set()
        self._spin = threading.Thread(target=self._spin_until_stopped, daemon=True)
        self._spin.start()
        self.wait_ready(timeout)
        return self

    def start_sim(self) -> SimProcess:
        """The controller appears (for a node started with sim_first=False)."""
        return self.sim.start()

    def wait_ready(self, timeout: float) -> None:
        from rci_msgs.srv import ListControllers

        cli = self.service_client(ListControllers, "list_controllers")
        deadline = time.monotonic() + timeout
        while not cli.wait_for_service(0.2):
            if self.proc.poll() is not None:
                raise RuntimeError(f"the node exited with {self.proc.returncode}:\n{self.output()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the node did not come up in {timeout} s:\n{self.output()}")
        # Discovered is not ready: the services exist before the node has finished starting
        # (its first status poll, the at_connect settings). A call is answered only once it
        # spins, so after one the node sends the controller nothing a test did not ask for.
        # rclpy's own get_parameters: ours would be recorded among the session's service calls.
        from rcl_interfaces.srv import GetParameters

        params = self.service_client(GetParameters, "get_parameters")
        left = max(1.0, deadline - time.monotonic())
        if not params.wait_for_service(left):
            raise RuntimeError(f"the node's get_parameters did not come up:\n{self.output()}")
        # Asked again every ASK_AGAIN s: a service can match the request before the client's
        # response reader, and rmw_fastrtps then drops the response (ros2/rmw_fastrtps#390), so
        # a first call can go unanswered for good on a loaded host. get_parameters is harmless
        # to repeat.
        request = GetParameters.Request(names=["robot_model"])
        while True:
            fut = params.call_async(request)
            try:
                wait_future(fut, min(ASK_AGAIN, max(0.1, deadline - time.monotonic())),
                            "the node's first answer")
                return
            except TimeoutError:
                params.remove_pending_request(fut)
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise TimeoutError(f"the node's first answer: none in {timeout} s:\n"
                                       f"{self.output()}") from None

    def output(self) -> str:
        if self._log is None:
            return ""
        self._log.flush()
        pos = self._log.tell()
        self._log.seek(0)
        text = self._log.read().decode(errors="replace")
        self._log.seek(pos)
        return text

    def stop(self, sig: int = signal.SIGINT) -> int | None:
        """End the node with `sig` (as Ctrl-C does by default), then the client: its executor
        is shut down and its thread joined before the node and its entities are destroyed
        (destroying an entity while another thread spins the executor invalidates its wait
        set)."""
        rc = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.send_signal(sig)
                try:
                    self.proc.wait(15)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(5)
            rc = self.proc.returncode
        if getattr(self, "executor", None) is not None:
            self._spinning.clear()  # the spin thread ends after its current spin_once; only
            self._spin.join(30.0)  # then the executor is shut down (shutdown() from here
            if not self._spin.is_alive():  # while it spins destroys what it is waiting on)
                self.executor.shutdown(5.0)
                self.client.destroy_node()
            self.executor = None
        if self.sim is not None:
            self.sim.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
        return rc

    def _spin_until_stopped(self) -> None:
        while self._spinning.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    # -- ROS helpers --------------------------------------------------------------------------
    def service_client(self, srv_type, name: str):
        """One client per service for the rig's life: created while the executor spins (that
        is safe), destroyed only with the client node in stop()."""
        key = (srv_type, name)
        if key not in self._clients:
            full = name if name.startswith("/") else f"{self.node_name}/{name}"
            self._clients[key] = self.client.create_client(srv_type, full)
        return self._clients[key]

    def action_client(self, action_type, name: str):
        """One action client per action for the rig's life (see service_client)."""
        key = (action_type, name)
        if key not in self._clients:
            full = name if name.startswith("/") else f"{self.node_name}/{name}"
            self._clients[key] = action_client(self.client, action_type, full)
        return self._clients[key]

    def call(self, srv_type, name: str, /, request=None, timeout: float = 15.0, **fields):
        cli = self.service_client(srv_type, name)
        if not cli.wait_for_service(timeout):
            raise TimeoutError(f"service {name} not available")
        req = request if request is not None else srv_type.Request(**fields)
        return wait_future(cli.call_async(req), timeout, f"service {name}")

    def topic(self, name: str) -> str:
        """A topic of the node: "joint_states" -> /<ns>/joint_states, "~/x" -> node's private."""
        if name.startswith("~/"):
            return f"{self.node_name}/{name[2:]}"
        return name if name.startswith("/") else f"{self.ns}/{name}"

    def record(self, msg_type, topic: str, qos=10) -> Recorder:
        return Recorder(self.client, msg_type, self.topic(topic), qos)

    def publisher(self, msg_type, topic: str):
        return self.client.create_publisher(msg_type, self.topic(topic), 10)

    def set_params(self, **values):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        return self.call(SetParameters, "set_parameters", req).results


def format_param(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v if v else "''"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(format_param(x) for x in v) + "]"
    return repr(v)


_ACTION_CLIENT = None


def action_client(node, action_type, name: str):
    """An rclpy ActionClient whose requests may be sent from a thread other than the one that
    spins it (as every test and bench here does). rclpy 7.1.6's own registers a request's
    sequence number only after sending it, so a response taken by the executor in between is
    dropped ("Ignoring unexpected goal response") and the future never completes
    (ros2/rclpy#1123, fixed upstream by #1308 after this version). Here a lock spans the send
    and the registration, and the executor's take of responses."""
    global _ACTION_CLIENT
    if _ACTION_CLIENT is None:
        from rclpy.action import ActionClient

        class RaceFreeActionClient(ActionClient):
            def __init__(self, *args, **kwargs) -> None:
                self._requests = threading.RLock()
                super().__init__(*args, **kwargs)

            def take_data(self):
                with self._requests:
                    return super().take_data()

            def send_goal_async(self, *args, **kwargs):
                with self._requests:
                    return super().send_goal_async(*args, **kwargs)

            def _cancel_goal_async(self, goal_handle):
                with self._requests:
                    return super()._cancel_goal_async(goal_handle)

            def _get_result_async(self, goal_handle):
                with self._requests:
                    return super()._get_result_async(goal_handle)

        _ACTION_CLIENT = RaceFreeActionClient
    return _ACTION_CLIENT(node, action_type, name)


def wait_future(fut, timeout: float, what: str = "future"):
    """The result of an rclpy future completed by the executor thread; TimeoutError naming
    `what` after `timeout` s."""
    done = threading.Event()
    fut.add_done_callback(lambda _f: done.set())
    if not done.wait(timeout):
        raise TimeoutError(f"{what}: no response in {timeout} s")
    return fut.result()


def start_rig(model: str = "xMatePro7", record: dict[str, tuple[Any, str]] | None = None,
              **options) -> NodeUnderTest:
    """A started NodeUnderTest(model, **options) with a Recorder attribute per `record` entry
    (`{"link": (LinkStatistics, "link_statistics")}` -> rig.link); stopped again if it does not
    come up, so no simulator or node outlives a failed start."""
    rig = NodeUnderTest(model, **options)
    try:
        rig.start()
        for name, (msg_type, topic) in (record or {}).items():
            setattr(rig, name, rig.record(msg_type, topic))
    except BaseException:
        rig.stop()
        raise
    return rig


def stop_rig(rig: NodeUnderTest) -> None:
    """Stop the rig as Ctrl-C does; the node must exit with 0 (its output is the message)."""
    rc = rig.stop()
    assert rc == 0, f"the node exited with {rc}:\n{rig.output()}"


def rig_fixture(model: str = "xMatePro7", *, scope: str = "module",
                vary: tuple[str, Sequence] | None = None,
                record: dict[str, tuple[Any, str]] | None = None, **options):
    """A pytest fixture yielding a started rig (start_rig(model, record, **options)), stopped
    after its scope with the node's exit code checked: `rig = rig_fixture(params=PARAMS)`.

    `vary=("command_policy", ["arrival", "first-per-id"])` runs every test using it once per
    value, the value given as that NodeUnderTest argument; ids are the values."""
    import pytest

    values = None if vary is None else list(vary[1])

    @pytest.fixture(scope=scope, params=values, ids=None if values is None else
                    [str(v) for v in values])
    def rig(request):
        kw: dict[str, Any] = {"model": model, "record": record, **options}
        if vary is not None:
            kw[vary[0]] = request.param
        started = start_rig(**kw)
        yield started
        stop_rig(started)

    return rig

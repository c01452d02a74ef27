"""The driver: parameters -> real-time process + TCP Robot -> topics, services, actions.

Process layout: this (node) process owns the TCP connection (a Robot with no UDP socket of its
own: its states come from the real-time process's snapshot) and ROS; the RealtimeProcess child
owns UDP and runs the 1 kHz loop and the controllers. Threads here: the executor (services,
actions, command topics), the publisher (state topics, diagnostics), the IO poller (digital
inputs, motor power, safety stop over TCP at io_rate), the controller event thread.
"""

from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from rci_driver import protocol as wire
from rci_driver.client.robot import Robot
from rci_driver.errors import RciError
from rci_driver.node import diagnostics
from rci_driver.node.actions import Actions
from rci_driver.node.commands import CommandRouter
from rci_driver.node.description import DescriptionPublisher
from rci_driver.node.manager import ControllerManager
from rci_driver.node.params import RATES, ConfigError
from rci_driver.node.publishers import StatePublisher
from rci_driver.node.recording_bridge import SessionBag, SessionLog
from rci_driver.node.services import Services
from rci_driver.node.status import StatusReader
from rci_driver.node.tf_publisher import TfPublisher
from rci_driver.node.trajectory import TrajectoryServer
from rci_driver.realtime.loop import LoopConfig, LoopPolicy
from rci_driver.realtime.rtprocess import RealtimeProcess
from rci_driver.scheduling import RealtimeStatus
from rci_driver.shaping import ShapingConfig
from rci_driver.spec import load_spec
from rci_msgs.msg import ControllerState, IOState, LinkStatistics

LOG_CAPACITY = 16384  # cycles of the loop's log ring (16 s at 1 kHz)
RECONNECT_FIRST, RECONNECT_MAX = 0.25, 4.0  # s between TCP connection attempts, doubling


def latched_qos() -> QoSProfile:
    return QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      reliability=ReliabilityPolicy.RELIABLE)


class Driver:
    def __init__(self, node, cfg: dict, plugins: dict, plugin_params: dict, executor,
                 controller_values) -> None:
        self.node = node
        self.cfg = cfg
        self.log = SessionLog.install(node)  # its lines go into the bag too
        self.plugins = plugins
        self.plugin_params = plugin_params
        self.controller_values = controller_values  # name -> current ROS parameter values
        self.spec = load_spec(cfg["robot_model"])
        self.joint_names = [f"{cfg['joint_prefix']}joint{i + 1}" for i in range(self.spec.n)]
        self.rates = {k: float(cfg[k]) for k in RATES}
        self.motor_power: bool | None = None
        self.safety_stop: int | None = None
        self.di = [False] * len(wire.DigitalInput)
        self.do = [False] * len(wire.DigitalOutput)
        self.dropped = 0
        self._dropped_reported = 0
        self.last_drop = ""
        self._closed = threading.Event()
        self._io_lock = threading.Lock()
        self.rtp = None
        self.robot = None
        try:
            self.bag = self._start_recorder()  # first: the bag gets the start-up too
            self._connect()
            self._build(executor)
        except BaseException:
            self.close()
            raise

    # -- start-up -------------------------------------------------------------------------------
    def _connect(self) -> None:
        c = self.cfg
        loop = LoopConfig(shaping=ShapingConfig(cutoff_hz=c["realtime.cutoff_hz"]),
                          on_controller_error=LoopPolicy(c["realtime.on_controller_error"]),
                          spin=c["realtime.spin_us"] * 1e-6)
        cpu = c["realtime.cpu"]
        self.rtp = RealtimeProcess(c["robot_model"], c["robot_address"], c["robot_port"],
                                   c["local_address"], c["local_port"], c["realtime.priority"],
                                   None if cpu < 0 else cpu, LOG_CAPACITY, loop,
                                   preload=tuple(p.factory for p in self.plugins.values()),
                                   source_port=None if c["state_source_port"] < 0
                                   else c["state_source_port"],
                                   idle_poll=c["realtime.idle_poll"])
        self.realtime = self.rtp.start()
        rt = RealtimeStatus.from_dict(self.realtime)
        text = f"real-time loop: {rt.granted()}"
        if self.rtp.idle_poll is not None:
            text += f"; idle time polled on CPUs {self.rtp.idle_poll.cpus} (realtime.idle_poll)"
        if rt.problem:
            self.log.warn(f"{text}; {rt.problem} (commands may be late: see diagnostics)")
        else:
            self.log.info(text)
        self.reader = StatusReader(self.rtp)
        # The node comes up whether or not the controller is there; the IO thread connects
        # (and reconnects) with backoff, and configures the controller once it answers.
        self.robot = Robot(c["robot_address"], c["robot_port"], model=c["robot_model"],
                           tcp_timeout=c["tcp_timeout"], state_timeout=c["state_timeout"],
                           state_source=self.reader.state, wait_for_controller=False)
        self._backoff = RECONNECT_FIRST
        self._configured = False  # at_connect, motor power and the initial controller done

    def _on_connected(self) -> bool:
        """TCP is (again) up: send the at_connect settings (a reboot reset them); the first
        time also the motor power and the initial controller. False: try again later."""
        c = self.cfg
        self.log.info(f"connected to the {c['robot_model']} at {c['robot_address']}:"
                      f"{c['robot_port']} (state on {c['local_address']}:{c['local_port']})")
        first = not self._configured
        try:
            if self.state() is None:
                self.robot.read_state()  # waits state_timeout; raises with what to check
            if not self.manager.running:
                self._apply_at_connect()
            if first and c["motor_power_at_start"]:
                self.robot.set_motor_power(True)
            self._configured = True
        except RciError as e:
            self.log.error(f"configuring the controller after connecting: {e}",
                           throttle_duration_sec=10.0)
            return False
        name = c["controller"]
        if first and name:
            try:
                _, what = self.manager.switch(name, self.controller_values(name))
                self.log.info(what)
            except (RciError, ValueError) as e:
                self.log.error(f"initial controller {name!r} not started: {e}")
        return True

    def _apply_at_connect(self) -> None:
        c, r = self.cfg, self.robot
        a = "at_connect."
        if c[a + "collision.apply"]:
            r.set_collision_behavior(c[a + "collision.thresholds"])
        if c[a + "joint_impedance.apply"]:
            r.set_joint_impedance(c[a + "joint_impedance.stiffness"])
        if c[a + "cartesian_impedance.apply"]:
            r.set_cartesian_impedance(c[a + "cartesian_impedance.stiffness"])
        if c[a + "tcp.apply"]:
            from rci_driver.geometry import xyz_quat_to_pose

            T = xyz_quat_to_pose(c[a + "tcp.position"], c[a + "tcp.orientation"])
            r.set_coor(T)
        if c[a + "load.apply"]:
            r.set_load(c[a + "load.mass"], c[a + "load.center"], c[a + "load.inertia"])
        if c[a + "filters.apply"]:
            f = a + "filters."
            r.set_filters(c[f + "joint_position_hz"], c[f + "cartesian_position_hz"],
                          c[f + "torque_hz"])
            r.set_torque_filter_cut_off_frequency(c[a + "filters.torque_sensor_hz"])

    def _publisher_priority(self) -> int:
        """realtime.publisher_priority, or 0 when the loop itself runs at normal priority (a
        publisher above the loop would delay it; params checks it is below otherwise)."""
        loop, pub = self.cfg["realtime.priority"], self.cfg["realtime.publisher_priority"]
        if pub and not loop:
            self.log.info("realtime.priority is 0: the state publisher runs at normal priority "
                          "too")
            return 0
        return pub

    def _build(self, executor) -> None:
        node = self.node
        publisher = self.bag.publisher  # node.create_publisher, recorded when recording is on
        self.pub_controller = publisher(ControllerState, "controller_state", 10)
        self.pub_io = publisher(IOState, "io", 10)
        self.pub_safety = publisher(String, "safety_stop", latched_qos())
        self.pub_diag = publisher(DiagnosticArray, "diagnostics", 10)
        self.manager = ControllerManager(self.robot, self.rtp, self.plugins, self.state,
                                         self.publish_controller_state,
                                         lambda t: self.log.error(t))
        frames = {"base": self.cfg["base_frame"], "tcp": self.cfg["tcp_frame"],
                  "fc": self.cfg["fc_frame"]}
        self.publisher = StatePublisher(node, self.rtp, self.spec.model, self.joint_names,
                                        frames, self.rates, latched_qos(), self.publish_periodic,
                                        lambda: (self.motor_power, self.safety_stop,
                                                 self.robot.tcp.connected),
                                        self._error_onset, create_publisher=publisher,
                                        priority=self._publisher_priority())
        prefix = self.cfg["joint_prefix"]  # also the prefix of every link / TF frame
        self.description = DescriptionPublisher(node, self.spec, prefix, self.robot.model,
                                                latched_qos(), publisher)
        self.publisher.on_joint_states = TfPublisher(node, self.spec, prefix, self.robot.model,
                                                     publisher).publish
        self.commands = CommandRouter(self)
        self.services = Services(self, executor)
        self.actions = Actions(self, executor)
        self.trajectory = TrajectoryServer(self, executor)  # FollowJointTrajectory
        self._io_thread = threading.Thread(target=self._io_loop, name="rci-io", daemon=True)
        if self.robot.tcp.connected:
            self._poll_status()
        self.publish_controller_state()
        self.publisher.recorder = self.bag.recorder
        self.publisher.start()
        if self.robot.tcp.connected:  # configure before serving, as long as it answers
            deadline = time.monotonic() + 5.0
            while not self._on_connected() and self.robot.tcp.connected and \
                    time.monotonic() < deadline:
                time.sleep(0.2)  # e.g. its first state not there yet; then the IO thread retries
        else:
            self.log.warn(f"the controller at {self.cfg['robot_address']}:"
                          f"{self.cfg['robot_port']} does not answer yet; retrying with backoff")
        self._io_thread.start()

    # -- shared helpers -------------------------------------------------------------------------
    def state(self) -> wire.RobotState | None:
        return self.reader.state()

    def drop(self, why: str) -> None:
        self.dropped += 1
        self.last_drop = why
        self.log.warn(f"command dropped: {why}", throttle_duration_sec=2.0)

    def _error_onset(self) -> None:
        self.manager.note_error(bool(self.motor_power))

    # -- IO and TCP status polling --------------------------------------------------------------
    def _poll_status(self) -> None:
        r = self.robot
        di = [r.get_di(s) for s in wire.DigitalInput]
        power = r.get_motor_state()
        stop = int(r.get_safety_stop_state())
        changed = stop != self.safety_stop
        self.motor_power = power
        self.safety_stop = stop
        with self._io_lock:
            io_changed = di != self.di
            self.di = di
        if changed:
            self._publish(self.pub_safety, String(data=wire.SafetyStopState(stop).name))
        return io_changed

    def _io_loop(self) -> None:
        while not self._closed.is_set():
            if not (self.robot.tcp.connected and self._configured):
                self._reconnect()
                continue
            rate = self.rates.get("io_rate", 0.0)
            if rate <= 0:
                self._closed.wait(0.1)
                continue
            t0 = time.monotonic()
            try:
                self._poll_status()
                self.publish_io()
            except RciError as e:
                self.log.error(f"polling the controller over TCP: {e}", throttle_duration_sec=5.0)
            except Exception as e:  # noqa: BLE001 - keep polling; stop quietly at shutdown
                if not self.node.context.ok():
                    return
                self.log.error(f"IO polling: {type(e).__name__}: {e}", throttle_duration_sec=5.0)
            self._closed.wait(max(0.0, t0 + 1.0 / rate - time.monotonic()))

    def _reconnect(self) -> None:
        """No TCP connection (not there at start, a reboot, a cable): try again, waiting
        RECONNECT_FIRST s after the first failure, doubling up to RECONNECT_MAX."""
        try:
            if not self.robot.tcp.connected:
                self.robot.reconnect()
            ok = self._on_connected()
        except RciError as e:
            self.log.warn(f"not connected to the controller; retrying every <= "
                          f"{RECONNECT_MAX:g} s: {e}", throttle_duration_sec=10.0)
            ok = False
        if ok:
            self._backoff = RECONNECT_FIRST
            return
        self._closed.wait(self._backoff)
        self._backoff = min(2.0 * self._backoff, RECONNECT_MAX)

    def io_output(self, index: int, state: bool) -> None:
        with self._io_lock:
            self.do[index] = state
        self.publish_io()

    def publish_io(self) -> None:
        msg = IOState()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        with self._io_lock:
            msg.digital_inputs = list(self.di)
            msg.digital_outputs = list(self.do)
        msg.input_names = [m.name for m in wire.DigitalInput]
        msg.output_names = [m.name for m in wire.DigitalOutput]
        self._publish(self.pub_io, msg)

    def _publish(self, pub, msg) -> None:
        """Publish unless the ROS context is already shut down (the driver closes after it)."""
        if self.node.context.ok():
            try:
                pub.publish(msg)
            except Exception as e:  # noqa: BLE001 - a race with shutdown
                if self.node.context.ok():
                    self.log.error(f"publishing on {pub.topic_name}: {e}")

    # -- periodic reports -----------------------------------------------------------------------
    def publish_controller_state(self) -> None:
        m = getattr(self, "manager", None)
        if m is None:
            return
        msg = ControllerState()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.name = m.current or ""
        msg.status = m.status
        msg.message = m.message
        self._publish(self.pub_controller, msg)

    def publish_periodic(self) -> None:
        m, p = self.manager, self.publisher
        try:
            st = p.reader.read()
        except TimeoutError:
            st = None
        since = self.dropped - self._dropped_reported
        self._dropped_reported = self.dropped
        inp = diagnostics.Inputs(
            status=st, monitor=p.monitor, realtime=self.realtime, motor_power=self.motor_power,
            safety_stop=self.safety_stop, controller=m.current or "", controller_status=m.status,
            controller_message=m.message, dropped_commands=self.dropped, dropped_since_last=since,
            last_drop=self.last_drop, tcp_connected=self.robot.tcp.connected,
            tcp_requests=self.robot.tcp.last_command_id,
            hardware_id=f"{self.spec.model}@{self.cfg['robot_address']}",
            published=dict(p.published), skipped=dict(p.skipped), drained=p.drained,
            publisher_scheduling=p.scheduling,
            recording=self.bag.status())
        now = self.node.get_clock().now().to_msg()
        self.pub_diag.publish(diagnostics.array(now, inp))
        ls = LinkStatistics()
        ls.header.stamp = now
        p.pub["link_statistics"].publish(diagnostics.link_statistics(ls, inp))
        self.publish_controller_state()

    def _start_recorder(self) -> SessionBag:
        """One bag per session (recording.folder/<timestamp>_rci_driver/): the loop's every
        cycle (state, command, response time), the parameters, the robot model, and through
        the SessionBag every published message, service call, action goal and log line."""
        if not self.cfg["recording.enabled"]:
            return SessionBag(self.node, None)
        from rci_driver.recording import Recorder

        folder = self.cfg["recording.folder"]
        try:
            rec = Recorder(folder, session_name="rci_driver", model=self.spec.model,
                           frame_id=self.cfg["base_frame"],
                           compression=self.cfg["recording.compression"])
        except OSError as e:  # a bad parameter like any other: exit status 2, naming it
            raise ConfigError(f"parameter recording.folder = {folder!r} cannot be written: "
                              f"{e.strerror or e}; allowed: a folder this user can create and "
                              "write (or recording.enabled: false)") from None
        rec.write_parameters({k: v for k, v in self.cfg.items()})
        rec.write_robot_model(self.spec)
        bag = SessionBag(self.node, rec)
        self.log.info(f"recording to {rec.path}")
        return bag

    # -- shutdown -------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the controller, then the real-time child, then read its last cycles out of the
        ring into the bag, and close the bag: every cycle the child received is recorded."""
        self._closed.set()
        manager = getattr(self, "manager", None)
        if manager is not None:
            try:
                manager.close()
            except Exception as e:  # noqa: BLE001 - close the rest anyway
                self.log.error(f"closing manager: {e}")
        if self.rtp is not None:
            self.rtp.stop()
        for part in ("publisher", "commands"):
            obj = getattr(self, part, None)
            if obj is not None:
                try:
                    obj.close()
                except Exception as e:  # noqa: BLE001 - close the rest anyway
                    self.log.error(f"closing {part}: {e}")
        bag = getattr(self, "bag", None)
        if bag is not None and bag.recorder is not None:
            try:
                self.log.info(f"recording closed: {bag.close()}")
            except Exception as e:  # noqa: BLE001 - the bag keeps what was written
                self.log.error(f"closing the recording: {e}")
        if self.rtp is not None:
            self.rtp.close()
        if self.robot is not None:
            self.robot.close()




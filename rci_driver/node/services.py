"""The node's services: one per RCI command that takes or returns data, plus Trigger services.

Every response carries success + message. Arguments are checked by the Robot's validate.py
before anything is sent (the ArgumentError text names the field, the value and the limit), and a
few states are refused by the node itself (a motion running, motors off, a safety stop held).
Transitions that wait for the arm to come to rest (switch_controller, stop_move, error_recovery,
start/stop_drag) run in a worker thread so the executor stays free for actions and cancels.
"""

from __future__ import annotations

import numpy as np
from std_srvs.srv import Trigger

from rci_driver import protocol as wire
from rci_driver.client import validate
from rci_driver.controllers.base import pose_matrix
from rci_driver.errors import RciError
from rci_driver.node.manager import Refused
from rci_driver.node.threads import offload
from rci_msgs.msg import ControllerInfo
from rci_msgs.srv import (
    EnableVirtualGuide,
    GetDigitalInput,
    GetMotorState,
    GetSafetyStopState,
    ListControllers,
    LoadRobotModel,
    SetCartesianImpedance,
    SetCartesianLimit,
    SetCollisionBehavior,
    SetDesiredWrench,
    SetDigitalOutput,
    SetFilters,
    SetForceControlFrame,
    SetJointImpedance,
    SetJointLimit,
    SetLoad,
    SetMotorPower,
    SetTcp,
    SetTorqueFilterCutoff,
    StartDrag,
    SwitchController,
)


def respond(resp, fn):
    """Run fn(); success + its message, or success false + the error's text."""
    try:
        text = fn()
        resp.success = True
        resp.message = text or ""
    except (RciError, ValueError) as e:
        resp.success = False
        resp.message = str(e)
    return resp


class Services:
    def __init__(self, driver, executor) -> None:
        self.d = driver
        self.executor = executor
        self.robot = driver.robot
        self.spec = driver.spec
        node = driver.node
        quick = {
            "get_motor_state": (GetMotorState, self.get_motor_state),
            "set_collision_behavior": (SetCollisionBehavior, self.set_collision_behavior),
            "set_cartesian_limit": (SetCartesianLimit, self.set_cartesian_limit),
            "set_joint_limit": (SetJointLimit, self.set_joint_limit),
            "set_joint_impedance": (SetJointImpedance, self.set_joint_impedance),
            "set_cartesian_impedance": (SetCartesianImpedance, self.set_cartesian_impedance),
            "set_tcp": (SetTcp, self.set_tcp),
            "set_load": (SetLoad, self.set_load),
            "set_filters": (SetFilters, self.set_filters),
            "set_torque_filter_cutoff": (SetTorqueFilterCutoff, self.set_torque_filter_cutoff),
            "set_desired_wrench": (SetDesiredWrench, self.set_desired_wrench),
            "set_force_control_frame": (SetForceControlFrame, self.set_force_control_frame),
            "set_digital_output": (SetDigitalOutput, self.set_digital_output),
            "get_digital_input": (GetDigitalInput, self.get_digital_input),
            "get_safety_stop_state": (GetSafetyStopState, self.get_safety_stop_state),
            "enable_virtual_guide": (EnableVirtualGuide, self.enable_virtual_guide),
            "load_robot_model": (LoadRobotModel, self.load_robot_model),
            "list_controllers": (ListControllers, self.list_controllers),
            "reboot_robot": (Trigger, self.reboot_robot),
        }
        slow = {
            "set_motor_power": (SetMotorPower, self.set_motor_power),
            "switch_controller": (SwitchController, self.switch_controller),
            "start_drag": (StartDrag, self.start_drag),
            "stop_drag": (Trigger, self.stop_drag),
            "stop_move": (Trigger, self.stop_move),
            "error_recovery": (Trigger, self.error_recovery),
        }
        record = driver.bag.service  # the callback unchanged, or recording each call
        self.services = [node.create_service(t, f"~/{n}", record(f"~/{n}", fn))
                         for n, (t, fn) in quick.items()]
        for n, (t, fn) in slow.items():
            self.services.append(node.create_service(t, f"~/{n}",
                                                     record(f"~/{n}", self._offloaded(fn))))

    def _offloaded(self, fn):
        async def callback(req, resp):
            return await offload(self.executor, fn, req, resp)
        return callback

    # -- guards ---------------------------------------------------------------------------------
    def idle(self, what: str) -> None:
        """Refuse while a motion (a real-time controller or hand guiding) runs."""
        m = self.d.manager
        if m.running or m.move_active:
            raise Refused(f"{what}: not while {m.current} runs; call stop_move (or "
                          "switch_controller with name '') first")

    def powered(self, what: str) -> None:
        if not self.robot.get_motor_state():
            raise Refused(f"{what}: the motors are off; call set_motor_power with on: true first")

    # -- power, state ---------------------------------------------------------------------------
    def set_motor_power(self, req, resp):
        def run():
            m = self.d.manager
            steps = []
            if req.on:
                self.idle("set_motor_power")
            elif m.running:  # the controller refuses power changes during a motion
                steps.append(m.stop())
            self.robot.set_motor_power(bool(req.on))
            self.d.motor_power = bool(req.on)
            return "; ".join(steps + [f"motors {'on' if req.on else 'off'}"])
        return respond(resp, run)

    def get_motor_state(self, req, resp):
        def run():
            resp.on = self.robot.get_motor_state()
            self.d.motor_power = resp.on
        return respond(resp, run)

    def get_safety_stop_state(self, req, resp):
        def run():
            s = self.robot.get_safety_stop_state()
            resp.state, resp.name = int(s), s.name
        return respond(resp, run)

    # -- setters (validate.py names the field; the idle guard mirrors the controller's rules) ---
    def set_collision_behavior(self, req, resp):
        return respond(resp, lambda: self.robot.set_collision_behavior(list(req.thresholds)))

    def set_cartesian_limit(self, req, resp):
        def run():
            size = validate.box_size(list(req.size))
            frame = pose_matrix("center", req.center.position, req.center.orientation)
            self.idle("set_cartesian_limit")
            self.robot.set_cartesian_limit(size, frame, bool(req.active))
        return respond(resp, run)

    def set_joint_limit(self, req, resp):
        def run():
            validate.joint_limits(self.spec, list(req.upper), list(req.lower))
            self.idle("set_joint_limit")
            self.robot.set_joint_limit(list(req.upper), list(req.lower), bool(req.auto_limit))
            # auto_limit: our shaper clamps every command into them (from the next motion)
            if req.auto_limit:
                self.d.rtp.set_soft_limits(list(req.lower), list(req.upper))
            else:
                self.d.rtp.set_soft_limits(None, None)
        return respond(resp, run)

    def set_joint_impedance(self, req, resp):
        return respond(resp, lambda: self.robot.set_joint_impedance(list(req.stiffness)))

    def set_cartesian_impedance(self, req, resp):
        return respond(resp, lambda: self.robot.set_cartesian_impedance(req.stiffness))

    def set_tcp(self, req, resp):
        def run():
            p = req.flange_to_tcp
            T = pose_matrix("flange_to_tcp", p.position, p.orientation)
            self.idle("set_tcp")
            self.robot.set_coor(T)  # robot.model follows (the actions' IK and speed checks)
        return respond(resp, run)

    def set_load(self, req, resp):
        def run():
            validate.load(self.spec, req.mass, list(req.center), list(req.inertia))
            self.idle("set_load")
            self.robot.set_load(req.mass, list(req.center), list(req.inertia))
        return respond(resp, run)

    def set_filters(self, req, resp):
        return respond(resp, lambda: self.robot.set_filters(
            req.joint_position_hz, req.cartesian_position_hz, req.torque_hz))

    def set_torque_filter_cutoff(self, req, resp):
        def run():
            hz = validate.frequency(self.spec, "frequency", req.frequency)
            self.robot.set_torque_filter_cut_off_frequency(hz)
        return respond(resp, run)

    def set_desired_wrench(self, req, resp):
        return respond(resp, lambda: self.robot.set_cart_imp_desired_tau(req.wrench))

    def set_force_control_frame(self, req, resp):
        def run():
            T = pose_matrix("frame", req.frame.position, req.frame.orientation)
            kind = validate.enum("type", wire.FcFrameType, int(req.type))
            self.idle("set_force_control_frame")
            self.robot.set_fc_coor(T, kind)
        return respond(resp, run)

    def enable_virtual_guide(self, req, resp):
        def run():
            k = validate.cartesian_impedance(self.spec, req.stiffness)
            self.robot.enable_virtual_guide(bool(req.enable), k if np.any(k) else None)
        return respond(resp, run)

    # -- IO -------------------------------------------------------------------------------------
    def set_digital_output(self, req, resp):
        def run():
            signal = validate.enum("signal", wire.DigitalOutput, int(req.signal))
            self.robot.set_do(signal, bool(req.state))
            self.d.io_output(int(signal), bool(req.state))
            return f"{signal.name} {'high' if req.state else 'low'}"
        return respond(resp, run)

    def get_digital_input(self, req, resp):
        def run():
            signal = validate.enum("signal", wire.DigitalInput, int(req.signal))
            resp.level = self.robot.get_di(signal)
        return respond(resp, run)

    # -- model, reboot --------------------------------------------------------------------------
    def load_robot_model(self, req, resp):
        def run():
            m = self.robot.load_robot_model()
            resp.dh_param = m["dh_param"].tolist()
            resp.rob_dim = m["rob_dim"].tolist()
            resp.dynamic_params_with_friction = m["dynamic_with_friction"].tolist()
            resp.dynamic_params_without_friction = m["dynamic_without_friction"].tolist()
        return respond(resp, run)

    def reboot_robot(self, req, resp):
        def run():
            self.idle("reboot_robot")
            self.robot.reboot_robot()
            return "reboot requested; the state stream pauses while the controller restarts"
        return respond(resp, run)

    # -- controllers (offloaded) ----------------------------------------------------------------
    def list_controllers(self, req, resp):
        def run():
            m = self.d.manager
            active = m.current if m.running else ""
            resp.active = active
            resp.controllers = [
                ControllerInfo(name=n, description=p.cls.description, active=(n == active),
                               parameter_names=[f"controllers.{n}.{k}" for k in p.cls.parameters])
                for n, p in sorted(self.d.plugins.items())]
            return f"{len(resp.controllers)} controllers"
        return respond(resp, run)

    def switch_controller(self, req, resp):
        def run():
            name = req.name.strip()
            values = self.d.controller_values(name) if name in self.d.plugins else {}
            previous, what = self.d.manager.switch(name, values)
            resp.previous = previous
            return what
        return respond(resp, run)

    def start_drag(self, req, resp):
        def run():
            space = validate.enum("space", wire.DragSpace, int(req.space))
            kind = validate.enum("type", wire.DragType, int(req.type))
            self.idle("start_drag")
            self.powered("start_drag")
            m = self.d.manager
            with m.lock:
                self.robot.start_drag(space, kind)
                m.set_running("hand_guiding", {"space": space.name.lower(),
                                                "type": kind.name.lower()})
            return f"hand guiding ({space.name}, {kind.name}); stop_drag ends it"
        return respond(resp, run)

    def stop_drag(self, req, resp):
        def run():
            m = self.d.manager
            with m.lock:
                if m.running and m.current == "hand_guiding":
                    return m.stop()
                self.robot.stop_drag()
                return "StopDrag sent"
        return respond(resp, run)

    def stop_move(self, req, resp):
        def run():
            m = self.d.manager
            if m.running:
                return m.stop()
            self.robot.stop_move()
            return "no controller was running; StopMove sent"
        return respond(resp, run)

    def error_recovery(self, req, resp):
        return respond(resp, self.d.manager.recover)

"""move_joints / move_cartesian: one rest-to-rest move, run by the MoveJoints / MoveCartesian
actions (not selectable with switch_controller).

params (built from a motion.MovePlan by params_of): `goal` (n joint positions, or 16 row-major
pose values), `speed_factor` (0.001..1, motion.SpeedFactor), and for move_cartesian `elbow` (rad,
or None = free; 7-joint arms only). The move ends with MotionFinished; the loop then brings the
arm to rest and the node sends StopMove.
"""

from __future__ import annotations

import numpy as np

from rci_driver import protocol as wire
from rci_driver.controllers.base import ControllerPlugin
from rci_driver.motion import CartesianMotionGenerator, JointMotionGenerator, MovePlan, cycles_of
from rci_driver.realtime.loop import CartesianTarget, MotionFinished, OutputKind


class MoveJoints(ControllerPlugin):
    name = "move_joints"
    description = "one joint move (JointMotionGenerator); used by the move_joints action"
    controller_mode = wire.ControllerMode.JOINT_POSITION
    motion_mode = wire.StartMotionMode.JOINT_POSITION
    kind = OutputKind.JOINT
    selectable = False
    reads_state = False  # a trajectory in time: the loop runs it a cycle ahead

    def __init__(self, spec, params, setpoint) -> None:
        super().__init__(spec, params, setpoint)
        self.generator = JointMotionGenerator(spec, params["speed_factor"], params["goal"])

    @staticmethod
    def params_of(plan: MovePlan) -> dict:
        """The params that run a planned joint move (plain values: they cross processes)."""
        return {"goal": plan.goal.tolist(), "speed_factor": float(plan.speed_factor)}

    def start(self, state) -> None:
        self.generator.start(state.q.copy())

    def update(self, state, dt):
        q, done = self.generator.step(cycles_of(dt, self.spec.cycle_time))
        return MotionFinished(q) if done else q


class MoveCartesian(ControllerPlugin):
    name = "move_cartesian"
    description = "one straight-line TCP move (CartesianMotionGenerator); used by the " \
                  "move_cartesian action"
    controller_mode = wire.ControllerMode.CARTESIAN_POSITION
    motion_mode = wire.StartMotionMode.CARTESIAN_POSITION
    kind = OutputKind.CARTESIAN
    selectable = False

    def __init__(self, spec, params, setpoint) -> None:
        super().__init__(spec, params, setpoint)
        goal = np.asarray(params["goal"], dtype=float).reshape(4, 4)
        self.generator = CartesianMotionGenerator(spec, params["speed_factor"], goal)
        elbow = params.get("elbow")
        self.elbow = float(elbow) if elbow is not None and spec.has_elbow else None

    @staticmethod
    def params_of(plan: MovePlan) -> dict:
        """The params that run a planned Cartesian move (plain values: they cross processes)."""
        return {"goal": plan.goal.ravel().tolist(), "speed_factor": float(plan.speed_factor),
                "elbow": None if plan.psi is None else float(plan.psi)}

    def start(self, state) -> None:
        self.generator.start(state.toolTobase_pos_m.copy())

    def update(self, state, dt):
        pose, done = self.generator.step(cycles_of(dt, self.spec.cycle_time))
        out = pose if self.elbow is None else CartesianTarget(pose, self.elbow)
        return MotionFinished(out) if done else out

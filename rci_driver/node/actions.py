"""MoveJoints and MoveCartesian actions: one move through the real-time process.

The goal is checked first (length, NaN, joint limits, speed factor, a unit quaternion, IK
reachability) and refused with the reason as the result message. The move runs as the
move_joints / move_cartesian plugin: handed over without stopping when the running controller
has the same StartMove modes, else after bringing it to rest. Feedback (progress = elapsed share
of the planned duration, measured joints / pose) is sent at 20 Hz. Cancel brings the arm to rest
(the loop's hold). Afterwards the controller that ran before the goal is started again.
"""

from __future__ import annotations

import math
import time

import numpy as np
from rclpy.action import ActionServer, CancelResponse, GoalResponse

from rci_driver.client import validate
from rci_driver.controllers.base import pose_matrix
from rci_driver.controllers.move import MoveCartesian as CartesianMover
from rci_driver.controllers.move import MoveJoints as JointMover
from rci_driver.errors import ArgumentError, RciError
from rci_driver.motion import SpeedFactor, plan_cartesian_move, plan_joint_move
from rci_driver.node import convert
from rci_driver.node.threads import offload
from rci_driver.realtime.messages import Failed
from rci_msgs.action import MoveCartesian, MoveJoints

FEEDBACK_PERIOD = 0.05
JOINT_TOLERANCE = 2e-3  # rad: "reached"
POSITION_TOLERANCE = 2e-3  # m
ROTATION_TOLERANCE = 5e-3  # rad


def elbow_of_goal(value: float, spec) -> float | None:
    """The goal's elbow angle (rad), or None when it is free: the message spells "free" as NaN,
    which becomes None here, once, so no NaN goes on to the planning or the controller."""
    elbow = float(value)
    if math.isnan(elbow):
        return None
    if not math.isfinite(elbow):
        raise ArgumentError("elbow", elbow, "-pi..pi rad, or NaN (free)", problem="is not finite")
    if not spec.has_elbow:
        raise ArgumentError("elbow", elbow, f"NaN (the 6-joint {spec.model} has no elbow angle)")
    return validate.scalar("elbow", elbow, -math.pi, math.pi, "rad")


class Actions:
    def __init__(self, driver, executor) -> None:
        self.d = driver
        self.executor = executor
        node = driver.node
        record = driver.bag.action  # the callback unchanged, or recording goal and result
        self.servers = [
            ActionServer(node, MoveJoints, "~/move_joints",
                         record("~/move_joints", self._execute(self._move_joints)),
                         goal_callback=lambda g: GoalResponse.ACCEPT,
                         cancel_callback=lambda g: CancelResponse.ACCEPT),
            ActionServer(node, MoveCartesian, "~/move_cartesian",
                         record("~/move_cartesian", self._execute(self._move_cartesian)),
                         goal_callback=lambda g: GoalResponse.ACCEPT,
                         cancel_callback=lambda g: CancelResponse.ACCEPT),
        ]

    def _execute(self, work):
        def guarded(goal_handle):
            try:
                return work(goal_handle)
            except Exception as e:  # noqa: BLE001 - a bug must still end the goal with a reason
                self.d.log.error(f"action: {type(e).__name__}: {e}")
                res = (MoveJoints if isinstance(goal_handle.request, MoveJoints.Goal)
                       else MoveCartesian).Result()
                res.message = f"internal error: {type(e).__name__}: {e}"
                return "aborted", res

        async def execute(goal_handle):
            outcome, result = await offload(self.executor, guarded, goal_handle)
            if outcome == "succeeded":
                goal_handle.succeed()
            elif outcome == "canceled" and goal_handle.is_cancel_requested:
                goal_handle.canceled()
            else:
                goal_handle.abort()
            return result
        return execute

    # -- goals --------------------------------------------------------------------------------
    def _move_joints(self, gh):
        d, spec = self.d, self.d.spec
        result = MoveJoints.Result()
        try:
            goal = validate.joints("positions", list(gh.request.positions), spec, spec.q_min,
                                   spec.q_max, "rad")
            sf = SpeedFactor(gh.request.speed_factor)
            plan = plan_joint_move(d.robot.model, d.state().q.copy(), goal, sf)
        except (RciError, ValueError) as e:
            result.message = str(e)
            return "aborted", result

        def feedback(state):
            fb = MoveJoints.Feedback()
            fb.positions = state.q.tolist()
            return fb

        def reached(state):
            err = float(np.max(np.abs(state.q - plan.goal)))
            return err <= JOINT_TOLERANCE, f"{err:.4g} rad from the goal"

        outcome, text, state = self._run(gh, "move_joints", JointMover.params_of(plan),
                                         plan.duration, feedback, reached)
        result.success, result.message = outcome == "succeeded", text
        if state is not None:
            result.final_positions = state.q.tolist()
        return outcome, result

    def _move_cartesian(self, gh):
        d, spec = self.d, self.d.spec
        result = MoveCartesian.Result()
        req = gh.request
        try:
            T = pose_matrix("target", req.target.position, req.target.orientation)
            sf = SpeedFactor(req.speed_factor)
            elbow = elbow_of_goal(req.elbow, spec)
            plan = plan_cartesian_move(d.robot.model, d.state().q.copy(), T, sf, elbow, "target")
        except (RciError, ValueError) as e:
            result.message = str(e)
            return "aborted", result

        def feedback(state):
            fb = MoveCartesian.Feedback()
            convert.fill_pose(fb.pose, state.toolTobase_pos_m)
            return fb

        def reached(state):
            M = state.toolTobase_pos_m
            dp = float(np.linalg.norm(M[:3, 3] - T[:3, 3]))
            dr = float(np.linalg.norm(d.robot.model.pose_error(T, M)[3:]))
            ok = dp <= POSITION_TOLERANCE and dr <= ROTATION_TOLERANCE
            return ok, f"{dp * 1e3:.3g} mm and {dr:.3g} rad from the target"

        outcome, text, state = self._run(gh, "move_cartesian", CartesianMover.params_of(plan),
                                         plan.duration, feedback, reached)
        result.success, result.message = outcome == "succeeded", text
        if state is not None:
            convert.fill_pose(result.final_pose, state.toolTobase_pos_m)
        return outcome, result

    # -- the common run -----------------------------------------------------------------------
    def _run(self, gh, plugin: str, params: dict, duration: float, feedback, reached):
        d, m = self.d, self.d.manager
        try:
            t0, _ = m.begin_move(plugin, params)
        except (RciError, ValueError) as e:
            return "aborted", str(e), None
        start = time.monotonic()
        canceled = False
        ev = None
        while ev is None:
            ev = m.wait_terminal(t0, FEEDBACK_PERIOD)
            if ev is not None:
                break
            if gh.is_cancel_requested and not canceled:
                canceled = True
                try:
                    m.stop(user=False)
                except RciError as e:
                    d.log.error(f"{plugin}: cancel: {e}")
                continue
            state = d.state()
            if state is not None and gh.is_active:
                fb = feedback(state)
                fb.progress = min(1.0, (time.monotonic() - start) / duration) if duration else 1.0
                gh.publish_feedback(fb)
        restored = m.end_move()
        state = d.state()
        if isinstance(ev, Failed):
            return "aborted", f"{plugin} failed: {ev.text}{restored}", state
        if canceled:
            return "canceled", f"canceled: brought to rest{restored}", state
        if m.user_stopped:
            return "aborted", f"stopped by stop_move{restored}", state
        ok, how = reached(state) if state is not None else (False, "no state")
        if not ok:
            return "aborted", f"finished but {how}{restored}", state
        fb = feedback(state)
        fb.progress = 1.0
        gh.publish_feedback(fb)
        return "succeeded", restored.lstrip("; "), state

"""Motion: rest-to-rest moves and streamed targets on Ruckig, and the planning of a whole move.

Owns the speed factor (one value type, checked once when built), the limits it scales, the
joint-goal and pose checks the generators and the shapers share, the Ruckig plumbing, the
generators (JointMotionGenerator, CartesianMotionGenerator, OnlineJointTarget), and move planning
(plan_joint_move, plan_cartesian_move: the goal, the speed factor the whole move keeps to, its
duration) used by both the Python API and the node's actions. Pure: no sockets, no clocks. May
import the bottom modules (errors, spec, geometry, scheduling, numeric), protocol and kinematics.
"""

from rci_driver.motion.checks import (
    DEFAULT_SOFT_LIMIT_MARGIN,
    as_pose,
    as_vector,
    check_joint_goal,
    soft_limits,
)
from rci_driver.motion.generators import CartesianMotionGenerator, JointMotionGenerator
from rci_driver.motion.online_target import OnlineJointTarget
from rci_driver.motion.planning import MovePlan, plan_cartesian_move, plan_joint_move
from rci_driver.motion.profiles import advance, cycles_of, make_ruckig, plan_profile, set_rest
from rci_driver.motion.speed import DEFAULT_MARGIN, SpeedFactor, joint_limits

__all__ = [
    "DEFAULT_MARGIN",
    "DEFAULT_SOFT_LIMIT_MARGIN",
    "CartesianMotionGenerator",
    "JointMotionGenerator",
    "MovePlan",
    "OnlineJointTarget",
    "SpeedFactor",
    "advance",
    "as_pose",
    "as_vector",
    "check_joint_goal",
    "cycles_of",
    "joint_limits",
    "make_ruckig",
    "plan_cartesian_move",
    "plan_joint_move",
    "plan_profile",
    "set_rest",
    "soft_limits",
]

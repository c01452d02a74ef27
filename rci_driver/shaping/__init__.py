"""Command shaping applied before every send, so that no command trips the controller's limit
reflexes. The controller checks every command: joint positions against q_min/q_max, and the
finite-difference velocity, acceleration and jerk of consecutive commands against
dq/ddq/dddq_max (Cartesian: dp/ddp/dddp_max, translation and rotation), torques against tau_max
and their rate against dtau_max. The shapers keep every one of those inside `margin` x the limit
whatever the caller sends, and refuse NaN/inf/wrong lengths with a ShapingError naming the field
and index. The folder owns the shaping config (config), the controller's finite differences
(differences), the rate limiter's state machine (machine), the joint shaper's float fast path
(fastpath) and the three shapers (joint, cartesian, torque); it imports only the bottom modules,
protocol, kinematics and motion.
"""

from rci_driver.shaping.cartesian import CartesianShaper
from rci_driver.shaping.config import ShapingConfig, ShapingError
from rci_driver.shaping.joint import JointShaper
from rci_driver.shaping.machine import MODES
from rci_driver.shaping.torque import TorqueShaper

__all__ = ["MODES", "CartesianShaper", "JointShaper", "ShapingConfig", "ShapingError",
           "TorqueShaper"]

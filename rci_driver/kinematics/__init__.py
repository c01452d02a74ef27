"""Kinematics owns the model of the arm: the Pinocchio model built from the DH table and the
inertias of `RobotSpec`, forward kinematics, the Jacobian and the rigid-body dynamics
(`model`), the elbow angle of the 7-joint arms (`elbow`) and the inverse kinematics (`ik`). It
imports only the bottom modules (spec, geometry); the simulator and every layer above use it.
The pose helpers are geometry's (one home): import them from there.
"""

from rci_driver.kinematics.ik import IKError
from rci_driver.kinematics.model import RobotModel, dh_placement

__all__ = [
    "IKError",
    "RobotModel",
    "dh_placement",
]

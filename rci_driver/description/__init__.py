"""The robot's URDF, generated from config/robots/<model>.yaml (no hand-written copy to drift).

`python -m rci_driver.description --model xMate3 --prefix left_` prints it; the node publishes it
as robot_description (rci_driver/node/description.py). See urdf.py for the frame layout.
"""

from rci_driver.description.urdf import FLANGE, TCP, frame_names, joint_names, load_geometry, urdf

__all__ = ["FLANGE", "TCP", "frame_names", "joint_names", "load_geometry", "urdf"]

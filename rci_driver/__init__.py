"""rci_driver: a Python driver and ROS 2 node for ROKAE xMate arms over RCI."""

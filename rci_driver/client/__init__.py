"""The client: the sockets to one controller (link.py: TCP commands with their replies, the UDP
state stream and commands), the argument checks every command's input goes through before it is
sent (validate.py), and `Robot` (robot.py), the Python API of the non-real-time commands.

Imports the bottom modules, protocol and kinematics (the model for the robot's spec). The 1 kHz
side of the Python API is in realtime/ (the loop) and controllers/run.py (motions).
"""

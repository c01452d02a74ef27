"""The client layer and the Python API, over real loopback sockets, without ROS.

test_link: TcpLink and UdpLink against a raw TCP peer scripted per test (raw_server) and plain
UDP sockets. test_robot: Robot, each command read back from the simulated controller.
test_control: the real-time loop and the motions (move_j, move_l, streaming, impedance,
torque) under both of the simulator's command policies. The simulator is a real subprocess
(helpers.sim_fixture), one per module or per parameter.
"""

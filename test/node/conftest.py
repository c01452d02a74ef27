"""The ROS 2 node as a real process (`python -m rci_driver.node`) against the simulated
controller, another process, through an rclpy client spinning in this process.

node_harness.rig_fixture gives a module its rig (simulator + node + client, stopped at the
end with the node's exit code checked); node_calls holds the calls the tests share (status,
wait_for, reset between tests, switch, action). Also here: the bringup launch (test_bringup),
the URDF (test_description, partly without the node) and TF (test_tf).
"""

"""The session bag: the Recorder and the LoopCycle encoder in process (test_recording, bags read
back with rosbags and mcap), the node's recording end to end (test_node_recording: a real
node and simulator, a session through rclpy, SIGINT), and what reads bags (replay, into-sim,
report, recover).
"""

"""Faults, against the real processes: the simulator's fault interface (packet loss, bursts,
delay, a dropped TCP connection, a reboot, e-stops, collisions), faulty controller plugins
(test/plugins), bad input at every node service, and fuzzed bytes on the wire both ways
(test_fuzz, in process and over loopback).

fault_support.fault_rig is the rig these modules share: a loss threshold of 50 cycles, the
loop at SCHED_FIFO, controller_state, diagnostics and robot_state recorded.
"""

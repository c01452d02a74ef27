"""The simulated controller on its own, as a real process (helpers.sim_fixture) over loopback:
driven by a raw RCI client (sim_client.RawClient; the root conftest's `client`) or by a client
written as the vendor's does it (vendor_client). The state stream, the TCP commands, motion
execution and its limit reflexes, the command policies, fault injection. test_sim_requests runs
in process (marked unit): the TCP command table, and the simulator's own setter checks held
against the client's.
"""

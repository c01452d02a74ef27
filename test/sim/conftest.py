"""The simulated controller on its own, as a real process (helpers.sim_fixture) over loopback:
driven by a raw RCI client (sim_client.RawClient; the root conftest's `client`) or by a client
written as the vendor's does it (vendor_client). The state stream, the TCP commands, motion
execution and its limit reflexes, the command policies, fault injection. (The simulator's TCP
command table and its own setter checks, held against the client's, are unit tests:
test/unit/test_sim_requests.py.)
"""

"""The fast tier (`pytest -m unit`, `make test-fast`): the layers' code in process, deterministic,
no sockets and no processes (the root conftest refuses both to a test marked `unit`). The
protocol, geometry, kinematics, motion, shaping, numeric and errors modules; the client's
argument checks and the simulator's own (test_sim_requests); the real-time loop against a
scripted link and the shared-memory blocks in one process; and the import direction of the
layers (test_layers).
"""
